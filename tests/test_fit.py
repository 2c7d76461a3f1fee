"""calib.fit: accuracy on the paper's cases, honest intervals, identifiability, no flow."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import calib

from conftest import CHANNEL_CASE, PAPER_SHEAR_CASES, SHEAR_CASE

TABLE1 = PAPER_SHEAR_CASES[:5]


def synthetic(scene, truth, n=30, noise=0.01, seed=0, wall=None, clean=False):
    """n readings between the walls, Gaussian noise `noise` x peak (none when clean; then
    sigma = 1e-4 x peak); `wall`: relative sd of a measured wall stress."""
    rng = np.random.default_rng(seed)
    y = np.linspace(0.0, float(scene.H), n + 2)[1:-1]
    sol = calib.solve(scene, truth, jnp.asarray(np.append(y, scene.H)), throw=False)
    u = np.asarray(sol.u[:-1])
    peak = max(float(np.abs(u).max()), 1.0e-6)
    sigma = (noise if noise else 1e-4) * peak
    observed = u if clean else u + sigma * rng.standard_normal(n)
    kw = {}
    if wall:
        tau = float(sol.tau[-1])
        kw = dict(wall_stress=tau * (1 + wall * rng.standard_normal()),
                  wall_stress_sigma=wall * abs(tau))
    return calib.Data(scene, y, observed, sigma=sigma, **kw)


def known_of(case):
    return dict(mu_s=case["mu_s"], b=case["b"])


@pytest.fixture(scope="module")
def noisy_fits():
    shear = calib.Shear()
    fits = []
    for k, case in enumerate(TABLE1):
        data = synthetic(shear, case, n=30, noise=0.01, seed=k)
        # The default budget: 4 chains x 1000 draws after 500 warm-up steps.
        fits.append((case, data, calib.fit(data, known=known_of(case), seed=k,
                                           progress=False)))
    return fits


@pytest.mark.slow
@pytest.mark.parametrize("case", TABLE1)
def test_clean_data_recover_A_to_half_a_permille(shear, case, noisy_fits):
    """Noise-free readings (sigma = 1e-4 x peak) at the 30 heights of `noisy_fits`, with
    its default NUTS budget (4 chains): the same design, so these fits reuse the programs
    the fixture compiled. The posterior mean of A is the truth to 5e-4."""
    data = synthetic(shear, case, n=30, noise=0.0, clean=True)
    fit = calib.fit(data, known=known_of(case), progress=False)
    assert fit.method == "nuts" and fit.posterior["posterior"].sizes["chain"] == 4
    assert fit.estimate["A"] == pytest.approx(case["A"], rel=5e-4)


@pytest.mark.slow
def test_noisy_sparse_data_cover_the_truth(noisy_fits):
    """30 points, 1 % noise: the truth inside the 94 % interval and R-hat < 1.01."""
    for case, _, fit in noisy_fits:
        lo, hi = fit.interval("A", 0.94)
        assert lo <= case["A"] <= hi, (case, lo, hi)
        diag = fit.diagnostics
        assert diag["rhat"]["A"] < 1.01 and diag["divergences"] == 0
        assert set(fit.posterior.children) >= {"posterior", "sample_stats", "observed_data",
                                               "posterior_predictive", "log_likelihood"}


@pytest.mark.slow
def test_posterior_width_matches_the_cramer_rao_bound(noisy_fits):
    """The posterior sd of A against 1 / sqrt(Fisher information) from the solver's
    Jacobian at the truth (a prior much wider than the data makes them comparable)."""
    for case, data, fit in noisy_fits:
        y = jnp.asarray(data.y)

        def u(A, case=case):
            return calib.simulate(data.scene, dict(case, A=A), y, model="steady")

        J = np.asarray(jax.jacfwd(u)(case["A"]))
        crb = 1.0 / np.sqrt(np.sum((J / data.sigma) ** 2))
        sd = float(np.std(np.asarray(fit.posterior["posterior"]["A"])))
        assert sd == pytest.approx(crb, rel=0.2)


def test_one_steady_shear_profile_cannot_separate_A_from_mu_s(shear):
    data = synthetic(shear, SHEAR_CASE)
    with pytest.raises(calib.NotIdentifiableError, match="channel"):
        calib.fit(data, infer=("A", "mu_s", "b"), method="map", progress=False)
    with pytest.raises(calib.NotIdentifiableError, match=r"lambda\^0.50 A"):
        calib.fit(data, infer=("A", "mu_s"), known=dict(b=SHEAR_CASE["b"]), method="map",
                  progress=False)


@pytest.mark.slow
@pytest.mark.heavy
@pytest.mark.parametrize("second", ["channel", "wall stress"])
def test_a_second_kind_of_experiment_identifies_all_three(shear, second):
    truth = dict(A=0.83, mu_s=0.3, b=1.35)
    first = synthetic(shear, truth, seed=1)
    if second == "channel":
        other = synthetic(calib.Channel(), truth, seed=2)
    else:
        # A fast shear (inertial number ~1e-2, where b matters) with its wall stress
        # measured to 0.2 %, as a rheometer's torque is.
        other = synthetic(calib.Shear(U=300 * float(shear.U)), truth, seed=2, wall=0.002)
    fit = calib.fit([first, other], infer=("A", "mu_s", "b"), method="map", progress=False)
    post = fit.posterior["posterior"]
    for name in ("A", "mu_s", "b"):
        mean, sd = float(post[name].mean()), float(post[name].std())
        assert abs(mean - truth[name]) < 3 * sd, (name, mean, sd)
        # Identified, not a ridge: the log-normal prior alone has sd ~ 55 % of the median.
        assert sd < 0.25 * truth[name], (name, mean, sd)


# CI runs the same data and NUTS budget in test_a_one_sided_posterior_makes_map_fall_back_to_nuts
# (the MAP's fallback), with these assertions.
@pytest.mark.heavy
@pytest.mark.slow
def test_no_flow_data_put_A_above_the_critical_value(channel):
    """Channel readings that show no flow (A = 0.9 > A_c): the posterior lies above A_c
    instead of failing."""
    data = synthetic(channel, dict(CHANNEL_CASE, A=0.9), noise=0.0)
    data = calib.Data(channel, data.y, data.u, sigma=1e-4)
    fit = calib.fit(data, known=dict(mu_s=CHANNEL_CASE["mu_s"], b=CHANNEL_CASE["b"]),
                    method=calib.NUTS(num_chains=1, num_warmup=100, num_samples=150),
                    progress=False)
    A = np.asarray(fit.posterior["posterior"]["A"]).ravel()
    assert np.mean(A > 0.825) > 0.99
    assert fit.diagnostics["solver_failures"] == 0
    assert "no flow" in fit.diagnostics["verdict"]


def test_bad_requests(shear):
    data = synthetic(shear, SHEAR_CASE)  # 30 heights, as above: no new solve to compile
    with pytest.raises(ValueError, match="give \\['mu_s'\\]"):
        calib.fit(data, known=dict(b=1.35), method="map")
    with pytest.raises(ValueError, match="unknown names"):
        calib.fit(data, infer=("A", "phi"), method="map")
    with pytest.raises(ValueError, match="both inferred and `known`"):
        calib.fit(data, known=dict(A=0.8, mu_s=0.2, b=1.3), method="map")
    with pytest.raises(ValueError, match="steady data carry no information on t0"):
        calib.fit(data, infer=("A", "t0"), known=dict(mu_s=0.2, b=1.3), method="map")
    with pytest.raises(ValueError, match="`method`"):
        calib.fit(data, known=dict(mu_s=0.2, b=1.3), method="vi")
    with pytest.raises(ValueError, match=r"priors\['A'\].*positive support"):
        calib.fit(data, known=dict(mu_s=0.2, b=1.3), priors=dict(A=dist.Normal(0.8, 0.1)),
                  method="map")
    with pytest.raises(ValueError, match=r"priors\['A'\].*scalar"):
        calib.fit(data, known=dict(mu_s=0.2, b=1.3), method="map",
                  priors=dict(A=dist.LogNormal(jnp.zeros(3), 1.0)))
    with pytest.raises(ValueError, match="`data` must be"):
        calib.fit([], known=dict(mu_s=0.2, b=1.3))


@pytest.mark.slow
def test_pinn_as_method_returns_the_pinn_point(shear):
    """method="pinn": the Fit holds the PINN's estimate, one draw, and says it has no
    uncertainty (a tiny budget: the accuracy is tested below and in test_pinn_ngf)."""
    data = synthetic(shear, SHEAR_CASE, n=30, noise=0.0, clean=True)
    only = calib.fit(data, known=known_of(SHEAR_CASE), progress=False,
                     method=calib.PINN(adam_steps=20, lbfgs_steps=0))
    assert only.method == "pinn" and only.pinn is not None
    assert only.estimate["A"] == pytest.approx(only.pinn.estimate["A"])
    assert only.posterior["posterior"].sizes["draw"] == 1
    # The method's caveat is stated once, by the summary, not in the verdict.
    assert "no uncertainty" in only.summary().attrs["method"]
    assert "no uncertainty" not in only.diagnostics["verdict"]
    with pytest.raises(TypeError, match=r"calib.NUTS\(start=calib.PINN"):
        calib.fit(data, known=known_of(SHEAR_CASE), point="pinn")
    with pytest.raises(ValueError, match="`method`"):
        calib.fit(data, known=known_of(SHEAR_CASE), method="laplace")
    with pytest.raises(ValueError, match="`adam_steps`"):
        calib.PINN(adam_steps=-1)


@pytest.mark.heavy
@pytest.mark.slow
def test_pinn_as_the_first_stage_of_nuts(shear):
    """NUTS(start=PINN(...)): NUTS starts at the inverse PINN's A, and the result records
    it."""
    data = synthetic(shear, SHEAR_CASE, n=30, noise=0.0, clean=True)
    pinn = calib.PINN(adam_steps=2000, lbfgs_steps=8000, learning_rate=3e-3)
    staged = calib.fit(data, known=known_of(SHEAR_CASE), progress=False,
                       method=calib.NUTS(num_chains=2, num_warmup=100, num_samples=100,
                                         start=pinn))
    assert set(staged.point_estimates) == {"pinn"}
    assert staged.mode["A"] == pytest.approx(staged.point_estimates["pinn"]["A"])
    assert staged.point_estimates["pinn"]["A"] == pytest.approx(SHEAR_CASE["A"], rel=0.01)
    assert staged.estimate["A"] == pytest.approx(SHEAR_CASE["A"], rel=1e-3)


@pytest.mark.heavy
@pytest.mark.slow
def test_map_reaches_a_sharp_channel_mode_from_far_away(channel):
    """Precise channel data (sigma 1e-4 of peak) make the potential ~1e9 with a well only
    ~1e-5 wide in A; from the prior median (A = 0.8, close to rigid) the MAP must still
    land on the truth, not stall where the first step threw it (it stalled at A = 0.31
    with a backtracking line search)."""
    data = synthetic(channel, CHANNEL_CASE, n=60, noise=0.0, clean=True)
    fit = calib.fit(data, known=known_of(CHANNEL_CASE), method="map", progress=False)
    assert fit.mode["A"] == pytest.approx(CHANNEL_CASE["A"], rel=1e-4)
    assert not fit.notes


@pytest.mark.heavy
def test_thinned_predictive_draws_keep_their_posterior_labels(shear):
    """max_predictive thins the draws that get a predictive solve; each predictive draw is
    labelled by the posterior draw it came from, and its mean profile is that draw's
    forward solve (checked against calib.simulate)."""
    data = synthetic(shear, SHEAR_CASE, n=10, seed=3)
    fit = calib.fit(data, known=known_of(SHEAR_CASE), method=calib.MAP(num_draws=80),
                    max_predictive=20, progress=False)
    draws = fit.posterior["posterior_predictive"]["u_mean_0"].draw.values
    np.testing.assert_array_equal(draws, np.arange(0, 80, 4))
    np.testing.assert_array_equal(fit.posterior["log_likelihood"].draw.values, draws)
    chain, draw = 0, int(draws[3])
    A = float(fit.posterior["posterior"]["A"].sel(chain=chain, draw=draw))
    mean = np.asarray(fit.posterior["posterior_predictive"]["u_mean_0"].sel(chain=chain,
                                                                            draw=draw))
    expected = calib.simulate(shear, dict(SHEAR_CASE, A=A), jnp.asarray(data.y))
    np.testing.assert_allclose(mean, expected, rtol=1e-6, atol=1e-9 * float(shear.U))


@pytest.mark.heavy
@pytest.mark.slow
def test_a_sharp_mode_is_not_flagged_for_an_immaterial_gradient(shear):
    """Clean dense data (sigma 1e-4 of peak): L-BFGS stops with a gradient of ~15 per
    log-unit (the studies' table 1, A = 0.85), which the old check (gradient <= 1e-2)
    flagged; the posterior sd is ~7e-5 in log A, so the Newton step is ~1e-3 sd: not a
    reason to doubt the mode."""
    case = PAPER_SHEAR_CASES[2]
    y = np.linspace(0.0, float(shear.H), 102)[1:-1]
    u = np.asarray(calib.simulate(shear, case, jnp.asarray(y)))
    data = calib.Data(shear, y, u, sigma=1e-4 * float(np.max(u)))
    fit = calib.fit(data, known=known_of(case), method="map", progress=False)
    assert fit.mode["A"] == pytest.approx(case["A"], rel=1e-5)
    assert not [n for n in fit.notes if "MAP search" in n["message"]], fit.notes


def test_importance_weights_say_when_nothing_can_be_weighed_or_trusted():
    """The PSIS record on cases built for each branch: every solve failed (nothing to weigh:
    untrusted, and the note says it could not be checked); a proposal equal to the
    posterior (equal weights: trusted); a proposal far too narrow for its posterior
    (heavy-tailed weights: k > 0.7, low efficiency, untrusted); failed solves among good
    ones (counted, weight ~0)."""
    from calib._inference.fit import _laplace_note
    from calib._inference.importance import weigh

    m = 400
    failed = weigh(np.full(m, np.nan), np.zeros(m))
    assert not failed["trusted"] and failed["failed"] == m
    assert "not finite at any of its draws" in failed["reason"]
    assert "could not be checked" in _laplace_note(failed)

    rng = np.random.default_rng(0)
    x = rng.standard_normal(m)
    exact = weigh(-0.5 * x**2, -0.5 * x**2)
    assert exact["trusted"] and exact["efficiency"] == 1.0

    # Draws of a standard normal weighed against a normal 5 times wider.
    narrow = weigh(-0.5 * (x / 5.0) ** 2, -0.5 * x**2)
    assert not narrow["trusted"] and narrow["pareto_k"] > 0.7 and narrow["efficiency"] < 0.5
    assert "does not describe this posterior" in _laplace_note(narrow)

    # Failed solves among draws of an exact proposal (this raised in ArviZ's psislw: a
    # tail of equal values), and among draws of a slightly wide one.
    some = weigh(np.where(np.arange(m) < 10, -np.inf, -0.5 * x**2), -0.5 * x**2)
    assert some["failed"] == 10 and some["trusted"] and some["efficiency"] == 0.975
    assert np.all(some["weights"][:10] == 0.0)
    wide = weigh(np.where(np.arange(m) < 10, -np.inf, -0.5 * (x / 1.1) ** 2),
                       -0.5 * x**2)
    assert wide["failed"] == 10 and wide["trusted"] and np.all(wide["weights"][:10] < 1e-30)


def test_map_options_are_checked():
    with pytest.raises(ValueError, match="`importance`"):
        calib.MAP(importance="yes")
    with pytest.raises(ValueError, match="`fallback`"):
        calib.MAP(fallback="laplace")
    with pytest.raises(ValueError, match="`fallback`"):
        calib.MAP(fallback=calib.MAP())
    with pytest.raises(ValueError, match="`num_draws`"):
        calib.MAP(num_draws=0)
    assert calib.MAP().fallback_sampler() == calib.NUTS()
    assert calib.MAP(fallback="warn").fallback_sampler() is None
    nuts = calib.NUTS(num_chains=1, num_warmup=10, num_samples=10)
    assert calib.MAP(fallback=nuts).fallback_sampler() is nuts


# CI: every default MAP fit runs the correction (test_checks, test_noise, test_many, ...).
@pytest.mark.heavy
@pytest.mark.slow
def test_importance_corrected_map_agrees_with_laplace_on_a_gaussian_posterior(shear):
    """30 readings with 1 % noise, A alone: the posterior is Gaussian to within the
    importance weights' spread, so the corrected draws (a resample of Student-t proposals
    with the Laplace scale) keep the Laplace mean and sd, the weights are efficient, and
    every stage's solves are counted (400 proposals: the plain check's 400 draws share
    the program)."""
    data = synthetic(shear, SHEAR_CASE, seed=4)
    kw = dict(known=known_of(SHEAR_CASE), progress=False)
    corrected = calib.fit(data, method=calib.MAP(num_draws=400), **kw)
    plain = calib.fit(data, method=calib.MAP(num_draws=400, importance=False), **kw)
    imp = corrected.diagnostics["importance"]
    assert corrected.method == "map" and imp["trusted"] and imp["fallback"] is None
    # k alone may pass 0.7 here (weights all within a few % of each other): the
    # efficiency is what says the proposal fits (a t's tails spend some draws).
    assert imp["proposals"] == 400 and np.isfinite(imp["pareto_k"]) and imp["efficiency"] > 0.5
    assert plain.importance is None and plain.diagnostics["importance"] is None
    a, b = (np.asarray(f.posterior["posterior"]["A"]).ravel() for f in (corrected, plain))
    assert a.size == b.size == 400
    assert np.mean(a) == pytest.approx(np.mean(b), abs=0.1 * np.std(b))
    assert np.std(a) == pytest.approx(np.std(b), rel=0.15)
    # The method's caveat is stated once, in the summary (not in the verdict).
    assert "importance sampling" in corrected.summary().attrs["method"]
    assert corrected.diagnostics["ok"]
    solves = corrected.diagnostics["solves"]
    assert set(solves) >= {"mode", "hessian", "importance", "inference",
                           "posterior_predictive"}
    assert all(isinstance(v, int) and v > 0 for k, v in solves.items()
               if k != "posterior_predictive"), solves
    assert solves["hessian"] == 4 and solves["importance"] == 400  # 4 dim, dim 1
    # The start, and at least one line-search trial and one step per L-BFGS step.
    assert solves["mode"] > 2
    assert solves["inference"] == sum(v for k, v in solves.items()
                                      if k not in ("inference", "posterior_predictive"))
    # Both predictives reuse the solves that weighed their draws.
    assert "posterior_predictive" in solves and solves["posterior_predictive"] == 0
    assert plain.solves["posterior_predictive"] == 0
    assert plain.solves["importance"] == 400 and plain.solves["mode"] == solves["mode"]


@pytest.mark.slow
def test_a_one_sided_posterior_makes_map_fall_back_to_nuts(channel):
    """No-flow channel readings (A = 0.9 > A_c, the NUTS test above): the posterior is
    the prior cut off at A_c, the mode sits on that edge and the Laplace Gaussian there
    is far too narrow. The importance weights flag it (Pareto k > 0.7, low efficiency);
    with fallback=NUTS(...) the fit becomes a NUTS fit (the test above's budgets and
    programs) whose verdict says why, its solves counting the warm-up's leapfrog steps;
    with fallback="warn" the Laplace draws stay, with the note."""
    data = synthetic(channel, dict(CHANNEL_CASE, A=0.9), noise=0.0)
    data = calib.Data(channel, data.y, data.u, sigma=1e-4)
    nuts = calib.NUTS(num_chains=1, num_warmup=100, num_samples=150)
    kw = dict(known=dict(mu_s=CHANNEL_CASE["mu_s"], b=CHANNEL_CASE["b"]), progress=False)
    fell = calib.fit(data, method=calib.MAP(num_draws=400, fallback=nuts), **kw)
    imp = fell.diagnostics["importance"]
    assert not imp["trusted"] and imp["fallback"] == "nuts", imp
    assert fell.method == "nuts"
    assert "MAP fell back to NUTS" in fell.diagnostics["verdict"]
    assert "Pareto k" in fell.diagnostics["verdict"]
    A = np.asarray(fell.posterior["posterior"]["A"]).ravel()
    # The posterior lies above A_c instead of failing (test_no_flow_... above).
    assert A.size == 150 and np.mean(A > 0.825) > 0.99
    assert fell.diagnostics["solver_failures"] == 0
    assert "no flow" in fell.diagnostics["verdict"]
    # What the readings measure leads (the reliability issue: the fallback's fit was
    # flagged only by its divergences, with "raise target_accept"), and the divergences
    # are put at the flow threshold; one chain is said to be one chain.
    verdict = fell.diagnostics["verdict"]
    assert verdict.startswith("Not ok: no flow in any draw, sampler")
    assert "the far end of each interval is the prior's" in verdict
    assert fell.diagnostics["divergences"] > 0
    assert "at the flow/no-flow threshold" in verdict and "raise target_accept" not in verdict
    assert "needs two or more chains" in verdict and "chains disagree" not in verdict
    solves = fell.solves
    n_steps = np.asarray(fell.posterior["sample_stats"]["n_steps"])
    assert solves["nuts"] == int(n_steps.sum()) and solves["nuts_warmup"] >= 100
    assert solves["importance"] == 400
    assert solves["inference"] == (solves["mode"] + solves.get("hessian", 0)
                                   + solves["importance"] + solves["nuts_warmup"]
                                   + solves["nuts"])
    warned = calib.fit(data, method=calib.MAP(num_draws=400, fallback="warn"), **kw)
    assert warned.method == "map" and warned.importance is not None
    assert warned.importance["fallback"] == "warn"
    assert "does not describe this posterior" in warned.diagnostics["verdict"]
    assert not warned.diagnostics["ok"]


@pytest.mark.parametrize("importance", [True, False])
def test_the_predictive_of_weighed_draws_is_their_own_solves(shear, importance):
    """A MAP fit's draws (importance-corrected, or the plain Laplace draws its check
    weighs) keep the solves that weighed them, and its posterior predictive reads those
    instead of solving again: each draw's model mean must be calib.simulate at that
    draw's A (a misaligned resample index, or the proposals' order before the shuffle,
    would pair draws with other draws' solves)."""
    data = synthetic(shear, SHEAR_CASE, n=12, seed=5)
    fit = calib.fit(data, method=calib.MAP(num_draws=60, importance=importance),
                    known=known_of(SHEAR_CASE), max_predictive=40, progress=False)
    assert fit.method == "map" and fit.diagnostics["ok"]
    assert (fit.diagnostics["importance"] is not None) == importance
    assert fit.solves["posterior_predictive"] == 0 and fit.solves["importance"] == 60
    a = np.asarray(fit.posterior["posterior"]["A"])[0]
    mean = np.asarray(fit.posterior["posterior_predictive"]["u_mean_0"])[0]
    assert mean.shape == (30, 12)  # 60 draws thinned by 2 to at most 40
    assert len(np.unique(a[::2])) > 10  # distinct draws, so a mispairing would show
    for i in (0, 7, 29):
        u = np.asarray(calib.simulate(shear, known_of(SHEAR_CASE) | {"A": float(a[2 * i])},
                                      jnp.asarray(data.y)))
        np.testing.assert_allclose(mean[i], u, rtol=1e-9, atol=1e-12)


def test_the_weighing_potential_is_numpyros(shear):
    """`Programs.potentials` computes the potential from the model's trace (to keep the
    solves): it must equal NumPyro's `potential_energy` (the log-Jacobian of every
    constrained site included), and its solves `Programs.predict`'s at the same
    draws."""
    import jax.flatten_util

    from calib._inference.fit import make_job, plan_for

    data = synthetic(shear, SHEAR_CASE, n=8, seed=6)
    # Every kind of latent site, over two experiments: A (log-normal prior), an unknown
    # noise level, a noise model's own (the floor) and an inferred wall slip (on (0, 1):
    # a logistic map).
    data = [calib.Data(shear, data.y, data.u),
            calib.Data(shear, data.y, data.u, sigma=data.sigma, noise=calib.NoiseFloor(),
                       slip=calib.InferSlip())]
    job = make_job(data, ("A",), known_of(SHEAR_CASE), None, plan_for("map", progress=False), 0)
    assert set(job.programs.supports) == {"A", "sigma_0", "noise_floor_1", "slip_1"}
    programs = job.programs
    x0 = np.asarray(jax.flatten_util.ravel_pytree(programs.unconstrain(job.start_values))[0])
    xs = x0 + np.random.default_rng(0).normal(0.0, 0.05, (5, x0.size))
    value, forward = programs.potentials(job.obs, xs)
    energy = programs._flat_potential(job.obs)
    np.testing.assert_allclose(value, [float(energy(jnp.asarray(x))) for x in xs], rtol=1e-12)
    draws = programs.values(xs)
    for (u, _, ok, _), solved in zip(programs.predict(job.obs, draws), forward, strict=True):
        assert np.all(np.asarray(ok))
        np.testing.assert_allclose(np.asarray(solved[0]), np.asarray(u), rtol=1e-12)


def test_the_hessian_by_differences_of_exact_gradients():
    """`_hessian_by_differences` (transient designs' Hessian) on potentials with a known
    Hessian: exact for a quadratic, whatever its scale (a posterior sd of 1e-4 or of 1 in
    the log-parameters: the steps follow it); for a quartic within 1 % of the curvature
    at a point where it changes by 15 % across one sd; the batched call (B, dim) equals
    the single ones; 4 dim gradients each."""
    from calib._inference.programs import _hessian_by_differences

    rng = np.random.default_rng(0)
    m = rng.standard_normal((3, 3))
    for scale in (1e-4, 1.0):
        hess = (m @ m.T + 3 * np.eye(3)) / scale**2
        calls = []

        def gradients(points, hess=hess, calls=calls):
            calls.append(len(points))
            return np.stack([p @ hess for p in points])

        x = rng.standard_normal(3) * scale
        got, solves = _hessian_by_differences(gradients, x)
        np.testing.assert_allclose(got, hess, rtol=1e-7)
        assert solves == 12 and sum(calls) == 12

    # Column i is the derivative of the gradient along x_i (an asymmetric linear map
    # pins the convention; callers symmetrize).
    jac = rng.standard_normal((3, 3)) + 3 * np.eye(3)
    got, _ = _hessian_by_differences(lambda points: np.stack([jac @ p for p in points]),
                                     np.zeros(3))
    np.testing.assert_allclose(got, jac, rtol=1e-7)

    # A quartic: V = sum_i x_i^2 / 2 + c x_0^4 / 4, Hessian diag(1 + 3 c x_0^2, 1, 1);
    # c = 0.05: the curvature changes by 15 % across one sd.
    c = 0.05

    def quartic(points):
        return np.stack([p + np.where(np.arange(p.shape[-1]) == 0, c * p**3, 0.0)
                         for p in points])

    x = np.array([0.3, -0.2, 0.1])
    got, _ = _hessian_by_differences(quartic, x)
    np.testing.assert_allclose(got, np.diag([1 + 3 * c * 0.09, 1.0, 1.0]), rtol=1e-2,
                               atol=1e-8)
    batch = np.stack([x, 2 * x])
    both, _ = _hessian_by_differences(quartic, batch)
    np.testing.assert_allclose(both[0], got, rtol=1e-12)
    np.testing.assert_allclose(both[1], _hessian_by_differences(quartic, 2 * x)[0],
                               rtol=1e-12)


def test_the_mode_search_program_with_no_steps_is_a_value_and_gradient(shear):
    """`Programs._map` with max_iter = 0 (how a transient design's Hessian takes its
    gradients) returns its start unmoved, 0 steps, 1 potential evaluation, and NumPyro's
    potential and its gradient there."""
    import jax
    import jax.numpy as jnp

    from calib._inference.fit import make_job, plan_for

    y = np.linspace(0.0, float(shear.H), 12)[1:-1]
    u = np.asarray(calib.simulate(shear, dict(A=0.83, mu_s=0.205, b=1.35), jnp.asarray(y)))
    data = calib.Data(shear, y, u, sigma=0.01 * float(u.max()))
    job = make_job(data, ("A",), {"mu_s": 0.205, "b": 1.35}, None, plan_for("map"), 0)
    programs = job.programs
    x0 = jnp.array([np.log(0.9)])
    x, steps, value, g, evaluations = programs._run("map", programs._map, job.obs, x0,
                                                    jnp.asarray(0), jnp.asarray(0.0))
    expected_value, expected_g = jax.value_and_grad(programs._flat_potential(job.obs))(x0)
    np.testing.assert_array_equal(np.asarray(x), np.asarray(x0))
    assert int(steps) == 0 and int(evaluations) == 1
    np.testing.assert_allclose(float(value), float(expected_value), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g), np.asarray(expected_g), rtol=1e-9)
    # The same program with the log-Jacobian's weight 1: minus the log density in the
    # natural parameters, U + log A (A's map is exp), gradient U' + 1.
    _, _, natural, g_natural, _ = programs._run("map", programs._map, job.obs, x0,
                                                jnp.asarray(0), jnp.asarray(1.0))
    np.testing.assert_allclose(float(natural), float(expected_value) + np.log(0.9),
                               rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g_natural), np.asarray(expected_g) + 1.0,
                               rtol=1e-9)


def _hessian_against_forward_over_forward(data, infer, known):
    """`Programs.hessian` at the mode of `data` (central differences of the mode search's
    exact gradients) and forward over forward mode there, with the programs it ran."""
    from calib._inference.fit import make_job, plan_for

    job = make_job(data, infer, known, None, plan_for("map"), 0)
    programs = job.programs
    x, *_ = programs.find_mode(job.obs, job.start_values)
    calls, run = [], programs._run

    def counting(name, *args, **kw):
        calls.append(name)
        return run(name, *args, **kw)

    programs._run = counting
    try:
        got, solves = programs.hessian(job.obs, x)
    finally:
        programs._run = run
    exact = np.asarray(jax.jit(jax.jacfwd(jax.jacfwd(programs._flat_potential(job.obs))))(x))
    return programs, got, exact, solves, calls


def test_points_in_fixed_batches_give_each_point_its_own_output():
    """`_in_chunks`: 150 points along axis 0 and, batched, along axis 1 run as batches of
    exactly POTENTIAL_CHUNK (the last padded), each output the point's own, the padding
    dropped; no points is an error."""
    from calib._inference.programs import POTENTIAL_CHUNK, _in_chunks

    sizes = []

    def run(chunk, axis):
        sizes.append(chunk.shape[axis])
        return {"sum": np.sum(chunk, axis=-1), "first": (chunk[..., 0],)}

    xs = np.arange(150 * 3, dtype=float).reshape(150, 3)
    out = _in_chunks(lambda c: run(c, 0), xs, 0)
    np.testing.assert_array_equal(out["sum"], xs.sum(axis=1))
    np.testing.assert_array_equal(out["first"][0], xs[:, 0])
    assert sizes == [POTENTIAL_CHUNK] * 3
    batch = np.stack([xs, -xs])
    out = _in_chunks(lambda c: run(c, 1), batch, 1)
    np.testing.assert_array_equal(out["sum"], batch.sum(axis=-1))
    with pytest.raises(ValueError, match="no points"):
        _in_chunks(lambda c: run(c, 0), np.zeros((0, 3)), 0)


def test_a_samplers_predictive_by_the_potentials_program_equals_predict(shear):
    """`Programs.predict_draws` (a sampler's draws through the `potentials` program, in
    batches of 64 with the last padded) equals `predict` on the same draws: 70 draws of
    A and an unknown noise level, to 1e-10 of the peak velocity; draws lacking the noise
    level go through `predict` itself."""
    from calib._inference.fit import make_job, plan_for

    data = synthetic(shear, SHEAR_CASE, seed=5)
    data = calib.Data(shear, data.y, data.u)  # the noise level unknown: a latent site
    job = make_job(data, ("A",), known_of(SHEAR_CASE), None, plan_for("nuts"), 0)
    programs = job.programs
    rng = np.random.default_rng(0)
    draws = {name: np.exp(rng.normal(np.log(v), 0.05, 70))
             for name, v in (("A", SHEAR_CASE["A"]),
                             (next(n for n in programs.supports if n != "A"), 1e-6))}
    got = programs.predict_draws(job.obs, draws)
    want = programs.predict(job.obs, draws)
    u_got, u_want = np.asarray(got[0][0]), np.asarray(want[0][0])
    assert u_got.shape == u_want.shape and u_got.shape[0] == 70
    np.testing.assert_allclose(u_got, u_want, rtol=0, atol=1e-10 * np.abs(u_want).max())
    np.testing.assert_array_equal(np.asarray(got[0][3]), np.asarray(want[0][3]))
    # Draws that lack a latent site (here the noise level) cannot be put through the
    # potential, which needs every site: they go through `predict`, as before.
    only_A = {"A": draws["A"]}
    calls = []
    potentials = programs.potentials
    object.__setattr__(programs, "potentials",
                       lambda *a: calls.append(1) or potentials(*a))
    try:
        got = programs.predict_draws(job.obs, only_A)
    finally:
        object.__setattr__(programs, "potentials", potentials)
    assert calls == []
    np.testing.assert_array_equal(np.asarray(got[0][0]), u_want)


def test_a_steady_fits_hessian_by_differences_matches_forward_over_forward(shear):
    """A steady design's Hessian (no program of its own: 8 value-and-gradient calls of
    the compiled mode search) against forward-over-forward mode at the mode of 20
    readings with 1 % noise, A and mu_s: within 1e-3."""
    data = synthetic(shear, SHEAR_CASE, seed=3)
    programs, got, exact, solves, calls = _hessian_against_forward_over_forward(
        data, ("A", "mu_s"), {"b": SHEAR_CASE["b"]})
    assert not programs.forward_mode
    assert solves == 8 and calls == ["map"] * 8
    np.testing.assert_allclose(got, exact, rtol=1e-3, atol=1e-3 * np.abs(exact).max())


@pytest.mark.heavy
def test_a_transient_fits_hessian_by_differences_matches_forward_over_forward(shear):
    """A transient design's Hessian (central differences of the mode search's exact
    forward-mode gradients, `Programs.hessian`) against forward-over-forward mode at the
    mode of 9 start-up readings with 1 % noise, A and mu_s: within 1e-3 (measured for A
    alone: 8e-5), from 8 solves."""
    start_up = np.array([0.002, 0.01, 0.05, 0.2])
    y = np.linspace(0, float(shear.H), 11)[1:-1]
    t = start_up[np.arange(y.size) % start_up.size]
    grid = np.asarray(calib.simulate(shear, dict(A=0.83, mu_s=0.205, b=1.35), jnp.asarray(y),
                                     jnp.asarray(start_up), model="quasistatic"))
    u = grid[np.arange(y.size) % start_up.size, np.arange(y.size)]
    sigma = 0.01 * float(np.abs(u).max())
    noisy = u + sigma * np.random.default_rng(0).standard_normal(u.shape)
    data = calib.Data(shear, y, noisy, t=t, sigma=sigma)
    programs, got, exact, solves, calls = _hessian_against_forward_over_forward(
        data, ("A", "mu_s"), {"b": 1.35})
    assert programs.forward_mode
    assert solves == 8 and calls == ["map"] * 8  # value-and-gradient calls, nothing compiled
    np.testing.assert_allclose(got, exact, rtol=1e-3, atol=1e-3 * np.abs(exact).max())


def test_the_interval_of_a_known_parameter_says_so(noisy_fits):
    """issue #29: `fit.interval` of a parameter given in `known` names it, not ArviZ."""
    _, _, fit = noisy_fits[0]
    with pytest.raises(ValueError, match=r"'mu_s' was not inferred \(mu_s was given in "
                                         r"`known`: 0.205\); the posterior holds \['A'\]"):
        fit.interval("mu_s")


def test_a_collapsed_pinn_estimate_is_named_with_its_corner():
    """The inverse PINN on DEM profiles with (A, mu_s, b) inferred ran to A 0.0014, b 75.5
    (p10_slow; the MAP: A 0.487, mu_s 0.282, b 2.5): that is no estimate, and the reason
    names the values and the local-rheology corner; the MAP's values are an estimate."""
    from calib._inference.bounds import collapsed
    from calib._inference.priors import default_priors

    priors = {p: default_priors()[p] for p in ("A", "mu_s", "b")}
    why = collapsed({"A": 0.0014, "mu_s": 0.149, "b": 75.5}, priors)
    assert why.startswith("the inverse PINN collapsed to A = 0.0014 (below the prior's 0.1% ")
    assert "b = 75.5 (above the prior's 99.9% quantile 4.69)" in why
    assert "local-rheology corner" in why
    assert "mu_s" not in why  # 0.149 is inside its prior's 99.8 % range
    assert collapsed({"A": 0.487, "mu_s": 0.282, "b": 2.5}, priors) is None
    # Far out on b alone is a collapse too, without the corner's name.
    alone = collapsed({"A": 0.8, "b": 20.0}, priors)
    assert "b = 20 (above" in alone and "corner" not in alone
