"""H_stop observations as data: the thickness below which an inclined layer stops.

Inclined-plane experiments report, besides velocity profiles, the thickness H_stop(theta)
at which a layer stops flowing (or, equivalently, the angle at which a layer of given
thickness starts or stops): Pouliquen, Phys. Fluids 11, 542 (1999). In NGF it is the
linear-stability threshold of g = 0 (`calib.h_stop`, module `calib._scenes.incline`),
H_stop = pi A d / (2 sqrt(tan(theta) - mu_s)), so such data see A and mu_s but not b,
and the size effect H_stop / d grows with A. `calib.fit` takes them alone (infer A and
mu_s) or beside velocity profiles (which then pin b).

`HStopData` has the attributes a fit reads of a `calib.Data` (its readings `u` are the
H_stop values, its positions `y` the angles), and its experiment predicts them in closed
form; a proposal with tan(theta) <= mu_s at an angle where the layer was seen to stop is
impossible under the model (H_stop = inf) and gets zero likelihood, as a failed solve does.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .._forward.status import Status
from .._scenes.incline import Incline, h_stop
from .noise import KnownNoise
from .padding import bucket, pad


@dataclasses.dataclass(frozen=True, eq=False)
class HStopData:
    """Measured H_stop at several inclinations.

    Args:
        theta: inclinations [rad], in (0, pi/2).
        h_stop: the thickness [m] below which the layer stopped at each angle.
        sigma: their standard deviation [m], a scalar or one per angle (stored as an
            array, one per angle).
        d: grain diameter [m].
    """

    theta: np.ndarray
    h_stop: np.ndarray
    sigma: np.ndarray
    d: float

    def __post_init__(self):
        theta = np.atleast_1d(np.asarray(self.theta, dtype=float))
        hs = np.atleast_1d(np.asarray(self.h_stop, dtype=float))
        sigma = np.atleast_1d(np.asarray(self.sigma, dtype=float))
        if theta.ndim != 1 or theta.size == 0:
            raise ValueError("calib.HStopData: `theta` must be a non-empty 1-D array of angles")
        if not np.all(np.isfinite(theta)) or np.any((theta <= 0) | (theta >= np.pi / 2)):
            raise ValueError("calib.HStopData: `theta` is in radians and must lie in (0, pi/2), "
                             f"got {theta.tolist()}")
        if hs.shape != theta.shape:
            raise ValueError(f"calib.HStopData: `h_stop` has {hs.size} values but `theta` has "
                             f"{theta.size}")
        if not np.all(np.isfinite(hs)) or np.any(hs <= 0):
            raise ValueError("calib.HStopData: `h_stop` must be finite and positive [m]")
        if sigma.size == 1:
            sigma = np.full(theta.shape, sigma[0])
        if sigma.shape != theta.shape or not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
            raise ValueError("calib.HStopData: `sigma` must be positive and finite, a scalar "
                             "or one per angle")
        if not (np.isfinite(float(self.d)) and float(self.d) > 0):
            raise ValueError(f"calib.HStopData: `d` must be a positive grain diameter, got "
                             f"{self.d!r}")
        if np.any(hs < float(self.d)):
            thin = hs[hs < float(self.d)] / float(self.d)
            raise ValueError(
                f"calib.HStopData: `h_stop` below one grain diameter ({thin.tolist()} d, "
                f"d = {float(self.d):g} m): a stopping height is a layer of grains, at least "
                "one deep; check the units of h_stop and d")
        object.__setattr__(self, "theta", theta)
        object.__setattr__(self, "h_stop", hs)
        object.__setattr__(self, "sigma", sigma)
        object.__setattr__(self, "d", float(self.d))

    # The attributes `calib.fit` reads of a `calib.Data`.
    @property
    def scene(self) -> Incline:
        """The incline (default conditions) whose H_stop these are."""
        return Incline(d=self.d)

    @property
    def y(self) -> np.ndarray:
        return self.theta

    @property
    def u(self) -> np.ndarray:
        return self.h_stop

    t = None
    wall_stress = None
    wall_stress_sigma = None
    slip = None
    noise = KnownNoise()
    steady = True

    def __len__(self) -> int:
        return self.theta.size

    def check_known(self, known: dict, where: str) -> None:
        """Raise a ValueError from `where` when a known mu_s leaves an angle where no layer
        flows (tan(theta) <= mu_s: H_stop is infinite, nothing stops there)."""
        if "mu_s" not in known:
            return
        mu_s = float(known["mu_s"])
        still = self.theta[np.tan(self.theta) <= mu_s]
        if still.size:
            raise ValueError(
                f"{where}: H_stop data at theta = {np.round(np.degrees(still), 2).tolist()} "
                f"deg lie at or below atan(mu_s) = {np.degrees(np.arctan(mu_s)):.2f} deg (mu_s "
                f"= {mu_s:g}, known): no layer of any thickness flows there, so no stopping "
                "height can be measured; drop those angles, or check mu_s and that theta is "
                "in radians")

    def reading(self, i: int) -> dict:
        """Where reading i was taken, for the misfit report: its angle."""
        return {"theta_deg": float(np.degrees(self.theta[i])),
                "at": f"theta = {np.degrees(self.theta[i]):.3g} deg"}

    # What the readings are, in the misfit report.
    quantity = "stopping-height"

    def build_experiment(self, material_guess) -> HStopExperiment:
        return HStopExperiment(self)


@dataclasses.dataclass(frozen=True)
class _ClosedForm:
    """The `model` of an H_stop experiment (its name and its key in compiled programs)."""

    name: str = "h_stop"


@dataclasses.dataclass(frozen=True, eq=False)
class HStopExperiment:
    """`HStopData` prepared for a fit: the closed-form prediction of each H_stop."""

    data: HStopData
    model: _ClosedForm = _ClosedForm()
    reason: str = "H_stop data: the linear-stability threshold of g = 0 (closed form)"

    @property
    def y_eval(self):
        return np.asarray(self.data.theta)

    t_eval = None
    transient = False

    @property
    def point_index(self):
        return (None, np.arange(len(self.data)))

    def sizes(self) -> tuple:
        """The padded number of angles (`calib._observations.experiments.bucket`)."""
        return (bucket(len(self.data)),)

    def key(self) -> tuple:
        """The structure its compiled programs bake in: the closed form and the size."""
        return (type(self).__qualname__, self.model.name, self.sizes())

    def arrays(self, sizes=None) -> dict:
        """Its traced values: the angles (padded by repeating the last) and d."""
        sizes = self.sizes() if sizes is None else sizes
        return {"theta": jnp.asarray(pad(self.data.theta, sizes[0])),
                "d": jnp.asarray(self.data.d, dtype=float)}

    def predict(self, material, slip, arrays):
        """(H_stop at each (padded) angle, 0 for the wall stress (none observed), ok,
        status)."""
        hs = h_stop(material, arrays["theta"], d=arrays["d"])
        ok = jnp.all(jnp.isfinite(hs))
        status = jnp.where(ok, Status.SUCCESS, Status.NO_FLOW).astype(jnp.int32)
        return jnp.where(jnp.isfinite(hs), hs, 0.0), jnp.asarray(0.0), ok, status

    def plot(self, ax, mean, noisy, prob, band):
        """H_stop / d against the angle in degrees, with the `prob` predictive bands
        (`band(draws, prob)`: the fit's interval convention)."""
        order = np.argsort(self.data.theta)
        deg = np.degrees(self.data.theta[order])
        d = self.data.d
        ax.fill_between(deg, *(np.asarray(band(noisy[:, order], prob)) / d), alpha=0.2,
                        color="C0", label=f"{prob:.0%} HDI predictive")
        ax.fill_between(deg, *(np.asarray(band(mean[:, order], prob)) / d), alpha=0.5,
                        color="C0", label=f"{prob:.0%} HDI model H_stop")
        ax.errorbar(deg, self.data.h_stop[order] / d, self.data.sigma[order] / d, fmt="k.",
                    ms=4, label="data")
        ax.set(xlabel="theta [deg]", ylabel="H_stop / d", title="H_stop data")
