"""Simulation-based calibration: do `calib.fit`'s credible intervals mean what they say?
And does its misfit check stay quiet when the model made the data?

Draw the true parameters from the prior, simulate a data set of a fixed design with
Gaussian noise, fit it, and record where the truth falls in its posterior. When the
inference is exact, the truth lies inside the central q credible interval a fraction q
of the time and its rank among the posterior draws is uniform (S. Talts, M. Betancourt,
D. Simpson, A. Vehtari & A. Gelman, "Validating Bayesian inference algorithms with
simulation-based calibration", arXiv:1804.06788, 2018). Every data set shares one design,
so they are fitted together in batches (`calib.fit_many`): each program is compiled
once and runs once per batch.

The same data sets, made by the model with the noise the fit is told, measure the misfit
check's false alarms (`calib._inference.checks`): the share of fits whose posterior-predictive
check flags the model should be at or below its level (1 %).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._forward.status import Status
from .._observations.data import Data
from .._solve import solve
from .checks import MISFIT_LEVEL
from .fit import check_request
from .many import fit_many


@dataclasses.dataclass(frozen=True)
class Calibration:
    """The outcome of `calib.sbc`, one entry per data set (parameters in `truth`'s keys).

    Attributes:
        truth: the parameters drawn from the prior.
        lower, upper: the central `prob` credible interval of each fit.
        rank: the truth's randomized rank among the posterior draws, a point of (0, 1)
            (`randomized_rank`; uniform when the posterior is calibrated).
        prob: the interval's probability.
        seconds: wall time of each fit (its share of its batch's, `calib.fit_many`).
        skipped: draws whose simulation failed (neither flowing nor rigid), left out.
        misfit_p: each fit's posterior-predictive p-value (`diagnostics["misfit"]`).
        misfit_flagged: whether each fit's misfit check fired (a false alarm: the model
            made the data).
        misfit_level: the check's level.
    """

    truth: dict
    lower: dict
    upper: dict
    rank: dict
    prob: float
    seconds: np.ndarray
    skipped: int = 0
    misfit_p: np.ndarray | None = None
    misfit_flagged: np.ndarray | None = None
    misfit_level: float = float("nan")

    @property
    def false_alarm_rate(self) -> float:
        """Share of data sets on which the misfit check flagged the (true) model."""
        return float(np.mean(self.misfit_flagged))

    def false_alarm_range(self, level=0.999) -> tuple[int, int]:
        """The counts of false alarms a check at `misfit_level` gives with probability
        `level` (binomial, n data sets); a conservative check may fall below the range."""
        return _binomial_range(len(self.seconds), self.misfit_level, level)

    @property
    def coverage(self) -> dict:
        """Share of data sets whose interval holds the truth, per parameter."""
        return {p: float(np.mean((self.lower[p] <= t) & (t <= self.upper[p])))
                for p, t in self.truth.items()}

    def rank_uniformity(self) -> dict:
        """p-value of the ranks' uniformity per parameter (ArviZ's pointwise order test
        with a Cauchy combination, `arviz_stats` "pot_c"). Coverage of one central
        interval misses a posterior that is too wide (it covers more, and the binomial
        range's upper end is often n itself); the ranks then pile up in the middle and this
        test fails on them (tests/test_calibration.py builds such ranks; what it
        measured: docs/reference/verification.md, "Simulation-based calibration")."""
        from arviz_stats.base import array_stats

        return {p: float(array_stats.uniformity_test(np.asarray(r, dtype=float))[0])
                for p, r in self.rank.items()}

    def coverage_range(self, level=0.999) -> tuple[int, int]:
        """The counts of covered data sets that a calibrated posterior gives with
        probability `level` (binomial, n data sets, success `prob`)."""
        return _binomial_range(len(self.seconds), self.prob, level)


def _binomial_range(n, p, level):
    """The central range of a binomial(n, p) count holding probability `level`."""
    k = np.arange(n + 1)
    pmf = np.array([math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in k])
    cdf = np.cumsum(pmf)
    tail = (1 - level) / 2
    return int(k[np.searchsorted(cdf, tail)]), int(k[np.searchsorted(cdf, 1 - tail)])


def sbc(scene, y, *, infer=("A",), known=None, priors=None, n_datasets=100, noise=0.01,
        prob=0.9, t=None, seed=0, progress=True, **fit_options) -> Calibration:
    """Simulation-based calibration of `calib.fit` on one experimental design.

    Args:
        scene: the scene of every data set (any: `calib.Shear`, `calib.Channel`,
            `calib.Couette`, ...).
        y: positions of the readings [m] in the scene's coordinate, inside
            `scene.domain` (heights; the Couette cell's radii) (with `t`: their times
            [s], one per reading).
        infer, known, priors: as for `calib.fit`; the truths are drawn from `priors`
            (the defaults when None).
        n_datasets: how many data sets.
        noise: the noise standard deviation, a fraction of the peak speed at the prior
            medians (one value for every data set: a noise level that followed each
            truth would carry information the fit is not told about).
        prob: the probability of the central credible interval checked.
        seed: the random seed (data sets and fits).
        progress: print a line per batch and per data set.
        fit_options: passed to `calib.fit_many` (method=calib.NUTS(...), batch_size=...,
            executor=... for a Dask client, ...).
    """

    if int(n_datasets) != n_datasets or n_datasets < 1:
        raise ValueError(f"calib.sbc: `n_datasets` must be a positive integer, got {n_datasets}")
    if not 0.0 < prob < 1.0:
        raise ValueError(f"calib.sbc: `prob` must lie in (0, 1), got {prob}")
    if not noise > 0.0:
        raise ValueError(f"calib.sbc: `noise` must be positive, got {noise}")
    y = np.asarray(y, dtype=float)
    probe = Data(scene, y, np.zeros_like(y), t=t, sigma=1.0)
    infer, known, priors = check_request(infer, known, priors, [probe])
    rng = np.random.default_rng(seed)
    key = jax.random.PRNGKey(seed)
    # The far end of the domain: solved with the readings (the top wall of a planar
    # scene, the outer wall of the Couette cell; not H, which is a radius there).
    end = float(scene.domain[1])
    medians = {p: float(np.median(priors[p].sample(jax.random.PRNGKey(0), (2001,))))
               for p in infer}
    reference = _simulate(scene, known | medians, y, t, end)
    if reference is None or not np.abs(reference).max() > 0:
        raise ValueError("calib.sbc: the design shows no flow at the prior medians; give "
                         "`noise` relative to a flowing case through a flowing design")
    sigma = noise * float(np.abs(reference).max())
    out = {name: {p: [] for p in infer} for name in ("truth", "lower", "upper", "rank")}
    truths, datasets, skipped = [], [], 0
    while len(datasets) < int(n_datasets):
        key, k_draw = jax.random.split(key)
        draws = {p: float(priors[p].sample(jax.random.fold_in(k_draw, j)))
                 for j, p in enumerate(infer)}
        u = _simulate(scene, known | draws, y, t, end)
        if u is None:
            skipped += 1
            if skipped > n_datasets:
                raise RuntimeError(f"calib.sbc: {skipped} simulations from the prior failed; "
                                   "narrow the priors")
            continue
        truths.append(draws)
        datasets.append(Data(scene, y, u + sigma * rng.standard_normal(u.shape), t=t,
                             sigma=np.asarray(sigma)))
    # Every data set shares one design: one batched fit (`calib.fit_many`), on this
    # process or on the `executor` given.
    fit_options.setdefault("method", "nuts")  # calib.fit's default
    fits = fit_many(datasets, infer=infer,
                    known={p: known[p] for p in known if p not in infer}, priors=priors,
                    seed=seed, progress=progress, **fit_options)
    seconds, misfit_p, misfit_flagged = [], [], []
    pit_rng = np.random.default_rng([seed, 1])  # apart from the data's noise
    for i, (draws, result) in enumerate(zip(truths, fits, strict=True), start=1):
        seconds.append(result.timings["total"])
        misfit_p.append(result.misfit[0]["p_value"])
        misfit_flagged.append(result.misfit[0]["flagged"])
        post = result.posterior["posterior"].to_dataset()
        for p in infer:
            values = np.asarray(post[p]).ravel()
            lo, hi = np.quantile(values, [0.5 - prob / 2, 0.5 + prob / 2])
            out["truth"][p].append(draws[p])
            out["lower"][p].append(lo)
            out["upper"][p].append(hi)
            out["rank"][p].append(randomized_rank(values, draws[p], pit_rng))
        if progress:
            inside = all(out["lower"][p][-1] <= draws[p] <= out["upper"][p][-1] for p in infer)
            print(f"[calib.sbc] data set {i}/{n_datasets}: "
                  + ", ".join(f"{p} = {draws[p]:.4g}" for p in infer)
                  + f" {'inside' if inside else 'OUTSIDE'} its {prob:.0%} interval "
                  + (", misfit FLAGGED" if misfit_flagged[-1] else ""), flush=True)
    arrays = {name: {p: np.asarray(v) for p, v in d.items()} for name, d in out.items()}
    return Calibration(prob=prob, seconds=np.asarray(seconds), skipped=skipped,
                       misfit_p=np.asarray(misfit_p), misfit_flagged=np.asarray(misfit_flagged),
                       misfit_level=MISFIT_LEVEL, **arrays)


def randomized_rank(draws, truth, rng) -> float:
    """The truth's rank among L posterior draws as a point of (0, 1): (number of draws
    below it + U) / (L + 1), U uniform on (0, 1).

    Talts et al. (2018) show the integer rank uniform on {0, ..., L} for a calibrated
    posterior; adding U spreads each integer over its cell, so the result is uniform on
    (0, 1) itself, as the continuous order-statistic test of `rank_uniformity` assumes.
    The bare fraction of draws below the truth is not: it ties, and it reaches 0 and 1
    (a truth above every draw, 1 time in L + 1), where that test's Beta tail probability
    is 0 and its Cauchy combination gives p ~ 1e-15 whatever the other ranks are (an
    example: docs/reference/verification.md, "Simulation-based calibration").
    """
    draws = np.asarray(draws).ravel()
    below = int(np.sum(draws < truth))
    return float((below + rng.uniform()) / (draws.size + 1))


def _simulate(scene, truth, y, t, end):
    """Noise-free velocities of a truth at the readings; zero where the scene is rigid
    (a valid prediction, as in `calib.fit`), None when the solve failed. A steady solve
    is asked for the domain's far wall `end` too (inside the domain in every scene)."""
    if t is None:
        sol = solve(scene, truth, jnp.asarray(np.append(y, end)), throw=False)
        u = np.asarray(sol.u[:-1])
    else:
        t = np.asarray(t, dtype=float)
        t_unique, t_idx = np.unique(t, return_inverse=True)
        y_unique, y_idx = np.unique(y, return_inverse=True)
        sol = solve(scene, truth, jnp.asarray(y_unique), jnp.asarray(t_unique), throw=False)
        u = np.asarray(sol.u)[t_idx, y_idx]
    status = int(np.asarray(sol.status).max())
    if status == Status.NO_FLOW:
        return np.zeros_like(u)
    return u if status == Status.SUCCESS else None
