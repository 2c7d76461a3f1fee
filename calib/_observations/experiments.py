"""The forward model of one experiment: material parameters -> predicted observations.

Each `Data` becomes an `Experiment` that knows which solver it needs (steady for a
steady profile, the model `calib.choose_model` picks for a transient) and how to
pick the observed points out of the solution. Solver failures are not raised here:
the status travels with the prediction so that the likelihood can reject the proposal.
"""

from __future__ import annotations

import dataclasses

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from .._forward.models import Inertial, Steady, as_arrays, choose, solve_compiled
from .._forward.slip import apply_slip_to_scene, apply_slip_to_velocity
from .._forward.status import Status
from .._scenes.boundary import conditions_key
from .data import Data
from .padding import bucket, pad

# A transient fit's step tolerance follows the data's noise (`noise_tolerance`). Measured on
# the quasi-static shear start-up (A = 0.83, 30 readings over 0.01-0.2 s, n = 24, against
# n = 32 at rtol 1e-9; benchmarks/results/transient_tolerance.md): the largest velocity
# error at the readings is about 0.2 rtol max|u| (rtol 1e-6: 2.1e-5 sigma of 1 % noise;
# 1e-4: 2.1e-3; 1e-3: 1.7e-2; 1e-2: 5.3e-2), and the solver takes 138, 55, 37, 27 steps
# at rtol 1e-6, 1e-4, 1e-3, 1e-2 (one value and derivative: 56, 18, 15, 13 ms). The rule
# aims at 0.02 of the smallest sigma, and rounds to the nearest power of ten (so at most
# 10^0.5 looser: 0.06 sigma, inside the tenth of the noise the issue allows), so that
# data sets of one design with slightly different noise share their programs.
_NOISE_FRACTION = 0.1  # rtol = this x sigma_min / max|u|, to the nearest power of 10
_RTOL_RANGE = (1e-8, 1e-3)  # never looser than 1e-3, never tighter than 1e-8
_ATOL_PER_RTOL = 1e-2  # the state is scaled to O(1) (g / g_s, u / U)


def noise_tolerance(data: Data) -> float | None:
    """The relative step tolerance of a transient fit's solves for these data: a tenth of
    the smallest known noise relative to the largest reading, to the nearest power of ten
    (in log), kept in [1e-8, 1e-3]; None when the noise level is unknown (`sigma=None`:
    the model's default, 1e-6, stands)."""
    if data.sigma is None:
        return None
    peak = float(np.max(np.abs(data.u)))
    if not peak > 0:
        return None
    wanted = _NOISE_FRACTION * float(np.min(data.sigma)) / peak
    rounded = 10.0 ** np.round(np.log10(wanted))
    return float(np.clip(rounded, *_RTOL_RANGE))


@dataclasses.dataclass(frozen=True, eq=False)
class Experiment:
    """A `Data` prepared for repeated solves.

    What a compiled program may bake in (`key`) is the experiment's *structure*: the
    scene's type and wall conditions, the model (steady, quasi-static or inertial, with
    its resolution and step tolerance), and the padded sizes (`sizes`). Everything else
    - the scene's values, the reading positions and times, the readings' indices - is
    an *argument* (`arrays`), so that any data set of the same structure runs the same
    programs. The model is structure on purpose: switching between the quasi-static and
    the inertial model is a different program, and the step tolerance is rounded to a
    power of ten (`noise_tolerance`) so that nearby noise levels share one.
    """

    data: Data
    model: object
    reason: str
    y_eval: np.ndarray  # (m, dim) positions solved for; the last is `scene.stress_wall`
    t_eval: np.ndarray | None
    point_index: tuple  # (time index, height index) of every observation

    @classmethod
    def build(cls, data: Data, material_guess) -> Experiment:
        # The wall whose shear stress a `wall_stress` observes is solved for last.
        scene = data.scene
        wall = np.reshape(np.asarray(scene.stress_wall, dtype=float), (1, scene.dim))
        if data.steady:
            y_eval = np.concatenate([data.positions, wall])
            return cls(data, Steady(n=data.scene.fit_degree),
                       "steady data: the steady model", y_eval, None,
                       (None, np.arange(len(data))))
        y_unique, y_idx = np.unique(data.positions, axis=0, return_inverse=True)
        y_idx = y_idx.reshape(-1)
        t_unique, t_idx = np.unique(data.t, return_inverse=True)
        if t_unique[-1] <= 0:
            raise ValueError("calib.fit: transient data need a time after t = 0")
        # A given shear slip: choose for the wall speed the layer sees.
        seen = apply_slip_to_scene(as_arrays(data.scene), data.slip if isinstance(
            data.slip, float) else None)
        model, reason = choose(seen, material_guess, jnp.asarray(t_unique))
        if data.slip is not None and not data.scene.moving_wall and isinstance(model, Inertial):
            raise ValueError(
                "calib.fit: a transient channel with `slip` needs the quasi-static model (the "
                "slip speed is an exact shift of the quasi-static solution only), but this "
                f"one needs the inertial model ({reason}); fit it without slip")
        # Forward mode (NUTS's forward_mode_differentiation): a handful of material
        # parameters, long time integrations — for whichever transient model was chosen.
        model = dataclasses.replace(model, adjoint=diffrax.ForwardMode())
        rtol = noise_tolerance(data)
        if rtol is not None:
            model = dataclasses.replace(model, rtol=rtol, atol=_ATOL_PER_RTOL * rtol)
            reason += f"; step tolerance rtol {rtol:.0e}, from the noise"
        return cls(data, model, reason, np.concatenate([y_unique.astype(float), wall]),
                   t_unique.astype(float), (t_idx, y_idx))

    @property
    def transient(self) -> bool:
        return self.t_eval is not None

    def sizes(self) -> tuple:
        """The padded sizes: (readings,) steady; (readings, heights, times) transient."""
        readings = bucket(len(self.data))
        if self.t_eval is None:
            return (readings,)
        return (readings, bucket(self.y_eval.shape[0] - 1), bucket(self.t_eval.size))

    def key(self) -> tuple:
        """The structure a compiled program of this experiment bakes in (see the class
        docstring): process-independent text and numbers."""
        scene = self.data.scene
        fields = tuple(name for name, value in vars(scene).items() if value is None)
        return (type(scene).__module__, type(scene).__qualname__, conditions_key(scene),
                fields, repr(self.model), self.sizes())

    def arrays(self, sizes=None) -> dict:
        """The experiment's traced values, padded to `sizes` (default `self.sizes()`):
        the scene as float arrays, the positions solved for (readings', padded by
        repeating the last, then the stress wall's) and, for a transient, the times
        (padded by repeating the last) and the readings' (time, height) indices (padded
        with 0)."""
        sizes = self.sizes() if sizes is None else sizes
        heights = sizes[0] if not self.transient else sizes[1]
        y = np.concatenate([pad(self.y_eval[:-1], heights), self.y_eval[-1:]])
        # The scene as its leaves (a list: a stored program's arguments must be built-in
        # containers); `predict` puts them back into this experiment's scene type.
        out = {"scene": jax.tree.leaves(as_arrays(self.data.scene)), "y_eval": jnp.asarray(y)}
        if self.transient:
            t_idx, y_idx = self.point_index
            out |= {"t_eval": jnp.asarray(pad(self.t_eval, sizes[2])),
                    "t_idx": jnp.asarray(pad(t_idx, sizes[0], 0)),
                    "y_idx": jnp.asarray(pad(y_idx, sizes[0], 0))}
        return out

    def predict(self, material, slip, arrays):
        """(velocity at the (padded) observed points, shear stress at `scene.stress_wall`
        (the top wall of the planar scenes), ok flag, status), from the traced values
        `arrays` (`Experiment.arrays`: the scene, the positions, the times).

        `slip` (traced, or None for no slip): the shear wall's speed fraction, or the
        channel's slip speed (`calib._forward.slip`): the shear solve sees the wall at slip x U,
        the channel's velocity is shifted by the slip speed along the flow (its stress and
        fluidity are unchanged).
        """
        scene = jax.tree.unflatten(jax.tree.structure(self.data.scene), arrays["scene"])
        g_init = 1e-2 * scene.g_scale()
        scene = apply_slip_to_scene(scene, slip)
        sol = solve_compiled(self.model, scene, material, arrays["y_eval"],
                             arrays.get("t_eval"), jnp.asarray(g_init))
        if self.transient:
            u = sol.u[arrays["t_idx"], arrays["y_idx"]]
            tau_top = sol.tau[-1, -1]
        else:
            u = sol.u[:-1]
            tau_top = sol.tau[-1]
        u = apply_slip_to_velocity(scene, u, slip)
        # The rigid state is a valid prediction (no flow beyond the channel's critical A).
        ok = (sol.status == Status.SUCCESS) | (sol.status == Status.NO_FLOW)
        # A non-finite solve (see `calib._inference.programs`: solver errors become NaN in fits) is
        # a failed one, whatever its status says.
        ok = ok & jnp.all(jnp.isfinite(u)) & jnp.isfinite(tau_top)
        return u, tau_top, ok, sol.status
