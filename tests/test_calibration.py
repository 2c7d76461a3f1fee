"""Honest intervals: simulation-based calibration, transient data, reuse of compiled programs."""

import numpy as np
import pytest

import calib

from conftest import SHEAR_CASE

KNOWN = dict(mu_s=SHEAR_CASE["mu_s"], b=SHEAR_CASE["b"])


def readings(scene, n=30):
    return np.linspace(0.0, float(scene.H), n + 2)[1:-1]


@pytest.mark.heavy
@pytest.mark.slow
def test_simulation_based_calibration_small_budget(shear):
    """40 data sets drawn from the prior (the full 100+ in benchmarks/sbc.py): the 90 %
    intervals cover the truth as often as a calibrated posterior would (binomial 99.9 %
    range), and the truth's rank among the draws is not piled at either end."""
    result = calib.sbc(shear, readings(shear), known=KNOWN, n_datasets=40, seed=3,
                       method=calib.NUTS(num_chains=2, num_warmup=200, num_samples=300),
                       progress=False)
    covered = int(round(result.coverage["A"] * 40))
    lo, hi = result.coverage_range(0.999)
    assert lo <= covered <= hi, (covered, lo, hi)
    ranks = result.rank["A"]
    assert 0.3 < np.mean(ranks) < 0.7
    assert np.mean(ranks < 0.05) < 0.2 and np.mean(ranks > 0.95) < 0.2
    # Too-wide intervals cover more, which the binomial range may allow: the ranks' shape
    # catches them (test_rank_uniformity_flags_too_wide_and_too_narrow_posteriors).
    assert result.rank_uniformity()["A"] > 1e-3


def _made_up_calibration(width, n=40, seed=0):
    """SBC ranks of a Gaussian toy problem: truth ~ N(0, 1), datum x ~ N(truth, 1), and a
    'posterior' N(x, width^2) (the exact one, under a flat prior, has width 1)."""
    from scipy.stats import norm

    rng = np.random.default_rng(seed)
    truth = rng.standard_normal(n)
    x = truth + rng.standard_normal(n)
    rank = norm.cdf((truth - x) / width)
    lo, hi = x + width * norm.ppf(0.05), x + width * norm.ppf(0.95)
    return calib._inference.sbc.Calibration(truth={"A": truth}, lower={"A": lo}, upper={"A": hi},
                                  rank={"A": rank}, prob=0.9, seconds=np.ones(n))


def test_rank_uniformity_flags_too_wide_and_too_narrow_posteriors():
    """The check the SBC test relies on, on cases built to fail it: a posterior 3x too
    wide passes the coverage range (it covers 40 of 40, the range's top) yet fails the
    rank test; one 2x too narrow fails both; the exact one passes both."""
    for seed in range(3):
        exact = _made_up_calibration(1.0, seed=seed)
        assert exact.rank_uniformity()["A"] > 1e-3
        lo, hi = exact.coverage_range(0.999)
        assert lo <= round(exact.coverage["A"] * 40) <= hi
        wide = _made_up_calibration(3.0, seed=seed)
        assert round(wide.coverage["A"] * 40) <= wide.coverage_range(0.999)[1]
        assert wide.rank_uniformity()["A"] < 1e-3
        assert _made_up_calibration(0.5, seed=seed).rank_uniformity()["A"] < 1e-3


def test_ranks_of_exact_posterior_draws_pass_the_uniformity_test():
    """300 data sets of a Gaussian toy problem with draws from the exact posterior, 50
    draws each (so a truth above or below every draw is common): the randomized ranks
    `calib.sbc` records pass the test on every seed, and the bare fraction of draws below
    the truth, which hits 0 and 1, fails it on these same exact draws."""
    from calib._inference.sbc import Calibration, randomized_rank

    def p_value(rank):
        return Calibration(truth={"A": np.zeros(n)}, lower={"A": np.zeros(n)},
                           upper={"A": np.zeros(n)}, rank={"A": np.asarray(rank)},
                           prob=0.9, seconds=np.ones(n)).rank_uniformity()["A"]

    n, draws = 300, 50
    for seed in range(3):
        rng = np.random.default_rng(seed)
        truth = rng.standard_normal(n)
        x = truth + rng.standard_normal(n)
        posterior = x[:, None] + rng.standard_normal((n, draws))  # N(x, 1): exact
        fractions = np.mean(posterior < truth[:, None], axis=1)
        assert np.any(fractions == 0.0) or np.any(fractions == 1.0)
        assert p_value(fractions) < 1e-6
        ranks = [randomized_rank(d, t, rng) for d, t in zip(posterior, truth, strict=True)]
        assert 0.0 < min(ranks) and max(ranks) < 1.0
        assert p_value(ranks) > 1e-3


@pytest.mark.heavy
@pytest.mark.slow
def test_transient_data_recover_A(shear):
    """30 readings with 1 % noise over the start-up (0.01-0.2 s): the quasi-static model
    is chosen, and the truth lies in the Laplace 94 % interval, which is narrow."""
    times = np.array([0.01, 0.02, 0.05, 0.1, 0.2])
    y = readings(shear)
    t = times[np.arange(y.size) % times.size]
    grid = np.asarray(calib.simulate(shear, SHEAR_CASE, y, times, model="quasistatic"))
    u = grid[np.arange(y.size) % times.size, np.arange(y.size)]
    sigma = 0.01 * np.abs(u).max()
    rng = np.random.default_rng(7)
    fit = calib.fit(calib.Data(shear, y, u + sigma * rng.standard_normal(y.size), t=t,
                               sigma=sigma), known=KNOWN, method="map", progress=False)
    print(fit.timings, fit.mode)
    assert "quasi" in fit.models[0].lower()
    lo, hi = fit.interval("A", 0.94)
    assert lo <= SHEAR_CASE["A"] <= hi, (lo, hi)
    assert hi - lo < 0.1 * SHEAR_CASE["A"]


_PROCESS = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
import numpy as np
import calib
from calib._inference import programs as _programs
scene = calib.Shear()
y = np.linspace(0.0, float(scene.H), 12)[1:-1]
u = np.asarray(calib.simulate(scene, dict(A=0.83, mu_s=0.205, b=1.35), y))
data = calib.Data(scene, y, u * (1 + 0.01 * np.sin(7 * y / scene.H)), sigma=0.01 * u.max())
fit = calib.fit(data, known=dict(mu_s=0.205, b=1.35), progress=False,
                method=calib.NUTS(num_chains=2, num_warmup=50, num_samples=50))
origins = {k: v for p in _programs._CACHE.values() for k, v in p.origins.items()}
print(json.dumps(dict(estimate=fit.estimate["A"], origins=origins)))
"""


@pytest.mark.heavy
@pytest.mark.slow
def test_a_second_process_loads_the_stored_programs_instead_of_tracing(tmp_path):
    """With the persistent cache on, the first process stores every program it traces;
    the second loads them all and gets the same posterior, draw for draw."""
    import json
    import os
    import subprocess
    import sys

    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _PROCESS, str(tmp_path)], check=True,
                             capture_output=True, text=True,
                             env=dict(os.environ, PYTHONPATH=os.getcwd()))
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    first, second = runs
    assert set(first["origins"].values()) == {"traced and stored"}, first
    assert set(second["origins"].values()) == {"loaded"}, second
    assert second["estimate"] == first["estimate"]
