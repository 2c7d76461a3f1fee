"""Honest intervals: simulation-based calibration, transient data, reuse of compiled programs."""

import numpy as np
import pytest

import calib

from conftest import SHEAR_CASE

KNOWN = dict(mu_s=SHEAR_CASE["mu_s"], b=SHEAR_CASE["b"])


def readings(scene, n=30):
    return np.linspace(0.0, float(scene.H), n + 2)[1:-1]


@pytest.mark.slow
def test_simulation_based_calibration_small_budget(shear):
    """40 data sets drawn from the prior (the full 100+ in benchmarks/sbc.py): the 90 %
    intervals cover the truth as often as a calibrated posterior would (binomial 99.9 %
    range), and the truth's rank among the draws is not piled at either end."""
    result = calib.sbc(shear, readings(shear), known=KNOWN, n_datasets=40, num_chains=2,
                       num_warmup=200, num_samples=300, seed=3, progress=False)
    covered = int(round(result.coverage["A"] * 40))
    lo, hi = result.coverage_range(0.999)
    assert lo <= covered <= hi, (covered, lo, hi)
    ranks = result.rank["A"]
    assert 0.3 < np.mean(ranks) < 0.7
    assert np.mean(ranks < 0.05) < 0.2 and np.mean(ranks > 0.95) < 0.2


@pytest.mark.slow
def test_a_second_data_set_of_the_same_design_compiles_nothing(shear):
    y = readings(shear)
    fits = []
    for seed in (0, 1):
        u = np.asarray(calib.simulate(shear, SHEAR_CASE, y))
        rng = np.random.default_rng(seed)
        data = calib.Data(shear, y, u + 0.01 * u.max() * rng.standard_normal(y.size),
                          sigma=0.01 * u.max())
        fits.append(calib.fit(data, known=KNOWN, num_chains=2, num_warmup=100,
                              num_samples=100, progress=False))
    assert fits[1].timings["compile"] == 0.0
    assert fits[0].estimate["A"] != fits[1].estimate["A"]  # the data did change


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
