"""The importance correction's proposals (`calib._inference.importance`) on a posterior
built to defeat an ellipsoid: a banana."""

import types

import numpy as np
import pytest

from calib._inference.importance import corrected, quadratic_map, student_t, weigh

# x1 ~ N(0, 1), x2 | x1 ~ N(C x1^2, S^2): the ridge x2 = C x1^2 sits C / S = 0.8 sd of x2
# off the straight line at x1 = 1 sd, 7 sd at 3 sd (the joint shear + channel posterior of
# benchmarks/laplace.py: 0.8 sd at one sd, 6 at three).
C, S = 0.08, 0.1


def _log_banana(x):
    return -0.5 * x[:, 0] ** 2 - 0.5 * ((x[:, 1] - C * x[:, 0] ** 2) / S) ** 2


def _potentials(points):
    return [(_log_banana(p), {"x1": p[:, 0]}) for p in points]


def make_job(seed):
    # The mode is (0, 0) and the Hessian there diag(1, 1 / S^2).
    return types.SimpleNamespace(x=np.zeros(2), hess=np.diag([1.0, 1.0 / S**2]), seed=seed)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_quadratic_map_follows_a_banana_where_an_ellipsoid_does_not(seed):
    """Both corrections start from the same first round (a Student-t about the Laplace
    approximation). With an ellipsoidal second round (a Student-t about the first round's
    weighted mean and covariance, the correction before the map) the weights' Pareto k is
    over 0.7: untrusted. With the quadratic map it is below 0.5, and the weighted draws
    give the exact moments of x2 (mean C, sd sqrt(2 C^2 + S^2)) to Monte Carlo error."""
    job = make_job(seed)
    chol = np.linalg.cholesky(job.hess)
    draws, records, forwards = corrected([job], [chol], _potentials, 700)
    draws, record = draws[0], records[0]
    assert record["pareto_k"] < 0.5 and record["trusted"]
    assert abs(draws[:, 1].mean() - C) < 0.15 * C  # ~2 Monte Carlo se
    assert abs(draws[:, 1].std() / np.sqrt(2 * C**2 + S**2) - 1) < 0.12
    assert abs(draws[:, 0].std() - 1) < 0.1
    # The resampled draws keep their own solves (here: x1).
    np.testing.assert_array_equal(forwards[0]["x1"], draws[:, 0])

    # The ellipsoid, from the same first round.
    rng = np.random.default_rng(seed + 2)
    p1, q1 = student_t(rng, job.x, 1.3 * np.linalg.inv(chol).T, 350)
    w = weigh(_log_banana(p1), q1(p1))["weights"]
    mean = w @ p1
    cov = (p1 - mean).T @ ((p1 - mean) * w[:, None])
    p2, q2 = student_t(rng, mean, 1.3 * np.linalg.cholesky(cov), 350)
    points = np.concatenate([p1, p2])
    ellipsoid = weigh(_log_banana(points),
                      np.logaddexp(q1(points), q2(points)) - np.log(2.0))
    assert ellipsoid["pareto_k"] > 0.7


def test_the_quadratic_map_density_integrates_to_one():
    """The map's log density is normalized: its integral, estimated by importance
    sampling from a Student-t (2 degrees of freedom) far wider than it, is 1 to within
    Monte Carlo error; a density off by a constant or a Jacobian would miss."""
    rng = np.random.default_rng(3)
    p, log_q = student_t(rng, np.zeros(2), np.diag([1.3, 1.3 * S]), 350)
    w = weigh(_log_banana(p), log_q(p))["weights"]
    _, log_map = quadratic_map(rng, p, w, np.zeros(2), np.diag([1.0, 1.0 / S**2]), 10)
    wide, log_wide = student_t(rng, np.zeros(2), np.diag([4.0, 2.0]), 400_000, df=2.0)
    ratio = np.exp(log_map(wide) - log_wide(wide))
    se = ratio.std() / np.sqrt(len(ratio))
    assert se < 0.01
    assert abs(ratio.mean() - 1) < 3 * se


def test_the_quadratic_map_draws_follow_its_density():
    """The map's draws come from the density it reports: the probability that both
    coordinates are far out (a joint tail, where independent conditionals and a shared
    Student-t scale differ by a factor of ~2) from its draws equals the integral of its
    density there (importance sampling from a wide Student-t)."""
    rng = np.random.default_rng(4)
    p, log_q = student_t(rng, np.zeros(2), np.diag([1.3, 1.3 * S]), 350)
    w = weigh(_log_banana(p), log_q(p))["weights"]
    draws, log_map = quadratic_map(rng, p, w, np.zeros(2), np.diag([1.0, 1.0 / S**2]),
                                   400_000)

    def far(x):  # beyond 2.5 sd on both axes, about the ridge for x2
        return (np.abs(x[:, 0]) > 2.5) & (np.abs(x[:, 1] - C * x[:, 0] ** 2) > 2.5 * S)

    from_draws = far(draws).mean()
    wide, log_wide = student_t(rng, np.zeros(2), np.diag([4.0, 2.0]), 400_000, df=2.0)
    terms = far(wide) * np.exp(log_map(wide) - log_wide(wide))
    se = np.hypot(terms.std() / np.sqrt(len(terms)),
                  np.sqrt(from_draws * (1 - from_draws) / len(draws)))
    assert from_draws > 20 * se
    assert abs(from_draws - terms.mean()) < 4 * se


def test_too_few_weighted_draws_fit_no_map():
    """One draw carrying all the weight: no map (the correction then draws its second
    round from the first round's proposal)."""
    rng = np.random.default_rng(0)
    points = rng.standard_normal((50, 2))
    weights = np.zeros(50)
    weights[7] = 1.0
    assert quadratic_map(rng, points, weights, np.zeros(2), np.eye(2), 10) is None
    assert quadratic_map(rng, points, np.full(50, 0.02), np.zeros(2), np.eye(2),
                         10) is not None


def test_a_correction_whose_first_round_finds_one_point_draws_its_second_from_the_first():
    """A posterior 1000 times narrower than its Laplace approximation: the first round's
    weight sits on one or two draws, too few to fit a map, so the second round draws from
    the first round's proposal again (`corrected`'s fall-back) and the record says the
    weights cannot be trusted, and why."""
    job = make_job(0)
    chol = np.linalg.cholesky(job.hess)
    narrow = 1e-3 * np.array([1.0, S])

    def potentials(points):
        return [(-0.5 * np.sum((p / narrow) ** 2, axis=1), {"x1": p[:, 0]}) for p in points]

    rng = np.random.default_rng(job.seed + 2)
    p1, q1 = student_t(rng, job.x, 1.3 * np.linalg.inv(chol).T, 350)
    w = weigh(potentials([p1])[0][0], q1(p1))["weights"]
    assert 1.0 / np.sum(w**2) < 4  # fewer than d + 2 effective draws: no map
    draws, records, _ = corrected([job], [chol], potentials, 700)
    assert draws[0].shape == (700, 2)
    assert not records[0]["trusted"] and records[0]["efficiency"] < 0.05
    # PSIS has no tail to fit here (ArviZ's k is NaN): reported as k = inf, not as a fit
    # that could not be checked.
    assert records[0]["pareto_k"] == np.inf and "k = inf" in records[0]["reason"]
