"""What is believed about the material before the next experiment (`calib.Belief`).

Experiment design averages over what is currently believed: the posterior of a
`calib.fit` (its draws), a saved fit (`Fit.save`'s folder), or the prior alone. A belief
holds draws of the material parameters it is uncertain about (the `names`), the values
held fixed (`known`), and the covariance of the logarithms of its draws: the parameters
are positive and every default prior is log-normal, so the log parameters are the
coordinates in which the belief is closest to Gaussian, in which NumPyro samples the
default fits, and in which `calib.design` approximates the posterior (its "prior
precision" is the inverse of this covariance).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from collections.abc import Mapping

import jax
import numpy as np
import numpyro.distributions as dist

from .._forward.params import DEFAULT_T0, PARAMETERS
from .._inference.priors import default_priors
from .._inference.results import Fit


@dataclasses.dataclass(frozen=True, eq=False)
class Belief:
    """Draws of the uncertain material parameters and the known values of the others.

    Args:
        draws: parameter name (A, mu_s, b, t0) -> 1-D array of positive draws, all of
            one length.
        known: the values of the material parameters not in `draws` (t0 defaults to
            1e-3 s).
        covariance: the covariance of the log parameters (in the order of `draws`);
            None: the draws' sample covariance. A belief whose draws all sit at one point
            (a linearisation) needs it.
        source: where the belief came from (for tables).

    Raises:
        ValueError: an unknown parameter, non-positive or non-finite draws, lengths that
            differ, a parameter both drawn and known or neither, a covariance of the wrong
            shape or not positive definite.
    """

    draws: dict
    known: dict
    covariance: np.ndarray | None = None
    source: str = "draws"

    def __post_init__(self):
        if not isinstance(self.draws, Mapping) or not self.draws:
            raise ValueError("calib.Belief: `draws` must be a non-empty mapping of parameter "
                             "names to arrays of draws")
        draws, sizes = {}, set()
        for name, value in self.draws.items():
            if name not in PARAMETERS:
                raise ValueError(f"calib.Belief: unknown parameter {name!r} in `draws`; "
                                 f"choose from {PARAMETERS}")
            arr = np.asarray(value, dtype=float).ravel()
            if arr.size == 0 or not np.all(np.isfinite(arr) & (arr > 0)):
                raise ValueError(f"calib.Belief: the draws of {name} must be finite and "
                                 "positive (and there must be some)")
            draws[name] = arr
            sizes.add(arr.size)
        if len(sizes) != 1:
            raise ValueError(f"calib.Belief: every parameter needs as many draws; got "
                             f"{ {k: v.size for k, v in draws.items()} }")
        known = {k: float(v) for k, v in dict(self.known or {}).items()}
        clash = sorted(set(known) & set(draws))
        if clash:
            raise ValueError(f"calib.Belief: {clash} are both drawn and `known`")
        if "t0" not in draws:
            known.setdefault("t0", DEFAULT_T0)
        missing = [p for p in PARAMETERS if p not in draws and p not in known]
        if missing:
            raise ValueError(f"calib.Belief: give {missing} in `known` (or draws of them)")
        for name, value in known.items():
            if name not in PARAMETERS or not (math.isfinite(value) and value > 0):
                raise ValueError(f"calib.Belief: `known[{name!r}]` must be a positive "
                                 "material parameter")
        object.__setattr__(self, "draws", draws)
        object.__setattr__(self, "known", known)
        p = len(draws)
        if self.covariance is None:
            if next(iter(sizes)) <= p:
                raise ValueError(f"calib.Belief: {next(iter(sizes))} draws cannot give the "
                                 f"covariance of {p} parameters; give `covariance`")
            cov = np.atleast_2d(np.cov(self.log_draws(), rowvar=False))
        else:
            cov = np.asarray(self.covariance, dtype=float)
            if cov.shape != (p, p):
                raise ValueError(f"calib.Belief: `covariance` must be {p} x {p} (the log "
                                 f"parameters {list(draws)}), got shape {cov.shape}")
        cov = 0.5 * (cov + cov.T)
        if not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(cov)[0] <= 0:
            raise ValueError("calib.Belief: the covariance of the log parameters is not "
                             "positive definite (a parameter that does not vary: hold it in "
                             "`known`)")
        object.__setattr__(self, "covariance", cov)

    @property
    def names(self) -> tuple:
        return tuple(self.draws)

    def __len__(self) -> int:
        return next(iter(self.draws.values())).size

    def log_draws(self) -> np.ndarray:
        """(draws, parameters): the logarithms of the draws."""
        return np.log(np.stack([self.draws[p] for p in self.names], axis=-1))

    def sd(self) -> dict:
        """The sd of each parameter's draws."""
        return {p: float(np.std(v)) for p, v in self.draws.items()}

    def median(self) -> dict:
        return {p: float(np.median(v)) for p, v in self.draws.items()}

    def thinned(self, n: int | None) -> Belief:
        """At most n of the draws, evenly spaced (MCMC draws are in chain order, so
        even spacing keeps every chain), with the covariance of all of them."""
        if n is None or n >= len(self):
            return self
        index = np.linspace(0, len(self) - 1, n).round().astype(int)
        return dataclasses.replace(self, draws={p: v[index] for p, v in self.draws.items()},
                                   covariance=self.covariance)

    # -- where beliefs come from ------------------------------------------------------

    @classmethod
    def from_fit(cls, fit) -> Belief:
        """The posterior draws of a `calib.Fit` (every chain), and its known values."""
        post = fit.posterior["posterior"].to_dataset()
        draws = {p: np.asarray(post[p]).ravel() for p in fit.infer}
        return cls(draws, dict(fit.known), source=f"fit ({fit.method}, {len(fit.experiments)} "
                                                  "experiment(s))")

    @classmethod
    def from_prior(cls, infer, known=None, priors=None, *, draws=1000, seed=0) -> Belief:
        """Draws of the priors of `infer` (the defaults of `calib.fit`, or NumPyro
        distributions in `priors`); the covariance is the exact one of log-normal priors,
        otherwise the draws'.

        The defaults are log-normal: A median 0.8, mu_s 0.25, b 1.0, each a factor
        e^0.5 = 1.65 at one sd; t0 median 1e-3 s, a factor e at one sd."""
        infer = (infer,) if isinstance(infer, str) else tuple(infer)
        bad = [p for p in infer if p not in PARAMETERS]
        if bad or not infer:
            raise ValueError(f"calib.Belief.from_prior: `infer` must name parameters among "
                             f"{PARAMETERS}, got {infer!r}")
        merged = default_priors() | dict(priors or {})
        key = jax.random.PRNGKey(seed)
        samples = {p: np.asarray(merged[p].sample(jax.random.fold_in(key, i), (int(draws),)))
                   for i, p in enumerate(infer)}
        exact = all(isinstance(merged[p], dist.LogNormal) for p in infer)
        cov = np.diag([float(merged[p].scale) ** 2 for p in infer]) if exact else None
        return cls(samples, dict(known or {}), covariance=cov, source="prior")

    @classmethod
    def load(cls, folder) -> Belief:
        """The posterior of a fit saved by `Fit.save` (or `calib fit --out`): the draws
        in `posterior.nc`, the inferred and known parameters in `summary.json`."""
        import xarray as xr

        folder = pathlib.Path(folder)
        summary, nc = folder / "summary.json", folder / "posterior.nc"
        for path in (summary, nc):
            if not path.is_file():
                raise ValueError(f"calib.Belief.load: {path} not found (a folder written by "
                                 "calib.Fit.save or `calib fit --out`)")
        doc = json.loads(summary.read_text())
        try:
            infer, known = list(doc["infer"]), dict(doc["known"])
        except (KeyError, TypeError):
            raise ValueError(f"calib.Belief.load: {summary} lacks `infer` and `known`") from None
        tree = xr.open_datatree(nc)
        try:
            post = tree["posterior"].to_dataset()
            missing = [p for p in infer if p not in post]
            if missing:
                raise ValueError(f"calib.Belief.load: {nc} has no draws of {missing}")
            draws = {p: np.asarray(post[p].values).ravel() for p in infer}
        finally:
            tree.close()
        return cls(draws, known, source=f"saved fit {folder}")


def as_belief(belief) -> Belief:
    """A `Belief` from a `calib.Fit`, a saved fit's folder or a Belief."""

    if isinstance(belief, Belief):
        return belief
    if isinstance(belief, Fit):
        return Belief.from_fit(belief)
    if isinstance(belief, str | pathlib.Path):
        return Belief.load(belief)
    raise ValueError("calib.design: `belief` must be a calib.Fit, a calib.Belief (e.g. "
                     "calib.Belief.from_prior(('A', 'mu_s', 'b'))) or the folder of a saved "
                     f"fit, got {type(belief).__name__}")
