"""Every mode of the posterior (`calib._inference.modes`): a screen of the prior's
central region and searches from its other basins. The test posterior is built to have
two modes: the readings fix A (mu_s known) and hardly touch b, whose prior has two
peaks, at b = 0.5 and b = 3, of equal mass."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import calib
from calib._inference.fit import _chain_starts

from conftest import SHEAR_CASE


@pytest.mark.slow
def test_a_second_mode_is_found_weighed_and_reported(shear):
    y = np.linspace(0.05, 0.95, 20) * float(shear.H)
    u = np.asarray(calib.simulate(shear, SHEAR_CASE, jnp.asarray(y)))
    sigma = 0.01 * float(np.abs(u).max())
    u = u + sigma * np.random.default_rng(0).standard_normal(y.size)
    two_peaks = dist.MixtureSameFamily(dist.Categorical(probs=np.array([0.5, 0.5])),
                                       dist.LogNormal(np.log(np.array([0.5, 3.0])), 0.15))
    # NumPyro's mixture broadcasts by rank promotion, which the suite makes an error.
    with jax.numpy_rank_promotion("allow"):
        fit = calib.fit(calib.Data(shear, y, u, sigma=sigma), infer=("A", "b"),
                        known={"mu_s": SHEAR_CASE["mu_s"]}, priors={"b": two_peaks},
                        method=calib.MAP(fallback="warn"), progress=False)
    modes = fit.diagnostics["modes"]
    assert len(modes) == 2
    assert sorted(round(m["values"]["b"], 1) for m in modes) == [0.5, 3.0]
    for m in modes:  # equal peaks: about half the mass each; A the readings' in both
        assert 0.4 < m["weight"] < 0.6
        assert abs(m["values"]["A"] / SHEAR_CASE["A"] - 1) < 0.05
    assert modes[0]["log_posterior"] >= modes[1]["log_posterior"]
    assert fit.estimate["b"] == pytest.approx(modes[0]["values"]["b"], rel=0.2)
    diag = fit.diagnostics
    assert not diag["ok"] and diag["verdict"].startswith("Not ok: several modes. ")
    assert "the posterior has 2 modes" in diag["verdict"]
    assert diag["solves"]["modes_hessian"] == 2


def test_chains_start_at_every_mode_that_carries_mass():
    """NUTS's chains take the weighty modes in turn (the noise level from the best mode's
    point); one mode, or a second one below 1 % of the mass, keeps the single start."""
    mode = {"A": 0.8, "b": 3.0, "sigma": 1e-3}
    job = types.SimpleNamespace(mode=mode, modes=[
        {"values": {"A": 0.8, "b": 3.0}, "weight": 0.6},
        {"values": {"A": 0.81, "b": 0.5}, "weight": 0.4},
        {"values": {"A": 2.0, "b": 9.0}, "weight": 0.001}])
    assert _chain_starts(job) == [mode, {"A": 0.81, "b": 0.5, "sigma": 1e-3}]
    job.modes = job.modes[:1]
    assert _chain_starts(job) is mode


def test_the_screen_is_a_latin_hypercube_of_the_central_prior(shear):
    """Each inferred parameter's column holds one point in each of `SCREEN` equal strata
    of its prior's central 90 % (in probability); the other sites keep their starts."""
    from calib._inference import fit as fit_module
    from calib._inference.modes import SCREEN, screen

    y = np.linspace(0.1, 0.9, 6) * float(shear.H)
    data = calib.Data(shear, y, np.ones(6) * 1e-5)  # sigma unknown: a noise site too
    plan = fit_module.plan_for("map", progress=False)
    job = fit_module.make_job(data, ("A", "b"), {"mu_s": 0.2}, None, plan, 0)
    xs = screen(job.programs, job.priors, job.infer, job.start_values)
    values = job.programs.values(xs)
    assert xs.shape[0] == SCREEN
    for p in ("A", "b"):
        cdf = np.asarray(job.priors[p].cdf(jnp.asarray(values[p])))
        strata = np.floor((cdf - 0.05) / 0.9 * SCREEN).astype(int)
        assert sorted(strata) == list(range(SCREEN)), p
    np.testing.assert_allclose(values["sigma"], job.start_values["sigma"], rtol=1e-12)
