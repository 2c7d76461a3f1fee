"""Planned experiments (`calib.Candidate`) and grids of them (`calib.design_grid`).

A candidate is what an experimentalist decides before running anything: the scene and
its settings (wall speed, wall pressure, gap, driving force, wall conditions), the
positions that would be read (heights, or radii in the annular cell) and, for a
start-up, the times; whether the wall shear stress (a rheometer's torque or force) would
be recorded; the noise the readings are expected to carry; and what the run would cost.
`calib.design` ranks candidates by what they would teach about the material.

The scene is any registered scene (`calib._scenes.planar.SCENES`, by `kind`): the candidate asks
it for its domain and stress wall and never branches on its type, so scenes added later
(the annular cell, an incline) are candidates as soon as they exist.

Candidate files (`read_candidates`, used by `calib design`) are TOML::

    [defaults]                 # optional: applies to every entry below
    noise = 0.01               # sd = 1 % of the largest predicted speed
    points = 30

    [[candidate]]              # one experiment: scalars only
    kind = "shear"
    U = 0.0089                 # any field of the scene (its `toml_fields`)
    wall_stress = true
    wall_stress_noise = 0.01
    cost = 2.0
    label = "fast shear with torque"

    [[grid]]                   # a grid: list values are ranges (a Cartesian product)
    kind = "channel"
    G = [6e4, 8e4, 1e5]
    points = [10, 30]
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import pathlib
import tomllib
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._observations.data import Data
from .._scenes.boundary import from_toml
from .._scenes.planar import SCENES, Scene, check_scene


@dataclasses.dataclass(frozen=True, eq=False)
class Candidate:
    """One planned experiment: what would be measured, how precisely, at what cost.

    Args:
        scene: the scene with its settings (`calib.Shear(U=...)`, `calib.Channel(G=...)`,
            `calib.Couette(V=...)`, ...).
        y: the positions that would be read [m] (heights in [0, H]; radii in the
            annular cell; `scene.domain`).
        t: times [s] of a start-up transient, one per reading (None: a steady profile).
        sigma: the expected noise sd of the velocity readings [m/s], a scalar or one per
            reading; or
        noise: the same as a fraction of the largest predicted speed (the median over the
            belief's draws of the profile's largest |u|). Give exactly one of the two.
        wall_stress_sigma: the sd [Pa] of a wall shear stress recorded at
            `scene.stress_wall` (a torque or force); or
        wall_stress_noise: the same as a fraction of the predicted wall stress. Neither:
            no wall stress is recorded.
        cost: what the run would cost, in any unit (days, euros); optional. `calib.design`
            then reports the gain per cost.
        label: a name for tables and plots (default: the scene and its settings).
        settings: the grid coordinates of the candidate (`design_grid` fills them; the
            plots chart the gain against them).

    Raises:
        ValueError: positions outside the domain, negative times, a non-positive noise,
            both or neither of `sigma` and `noise`, a non-positive cost.
    """

    scene: Scene
    y: ArrayLike
    t: ArrayLike | None = None
    sigma: ArrayLike | None = None
    noise: float | None = None
    wall_stress_sigma: float | None = None
    wall_stress_noise: float | None = None
    cost: float | None = None
    label: str | None = None
    settings: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        check_scene("calib.Candidate", self.scene)
        if (self.sigma is None) == (self.noise is None):
            raise ValueError("calib.Candidate: give exactly one of `sigma` (the readings' "
                             "noise sd in m/s) and `noise` (a fraction of the largest "
                             "predicted speed, e.g. 0.01)")
        if self.wall_stress_sigma is not None and self.wall_stress_noise is not None:
            raise ValueError("calib.Candidate: give at most one of `wall_stress_sigma` [Pa] "
                             "and `wall_stress_noise` (a fraction of the wall stress)")
        for name in ("noise", "wall_stress_sigma", "wall_stress_noise", "cost"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _positive(name, value))
        # The readings' own checks (positions in the domain, times, sigma) are calib.Data's.
        data = self.template()
        object.__setattr__(self, "y", data.y)
        object.__setattr__(self, "t", data.t)
        if self.sigma is not None:
            object.__setattr__(self, "sigma", data.sigma)
        if self.label is None:
            object.__setattr__(self, "label", _default_label(self))
        object.__setattr__(self, "settings", dict(self.settings))

    @property
    def kind(self) -> str:
        return type(self.scene).kind

    @property
    def wall_stress(self) -> bool:
        """Whether the wall shear stress would be recorded."""
        return self.wall_stress_sigma is not None or self.wall_stress_noise is not None

    def __len__(self) -> int:
        return int(np.size(self.y))

    def template(self) -> Data:
        """A `calib.Data` of this design with zero readings: what the forward model that
        `calib.design` predicts this experiment with is built from (the readings themselves
        do not enter it)."""
        return Data(self.scene, np.asarray(self.y), np.zeros(np.size(self.y)),
                    t=None if self.t is None else np.asarray(self.t),
                    sigma=None if self.sigma is None else np.asarray(self.sigma))

    def data(self, u, wall_stress=None, *, sigma=None, wall_stress_sigma=None) -> Data:
        """The `calib.Data` of this experiment once run: readings `u` (and the wall stress,
        when it is recorded) with the noise sds it was planned with (`sigma`,
        `wall_stress_sigma` give them when the plan states them relative)."""
        sigma = self.sigma if sigma is None else sigma
        if sigma is None:
            raise ValueError("calib.Candidate.data: this candidate's noise is relative; give "
                             "the absolute `sigma` [m/s]")
        if self.wall_stress and wall_stress is None:
            raise ValueError("calib.Candidate.data: this candidate records the wall stress; "
                             "give `wall_stress`")
        ws_sigma = self.wall_stress_sigma if wall_stress_sigma is None else wall_stress_sigma
        if self.wall_stress and ws_sigma is None:
            raise ValueError("calib.Candidate.data: the wall stress noise is relative; give "
                             "the absolute `wall_stress_sigma` [Pa]")
        return Data(self.scene, np.asarray(self.y), np.asarray(u),
                    t=None if self.t is None else np.asarray(self.t), sigma=np.asarray(sigma),
                    wall_stress=wall_stress if self.wall_stress else None,
                    wall_stress_sigma=ws_sigma if self.wall_stress else None)


def _positive(name, value) -> float:
    """`value` as a positive finite float, or a ValueError naming `name`."""
    try:
        number = float(value) if not isinstance(value, bool | str) else math.nan
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"calib.Candidate: `{name}` must be a positive number, got {value!r}")
    return number


def _fmt(value) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def _default_label(c: Candidate) -> str:
    """The scene's kind, its settings that differ from the defaults, the readings."""
    defaults = SCENES[c.kind]()
    parts = [c.kind] + [f"{k}={_fmt(float(getattr(c.scene, k)))}" for k in c.scene.toml_fields
                        if float(getattr(c.scene, k)) != float(getattr(defaults, k))]
    parts += [f"{w}={getattr(c.scene, w).toml_name}" for w in ("g_bottom", "g_top")
              if getattr(c.scene, w) != getattr(defaults, w)]
    if "heights" in c.settings:
        parts.append(f"heights#{c.settings['heights']}")
    parts.append(f"{np.unique(c.y).size} pts")
    if c.t is not None:
        parts.append(f"x {np.unique(c.t).size} times")
    for name in ("noise", "sigma"):
        if name in c.settings:
            parts.append(f"{name}={_fmt(float(c.settings[name]))}")
    if c.wall_stress:
        parts.append("+ wall stress")
    return " ".join(parts)


# Keys of a grid or candidate entry besides the scene's own fields.
_READING_KEYS = ("points", "heights", "y", "times")
_NOISE_KEYS = ("noise", "sigma", "wall_stress", "wall_stress_noise", "wall_stress_sigma")
_OTHER_KEYS = ("cost", "label")


def _axis(value) -> list:
    """A grid axis: a list or tuple (or 1-D array) is a range, anything else one value."""
    if isinstance(value, list | tuple):
        return list(value)
    if isinstance(value, np.ndarray) and value.ndim == 1:
        return list(value)
    return [value]


def _positions(scene, points, heights, y):
    lo, hi = (float(v) for v in scene.domain)
    if y is not None:
        return np.asarray(y, dtype=float)
    if heights is not None:
        fractions = np.asarray(heights, dtype=float)
        if fractions.ndim != 1 or np.any((fractions < 0) | (fractions > 1)):
            raise ValueError("calib.design_grid: `heights` are fractions of the domain, in "
                             f"[0, 1] (0 at {lo:g} m, 1 at {hi:g} m), got {heights!r}")
        return lo + fractions * (hi - lo)
    if isinstance(points, bool) or not isinstance(points, int | np.integer) or points < 1:
        raise ValueError(f"calib.design_grid: `points` must be a positive integer, got "
                         f"{points!r}")
    # Interior positions, evenly spread: a wall's own velocity carries no information.
    return np.linspace(lo, hi, int(points) + 2)[1:-1]


def design_grid(scene_kind: str, *, points: int | Sequence[int] = 30, heights=None, y=None,
                times=None, noise: float | Sequence[float] | None = None,
                sigma: float | Sequence[float] | None = None,
                wall_stress: bool | Sequence[bool] = False, wall_stress_noise=None,
                wall_stress_sigma=None, cost=None, **ranges) -> list[Candidate]:
    """Candidates over a grid of scene settings and readings (a Cartesian product).

    Every keyword may be a single value or a list of values (an axis of the grid):

    Args:
        scene_kind: the scene, by its name in scene files: "shear", "channel", "couette",
            "incline", "chute" (`calib.Shear`, `calib.Channel`, `calib.Couette`,
            `calib.Incline`, `calib.Chute`), or any scene registered later.
        **ranges: the scene's fields (its `toml_fields`: e.g. U, Pw, H for shear; G for
            the channel; V, R_in, R_out for the annular cell) and its wall conditions
            (`g_bottom`, `g_top`: "zero_flux", "zero", "local" or the objects).
        points: the number of evenly spaced interior readings (30); or
        heights: which positions, as fractions of the domain in [0, 1] (a list of floats
            is one layout; a list of lists, several); or
        y: absolute positions [m] (one layout).
        times: the times [s] of a start-up (every position is read at every time);
            None: the steady profile.
        noise / sigma: the readings' expected noise, relative to the largest predicted
            speed or in m/s (exactly one; see `calib.Candidate`).
        wall_stress: whether the wall shear stress is recorded (False), e.g.
            [False, True].
        wall_stress_noise / wall_stress_sigma: its noise, relative or in Pa (required
            with wall_stress=True).
        cost: a number, or a function of the candidate (e.g. of its wall speed).

    Returns:
        a list of `calib.Candidate`, each with its grid coordinates in `settings`.

    Raises:
        ValueError: an unknown scene kind or key (the error lists the valid ones), a
            scene setting the scene refuses, a candidate the checks of `Candidate` refuse.
    """
    if scene_kind not in SCENES:
        kinds = ", ".join(f'"{k}"' for k in SCENES)
        raise ValueError(f"calib.design_grid: unknown `scene_kind` {scene_kind!r}; choose "
                         f"from {kinds}")
    cls = SCENES[scene_kind]
    allowed = set(cls.toml_fields) | {"g_bottom", "g_top"}
    unknown = sorted(set(ranges) - allowed)
    if unknown:
        raise ValueError(f"calib.design_grid: {scene_kind} has no setting {unknown}; its "
                         f"settings are {sorted(allowed)}, the readings' keys "
                         f"{list(_READING_KEYS + _NOISE_KEYS)} and `cost`")
    given = sum(v is not None for v in (heights, y))
    if given > 1:
        raise ValueError("calib.design_grid: give at most one of `heights` and `y`")
    if (noise is None) == (sigma is None):
        raise ValueError("calib.design_grid: give exactly one of `noise` (a fraction of the "
                         "largest predicted speed, e.g. 0.01) and `sigma` [m/s]")
    axes = {k: _axis(v) for k, v in ranges.items()}
    axes["wall_stress"] = _axis(wall_stress)
    axes["noise" if noise is not None else "sigma"] = _axis(noise if noise is not None
                                                             else sigma)
    if heights is not None:
        h = list(heights)
        axes["heights"] = h if h and all(np.ndim(v) == 1 for v in h) else [h]
    elif y is None:
        axes["points"] = _axis(points)
    names = list(axes)
    out = []
    for values in itertools.product(*(axes[n] for n in names)):
        point = dict(zip(names, values, strict=True))
        fields = {k: v for k, v in point.items() if k in cls.toml_fields}
        conditions = {w: from_toml(f"calib.design_grid({w}=...)", w, point[w])
                      if isinstance(point[w], str) else point[w]
                      for w in ("g_bottom", "g_top") if w in point}
        scene = cls(**{k: float(v) for k, v in fields.items()}, **conditions)
        pos = _positions(scene, point.get("points"), point.get("heights"), y)
        t = None
        if times is not None:
            tt = np.asarray(times, dtype=float).ravel()
            pos, t = np.tile(pos, tt.size), np.repeat(tt, pos.size)
        records = bool(point["wall_stress"])
        if records and wall_stress_noise is None and wall_stress_sigma is None:
            raise ValueError("calib.design_grid: wall_stress=True needs `wall_stress_noise` "
                             "(a fraction of the wall stress) or `wall_stress_sigma` [Pa]")
        settings = {k: (float(v) if k in cls.toml_fields else v) for k, v in point.items()
                    if k not in ("heights",) and len(axes[k]) > 1 or k == "wall_stress"}
        if "heights" in axes and len(axes["heights"]) > 1:
            settings["heights"] = axes["heights"].index(point["heights"])
        candidate = Candidate(
            scene, pos, t=t, sigma=point.get("sigma"), noise=point.get("noise"),
            wall_stress_noise=wall_stress_noise if records else None,
            wall_stress_sigma=wall_stress_sigma if records else None,
            settings=settings)
        if cost is not None:
            value = cost(candidate) if callable(cost) else cost
            candidate = dataclasses.replace(candidate, cost=value, label=candidate.label)
        out.append(candidate)
    return out


def read_candidates(path) -> list[Candidate]:
    """The candidates of a TOML file (module docstring: `[defaults]`, `[[candidate]]`,
    `[[grid]]`); errors name the file and the entry."""
    path = pathlib.Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"calib: candidates file {path} not found") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"calib: candidates file {path} is not valid TOML: {err}") from None
    unknown = sorted(set(doc) - {"defaults", "candidate", "grid"})
    if unknown:
        raise ValueError(f"calib: {path}: unknown tables {unknown}; expected [defaults], "
                         "[[candidate]] and [[grid]]")
    defaults = dict(doc.get("defaults", {}))
    out = []
    for table in ("candidate", "grid"):
        entries = doc.get(table, [])
        if not isinstance(entries, list):
            raise ValueError(f"calib: {path}: write [[{table}]] (an array of tables)")
        for k, entry in enumerate(entries):
            spec = defaults | dict(entry)
            where = f"calib: {path}: [[{table}]] number {k + 1}"
            kind = spec.pop("kind", None)
            label = spec.pop("label", None)
            if kind is None:
                raise ValueError(f"{where} needs `kind` (" + ", ".join(
                    f'"{s}"' for s in SCENES) + ")")
            if table == "candidate":
                ranged = [n for n, v in spec.items() if isinstance(v, list) and n not in (
                    "heights", "y", "times")]
                if ranged:
                    raise ValueError(f"{where}: {ranged} are lists; a [[candidate]] is one "
                                     "experiment (write ranges in a [[grid]])")
            try:
                made = design_grid(kind, **spec)
            except (TypeError, ValueError) as err:
                raise ValueError(f"{where}: {err}") from None
            if label is not None:
                made = [dataclasses.replace(c, label=label if len(made) == 1 else
                                            f"{label} {c.label}") for c in made]
            out.extend(made)
    if not out:
        raise ValueError(f"calib: {path} holds no [[candidate]] or [[grid]]")
    return out
