"""Observations: velocity readings in one experiment (one scene), and their files.

Only the velocity is observed, u_i = u(y_i [, t_i]) + noise, with Gaussian noise of
known standard deviation `sigma` (one value, or one per point) or, with
`sigma=None`, of one unknown level that `calib.fit` infers. Optionally the wall shear
stress is measured too (what a rheometer records as torque or force), which is what
separates A from mu_s in a velocity-driven scene (docs/model.md, "Four things", identifiability).

Files: a CSV with columns y, u and optionally t, sigma (SI units), and the scene in a
small TOML file beside it (same name, `.toml`)::

    [scene]
    kind = "shear"        # any registered scene kind (`calib._scenes.planar.SCENES`)
    d = 0.0008
    H = 0.016
    U = 8.86e-05          # any field of that scene (its `toml_fields`); the rest default

    [wall_stress]         # optional: the measured shear stress at the top wall [Pa]
    value = 22.5
    sigma = 0.2

    [noise]               # optional (default: known): the noise model, calib._observations.noise
    kind = "student_t"    # "known", "scaled", "floor" or "student_t", with its fields
    nu = 4.0

    [slip]                # optional (default: none): wall slip, calib._forward.slip
    value = 0.9           # or: infer = true
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import pathlib
import tomllib

import numpy as np

from .._files import ExistingFilesError, replace_atomically
from .._forward.slip import InferSlip, check_slip, slip_from_toml, slip_toml
from .._scenes.boundary import ZeroFlux, from_toml
from .._scenes.planar import SCENES, Scene, check_scene
from .._validate import real_array
from .noise import AbstractNoise, KnownNoise, check_noise, noise_from_toml


def _vector(name, value, n=None):
    arr = real_array("calib.Data", name, value)
    if arr.ndim != 1:
        raise ValueError(f"calib.Data: `{name}` must be 1-D, got shape {arr.shape}")
    if n is not None and arr.size != n:
        raise ValueError(f"calib.Data: `{name}` has {arr.size} values but `y` has {n} "
                         "positions")
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class Data:
    """Velocity observations of one experiment.

    Args:
        scene: the scene of the experiment (`calib.Shear`, `calib.Channel`,
            `calib.Couette`, `calib.Incline`, `calib.Chute`: any registered kind).
        y: positions of the n readings [m], an (n, scene.dim) array, or in a 1D scene
            (every scene so far) a vector of the coordinate, in `scene.domain` (heights in
            [0, H]; `calib.Couette`: radii in [R_in, R_out]; `calib.Chute`: x across the
            gap, in [0, W]). `Data.positions` is always (n, dim).
        u: velocities [m/s], one per height.
        t: times [s] of a transient, one per reading (None: a steady profile).
        sigma: noise standard deviation [m/s], a scalar or one per reading (None: unknown,
            inferred by `calib.fit`).
        wall_stress: measured shear stress at the top wall [Pa] (optional; the wall at
            `scene.stress_wall`: `calib.Couette`'s inner wall).
        wall_stress_sigma: its standard deviation [Pa] (required with `wall_stress`).
        noise: the noise model of the readings (*Noise models* in this reference):
            `calib.KnownNoise()` (the default: Gaussian with sd `sigma`), `calib.ScaledNoise()`,
            `calib.NoiseFloor()`, `calib.StudentT(nu=...)` or `calib.GPDiscrepancy()`.
        slip: wall slip (*Wall slip* in this reference): None (no slip, the default); a
            number (shear: the fraction in (0, 1] of the wall speed the first layer moves
            at; channel: the slip speed [m/s] at both walls, >= 0, along the flow); or
            `calib.InferSlip()` to infer it.

    Raises:
        ValueError: no points, NaN or infinite values, heights outside the layer,
            negative times, non-positive sigma, or lengths that do not match.
    """

    scene: Scene
    y: np.ndarray
    u: np.ndarray
    t: np.ndarray | None = None
    sigma: np.ndarray | None = None
    wall_stress: float | None = None
    wall_stress_sigma: float | None = None
    noise: AbstractNoise | None = None
    slip: float | InferSlip | None = None

    def __post_init__(self):
        check_scene("calib.Data", self.scene)
        if np.size(self.y) == 0:
            raise ValueError("calib.Data: no points (`y` is empty)")
        # The scene checks its positions: shape (n, scene.dim) (a vector in a 1D scene),
        # inside the scene.
        positions = self.scene.check_positions("calib.Data", "y", self.y)
        n = positions.shape[0]
        y = positions[:, 0] if self.scene.dim == 1 else positions
        u = _vector("u", self.u, n)
        t = None if self.t is None else _vector("t", self.t, n)
        if t is not None and t.min() < 0:
            raise ValueError("calib.Data: `t` must be non-negative")
        sigma = self.sigma
        if sigma is not None:
            sigma = _vector("sigma", sigma)
            sigma = np.full(n, sigma[0]) if sigma.size == 1 else _vector("sigma", sigma, n)
            if np.any(sigma <= 0):
                raise ValueError("calib.Data: `sigma` must be positive (a zero or negative "
                                 "noise level has no likelihood)")
        if (self.wall_stress is None) != (self.wall_stress_sigma is None):
            raise ValueError("calib.Data: give `wall_stress` and `wall_stress_sigma` together")
        if self.wall_stress is not None:
            for name in ("wall_stress", "wall_stress_sigma"):
                if not math.isfinite(float(getattr(self, name))):
                    raise ValueError(f"calib.Data: `{name}` must be finite")
            if float(self.wall_stress_sigma) <= 0:
                raise ValueError("calib.Data: `wall_stress_sigma` must be positive")
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "sigma", sigma)
        noise = check_noise(self.noise)
        noise.check(self)
        object.__setattr__(self, "noise", noise)
        object.__setattr__(self, "slip", check_slip(self.scene, self.slip))

    @property
    def positions(self) -> np.ndarray:
        """The readings' positions as an (n, scene.dim) array (`y` is the same positions,
        a vector of their one coordinate in a 1D scene)."""
        return self.y.reshape(len(self.u), self.scene.dim)

    @property
    def steady(self) -> bool:
        return self.t is None

    # What the readings are, in the misfit report.
    quantity = "velocity"

    def check_known(self, known: dict, where: str) -> None:
        """Raise a ValueError from `where` when these readings cannot answer a fit with
        the `known` parameters: one reading with a noise parameter to infer (the posterior
        would be the prior's and the chains would disagree, for which the sampler's advice,
        more warm-up, is wrong)."""
        noise = check_noise(self.noise)
        if len(self) == 1 and (self.sigma is None or noise.latent(self)):
            what = ("an unknown noise level (`sigma=None`)" if self.sigma is None else
                    f"the noise parameter of calib.{type(noise).__name__}() "
                    f"({', '.join(noise.latent(self))})")
            raise ValueError(f"{where}: one reading cannot identify {what}: a noise "
                             "parameter is inferred from the readings' scatter about the "
                             "model, and one reading has none; give more readings, or its "
                             "error bar `sigma` with the default calib.KnownNoise()")

    def reading(self, i: int) -> dict:
        """Where reading i was taken, for the misfit report: its coordinate y (and y / d)
        in a 1D scene, else its position; its time in a transient; `at` says it in words."""
        d = float(self.scene.d)
        if self.scene.dim == 1:
            out = {"y": float(self.y[i]), "y_over_d": float(self.y[i]) / d,
                   "at": f"{self.scene.coordinate} = {float(self.y[i]) / d:.3g} d"}
        else:
            out = {"position": [float(v) for v in self.positions[i]],
                   "at": "(" + ", ".join(f"{v / d:.3g}" for v in self.positions[i]) + ") d"}
        if self.t is not None:
            out |= {"t": float(self.t[i]), "at": out["at"] + f", t = {float(self.t[i]):.3g} s"}
        return out

    def __len__(self) -> int:
        return self.u.size

    def to_csv(self, path, *, overwrite: bool = False) -> pathlib.Path:
        """Write the readings to `path` (CSV) and the scene to the `.toml` beside it.

        Refuses to replace either file unless `overwrite=True` (the TOML is named by the
        CSV, not by the caller). Each file is written beside itself and moved into place,
        so an interrupted or failed write (a full disk) leaves the old file or none,
        never half of one."""
        return write_data_files("calib.Data.to_csv", path, self.csv_text(), self.toml_text(),
                                overwrite=overwrite)

    def csv_text(self) -> str:
        """The readings as `to_csv` writes them: columns y, u and, where given, t, sigma."""
        columns = {"y": self.y, "u": self.u}
        if self.t is not None:
            columns["t"] = self.t
        if self.sigma is not None:
            columns["sigma"] = self.sigma
        out = io.StringIO(newline="")
        writer = csv.writer(out)
        writer.writerow(columns)
        for row in zip(*columns.values(), strict=True):
            writer.writerow([repr(float(v)) for v in row])
        return out.getvalue()

    def toml_text(self) -> str:
        """The scene file `to_csv` writes beside the CSV (`write_scene`)."""
        return scene_toml(self.scene, self.wall_stress, self.wall_stress_sigma,
                          noise=self.noise, slip=self.slip)

    @classmethod
    def read(cls, path, scene=None) -> Data:
        """Read a CSV written by `to_csv` (or by hand); the scene comes from `scene`
        (a TOML path or a scene object), by default the `.toml` beside the CSV."""
        path = pathlib.Path(path)
        try:
            # utf-8-sig: a byte-order mark (as spreadsheets write) is not part of "y".
            with path.open(newline="", encoding="utf-8-sig") as f:
                lines = list(csv.reader(f))
        except FileNotFoundError:
            raise ValueError(f"calib.Data.read: data file {path} not found") from None
        except IsADirectoryError:
            raise ValueError(f"calib.Data.read: {path} is a folder, not a data file") from None
        except UnicodeDecodeError:
            raise ValueError(f"calib.Data.read: {path} is not a text CSV file (it does not "
                             "decode as UTF-8: a binary or spreadsheet file?)") from None
        if not lines:
            raise ValueError(f"calib.Data.read: {path} is empty (it needs a header y,u[,t]"
                             "[,sigma] and data rows)")
        header = [h.strip() for h in lines[0]]
        missing = {"y", "u"} - set(header)
        if missing:
            found = ", ".join(repr(h) for h in header)
            other = next((c for c in ";\t|" if c in lines[0][0]), None) if len(
                header) == 1 else None
            hint = (f"; it looks {'tab' if other == chr(9) else repr(other)}-separated: "
                    "calib reads comma-separated values with '.' decimals"
                    if other else "")
            raise ValueError(f"calib.Data.read: {path} lacks the column(s) {sorted(missing)} "
                             f"(its header, split at commas: {found}){hint}")
        unknown = set(header) - {"y", "u", "t", "sigma"}
        if unknown:
            raise ValueError(f"calib.Data.read: {path} has unknown columns {sorted(unknown)}; "
                             "expected y, u, t, sigma")
        if len(set(header)) != len(header):
            raise ValueError(f"calib.Data.read: {path} names a column twice: {header}")
        # Every row must have exactly the header's fields: a row with an extra or a
        # missing value is an error, never silently cut or padded. Blank lines carry no
        # reading and are skipped (their line numbers still count).
        rows = []
        for line_number, fields in enumerate(lines[1:], start=2):
            if not any(f.strip() for f in fields):
                continue
            if len(fields) != len(header):
                raise ValueError(
                    f"calib.Data.read: {path}, line {line_number}: {len(fields)} field(s), "
                    f"but the header has {len(header)} ({','.join(header)}): {fields}")
            values = {}
            for name, field in zip(header, fields, strict=True):
                try:
                    values[name] = float(field)
                except ValueError:
                    raise ValueError(f"calib.Data.read: {path}, line {line_number}, column "
                                     f"`{name}`: {field!r} is not a number") from None
            rows.append(values)
        if not rows:
            raise ValueError(f"calib.Data.read: {path} has no data rows")

        def column(name):
            return np.array([r[name] for r in rows])

        wall, extras = (None, None), {}
        if scene is None or isinstance(scene, str | pathlib.Path):
            toml = path.with_suffix(".toml") if scene is None else scene
            scene, wall = read_scene(toml)
            extras = read_extras(toml)
        return cls(scene, column("y"), column("u"),
                   t=column("t") if "t" in header else None,
                   sigma=column("sigma") if "sigma" in header else None,
                   wall_stress=wall[0], wall_stress_sigma=wall[1], **extras)


# The tables a scene file may hold: the scene, a measured wall stress, a noise model, a
# wall slip, and the provenance of particle data (`calib.dem`).
TOML_TABLES = ("scene", "wall_stress", "noise", "slip", "dem")


def write_scene(scene, path, wall_stress=None, wall_stress_sigma=None, *, noise=None,
                slip=None) -> None:
    """Write a scene (and an optional wall-stress measurement, a noise model other than
    the default, a wall slip) as TOML (`scene_toml`), replacing `path` atomically."""
    replace_atomically(pathlib.Path(path), scene_toml(
        scene, wall_stress, wall_stress_sigma, noise=noise, slip=slip))


def scene_toml(scene, wall_stress=None, wall_stress_sigma=None, *, noise=None,
               slip=None) -> str:
    """The TOML text of a scene file: `[scene]` and the optional tables."""
    lines = ["[scene]", f'kind = "{scene.kind}"']
    lines += [f"{name} = {float(getattr(scene, name))!r}" for name in scene.toml_fields]
    # Fluidity wall conditions by name ("zero_flux", "zero", "local"); the default is left out.
    lines += [f'{w} = "{getattr(scene, w).toml_name}"' for w in ("g_bottom", "g_top")
              if not isinstance(getattr(scene, w), ZeroFlux)]
    if wall_stress is not None:
        lines += ["", "[wall_stress]", f"value = {float(wall_stress)!r}",
                  f"sigma = {float(wall_stress_sigma)!r}"]
    tables = [("noise", None if noise is None or isinstance(noise, KnownNoise)
               else noise.to_toml()), ("slip", slip_toml(slip))]
    for name, table in tables:
        if table is not None:
            lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def write_data_files(where: str, path, csv_text: str, toml_text: str, *,
                     overwrite: bool = False) -> pathlib.Path:
    """Write a data set's CSV to `path` and its scene TOML beside it (`.toml`), each
    atomically; refuse to replace either unless `overwrite` (`ExistingFilesError`, a
    FileExistsError naming them in its message and `paths`)."""
    path = pathlib.Path(path)
    toml = path.with_suffix(".toml")
    if not overwrite:
        taken = [str(p) for p in (path, toml) if p.exists()]
        if taken:
            raise ExistingFilesError(f"{where}: {' and '.join(taken)} already exist"
                                     f"{'s' if len(taken) == 1 else ''}; pass overwrite=True "
                                     "to replace them (the scene TOML goes beside the CSV)",
                                     taken)
    replace_atomically(path, csv_text)
    replace_atomically(toml, toml_text)
    return path


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(float(v))


def read_extras(path) -> dict:
    """The noise model and slip of a scene TOML ([noise] kind = "scaled" | "floor" |
    "student_t" | "gp" | "known", with the model's fields, e.g. nu = 4.0; [slip] value = 0.9 or
    infer = true), as keyword arguments of `calib.Data`; {} when it has neither."""
    doc = _load_toml(pathlib.Path(path))
    extras = {}
    if "noise" in doc:
        extras["noise"] = noise_from_toml(doc["noise"], path)
    if "slip" in doc:
        extras["slip"] = slip_from_toml(doc["slip"], path)
    return extras


def _load_toml(path):
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"calib: scene file {path} not found") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"calib: scene file {path} is not valid TOML: {err}") from None


def read_scene(path):
    """Read a scene TOML: returns (scene, (wall_stress, wall_stress_sigma) or (None, None)).

    [scene] may name the fluidity wall conditions: g_bottom / g_top = "zero_flux" (the
    default), "zero" or "local" (`calib.ZeroFlux`, `ZeroFluidity`, `LocalFluidity`)."""
    path = pathlib.Path(path)
    doc = _load_toml(path)
    unknown_tables = sorted(set(doc) - set(TOML_TABLES))
    if unknown_tables:
        raise ValueError(f"calib: {path}: unknown table(s) {unknown_tables}; a scene file "
                         f"has {', '.join(f'[{t}]' for t in TOML_TABLES)}")
    table = dict(doc.get("scene", {}))
    kind = table.pop("kind", None)
    conditions = {w: from_toml(f"calib: {path}: [scene]", w, table.pop(w))
                  for w in ("g_bottom", "g_top") if w in table}
    if kind not in SCENES:
        kinds = " or ".join(f'"{k}"' for k in SCENES)
        raise ValueError(f"calib: {path}: [scene] needs kind = {kinds}, got {kind!r}")
    cls = SCENES[kind]
    unknown = set(table) - set(cls.toml_fields)
    if unknown:
        raise ValueError(f"calib: {path}: unknown {kind} fields {sorted(unknown)}")
    for name, value in table.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"calib: {path}: [scene] {name} = {value!r} must be a number "
                             "in SI units (e.g. H = 0.016, not \"16 mm\")")
    scene = cls(**{k: float(v) for k, v in table.items()}, **conditions)
    wall = doc.get("wall_stress")
    if wall is None:
        return scene, (None, None)
    if set(wall) != {"value", "sigma"}:
        raise ValueError(f"calib: {path}: [wall_stress] needs exactly `value` and `sigma`")
    return scene, (float(wall["value"]), float(wall["sigma"]))
