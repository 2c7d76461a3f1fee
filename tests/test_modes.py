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


def _two_mode_fit(shear, method):
    y = np.linspace(0.05, 0.95, 20) * float(shear.H)
    u = np.asarray(calib.simulate(shear, SHEAR_CASE, jnp.asarray(y)))
    sigma = 0.01 * float(np.abs(u).max())
    u = u + sigma * np.random.default_rng(0).standard_normal(y.size)
    two_peaks = dist.MixtureSameFamily(dist.Categorical(probs=np.array([0.5, 0.5])),
                                       dist.LogNormal(np.log(np.array([0.5, 3.0])), 0.15))
    # NumPyro's mixture broadcasts by rank promotion, which the suite makes an error.
    with jax.numpy_rank_promotion("allow"):
        return calib.fit(calib.Data(shear, y, u, sigma=sigma), infer=("A", "b"),
                         known={"mu_s": SHEAR_CASE["mu_s"]}, priors={"b": two_peaks},
                         method=method, progress=False)


@pytest.mark.slow
def test_a_second_mode_is_found_weighed_and_reported(shear):
    fit = _two_mode_fit(shear, calib.MAP(fallback="warn"))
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


@pytest.mark.heavy
@pytest.mark.slow
def test_nuts_chains_start_at_both_modes(shear):
    """The same posterior under NUTS: one chain starts at each mode (each stays there: the
    valley between them is deep), R-hat sees the split, the verdict names the modes."""
    fit = _two_mode_fit(shear, calib.NUTS(num_chains=2, num_warmup=100, num_samples=100))
    b = np.asarray(fit.posterior["posterior"]["b"])  # (chains, draws)
    assert sorted(np.median(b, axis=1)) == pytest.approx([0.5, 3.0], rel=0.15)
    checks = {c["kind"]: c for c in fit.diagnostics["checks"]}
    assert checks["several modes"]["severity"] == "caution"
    assert "the chains started at the modes" in checks["several modes"]["message"]
    assert fit.diagnostics["rhat"]["b"] > 1.01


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


def test_mode_weights_are_laplace_evidence_and_an_indefinite_hessian_has_none():
    """Two modes of equal height whose curvatures differ by 4 in each of 2 directions: the
    wider one holds 4^2 / (1 + 4^2) of the mass (det H^-1/2); a saddle has no weight,
    and the verdict's words say so and which method judges the split."""
    from calib._inference.modes import weigh_modes
    from calib._inference.results import _modes_message

    curvature = {0: np.eye(2), 1: 16 * np.eye(2), 2: np.diag([1.0, -1.0])}
    programs = types.SimpleNamespace(hessian=lambda obs, x: (curvature[int(x[0])], 1))
    modes = [(np.array([k, 0.0]), 3.0, 10, 0.0) for k in range(3)]
    weights, hessians, solves = weigh_modes(programs, None, modes)
    assert weights[0] == pytest.approx(16 / 17) and weights[1] == pytest.approx(1 / 17)
    assert np.isnan(weights[2]) and solves == 3
    np.testing.assert_array_equal(hessians[1], 16 * np.eye(2))
    listed = [{"values": {"A": 0.8 + k}, "log_posterior": -3.0, "weight": w}
              for k, w in enumerate(weights)]
    sampled = _modes_message(listed, True)
    assert "94% of the mass" in sampled and "Hessian is not positive definite" in sampled
    assert "the chains started at the modes" in sampled
    assert "use method='nuts'" in _modes_message(listed, False)


def test_the_one_sided_words_name_the_no_flow_reading():
    from calib._inference.checks import one_sided_message

    entry = {"parameter": "A", "side": "upper", "edge": 0.9, "flat_drop": 0.1,
             "bounded_drop": 3.0}
    words = one_sided_message(entry, (0.83, 1.9), no_flow=True)
    assert "above 0.9 every value fits them" in words
    assert "every A past the critical value fits them alike" in words
    assert "the upper end of the interval, 1.9, is the prior's" in words
    assert "report A > 0.83" in words
    assert "critical value" not in one_sided_message(entry, (0.83, 1.9), no_flow=False)


def test_the_screen_covers_a_noise_model_s_own_parameters(shear):
    """With a GP discrepancy the screen spans the GP amplitude's and length's priors too
    (their central 90 %), beside the inferred parameters; nothing is compiled for it."""
    from calib._inference.bounds import noise_model_priors
    from calib._inference.fit import make_job, plan_for
    from calib._inference.modes import screen

    y = np.linspace(0.05, 0.95, 20) * float(shear.H)
    u = np.asarray(calib.simulate(shear, SHEAR_CASE, y))
    data = calib.Data(shear, y, u, sigma=np.full(20, 0.01 * u.max()),
                      noise=calib.GPDiscrepancy())
    job = make_job(data, ("A", "b"), {"mu_s": SHEAR_CASE["mu_s"]}, None, plan_for("map"), 0)
    priors = dict(job.priors) | noise_model_priors(job.experiments, job.obs)
    assert set(priors) == {"A", "b", "gp_amplitude", "gp_length"}
    xs = screen(job.programs, priors, tuple(priors), job.start_values)
    points = [job.programs.constrain(job.programs._unravel(x)) for x in xs]
    for name, prior in priors.items():
        values = np.array([float(p[name]) for p in points])
        lo, hi = (float(prior.icdf(q)) for q in (0.05, 0.95))
        assert lo <= values.min() < values.max() <= hi
        assert values.max() - values.min() > 0.5 * (hi - lo)  # spread over the range
