"""Noise models of the velocity readings, one per experiment (`calib.Data(..., noise=...)`).

Each is a frozen object, as diffrax's solvers are: adding a model means writing a class.
A model turns the model velocity `mean` and the readings' given standard deviation `sigma`
(or, where `calib.Data(..., sigma=None)`, one inferred level) into the likelihood of the
readings, and may add latent parameters of its own, inferred with the material
parameters and named per experiment in the posterior as the unknown noise level is:
`noise_scale` for one experiment, `noise_scale_0`, `noise_scale_1`, ... for several.

* `KnownNoise` (the default): Gaussian with sd `sigma`, today's behaviour.
* `ScaledNoise`: Gaussian with sd c * sigma, the factor c inferred. Real error bars (batch
  means of a particle simulation, repeatability of a rheometer) are often too small by a
  factor of a few: the issue's DEM fits missed by 1.6-4 error bars per reading.
* `NoiseFloor`: Gaussian with variance sigma^2 + s^2, the floor s [m/s] inferred: an error
  that does not shrink with the error bars (model error, a velocity resolution).
* `StudentT`: a Student-t likelihood of scale sigma and `nu` degrees of freedom, robust to a
  few outlying readings (Lange, Little & Taylor, "Robust statistical modeling using the t
  distribution", JASA 84, 1989; Gelman et al., *Bayesian Data Analysis*, 3rd ed., 17.2).
* `GPDiscrepancy`: readings u_i = model(y_i) + delta(y_i) + eps_i, a smooth model
  discrepancy delta ~ GP(0, eta^2 exp(-(y - y')^2 / (2 l^2))) besides the Gaussian noise
  eps_i of sd sigma_i; amplitude `gp_amplitude` (eta in units of the speed scale) and
  length `gp_length` (l in grain diameters) inferred per experiment (M. C. Kennedy & A.
  O'Hagan, "Bayesian calibration of computer models", JRSS B 63, 2001). The readings are
  then correlated: its likelihood is one multivariate normal (`likelihood`), its misfit
  check whitens with the full covariance, its pointwise log-likelihood is the
  leave-one-out conditional (`predictive`).

What every model reports as the "sd" of a reading (`scale`) is its likelihood's scale
parameter: the Gaussian sd for the first three, the Student-t scale for `StudentT` (its sd,
scale sqrt(nu / (nu - 2)), is infinite for nu <= 2).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist


def site_name(base: str, k: int, n: int) -> str:
    """Experiment k's name for a per-experiment latent (`base` alone for one experiment)."""
    return base if n == 1 else f"{base}_{k}"


def _positive(where, name, value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: `{name}` must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{where}: `{name}` must be finite and positive, got {value}")
    return value


class AbstractNoise(eqx.Module):
    """A likelihood of the velocity readings of one experiment (abstract).

    Subclasses say which latent sites they add (`latent`), their priors and starts, and
    the likelihood's scale per reading (`scale`); Gaussian by default (`distribution`,
    `loglik`, `replicate`).
    """

    kind = "abstract"  # the name in a scene TOML's [noise] table (a class attribute)

    def check(self, data) -> None:
        """Raise ValueError when this model cannot serve `data` (names the argument)."""

    def latent(self, data) -> dict:
        """Base names of this model's own latent sites -> their supports."""
        return {}

    def observe(self, data, scene) -> dict:
        """Extra entries of the observation pytree (traced: new data reuse programs)."""
        return {}

    def prior(self, base, o):
        raise NotImplementedError

    def start(self, base, o) -> float:
        """The site's starting value of the mode search."""
        return float(self.prior(base, o).icdf(0.5))

    def scale(self, sigma, values):
        """The likelihood's scale per reading, from `sigma` (given or inferred) and this
        model's latent values (by base name)."""
        return sigma

    def distribution(self, mean, scale):
        return dist.Normal(mean, scale)

    def likelihood(self, mean, sigma, values, o):
        """The distribution of the readings (NumPyro) given the model velocity `mean`, the
        noise sd `sigma` (given or inferred), this model's latent values (by base name) and
        the observation entry `o`; independent readings of scale `scale` by default."""
        return self.distribution(mean, self.scale(sigma, values))

    def predictive(self, data, mean, sigma, values, rng) -> dict:
        """The posterior-predictive groups of the readings (numpy, (draws, points)), from
        the model velocity `mean` per draw, the noise sd `sigma` ((draws, 1) inferred,
        (1, points) given) and this model's latent draws (by base name, (draws, 1)):
        "u" replicated readings, "sd" the likelihood's scale per reading, "loglik" the
        pointwise log-likelihood. A model of correlated readings adds "white" and
        "white_rep", the residuals of the data and of the replicates whitened by the
        full covariance: the misfit check's chi^2 is their sum of squares."""
        scale = np.broadcast_to(np.asarray(self.scale(sigma, values), dtype=float),
                                mean.shape)
        return {"u": self.replicate(mean, scale, rng), "sd": scale.copy(),
                "loglik": self.loglik(data.u[None, :] - mean, scale)}

    def loglik(self, resid, scale):
        """Pointwise log-likelihood (numpy) of residuals `resid` at `scale`."""
        return -0.5 * (resid / scale) ** 2 - np.log(scale * np.sqrt(2 * np.pi))

    def replicate(self, mean, scale, rng):
        """Replicated readings (numpy) around `mean`."""
        return mean + scale * rng.standard_normal(mean.shape)

    def to_toml(self) -> dict:
        """The [noise] table of a scene TOML."""
        return {"kind": self.kind}


class KnownNoise(AbstractNoise):
    """Gaussian noise of the given sd `calib.Data(..., sigma=...)`; with `sigma=None`, of one
    unknown level `sigma` (`sigma_k`) with a half-normal prior of scale 10 % of the
    experiment's largest speed (the default noise prior of `calib.fit`). The default."""

    kind = "known"


class ScaledNoise(AbstractNoise):
    """Gaussian noise of sd c * sigma: the given error bars times a factor c inferred per
    experiment, named `noise_scale` (`noise_scale_k`).

    Prior: c ~ LogNormal(0, `log_sd`), median 1 (the error bars are right), a factor
    e^`log_sd` at one sd; the default `log_sd` = 1 puts a factor 3 (chi^2 per reading 9)
    at 1.1 sd and 1/3 at the same distance, so that neither too-small nor too-large bars
    are ruled out a priori.

    Needs `sigma`: without error bars there is nothing to scale (`sigma=None` with the
    default `KnownNoise` infers one level instead).
    """

    log_sd: float = eqx.field(static=True)
    kind = "scaled"

    def __init__(self, log_sd=1.0):
        self.log_sd = _positive("calib.ScaledNoise", "log_sd", log_sd)

    def check(self, data):
        if data.sigma is None:
            raise ValueError("calib.Data: `noise=calib.ScaledNoise()` scales the given error "
                             "bars and needs `sigma`; with `sigma=None` the default "
                             "calib.KnownNoise() infers one noise level")

    def latent(self, data):
        return {"noise_scale": dist.constraints.positive}

    def prior(self, base, o):
        return dist.LogNormal(0.0, self.log_sd)

    def scale(self, sigma, values):
        return sigma * values["noise_scale"]

    def to_toml(self):
        return {"kind": self.kind, "log_sd": self.log_sd}


class NoiseFloor(AbstractNoise):
    """Gaussian noise of variance sigma^2 + s^2: the given error bars plus a floor s [m/s]
    inferred per experiment, named `noise_floor` (`noise_floor_k`), reported in m/s.

    Prior: s ~ HalfNormal(`prior_scale` x V), V the experiment's speed scale: the wall
    speed U of a shear scene, the largest observed speed of a channel (whose speed the
    material sets, not the scene). The default `prior_scale` = 0.1 is the prior of an
    unknown noise level (`calib.KnownNoise` with `sigma=None`: half-normal, scale 10 % of
    the largest speed): a floor of a few % of the speed is plausible, one of the whole speed
    is not.

    Needs `sigma` (with `sigma=None` the floor is the noise level the default
    calib.KnownNoise() infers).
    """

    prior_scale: float = eqx.field(static=True)
    kind = "floor"

    def __init__(self, prior_scale=0.1):
        self.prior_scale = _positive("calib.NoiseFloor", "prior_scale", prior_scale)

    def check(self, data):
        if data.sigma is None:
            raise ValueError("calib.Data: `noise=calib.NoiseFloor()` adds a floor to the given "
                             "error bars and needs `sigma`; with `sigma=None` the default "
                             "calib.KnownNoise() infers one noise level")

    def latent(self, data):
        return {"noise_floor": dist.constraints.positive}

    def observe(self, data, scene):
        return {"speed_scale": jnp.asarray(speed_scale(data, scene), dtype=float)}

    def prior(self, base, o):
        return dist.HalfNormal(self.prior_scale * o["speed_scale"])

    def start(self, base, o):
        # Below the prior's median (6.7 % of the speed): a fit starts near the error bars
        # it was given and raises the floor only where the readings ask for it.
        return 0.01 * float(o["speed_scale"])

    def scale(self, sigma, values):
        return jnp.sqrt(sigma**2 + values["noise_floor"] ** 2)

    def to_toml(self):
        return {"kind": self.kind, "prior_scale": self.prior_scale}


class StudentT(AbstractNoise):
    """A Student-t likelihood with `nu` degrees of freedom and scale sigma: a few readings
    far off the profile (a bad batch, a wall-pocket bin) pull the fit much less than under
    a Gaussian, whose log-likelihood falls off quadratically (the t's, logarithmically).

    `nu` is fixed (> 0): 4 (the default) is the usual robust choice (Lange et al. 1989); as
    nu grows the model tends to `KnownNoise`. With `sigma=None` the scale is one unknown
    level `sigma` (`sigma_k`) with the prior of `KnownNoise`'s.

    Its reported sd per reading (`u_sd`) is the scale sigma, not the t's sd.
    """

    nu: float = eqx.field(static=True)
    kind = "student_t"

    def __init__(self, nu=4.0):
        self.nu = _positive("calib.StudentT", "nu", nu)

    def distribution(self, mean, scale):
        return dist.StudentT(self.nu, mean, scale)

    def loglik(self, resid, scale):
        nu = self.nu
        const = (math.lgamma(0.5 * (nu + 1)) - math.lgamma(0.5 * nu)
                 - 0.5 * math.log(nu * math.pi))
        return const - np.log(scale) - 0.5 * (nu + 1) * np.log1p((resid / scale) ** 2 / nu)

    def replicate(self, mean, scale, rng):
        return mean + scale * rng.standard_t(self.nu, mean.shape)

    def to_toml(self):
        return {"kind": self.kind, "nu": self.nu}


# Added to every covariance's diagonal, relative to its scale (eta^2 + the mean noise
# variance): far below any sigma^2 a reading has, it only keeps the Cholesky factor of a
# covariance dominated by a long, tall GP (nearly rank one) from failing at round-off.
_JITTER = 1e-9
_DRAWS_PER_BLOCK = 256  # predictive covariances are built this many draws at a time


def gp_covariance(x, var, eta, length, xp=jnp, mask=None):
    """The readings' covariance K + diag(var) (+ jitter), K_ij = eta^2 exp(-|x_i - x_j|^2 /
    (2 length^2)), for positions `x` (n, dim) in the length's units; `var` (..., n) the noise
    variances, `eta` and `length` of shape (...) (one covariance (..., n, n) per entry).
    `mask` (n,) bool: the entries it drops (padding) get the identity's rows and columns,
    and do not enter the jitter's scale."""
    n = x.shape[0]
    eta2 = xp.asarray(eta)[..., None, None] ** 2
    r2 = xp.sum((x[:, None, :] - x[None, :, :]) ** 2, axis=-1) / xp.asarray(
        length)[..., None, None] ** 2
    if mask is None:
        mean_var = xp.mean(var, axis=-1)
    else:
        mean_var = xp.sum(xp.where(mask, var, 0.0), axis=-1) / xp.sum(mask)
    jitter = _JITTER * (eta2[..., 0, 0] + mean_var)
    diag = (var + jitter[..., None])[..., :, None] * xp.eye(n)
    cov = eta2 * xp.exp(-0.5 * r2) + diag
    if mask is None:
        return cov
    both = mask[:, None] & mask[None, :]
    return xp.where(both, cov, xp.eye(n))


class GPDiscrepancy(AbstractNoise):
    """A Gaussian-process model discrepancy (Kennedy & O'Hagan 2001): the readings are

        u_i = model(y_i) + delta(y_i) + eps_i,
        delta ~ GP(0, eta^2 exp(-(y - y')^2 / (2 l^2))),   eps_i ~ N(0, sigma_i^2),

    with sigma the given error bars (or, with `calib.Data(..., sigma=None)`, one inferred
    level `sigma`, as under `KnownNoise`). Marginalising delta, the readings of an
    experiment are one multivariate normal of covariance K + diag(sigma^2) (Cholesky
    factored, with a jitter of 1e-9 of its scale on the diagonal). Inferred per experiment:

    * `gp_amplitude` (`gp_amplitude_k`): eta / V, the discrepancy's amplitude in units of
      the speed scale V (the wall speed U in shear, the largest |u| of a channel, as for
      `NoiseFloor`). Prior HalfNormal(`amplitude_scale`), default 0.1: a discrepancy of a
      few % of the speed is plausible, one of the whole speed is not, and eta = 0 (the
      physics model is right) is inside the prior, not at its edge.
    * `gp_length` (`gp_length_k`): l in grain diameters d. Prior LogNormal(log
      `length_median`, `length_log_sd`), defaults 3 d and 0.5: 95 % between 1.1 d and
      8 d. The length prior is the physics here. A GP discrepancy and the material
      parameters are confounded (J. Brynjarsdottir & A. O'Hagan, "Learning about
      physical parameters: the importance of model discrepancy", Inverse Problems 30,
      114007, 2014): a discrepancy as long as the layer can bend the profile the way A,
      mu_s or b do, and one shorter than the reading spacing is noise. A few d is the
      scale of what NGF leaves out (the first layers at a rough wall, the cooperativity
      length ~ A d); above the spacing, well below the gap. Pass `length` (in d) to fix
      it instead.

    The misfit check (`diagnostics["misfit"]` of a `calib.Fit`) whitens the residuals with
    the full covariance (chi^2 = r^T (K + Sigma)^-1 r, chi^2_n under the model), and the
    standardized residuals are in units of the marginal sd sqrt(eta^2 + sigma^2). The
    pointwise log-likelihood of reading i (`diagnostics["misfit"]`'s PSIS-LOO,
    `calib.compare`) is its leave-one-out conditional given the other readings, in closed
    form from C = K + Sigma and r = u - model (S. Sundararajan & S. S. Keerthi, Neural
    Computation 13, 2001; C. E. Rasmussen & C. K. I. Williams, *Gaussian Processes for
    Machine Learning*, 2006, eq. 5.10-5.12):

        log p(u_i | u_-i, theta) = -log(2 pi) / 2 + log [C^-1]_ii / 2
                                   - [C^-1 r]_i^2 / (2 [C^-1]_ii).

    Weighting the draws by these conditionals is the PSIS-LOO of a non-factorized model
    (P.-C. Buerkner, J. Gabry & A. Vehtari, Computational Statistics 36, 2021); the
    conditionals do not sum to the joint log-likelihood, and ArviZ's PSIS-LOO and LOO-PIT
    of such fits are approximate (LOO-PIT uses the marginal replicates). A GP predicts a
    left-out reading from its neighbours, so against a model of independent readings it
    wins LOO wherever the residuals are smooth: read the elpd difference as "the
    residuals are correlated", not as "the physics is better".

    Steady readings only: transient data (readings at (y, t)) are refused (`check`); a
    separable kernel in (y, t) would need a time length of its own, which the start-up
    data that calib fits (a few profiles) cannot inform.

    Args:
        length: fix l (in grain diameters) instead of inferring it; None (default) infers.
        amplitude_scale: the half-normal prior's scale of eta / V.
        length_median, length_log_sd: the log-normal prior of l / d (ignored when `length`
            is given).

    Raises:
        ValueError: a non-positive or non-finite argument (named); in `calib.Data`,
            transient readings, or a length (fixed, or the prior's median) below the
            readings' spacing or above their span.
    """

    length: float | None = eqx.field(static=True)
    amplitude_scale: float = eqx.field(static=True)
    length_median: float = eqx.field(static=True)
    length_log_sd: float = eqx.field(static=True)
    kind = "gp"

    def __init__(self, length=None, *, amplitude_scale=0.1, length_median=3.0,
                 length_log_sd=0.5):
        where = "calib.GPDiscrepancy"
        self.length = None if length is None else _positive(where, "length", length)
        self.amplitude_scale = _positive(where, "amplitude_scale", amplitude_scale)
        self.length_median = _positive(where, "length_median", length_median)
        self.length_log_sd = _positive(where, "length_log_sd", length_log_sd)

    def check(self, data):
        if data.t is not None:
            raise ValueError("calib.Data: `noise=calib.GPDiscrepancy()` models a discrepancy "
                             "in height only and refuses transient data (readings at (y, t)); "
                             "use calib.ScaledNoise() or calib.NoiseFloor() there")
        x = np.unique(data.positions / float(data.scene.d), axis=0)
        if x.shape[0] < 2:
            return
        name, value = (("length", self.length) if self.length is not None
                       else ("length_median", self.length_median))
        # The closest and the farthest pair of distinct positions (in grain diameters).
        dist_ij = np.sqrt(np.sum((x[:, None, :] - x[None, :, :]) ** 2, axis=-1))
        spacing = float(np.min(dist_ij[np.triu_indices(x.shape[0], 1)]))
        span = float(np.max(dist_ij))
        if value < spacing:
            raise ValueError(
                f"calib.GPDiscrepancy: `{name}` = {value:g} d is below the readings' spacing "
                f"({spacing:.3g} d): such a discrepancy is indistinguishable from noise")
        if value > span:
            raise ValueError(
                f"calib.GPDiscrepancy: `{name}` = {value:g} d exceeds the readings' span "
                f"({span:.3g} d): such a discrepancy bends the whole profile as the material "
                "parameters do (Brynjarsdottir & O'Hagan 2014); give a shorter length")

    def latent(self, data):
        sites = {"gp_amplitude": dist.constraints.positive}
        if self.length is None:
            sites["gp_length"] = dist.constraints.positive
        return sites

    def observe(self, data, scene):
        return {"speed_scale": jnp.asarray(speed_scale(data, scene), dtype=float),
                "gp_x": jnp.asarray(data.positions / float(scene.d), dtype=float)}

    def prior(self, base, o):
        if base == "gp_amplitude":
            return dist.HalfNormal(self.amplitude_scale)
        return dist.LogNormal(math.log(self.length_median), self.length_log_sd)

    def start(self, base, o):
        # A small amplitude (below the prior's median, 6.7 % of V): the search starts
        # near the physics model alone and grows the discrepancy where the readings ask.
        if base == "gp_amplitude":
            return 0.01
        return self.length_median

    def _length(self, values):
        return values["gp_length"] if self.length is None else self.length

    def likelihood(self, mean, sigma, values, o):
        """One multivariate normal of the (padded) readings. The padding (`o["mask"]`
        False) is decoupled: its rows and columns of the covariance are those of the
        identity and its mean is the padded reading (0), so each padded entry adds the
        constant -log(2 pi) / 2, which the log-density of `calib.fit` takes back."""
        n = mean.shape[-1]
        keep = o.get("mask", jnp.ones(n, bool))
        var = jnp.broadcast_to(jnp.asarray(sigma) ** 2, (n,))
        eta = values["gp_amplitude"] * o["speed_scale"]
        cov = gp_covariance(o["gp_x"], var, eta, self._length(values), mask=keep)
        mean = jnp.where(keep, mean, o.get("u", 0.0))
        return dist.MultivariateNormal(mean, scale_tril=jnp.linalg.cholesky(cov))

    def predictive(self, data, mean, sigma, values, rng):
        S, n = mean.shape
        x = data.positions / float(data.scene.d)
        var = np.broadcast_to(np.asarray(sigma, dtype=float) ** 2, (S, n))
        eta = np.asarray(values["gp_amplitude"], dtype=float).reshape(S) * speed_scale(
            data, data.scene)
        length = np.broadcast_to(np.asarray(self._length(values), dtype=float), (S, 1))
        out = {key: np.empty((S, n)) for key in ("u", "loglik", "white", "white_rep")}
        for lo in range(0, S, _DRAWS_PER_BLOCK):
            b = slice(lo, lo + _DRAWS_PER_BLOCK)
            chol = np.linalg.cholesky(gp_covariance(x, var[b], eta[b], length[b, 0], xp=np))
            inv_chol = np.linalg.inv(chol)
            resid = data.u[None, :] - mean[b]
            white = np.einsum("sij,sj->si", inv_chol, resid)
            alpha = np.einsum("sji,sj->si", inv_chol, white)  # C^-1 r
            inv_diag = np.sum(inv_chol**2, axis=1)  # [C^-1]_ii = sum_k (L^-1)_ki^2
            out["loglik"][b] = (-0.5 * np.log(2 * np.pi) + 0.5 * np.log(inv_diag)
                                - 0.5 * alpha**2 / inv_diag)
            z = rng.standard_normal(resid.shape)
            out["u"][b] = mean[b] + np.einsum("sij,sj->si", chol, z)
            out["white"][b], out["white_rep"][b] = white, z
        out["sd"] = np.sqrt(eta[:, None] ** 2 + var)
        return out

    def to_toml(self):
        table = {"kind": self.kind, "amplitude_scale": self.amplitude_scale}
        if self.length is None:
            table |= {"length_median": self.length_median, "length_log_sd": self.length_log_sd}
        else:
            table["length"] = self.length
        return table


def speed_scale(data, scene) -> float:
    """The experiment's speed scale V [m/s]: the moving wall's speed (shear: U), the largest
    |u| for a channel."""
    if scene.moving_wall:
        return abs(float(scene.speed_scale()))
    return max(float(np.abs(data.u).max()), 1e-30)


NOISE_MODELS = {cls.kind: cls for cls in (KnownNoise, ScaledNoise, NoiseFloor, StudentT,
                                          GPDiscrepancy)}


def check_noise(noise):
    """`calib.Data(..., noise=...)`: a noise model object (None: KnownNoise())."""
    if noise is None:
        return KnownNoise()
    if not isinstance(noise, AbstractNoise):
        raise ValueError("calib.Data: `noise` must be calib.KnownNoise(), ScaledNoise(), "
                         f"NoiseFloor(), StudentT(nu=...) or GPDiscrepancy(), got {noise!r}")
    return noise


def noise_from_toml(table, where) -> AbstractNoise:
    """A [noise] table -> the noise model."""
    table = dict(table)
    kind = table.pop("kind", None)
    if kind not in NOISE_MODELS:
        raise ValueError(f"calib: {where}: [noise] needs kind = one of "
                         f"{sorted(NOISE_MODELS)}, got {kind!r}")
    try:
        return NOISE_MODELS[kind](**table)
    except TypeError:
        raise ValueError(f"calib: {where}: [noise] kind = {kind!r} takes no fields "
                         f"{sorted(table)}") from None


def predictive_noise(data, k: int, n: int, samples: dict):
    """Experiment k's noise sd and this noise model's latent draws (by base name), from
    the posterior draws `samples` by site name: (sigma, own), sigma (draws, 1) when
    inferred, (1, points) when given; each latent (draws, 1)."""
    sigma = samples[site_name("sigma", k, n)][:, None] if data.sigma is None \
        else data.sigma[None, :]
    own = {base: np.asarray(samples[site_name(base, k, n)])[:, None]
           for base in data.noise.latent(data)}
    return np.asarray(sigma), own
