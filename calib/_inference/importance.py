"""The importance correction of a Laplace approximation (`calib.MAP()`): adaptive
proposals about the mode, Pareto-smoothed weights against the exact posterior, and
equal-weight draws.

Two rounds of `num_draws / 2` proposals, in NumPyro's unconstrained parameters:

1. A Student-t (`_FIRST_DF` degrees of freedom: tails heavier than the posterior's)
   about the mode, `_FIRST_SCALE` times the Laplace scale.
2. A quadratic triangular transport map (`quadratic_map`) fitted to the first round's
   weighted draws: in the Laplace eigen-coordinates, softest first, each coordinate is a
   Student-t whose centre is a quadratic function of the softer ones. It follows a
   curved ("banana") posterior, which no ellipsoid does.

Every proposal is then weighed against the two rounds' mixture (deterministic-mixture
weights, Owen & Zhou, JASA 95, 2000), the weights are Pareto-smoothed (`weigh`: PSIS,
Vehtari et al., JMLR 25, 2024), and the draws are a systematic resample of the
proposals (`systematic_resample`).

Why the map: the shear + channel (A, mu_s, b) posterior of benchmarks/laplace.py is a
banana: along its softest direction the ridge of the log density bends away from the
Laplace approximation's straight line by several sd of the stiffest direction. Two
Student-t rounds (the second about the first's weighted mean and covariance) leave heavy
weights on that ridge and often fall back to NUTS; with the map as the second round the
Pareto k stays in ArviZ's reliable range and the sd matches a long NUTS run's, for the
same solves (docs/benchmarks.md, "MAP + importance sampling";
benchmarks/results/laplace.md).
"""

from __future__ import annotations

import math

import jax
import numpy as np

# The first round's Student-t: degrees of freedom, and scale over the Laplace one.
_FIRST_DF, _FIRST_SCALE = 3.0, 1.3
# The second round's conditionals: degrees of freedom, and scale over the first round's
# weighted residuals (measured on the banana above: 1.2 gave k up to 0.65, 1.4 one fit in
# 24 over 0.7, 1.6 none).
_MAP_DF, _MAP_SCALE = 5.0, 1.6
# PSIS (Vehtari et al. 2024): with Pareto k above 0.7 importance sampling from the
# proposal cannot be trusted, i.e. the proposal misses the posterior's shape.
PARETO_K = 0.7
LAPLACE_ESS = 0.5  # importance-sampling efficiency below which the Gaussian is off


def _t_log_density(r, df):
    """Log density of the standard Student-t (df degrees of freedom), d-variate over the
    last axis of r."""
    d = r.shape[-1]
    return (math.lgamma(0.5 * (df + d)) - math.lgamma(0.5 * df) - 0.5 * d * math.log(df * math.pi)
            - 0.5 * (df + d) * np.log1p(np.sum(r**2, axis=-1) / df))


def _t_draws(rng, n, d, df):
    return rng.standard_normal((n, d)) * np.sqrt(df / rng.chisquare(df, n))[:, None]


def student_t(rng, center, scale, n, df=_FIRST_DF):
    """n draws of a multivariate Student-t about `center` with scale matrix scale scale^T
    (`scale` triangular, lower or upper: its log-determinant is its diagonal's), and its
    log density at any points."""
    points = center + _t_draws(rng, n, len(center), df) @ scale.T
    log_det = float(np.sum(np.log(np.abs(np.diag(scale)))))

    def log_density(x):
        return _t_log_density(np.linalg.solve(scale, (x - center).T).T, df) - log_det

    return points, log_density


def _features(z, quadratic):
    """The regressors of a coordinate on the softer ones z (n, j): 1, z_a, and for a
    quadratic map z_a z_b (a <= b)."""
    n, j = z.shape
    columns = [np.ones(n)] + [z[:, a] for a in range(j)]
    if quadratic:
        columns += [z[:, a] * z[:, b] for a in range(j) for b in range(a, j)]
    return np.stack(columns, axis=1)


def quadratic_map(rng, points, weights, center, hess, n):
    """n draws of a quadratic triangular transport map fitted to weighted draws, and its
    log density; None where the weights are too few to fit it.

    With z = W (x - center), W^T W = hess and the coordinates ordered softest first (the
    Laplace eigenvectors by ascending curvature), the map is

        z_j = m_j(z_1 .. z_{j-1}) + s_j e_j,    e_j ~ Student-t(_MAP_DF),

    m_j quadratic in the softer coordinates, fitted to the weighted draws by weighted
    least squares, and s_j `_MAP_SCALE` times the weighted rms of its residuals (Marzouk,
    Moselhy, Parno & Spantini, "Sampling via measure transport: an introduction",
    Handbook of Uncertainty Quantification, 2016: a lower-triangular map, so its density
    is the product of the conditionals'). A curved ridge z_d ~ c z_1^2 is then one
    coefficient. With fewer effective draws than twice the quadratic terms, the map is
    linear (an ellipsoid: a Student-t in disguise).
    """
    d = len(center)
    curvature, vectors = np.linalg.eigh(hess)
    if not np.all(curvature > 0):
        return None
    W = (vectors * np.sqrt(curvature)).T
    log_det = 0.5 * float(np.sum(np.log(curvature)))
    z = (points - center) @ W.T
    ess = 1.0 / float(np.sum(weights**2))
    # The last coordinate's regressors: 1, the d - 1 softer ones, their d (d - 1) / 2 products.
    quadratic = ess >= 2 * (d + d * (d - 1) // 2)
    if ess < d + 2:
        return None
    coefs, scales = [], []
    for j in range(d):
        phi = _features(z[:, :j], quadratic)
        gram = phi.T @ (phi * weights[:, None])
        gram += 1e-10 * np.trace(gram) * np.eye(len(gram))  # near-collinear features
        beta = np.linalg.solve(gram, phi.T @ (weights * z[:, j]))
        rms = float(np.sqrt(weights @ (z[:, j] - phi @ beta) ** 2))
        if not (np.isfinite(rms) and rms > 0 and np.all(np.isfinite(beta))):
            return None
        coefs.append(beta)
        scales.append(_MAP_SCALE * rms)
    drawn = np.zeros((n, d))
    # Independent univariate t's, one per conditional (not `_t_draws`' multivariate t,
    # whose shared scale would couple them: the density below is their product).
    noise = rng.standard_normal((n, d)) * np.sqrt(_MAP_DF / rng.chisquare(_MAP_DF, (n, d)))
    for j in range(d):
        drawn[:, j] = _features(drawn[:, :j], quadratic) @ coefs[j] + scales[j] * noise[:, j]
    new = center + np.linalg.solve(W, drawn.T).T

    def log_density(x):
        zx = (x - center) @ W.T
        out = np.full(len(x), log_det)
        for j in range(d):
            r = (zx[:, j] - _features(zx[:, :j], quadratic) @ coefs[j]) / scales[j]
            out += _t_log_density(r[:, None], _MAP_DF) - np.log(scales[j])
        return out

    return new, log_density


def weigh(log_post, log_q) -> dict:
    """Pareto-smoothed importance weights of draws from a proposal against the exact
    posterior, and whether they can be trusted.

    Each draw is weighed by the exact posterior density `log_post` over the proposal's
    `log_q` (both in the unconstrained space, up to constants). PSIS (Vehtari, Simpson,
    Gelman, Yao & Gabry, JMLR 25, 2024; ArviZ's `psislw`) fits a generalized Pareto
    distribution to the largest ratios, replaces them by its quantiles, and reports the
    shape k of that tail: k <= 0.7 means the weighted draws estimate posterior
    expectations reliably; k > 0.7 means the exact posterior has mass or tails the
    proposal does not (a mode on the edge of a flat region, a skewed or multi-modal
    posterior).

    Returns {"proposals", "pareto_k", "efficiency" (the weights' effective sample size
    over the proposals), "failed" (proposals whose solve failed: weight ~0), "trusted",
    "reason" (why not, else None), "fallback" (None), "weights" (normalized)}.
    """
    from arviz_stats.base.array import array_stats

    m = len(log_post)
    log_ratio = np.asarray(log_post) - np.asarray(log_q)
    finite = np.isfinite(log_ratio)
    record = {"proposals": m, "pareto_k": float("nan"), "efficiency": 0.0,
              "failed": int(np.sum(~finite)), "trusted": False, "reason": None,
              "fallback": None, "weights": np.full(m, 1.0 / m)}
    if not finite.any():
        record["reason"] = ("the posterior density is not finite at any of its draws "
                            "(every solve there failed)")
        return record
    if np.ptp(log_ratio[finite]) < 1e-6:
        # Equal weights on the solved draws: the proposal is the posterior there (PSIS
        # has no tail to fit: ArviZ raises "All tail values are the same").
        w = finite / finite.sum()
        record.update(pareto_k=0.0, efficiency=float(finite.mean()), trusted=True,
                      weights=w)
        return record
    # A failed solve is a point of zero posterior density: weight (almost) zero.
    log_ratio = np.where(finite, log_ratio, log_ratio[finite].min() - 100.0)
    # ArviZ's psislw takes LOO's log-likelihoods and weights by their negatives.
    log_w, k = array_stats.psislw(-(log_ratio - log_ratio.max()))
    # No tail to fit (one or two ratios dwarf the rest: ArviZ gives NaN): the heaviest
    # tail there is, not "could not be checked" (`_laplace_note` reads NaN that way).
    k = float(k) if np.isfinite(k) else math.inf
    w = np.exp(np.asarray(log_w) - np.max(log_w))
    w = w / w.sum()
    ess = float(1.0 / np.sum(w**2) / m)  # relative effective sample size
    # k measures the shape of the weights' tail, not its size: a near-Gaussian posterior
    # with slightly skewed weights (all within 10 % of each other) can have k > 0.7 and
    # an importance-sampling efficiency of 0.99. Both must be poor.
    trusted = bool(k <= PARETO_K or ess >= LAPLACE_ESS)
    record.update(pareto_k=k, efficiency=ess, trusted=trusted, weights=w)
    if not trusted:
        record["reason"] = (f"importance weights of its draws against the exact posterior "
                            f"have Pareto k = {k:.2f} > {PARETO_K} and an efficiency of "
                            f"{ess:.0%}")
    return record


def systematic_resample(weights, n, rng) -> np.ndarray:
    """Indices of n equal-weight draws, each point repeated about weights x n times
    (systematic resampling: one uniform offset, n evenly spaced positions through the
    weights' cumulative sum; less noise than independent draws: Douc, Cappe & Moulines,
    ISPA 2005)."""
    positions = (rng.uniform() + np.arange(n)) / n
    cumulative = np.cumsum(weights)
    cumulative[-1] = 1.0  # round-off must not leave the last position past the end
    return np.searchsorted(cumulative, positions)


def corrected(jobs, chols, potentials, num_draws):
    """Each fit's equal-weight posterior draws, importance records and the draws' forward
    solves, from its mode `job.x`, Hessian `job.hess` (Cholesky factor in `chols`) and
    seed: the two rounds of the module docstring. `potentials(points)` maps one (m, dim)
    array per fit to (log posterior densities, forward solves) per fit."""
    half = -(-num_draws // 2)
    rngs = [np.random.default_rng(job.seed + 2) for job in jobs]
    first = []
    for job, chol, rng in zip(jobs, chols, rngs, strict=True):
        # The Laplace covariance H^-1 = (L L^T)^-1 = L^-T L^-1: scale matrix L^-T.
        scale = _FIRST_SCALE * np.linalg.inv(chol).T
        first.append(student_t(rng, np.asarray(job.x), scale, half))
    round_1 = potentials([p for p, _ in first])
    second = []
    for (points, log_q), (lp, _), rng, job, chol in zip(first, round_1, rngs, jobs, chols,
                                                        strict=True):
        weights = weigh(lp, log_q(points))["weights"]
        fitted = quadratic_map(rng, points, weights, np.asarray(job.x), job.hess,
                               num_draws - half)
        # Too few distinct weights to fit a map: the first round's proposal again.
        second.append(fitted or student_t(rng, np.asarray(job.x),
                                          _FIRST_SCALE * np.linalg.inv(chol).T,
                                          num_draws - half))
    round_2 = potentials([p for p, _ in second])
    draws, records, forwards = [], [], []
    for (p1, q1), (p2, q2), (lp1, f1), (lp2, f2), rng in zip(first, second, round_1, round_2,
                                                             rngs, strict=True):
        points = np.concatenate([p1, p2])
        share = len(p1) / len(points)
        log_mix = np.logaddexp(np.log(share) + q1(points), np.log1p(-share) + q2(points))
        record = weigh(np.concatenate([lp1, lp2]), log_mix)
        chosen = rng.permutation(systematic_resample(record["weights"], num_draws, rng))
        draws.append(points[chosen])
        # The chosen draws' solves, for the predictive (which then solves nothing).
        forwards.append(jax.tree.map(lambda a, b, c=chosen: np.concatenate([a, b])[c], f1, f2))
        records.append(record)
    return draws, records, forwards
