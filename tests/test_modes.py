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
    # Each mode's Hessian: central differences of 4 dim exact gradients (dim 2).
    assert diag["solves"]["modes_hessian"] == 2 * 4 * 2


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
    programs = types.SimpleNamespace(
        hessian=lambda obs, x, natural: (curvature[int(x[0])], 1))
    modes = [(np.array([k, 0.0]), 3.0, 10, 0.0, False) for k in range(3)]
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


class _AnalyticPrograms:
    """The part of `Programs` the mode hunt uses, for an analytic posterior in the
    unconstrained coordinates z = log(A, b) (no forward solve, no compiled program): b's
    log density in z is a mixture of normals, 0.3 N(0, 1) + 0.7 N(1.5, 0.5), unimodal
    (a shoulder at small b); in b itself, divided by b, it has two maxima, at b ~ 0.37
    and ~ 3.2, the prior medians in the first one's basin; A is log-normal about 0.8."""

    supports = {"A": dist.constraints.positive, "b": dist.constraints.positive}
    max_iter = 1000

    def __init__(self):
        def potential(x, natural):
            za, zb = x[0], x[1]
            mix = jnp.logaddexp(jnp.log(0.3) + jax.scipy.stats.norm.logpdf(zb, 0.0, 1.0),
                                jnp.log(0.7) + jax.scipy.stats.norm.logpdf(zb, 1.5, 0.5))
            return 0.5 * ((za - np.log(0.8)) / 0.1) ** 2 - mix + natural * (za + zb)

        self._u = jax.jit(potential)
        self._g = jax.jit(jax.grad(potential))
        self._h = jax.jit(jax.hessian(potential))
        self.natural_searches = 0

    def unconstrain(self, values):
        return {k: jnp.log(jnp.asarray(values[k], float)) for k in self.supports}

    def values(self, x):
        x = np.asarray(x)
        return {"A": np.exp(x[..., 0]), "b": np.exp(x[..., 1])}

    def log_jacobian(self, x):
        return jnp.sum(jnp.asarray(x))

    def potentials(self, obs, xs):
        return np.array([float(self._u(jnp.asarray(x), 0.0)) for x in xs]), None

    def find_mode(self, obs, start, max_iter=None, natural=False):
        from scipy.optimize import minimize

        self.natural_searches += bool(natural)
        x0 = np.log([start["A"], start["b"]])
        w = float(natural)
        r = minimize(lambda x: float(self._u(jnp.asarray(x), w)), x0,
                     jac=lambda x: np.asarray(self._g(jnp.asarray(x), w)), method="BFGS",
                     options={"maxiter": self.max_iter if max_iter is None else max_iter,
                              "gtol": 1e-9})
        return r.x, int(r.nit), float(r.fun), float(np.max(np.abs(r.jac))), int(r.nfev)

    def hessian(self, obs, x, natural=False):
        return np.asarray(self._h(jnp.asarray(x), float(natural))), 1


def test_a_maximum_of_the_natural_density_only_is_found_and_weighed():
    """The potential has one mode (b ~ 4.4); the density in the natural parameters has a
    second maximum at b ~ 0.37, which the search from the prior medians finds and lists
    after the potential's mode, marked (at the grid's maximum of the natural density),
    with its Laplace weight in the natural coordinates (from the natural density's
    Hessian); the same list from every run."""
    from scipy.stats import norm

    from calib._inference.modes import search_all, weigh_modes

    programs = _AnalyticPrograms()
    priors = {"A": dist.LogNormal(np.log(0.8), 0.5), "b": dist.LogNormal(np.log(0.3), 0.5)}
    start = {"A": 0.8, "b": 0.3}
    first = programs.find_mode(None, start)
    runs = [search_all(programs, None, first, priors, ("A", "b"), start) for _ in range(2)]
    modes, _ = runs[0]
    assert [m[4] for m in modes] == [False, True]
    np.testing.assert_array_equal(modes[1][0], runs[1][0][1][0])
    b = [float(np.exp(m[0][1])) for m in modes]
    z = np.linspace(-6, 6, 120001)
    log_natural = np.log(0.3 * norm.pdf(z, 0, 1) + 0.7 * norm.pdf(z, 1.5, 0.5)) - z
    peaks = z[1:-1][(np.diff(log_natural)[:-1] > 0) & (np.diff(log_natural)[1:] <= 0)]
    assert b[0] == pytest.approx(np.exp(1.5 - 0.0), rel=0.5)  # the z-density's mode
    assert np.log(b[1]) == pytest.approx(peaks[0], abs=1e-4)
    # At the natural maximum the potential is not stationary: its gradient is the
    # log-Jacobian's, -1 in each coordinate.
    np.testing.assert_allclose(np.asarray(programs._g(jnp.asarray(modes[1][0]), 0.0)),
                               [-1.0, -1.0], atol=1e-6)
    weights, hessians, _ = weigh_modes(programs, None, modes)
    # Laplace in b about the bump, against the z-mode's Laplace in z: the ratio of the
    # two Laplace evidences, each from its own density's curvature.
    h_nat = np.asarray(programs._h(jnp.asarray(modes[1][0]), 1.0))
    np.testing.assert_allclose(hessians[1], h_nat)
    log_ev = [-m[1] - 0.5 * np.log(np.linalg.det(h)) for m, h in zip(modes, hessians)]
    assert weights[1] == pytest.approx(1 / (1 + np.exp(log_ev[0] - log_ev[1])))
    assert 0.01 < weights[1] < 0.5


def test_a_natural_maximum_that_is_a_known_mode_s_counterpart_is_not_listed():
    """Where the medians lie in the potential mode's basin, the natural search ends at
    that mode's counterpart (shifted by about a prior sd of a loose parameter): no
    second entry."""
    from calib._inference.modes import search_all

    programs = _AnalyticPrograms()
    priors = {"A": dist.LogNormal(np.log(0.8), 0.5), "b": dist.LogNormal(np.log(4.0), 0.2)}
    start = {"A": 0.8, "b": 4.0}
    modes, _ = search_all(programs, None, programs.find_mode(None, start), priors,
                          ("A", "b"), start)
    assert [m[4] for m in modes] == [False] and programs.natural_searches >= 1


def test_a_natural_search_out_of_its_budget_lists_no_maximum():
    """The natural density's second maximum (found above with the full budget) is not
    listed when its search runs out of steps before converging: a point on the way is
    no maximum."""
    from calib._inference.modes import search_all

    programs = _AnalyticPrograms()
    priors = {"A": dist.LogNormal(np.log(0.8), 0.5), "b": dist.LogNormal(np.log(0.3), 0.5)}
    start = {"A": 0.8, "b": 0.3}
    first = programs.find_mode(None, start)
    full, _ = search_all(programs, None, first, priors, ("A", "b"), start)
    assert any(m[4] for m in full)
    short, _ = search_all(programs, None, first, priors, ("A", "b"), start, max_steps=3)
    assert programs.natural_searches >= 2 and not any(m[4] for m in short)


def test_the_verdict_says_which_mode_is_reported_and_why():
    """Another mode with next to none of the mass: an information entry, first after the
    headline, names the reported mode, its mass and its distance out in the prior, and
    the other's values, log posteriors and weight."""
    from calib._inference.results import _reported_mode_message, _verdict

    modes = [{"values": {"A": 0.2377, "b": 53.29}, "log_posterior": 69.35,
              "log_density_natural": 68.30, "weight": 1.0, "natural_only": False,
              "prior_sd": {"A": -2.4, "b": 8.0}},
             {"values": {"A": 0.7265, "b": 1.277}, "log_posterior": -3.11,
              "log_density_natural": -1.76, "weight": 1e-31, "natural_only": True,
              "prior_sd": {"A": -0.2, "b": 0.5}}]
    words = _reported_mode_message(modes)
    assert words.startswith("of the 2 modes found, the one reported (A = 0.238, b = 53.3; "
                            "log posterior 69.3) holds all but 1e-31 of the approximate "
                            "mass and lies 8.0 prior sd out in b; ")
    assert ("the other (A = 0.727, b = 1.28; log posterior -3.1, -1.8 in the natural "
            "parameters, weight 1e-31) is a maximum of the density in the natural "
            "parameters only") in words
    checks = [{"kind": "misfit", "severity": "problem", "message": "misfit words"},
              {"kind": "reported mode", "severity": "info", "message": words}]
    assert _verdict(checks, False).startswith("Not ok: misfit. of the 2 modes found")
    # With two others, each is "another", not "the other".
    third = dict(modes[1], values={"A": 0.5, "b": 3.0}, natural_only=False, weight=1e-9)
    words = _reported_mode_message([*modes, third])
    assert "the other" not in words and words.count("; another (") == 2
    assert "another (A = 0.5, b = 3; log posterior -3.1, weight 1e-09) is a local maximum" \
        in words


@pytest.mark.heavy
@pytest.mark.slow
def test_p30_slow_lists_both_modes_from_every_seed():
    """examples/dem/profiles/p30_slow, (A, mu_s, b) from the velocity and the wall stress,
    KnownNoise: the potential's mode at b ~ 53 (8 prior sd out) and the natural density's
    maximum at b ~ 1.3 (~1e-31 of the mass), the same list from seeds 0 and 1; the
    verdict says which is reported and why, and names the other."""
    import pathlib

    path = pathlib.Path(__file__).parents[1] / "examples/dem/profiles/p30_slow.csv"
    data = calib.Data.read(str(path))
    lists = []
    for seed in (0, 1):
        fit = calib.fit(data, infer=("A", "mu_s", "b"), method="map", seed=seed,
                        progress=False)
        modes = fit.diagnostics["modes"]
        lists.append([(m["values"], m["log_posterior"], m["natural_only"]) for m in modes])
    assert lists[0] == lists[1]
    assert [m["natural_only"] for m in modes] == [False, True]
    assert modes[0]["values"]["b"] == pytest.approx(53, rel=0.05)
    assert modes[1]["values"]["b"] == pytest.approx(1.28, rel=0.05)
    assert modes[1]["values"]["A"] == pytest.approx(0.726, rel=0.02)
    assert modes[0]["log_posterior"] > modes[1]["log_posterior"]
    assert modes[1]["log_density_natural"] == pytest.approx(-1.758, abs=0.01)
    assert modes[1]["weight"] < 1e-20 and modes[0]["prior_sd"]["b"] > 7
    checks = {c["kind"]: c for c in fit.diagnostics["checks"]}
    words = checks["reported mode"]["message"]
    assert "holds all but 1e-31 of the approximate mass and lies 8.0 prior sd out in b" in words
    assert "b = 1.28" in words and "natural parameters only" in words
    verdict = fit.diagnostics["verdict"]
    assert verdict.split(". ", 1)[1].startswith("of the 2 modes found, the one reported")


def test_a_mode_s_distance_out_in_the_prior_is_in_prior_sd_of_the_log():
    from calib._inference.fit import prior_sd_out

    # The prior's log moments come from 4000 draws (any prior): about 1 % off here.
    prior = dist.LogNormal(0.0, 0.5)
    assert prior_sd_out(prior, np.exp(1.0)) == pytest.approx(2.0, rel=0.03)
    assert prior_sd_out(prior, np.exp(-4.0)) == pytest.approx(-8.0, rel=0.03)
    assert np.isnan(prior_sd_out(prior, 0.0))  # no logarithm: unknown, not 0
