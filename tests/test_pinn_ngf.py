"""The NGF PINN against the spectral solver (calib.simulate) and its failure reports.

Budgets are small (seconds each); benchmarks/pinn.py runs the paper's cases at full
budget. MODEL.md gives the cases (the paper's forward shear cases and its Table 1).
"""

import jax.numpy as jnp
import numpy as np
import pytest

import calib
import pinn
from calib._pinn.ngf import (
    Paper,
    PinnBranchError,
    PinnCollapseError,
    Reduced,
    pinn_estimate,
    pinn_forward,
)

from conftest import PAPER_SHEAR_CASES

FORWARD = {0.97: dict(A=0.97, mu_s=0.145, b=1.20), 1.05: dict(A=1.05, mu_s=0.106, b=1.25)}


@pytest.mark.parametrize("A", [0.97, pytest.param(1.05, marks=pytest.mark.heavy)])
def test_reduced_forward_shear_matches_spectral(A):
    scene, params = calib.Shear(), FORWARD[A]
    sol = pinn_forward(scene, params, adam_steps=1000, lbfgs_steps=2000, seed=0)
    y = np.linspace(0.0, float(scene.H), 201)
    ref = np.asarray(calib.simulate(scene, params, jnp.asarray(y)))
    error = np.max(np.abs(sol.u(y) - ref)) / float(scene.U)
    assert error <= 1e-2, f"max velocity error {error:.2%} of U"
    assert np.all(sol.g(y) > 0)
    assert sol.iterations == 3000 and sol.history.size == 3000 and sol.wall_time > 0
    # The quasi-static shear stress is uniform and equals the spectral solver's.
    tau_ref = float(calib.solve(scene, params, jnp.asarray(y)).tau[0])
    assert sol.tau(y)[0] == pytest.approx(tau_ref, rel=1e-2)


def _shear_data(params, n=30):
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), n + 2)[1:-1]
    return calib.Data(scene, y, np.asarray(calib.simulate(scene, params, jnp.asarray(y))))


@pytest.mark.heavy
def test_reduced_inverse_recovers_A_on_a_paper_case():
    truth = PAPER_SHEAR_CASES[0]  # A = 0.83, mu_s = 0.205, b = 1.35
    est = pinn_estimate([_shear_data(truth)], ("A",), dict(mu_s=truth["mu_s"], b=truth["b"]),
                        adam_steps=2000, lbfgs_steps=8000, learning_rate=3e-3, seed=0)
    assert abs(est.estimate["A"] / truth["A"] - 1) <= 5e-3, est.estimate
    assert est.formulation == "reduced" and est.iterations == est.history.size
    assert est.gradient_ratios["A"] > 1e-5
    assert est.converged, est.message


def test_noisy_data_weigh_less_than_clean_data():
    """Reduced(w_data=None): the data weight follows the noise, 1e-4 / (sigma / U)^2 in
    [1, 100]: 100 for clean data, 1 at 1 % noise (with 100 the network fits the noise:
    A 1.4-1.9 % off on the paper's cases 0.83-0.85 at 1 %, 0.2-0.5 % with 1; the
    accuracy itself is the studies' to measure, one training run is not a sample)."""
    from calib._pinn.ngf import _data_weight, _problem, _scene_scales

    truth = PAPER_SHEAR_CASES[1]
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 32)[1:-1]
    u = np.asarray(calib.simulate(scene, truth, jnp.asarray(y)))
    scales = _scene_scales(scene, calib.Material(**truth, t0=1e-3), None, u_data=u)
    problem = _problem(Reduced(), scene, scales)
    U = float(scene.U)
    weight = lambda f, **kw: _data_weight(f, problem, calib.Data(scene, y, u, **kw))  # noqa
    assert weight(Reduced()) == 100.0  # no sigma: clean
    assert weight(Reduced(), sigma=1e-4 * U) == 100.0
    assert weight(Reduced(), sigma=3e-3 * U) == pytest.approx(100 / 9)
    assert weight(Reduced(), sigma=1e-2 * U) == pytest.approx(1.0)
    assert weight(Reduced(), sigma=5e-2 * U) == 1.0
    assert weight(Reduced(w_data=7.0), sigma=1e-2 * U) == 7.0


@pytest.mark.heavy
@pytest.mark.slow
@pytest.mark.parametrize("truth", [PAPER_SHEAR_CASES[4]], ids=lambda c: f"A={c['A']}")
def test_reduced_inverse_paper_case_at_the_default_budget(truth):
    """One of the paper's five cases (A = 1.05, mu_s = 0.106: the farthest from the case
    above) in CI; all five are benchmarks/pinn.py's accuracy table (errors 0.003-0.050 %)."""
    # The default budget (2000 Adam at 3e-3, then 10 000 L-BFGS) and data weight (100).
    est = pinn_estimate([_shear_data(truth)], ("A",), dict(mu_s=truth["mu_s"], b=truth["b"]))
    assert abs(est.estimate["A"] / truth["A"] - 1) <= 5e-3, est.estimate
    assert est.converged, est.message


CHANNEL = dict(A=0.48, mu_s=0.382, b=0.938)


@pytest.mark.heavy
def test_channel_forward_from_a_spectral_guess_matches_spectral():
    # Seeded from the spectral state at A = 0.3 (not the truth, 0.48): the PINN itself
    # finds the A = 0.48 flow, whose peak speed is 0.0873 m/s (MODEL.md).
    scene = calib.Channel()
    guess = calib.solve(scene, {**CHANNEL, "A": 0.3}, jnp.linspace(0.0, scene.H, 64))
    sol = pinn_forward(scene, CHANNEL, adam_steps=2000, lbfgs_steps=10000, warm_start=guess)
    y = np.linspace(0.0, float(scene.H), 201)
    ref = np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(y)))
    error = np.max(np.abs(sol.u(y) - ref)) / np.max(np.abs(ref))
    assert error <= 1e-2, f"max velocity error {error:.2%} of the peak"


@pytest.mark.heavy
def test_channel_false_branch_is_reported():
    # From the local rheology the channel PINN stalls on a slow state (~2 % of the true
    # flow rate) with a modest residual; the flow-rate check against calib.solve says so.
    with pytest.raises(PinnBranchError, match="false branch"):
        pinn_forward(calib.Channel(), CHANNEL, adam_steps=2000, lbfgs_steps=4000,
                     warm_start="local")


@pytest.mark.heavy
def test_channel_inverse_recovers_A_within_one_percent():
    # The paper reports 0.476 for 0.48. Default warm start: the spectral state at the
    # starting guess (A = 1.0 is rigid, so A starts where the seed flows, 0.8).
    scene = calib.Channel()
    y = np.linspace(0.0, float(scene.H), 32)[1:-1]
    data = calib.Data(scene, y, np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(y))))
    est = pinn_estimate([data], ("A",), dict(mu_s=CHANNEL["mu_s"], b=CHANNEL["b"]))
    assert abs(est.estimate["A"] / CHANNEL["A"] - 1) <= 1e-2, est.estimate


def test_channel_from_a_flat_start_collapse_is_reported():
    # The stress-driven channel has no wall speed to hold the flow up: from a flat g the
    # PINN falls onto the rigid solution g = 0, which must be raised, not returned.
    with pytest.raises(PinnCollapseError, match="warm_start"):
        pinn_forward(calib.Channel(), dict(A=0.48, mu_s=0.382, b=0.938), adam_steps=1000,
                     lbfgs_steps=2000)


def test_no_flow_data_is_a_collapse():
    scene = calib.Channel()
    y = np.linspace(0.0, float(scene.H), 12)[1:-1]
    data = calib.Data(scene, y, np.zeros_like(y))
    with pytest.raises(PinnCollapseError, match="no flow"):
        pinn_estimate([data], ("A",), dict(mu_s=0.382, b=0.938), adam_steps=250,
                      lbfgs_steps=250)


@pytest.mark.heavy
def test_bad_scaling_warns_negligible_A_gradient():
    # g measured in sqrt(Pw / (rho_s d^2)) with an absolute fluidity residual: the
    # residual that carries A is ~1e-8 of the loss (the new-user experiment).
    truth = PAPER_SHEAR_CASES[0]
    bad = Reduced(positivity="softplus", g_scale=float(calib.Shear().g_scale()))
    with pytest.warns(pinn.NegligibleGradientWarning, match="A"):
        est = pinn_estimate([_shear_data(truth)], ("A",),
                            dict(mu_s=truth["mu_s"], b=truth["b"]), formulation=bad,
                            adam_steps=10, lbfgs_steps=0)
    assert est.gradient_ratios["A"] < 1e-5


def test_paper_formulation_runs_and_its_loss_decreases():
    small = Paper(width=16, depth=2, n_collocation=64)
    sol = pinn_forward(calib.Shear(), FORWARD[0.97], formulation=small, adam_steps=250,
                       lbfgs_steps=0, learning_rate=1e-3)
    h = sol.history
    assert sol.formulation == "paper" and np.all(np.isfinite(h))
    assert np.mean(h[-25:]) < 0.5 * np.mean(h[:25])
    assert sol.u(np.linspace(0, float(calib.Shear().H), 5)).shape == (5,)


def test_a_paper_estimate_goes_on_from_its_own_solution():
    """warm_start = a paper-formulation PinnSolution trains on from its network and its
    scalars (no fresh network, no fit to a guess): with no steps, and another seed, it
    returns the same fields and A bit for bit (a fresh network of that seed differs);
    and it names the mismatch when the formulation's network is another size, or the
    window another."""
    truth = PAPER_SHEAR_CASES[0]
    data, known = _shear_data(truth, n=8), dict(mu_s=truth["mu_s"], b=truth["b"])
    small = Paper(width=8, depth=2, n_collocation=32)
    y = np.linspace(0.0, float(data.scene.H), 7)

    def estimate(**options):
        return pinn_estimate([data], ("A",), known, formulation=small, adam_steps=0,
                             lbfgs_steps=0, **options)

    first = estimate(init=dict(A=0.7), seed=0)
    again = estimate(warm_start=first.solutions[0], seed=1)
    assert again.estimate == first.estimate
    np.testing.assert_array_equal(again.solutions[0].u(y), first.solutions[0].u(y))
    fresh = estimate(seed=1)
    assert fresh.estimate["A"] == 1.0 and np.max(np.abs(
        fresh.solutions[0].u(y) - first.solutions[0].u(y))) > 1e-3 * float(np.max(data.u))
    # `init` still says where the scalars start.
    assert estimate(warm_start=first.solutions[0], init=dict(A=0.9)).estimate["A"] == \
        pytest.approx(0.9, rel=1e-12)
    with pytest.raises(ValueError, match="same width and depth"):
        pinn_estimate([data], ("A",), known, formulation=Paper(width=16, depth=2),
                      adam_steps=0, lbfgs_steps=1, warm_start=first.solutions[0])
    with pytest.raises(ValueError, match="`hard_bc` must be its own: hard_bc=False"):
        pinn_estimate([data], ("A",), known, formulation=Paper(width=8, depth=2,
                                                                hard_bc=True),
                      adam_steps=0, lbfgs_steps=1, warm_start=first.solutions[0])
    with pytest.raises(ValueError, match="same scene and window"):
        pinn_forward(data.scene, truth, formulation=small, t=0.01, adam_steps=0,
                     lbfgs_steps=1, warm_start=first.solutions[0], check_branch=False)
    taller = calib.Shear(H=1.5 * float(data.scene.H))
    with pytest.raises(ValueError, match="other scene values"):
        pinn_forward(taller, truth, formulation=small, adam_steps=0, lbfgs_steps=1,
                     warm_start=first.solutions[0], check_branch=False)
    with pytest.raises(ValueError, match="give a list, one per dataset"):
        pinn_estimate([data, data], ("A",), known, formulation=small, adam_steps=0,
                      lbfgs_steps=1, warm_start=first.solutions[0])
    other = estimate(init=dict(A=0.9), seed=0)
    with pytest.raises(ValueError, match="disagree on A"):
        pinn_estimate([data, data], ("A",), known, formulation=small, adam_steps=0,
                      lbfgs_steps=1, warm_start=[first.solutions[0], other.solutions[0]])


def test_going_on_keeps_the_carried_a_and_the_networks_own_scales(monkeypatch):
    """With a paper PinnSolution in a `warm_start` list, A starts at its value even where
    another dataset (a steady channel, which can stop) would have it lowered to where
    the spectral seed flows; and the loss keeps the scales the network was trained
    under, though another known mu_s would give others. Stopped before training."""
    from calib._pinn import ngf

    truth = PAPER_SHEAR_CASES[0]
    data, known = _shear_data(truth, n=8), dict(mu_s=truth["mu_s"], b=truth["b"])
    small = Paper(width=8, depth=2, n_collocation=32)
    scene = calib.Channel()
    channel = calib.Data(scene, np.linspace(0.1, 0.9, 5) * float(scene.H), np.ones(5) * 1e-2)
    trained = pinn_estimate([data], ("A",), known, formulation=small, adam_steps=0,
                            lbfgs_steps=0, init=dict(A=0.7)).solutions[0]
    seen = {}

    class Stop(Exception):
        pass

    def train(where, problems, formulation, g_inits, data, known, infer, init, *rest,
              **options):
        seen.update(A=init["A"], scales=problems[0].scales)
        raise Stop

    monkeypatch.setattr(ngf, "_spectral_seed", lambda scene, material: ("flows", 0.1))
    monkeypatch.setattr(ngf, "_train", train)
    with pytest.raises(Stop):
        pinn_estimate([data, channel], ("A",), dict(known, mu_s=1.5 * known["mu_s"]),
                      formulation=small, warm_start=[trained, "auto"])
    assert seen["A"] == trained.params["A"]
    assert seen["scales"] is trained.problem.scales
    fresh = ngf._scene_scales(data.scene, ngf.as_material(dict(
        known, mu_s=1.5 * known["mu_s"], A=0.7, t0=ngf.DEFAULT_T0)), None, u_data=data.u)
    assert fresh != trained.problem.scales  # what the loss would have had


@pytest.mark.heavy
def test_paper_fields_are_periodic_in_the_dummy_direction():
    """Paper(periodic_x=True) (default): x enters through (cos, sin)(2 pi x / H), so no
    field can grow along x (a pressure gradient along x would balance a non-uniform
    shear stress: a spurious 2D state); without it the fields differ at x = 0 and H."""
    scene = calib.Shear()
    H = float(scene.H)
    yt = np.linspace(0.0, H, 7)
    for periodic in (True, False):
        small = Paper(width=16, depth=2, n_collocation=32, periodic_x=periodic)
        sol = pinn_forward(scene, FORWARD[0.97], formulation=small, adam_steps=20,
                           lbfgs_steps=0)
        field = sol.model.parts[0][0]
        at = lambda x: np.stack([np.asarray(field(np.array([x, y]))) for y in yt])  # noqa
        gap = np.max(np.abs(at(0.0) - at(H)) / np.maximum(np.abs(at(H / 2)), 1e-300))
        assert (gap < 1e-12) if periodic else (gap > 1e-3)


def _paper_problem(scene, T, **options):
    """A small paper-formulation problem and its untrained fields (no training)."""
    import jax

    from calib._forward.params import as_material
    from calib._pinn.problems import PaperProblem, scene_scales

    material = as_material(FORWARD[0.97])
    problem = PaperProblem(scene, scene_scales(scene, material, T),
                           Paper(width=8, depth=2, n_collocation=64, **options))
    return problem, problem.init(jax.random.key(3)), material


def test_paper_hard_ic_starts_from_rest_with_the_initial_fluidity():
    """Paper(hard_ic=True): u, v and the stresses share a factor phi(t) with phi(0) = 0,
    so the start from rest holds exactly while g = P gamma_dot / tau_eq (a ratio in which
    phi cancels) stays finite at t -> 0, and the initial condition is the one the paper's
    system lacks, log(g / g_init). As published (hard_ic=False) rest is a soft condition
    on u, v only, and g(y, 0) is whatever the network's 0 / 0 makes it."""
    import jax

    scene, T = calib.Shear(), 0.1
    H = float(scene.H)
    x0 = jnp.stack([jnp.linspace(0, H, 7), jnp.linspace(0, H, 7), jnp.zeros(7)], 1)
    problem, (field,), _ = _paper_problem(scene, T, hard_ic=True)
    f0 = jax.vmap(field)(x0)
    assert np.all(np.asarray(f0[:, [0, 1, 3, 4, 5]]) == 0.0)
    g_init = 1e-2 * float(scene.g_scale())
    ic = np.asarray(problem.initial((field,), g_init, x0))
    assert ic.shape == (7, 1) and np.all(np.isfinite(ic))
    g = np.exp(ic[:, 0]) * g_init
    assert np.all(g > 0)
    soft, (field_soft,), _ = _paper_problem(scene, T, hard_ic=False)
    assert soft.initial((field_soft,), g_init, x0).shape == (7, 2)  # u / U and v / U


def test_paper_hard_bc_meets_the_walls_for_any_network():
    """Paper(hard_bc=True): no slip (u = 0 below, the ramped wall speed above, v = 0 on
    both) and P(H) = Pw hold for any weights, at any x and t; the wall terms vanish."""
    import jax

    scene, T = calib.Shear(), 0.1
    H = float(scene.H)
    rng = np.random.default_rng(0)
    n = 9
    xs, ts = rng.uniform(0, H, n), rng.uniform(0, T, n)
    for hard_ic in (False, True):
        problem, part, _ = _paper_problem(scene, T, hard_ic=hard_ic, hard_bc=True)
        for y_wall in (0.0, H):
            x = jnp.asarray(np.stack([xs, np.full(n, y_wall), ts], 1))
            f = np.asarray(jax.vmap(part[0])(x))
            wall_u = np.asarray(scene.wall_velocity(ts, True)) if y_wall else 0.0
            np.testing.assert_allclose(f[:, 0], wall_u, atol=1e-18)
            np.testing.assert_allclose(f[:, 1], 0.0, atol=1e-18)
            if y_wall:
                np.testing.assert_allclose(f[:, 2], float(scene.Pw), rtol=1e-13)
            assert np.max(np.abs(np.asarray(problem.walls(part, x)))) < 1e-12


def test_paper_log_time_map_and_causal_weights():
    """Paper(time_map="log") samples times uniformly in log(1 + t / t0): the share below
    t0 is log 2 / log(1 + T / t0) (linear: t / T). Causal weighting scales slice i's
    residual by sqrt(w_i), w_i = exp(-eps sum_{k<i} L_k): w_0 = 1, non-increasing, and
    the returned residual is the plain one times sqrt(w) of each point's slice."""
    import jax

    scene, T = calib.Shear(), 0.1
    t0 = 1e-3
    for time_map, share in (("linear", t0 / T), ("log", np.log(2) / np.log1p(T / t0))):
        problem, _, _ = _paper_problem(scene, T, time_map=time_map)
        t = np.asarray(problem.sample(jax.random.key(0))["pde"][:, 2])
        assert abs(np.mean(t < t0) - share) <= 1.0 / len(t) + 1e-12
        assert t.min() >= 0 and t.max() <= T
    problem, part, material = _paper_problem(scene, T, time_map="log", causal=10.0,
                                             causal_bins=8)
    x = problem.sample(jax.random.key(1))["pde"]
    w, L = (np.asarray(a) for a in problem.causal_weights(part, material, x))
    assert w[0] == 1.0 and np.all(np.diff(w) <= 0) and w[-1] < 1.0
    np.testing.assert_allclose(w, np.exp(-10.0 * (np.cumsum(L) - L)), rtol=1e-12)
    plain = _without_causal(problem)
    r = np.asarray(problem.residual(part, material, x))
    r0 = np.asarray(plain.residual(part, material, x))
    bins = np.clip(np.floor(np.asarray(problem.time_map.tau(x[:, 2])) * 8), 0, 7).astype(int)
    np.testing.assert_allclose(r, r0 * np.sqrt(w[bins])[:, None], rtol=1e-12)


def test_paper_ramp_fraction_puts_points_in_the_wall_ramp():
    """Paper(ramp_fraction=f): a share f of the collocation points at t <= 2 t_r (the
    shear's 1 ms wall ramp), half of those in the top quarter by the moving wall; the
    rest stratified as before; out-of-range fractions are refused by name."""
    import jax

    scene, T, f = calib.Shear(), 0.1, 0.25
    problem, _, _ = _paper_problem(scene, T, ramp_fraction=f)
    plain, _, _ = _paper_problem(scene, T)
    t_r = problem.start_time
    x = np.asarray(problem.sample(jax.random.key(0))["pde"])
    x0 = np.asarray(plain.sample(jax.random.key(0))["pde"])
    m = round(f * 64)  # the helper's 64 points
    assert np.all(x[:m, 2] <= 2 * t_r) and x[:m, 2].min() >= 0
    assert np.mean(x[:m, 1] >= 0.75 * float(scene.H)) >= 0.5
    ramp_share = np.mean(x[:, 2] <= 2 * t_r)
    assert ramp_share >= f + 0.5 * np.mean(x0[:, 2] <= 2 * t_r)
    np.testing.assert_array_equal(x[m:], x0[m:])
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="ramp_fraction"):
            Paper(ramp_fraction=bad)


def test_paper_seed_fluidity_weight_scales_only_the_fluidity_part():
    """Paper(seed_fluidity_weight=w): the warm start's misfit is the six outputs in their
    scales, then w log(g / g_target); doubling w doubles that part alone, w = 0 drops it;
    a negative weight, or L-BFGS steps that are not a whole number >= 0, are refused."""
    import jax

    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 9)
    u, g, tau = 0.5 * y / float(scene.H), 1.0 + y / float(scene.H), np.full_like(y, 50.0)
    parts = {}
    for w in (0.3, 0.6, 0.0):
        problem, part, _ = _paper_problem(scene, None, seed_fluidity_weight=w)
        target = problem.seed_target(y, None, u, g, tau, jax.random.key(1))
        parts[w] = np.asarray(problem.seed_residual(part, target))
    n = 6 * len(y)
    np.testing.assert_array_equal(parts[0.3][:n], parts[0.6][:n])
    assert np.abs(parts[0.3][n:]).max() > 1e-3  # the untrained g is off the target's
    np.testing.assert_allclose(parts[0.6][n:], 2 * parts[0.3][n:], rtol=1e-12)
    np.testing.assert_array_equal(parts[0.0][n:], 0.0)
    with pytest.raises(ValueError, match="seed_fluidity_weight"):
        Paper(seed_fluidity_weight=-0.1)
    for bad in (-1, 2.5):
        with pytest.raises(ValueError, match="seed_lbfgs"):
            Paper(seed_lbfgs=bad)


def test_paper_seed_lbfgs_sets_the_warm_starts_polish(monkeypatch):
    """Paper(seed_lbfgs=n): the fit to a warm start's guess runs 2000 Adam steps, then n
    L-BFGS steps (500 by default), whatever `steps` the reduced formulation's fit takes."""
    import jax

    from calib._pinn import ngf

    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 9)
    u, g, tau = 0.5 * y / float(scene.H), 1.0 + y / float(scene.H), np.full_like(y, 50.0)
    budgets = []

    def train(model, loss, sample, **options):
        budgets.append((options["adam_steps"], options["lbfgs_steps"]))
        return model, None

    monkeypatch.setattr(ngf.pinn, "train", train)
    for n in (None, 0, 37):
        problem, _, _ = _paper_problem(scene, None, **({} if n is None else
                                                       dict(seed_lbfgs=n)))
        target = problem.seed_target(y, None, u, g, tau, jax.random.key(1))
        ngf._pretrain("model", [problem], [target], jax.random.key(0), 123, None)
    assert budgets == [(2000, 500), (2000, 0), (2000, 37)]


def test_paper_time_features_widen_the_input():
    """Paper(time_features=n) appends sin / cos (k pi tau), k = 1..n, of the mapped time
    to the network's inputs of a transient (a steady problem has no time to expand)."""
    import jax

    scene, T = calib.Shear(), 0.1
    problem, (field,), _ = _paper_problem(scene, T, time_features=3)
    x = jnp.array([0.001, 0.004, 0.03])
    z = np.asarray(field.inputs(x))
    tau = float(problem.time_map.tau(0.03))
    k = np.arange(1, 4) * np.pi * tau
    np.testing.assert_allclose(z[-6:], np.concatenate([np.sin(k), np.cos(k)]), rtol=1e-12)
    assert z.shape == (4 + 6,) and np.isfinite(np.asarray(field(x))).all()
    steady, (field_s,), _ = _paper_problem(scene, None, time_features=3)
    assert np.asarray(field_s.inputs(x[:2])).shape == (3,)
    assert jax.vmap(field)(jnp.stack([x, x])).shape == (2, 6)


def test_paper_seed_target_ramps_a_quasi_static_guess():
    """A quasi-static guess is at full speed from t = 0; as a seed of the start-up from
    rest its u and tau take the factor phi(t) = 1 - exp(-t / t_r) (the wall's ramp), so it
    meets the ramped wall; P is lithostatic, sigma_xy = -tau, and g is left as it is."""
    import jax

    scene, T = calib.Shear(), 0.1
    problem, _, _ = _paper_problem(scene, T)
    y, t = problem.seed_grid(5)
    u = np.tile(np.linspace(0.0, float(scene.U), 5), (4, 1))
    g, tau = np.full_like(u, 0.1), np.full_like(u, 20.0)
    for start_up in (False, True):
        x, out, g_t = (np.asarray(a) for a in problem.seed_target(
            y, t, u, g, tau, jax.random.key(0), start_up=start_up))
        phi = -np.expm1(-x[:, 2] / float(scene.ramp)) if start_up else 1.0
        np.testing.assert_allclose(out[:, 0], u.ravel() * phi, rtol=1e-12)
        np.testing.assert_allclose(out[:, 5], -20.0 * phi, rtol=1e-12)
        np.testing.assert_allclose(out[:, 2], np.asarray(scene.pressure(x[:, 1])), rtol=1e-12)
        np.testing.assert_allclose(g_t, 0.1)
        top = x[:, 1] == float(scene.H)
        np.testing.assert_allclose(out[top, 0], np.asarray(
            scene.wall_velocity(x[top, 2], start_up)), rtol=1e-12)


def test_paper_wall_flux_is_the_relative_fluidity_gradient_at_the_walls():
    """Paper(wall_flux=True) adds the zero-flux condition the scenes assume (dg/dy = 0 at
    the walls; the paper states only no slip) as a fourth wall residual, H (dg/dy) / g
    of the closure's g = P gamma_dot / tau_eq: checked against a central difference."""

    scene, T = calib.Shear(), 0.1
    H = float(scene.H)
    problem, part, _ = _paper_problem(scene, T, wall_flux=True)
    x = jnp.array([[0.3 * H, 0.0, 0.02], [0.7 * H, H, 0.05]])
    r = np.asarray(problem.walls(part, x))
    plain, _, _ = _paper_problem(scene, T)
    assert r.shape == (2, 4) and np.asarray(plain.walls(part, x)).shape == (2, 3)
    g = lambda z: float(problem._fluidity(part[0], jnp.asarray(z)))  # noqa: E731
    h = 1e-6 * H
    for point, value in zip(np.asarray(x), r[:, 3], strict=True):
        up, down = point + [0, h, 0], point - [0, h, 0]
        np.testing.assert_allclose(value, (g(up) - g(down)) / (2 * h) * H / g(point),
                                   rtol=1e-5)


def test_paper_warm_start_from_a_solution_lands_near_it():
    """warm_start=<a transient calib.Solution> fits the paper network to its fields
    (u, the lithostatic P, sigma_xy = -tau and the log of the derived g) before the
    physics: with no physics steps after it the network's u is within a few per cent of
    the seed's, where the unseeded network is far off; bad seeds are refused by name."""
    scene, T = calib.Shear(), 0.01
    H = float(scene.H)
    t = jnp.linspace(0.0, T, 21)
    seed = calib.solve(scene, FORWARD[0.97], jnp.linspace(0.0, H, 25), t, model="inertial")
    small = Paper(width=16, depth=2, n_collocation=64)
    y, tt = np.asarray(seed.y), np.asarray(t)[1:]
    u_seed = np.asarray(seed.u)[1:]
    U = float(np.max(np.abs(u_seed)))
    errors = {}
    for name, warm in (("seeded", seed), ("unseeded", None)):
        sol = pinn_forward(scene, FORWARD[0.97], formulation=small, t=T, adam_steps=0,
                           lbfgs_steps=0, warm_start=warm, check_branch=False)
        errors[name] = float(np.sqrt(np.mean((sol.u(y, tt) - u_seed) ** 2))) / U
    assert errors["seeded"] < 0.05 and errors["seeded"] < 0.2 * errors["unseeded"]
    bad = [("spectral", "the paper formulation must be"),
           (calib.solve(scene, FORWARD[0.97], jnp.linspace(0.0, H, 9)), "transient calib"),
           (calib.solve(scene, FORWARD[0.97], jnp.linspace(0.0, H, 9), t[:5],
                        model="inertial"), "reach the end of the window")]
    for warm, message in bad:
        with pytest.raises(ValueError, match=message):
            pinn_forward(scene, FORWARD[0.97], formulation=small, t=T, adam_steps=0,
                         lbfgs_steps=0, warm_start=warm)
    with pytest.raises(ValueError, match="seeds the paper formulation"):
        pinn_forward(scene, FORWARD[0.97], t=T, adam_steps=0, lbfgs_steps=0,
                     warm_start="reduced")
    # A reduced PinnSolution seeds only the same window.
    other = pinn_forward(scene, FORWARD[0.97], t=2 * T, adam_steps=0, lbfgs_steps=0,
                         check_branch=False)
    with pytest.raises(ValueError, match="reduced formulation's of the same window"):
        pinn_forward(scene, FORWARD[0.97], formulation=small, t=T, adam_steps=0,
                     lbfgs_steps=0, warm_start=other)


def _without_causal(problem):
    """The same problem without causal weighting."""
    import dataclasses

    return dataclasses.replace(problem, options=dataclasses.replace(problem.options,
                                                                    causal=0.0))


def test_bad_arguments_name_the_argument():
    data = _shear_data(PAPER_SHEAR_CASES[0])
    with pytest.raises(ValueError, match="infer"):
        pinn_estimate([data], ("nonsense",), dict(mu_s=0.2, b=1.3))
    with pytest.raises(ValueError, match="known"):
        pinn_estimate([data], ("A",), dict(mu_s=0.2))
    with pytest.raises(ValueError, match="adam_steps"):
        pinn_forward(calib.Shear(), FORWARD[0.97], adam_steps=-5)
    with pytest.raises(ValueError, match="formulation"):
        pinn_forward(calib.Shear(), FORWARD[0.97], formulation="exotic")
    with pytest.raises(ValueError, match=r"Paper\(fluidity_norm"):
        Paper(fluidity_norm="log")
    with pytest.raises(ValueError, match=r"Paper\(time_map"):
        Paper(time_map="sqrt")
    with pytest.raises(ValueError, match=r"Paper\(causal"):
        Paper(causal=-1.0)
    with pytest.raises(ValueError, match=r"Paper\(time_features"):
        Paper(time_features=-1)
    with pytest.raises(ValueError, match="multiple of `causal_bins`"):
        Paper(causal=1.0, causal_bins=16, n_collocation=100)
    with pytest.raises(ValueError, match="monitor"):
        pinn_forward(calib.Shear(), FORWARD[0.97], monitor="error")
    with pytest.raises(ValueError, match="scene"):
        pinn_forward("shear", FORWARD[0.97])
    with pytest.raises(ValueError, match="`warm_start` lists 2 seeds for 1 datasets"):
        pinn_estimate([data], ("A",), dict(mu_s=0.2, b=1.3), warm_start=["auto", "auto"])


@pytest.mark.heavy
@pytest.mark.slow
def test_reduced_transient_shear_startup_matches_quasistatic():
    """Shear start-up over 50 t0 (quasi-static) against calib.simulate: with the
    initial fluidity built into the output (Reduced(hard_ic=True), the default) the PINN
    follows the localisation of the band (~0.3 % of U; it missed by 4-90 % before)."""
    scene, params, T = calib.Shear(), FORWARD[0.97], 0.05
    y = np.linspace(0.0, float(scene.H), 201)
    ts = np.linspace(0.0, T, 11)
    ref = np.asarray(calib.simulate(scene, params, jnp.asarray(y), t=jnp.asarray(ts),
                                    model="quasistatic"))
    sol = pinn_forward(scene, params, t=T, adam_steps=2000, lbfgs_steps=8000, seed=0)
    u = sol.u(y, ts)
    assert u.shape == ref.shape
    error = np.max(np.abs(u - ref)) / float(scene.U)
    assert error <= 1e-2, f"max velocity error {error:.2%} of U"
    g = sol.g(y, ts)
    assert np.all(g > 0)
    assert g[0] == pytest.approx(1e-2 * float(scene.g_scale()), rel=1e-12)


def _chebyshev_field(scene, sol, n):
    """The paper network's six outputs built from a steady spectral solution (u and
    sigma_xy = -tau as their Chebyshev series through the solver's values at n + 1
    Lobatto heights, v = sigma_xx = sigma_yy = 0, the lithostatic P): a function of
    (x, y) that JAX differentiates as it does the network."""
    import jax

    H = float(scene.H)
    x_nodes = np.cos(np.pi * np.arange(n + 1) / n)
    V = np.polynomial.chebyshev.chebvander(x_nodes, n)
    cu, ct = (jnp.asarray(np.linalg.solve(V, np.asarray(a))) for a in (sol.u, sol.tau))

    def series(c, y):
        x = 1 - 2 * y / H

        def step(carry, ck):
            t_prev, t_k, total = carry
            return (t_k, 2 * x * t_k - t_prev, total + ck * t_k), None

        return jax.lax.scan(step, (x, 1.0 + 0 * x, 0.0 * x), c)[0][2]

    def field(z):
        zero = 0.0 * z[0]
        return jnp.stack([series(cu, z[1]), zero, scene.pressure(z[1]), zero, zero,
                          -series(ct, z[1])])

    return field


def test_paper_residuals_vanish_at_the_spectral_steady_state():
    """The paper formulation's equations (continuity, both momentum balances, the
    closure, the fluidity equation: PaperProblem's residual, in its own scalings) hold
    on the spectral solver's steady shear profile to round-off, an independent check of
    the PINN's physics against calib.solve's; at a material 10 % off in A the fluidity
    residual is O(0.1), so the check can fail. benchmarks/pinn_reference_loss.py does the
    same for the start-ups."""
    import jax

    from calib._pinn import ngf

    scene, params, n = calib.Shear(), FORWARD[0.97], 32
    material = calib.Material(**params, t0=1e-3)
    problem = ngf._problem(Paper(), scene, ngf._scene_scales(scene, material))
    H = float(scene.H)
    nodes = 0.5 * H * (1 - np.cos(np.pi * np.arange(n + 1) / n))
    field = _chebyshev_field(scene, calib.solve(scene, params, jnp.asarray(nodes)), n)
    points = jnp.stack([jnp.full(40, 0.3 * H),
                        jnp.asarray(np.random.default_rng(0).uniform(0.02, 0.98, 40) * H)], 1)

    def residuals(A):
        model = ngf.NGFModel((field,), {}, {k: jnp.asarray(float(v)) for k, v in
                                             dict(params, A=A, t0=1e-3).items()})
        return np.asarray(jax.vmap(lambda z: problem._pde((field,), model.material(), z))(
            points))

    at_truth = residuals(params["A"])
    assert at_truth.shape[1] == len(problem.equations)  # one name per column
    assert np.max(np.abs(at_truth)) < 1e-6, dict(zip(problem.equations,
                                                     np.max(np.abs(at_truth), axis=0)))
    wrong = residuals(1.1 * params["A"])
    fluidity = problem.equations.index("fluidity")
    assert np.sqrt(np.mean(wrong[:, fluidity] ** 2)) > 1e-2


def test_paper_rad_rounds_draw_where_the_residual_is():
    """Paper(rad_rounds=r): L-BFGS in r rounds, each on a batch drawn by RAD at the
    network it starts from. The RAD batch's residual points carry a larger mean residual
    than a plain batch at the same network; the rounds' TrainInfos join into one (steps,
    history and monitored iterations counted over the whole run); a bad count is refused
    by name."""
    import jax

    from calib._pinn import ngf

    scene, T = calib.Shear(), 0.01
    problem, part, material = _paper_problem(scene, T, rad_rounds=2)
    model = ngf.NGFModel((part,), {}, {k: jnp.asarray(float(getattr(material, k)))
                                        for k in ("A", "mu_s", "b", "t0")})
    sample = ngf._sampler((problem,), (None,))
    plain = sample(jax.random.key(5))["pde0"]
    rad = ngf._rad_batch(model, (problem,), sample, jax.random.key(5))["pde0"]
    size = lambda x: float(np.mean(np.asarray(  # noqa: E731
        ngf._residual_sizes(problem, part, model.material(), x))))
    # With k = c = 1 the expected ratio is 1 + CV^2 / 2 (CV: the residual sizes' coefficient
    # of variation, about 0.6 for this untrained network): 1.20 measured.
    assert rad.shape == plain.shape and size(rad) > 1.1 * size(plain)

    def info(adam, lbfgs, start):
        steps = adam + lbfgs
        return pinn.TrainInfo(history=np.arange(start, start + steps, dtype=float),
                              adam_steps=adam, lbfgs_steps=lbfgs, wall_time=2.0,
                              steps_per_second={"lbfgs": 10.0 + start}, parts={"pde0": 1.0},
                              scalars={}, stopped="budget",
                              monitored=((steps, 1.5, {"e": float(start)}),))
    joined = ngf._merged([info(4, 0, 0), info(0, 3, 4), info(0, 3, 7)])
    assert (joined.adam_steps, joined.lbfgs_steps, joined.wall_time) == (4, 6, 6.0)
    np.testing.assert_array_equal(joined.history, np.arange(10.0))
    assert [(i, s) for i, s, _ in joined.monitored] == [(4, 1.5), (7, 3.0), (10, 4.5)]
    assert joined.steps_per_second == {"lbfgs": 17.0}
    with pytest.raises(ValueError, match="rad_rounds"):
        Paper(rad_rounds=-1)


@pytest.mark.heavy
def test_paper_rad_rounds_train_in_rounds():
    """A pinn_forward with Paper(rad_rounds=2) takes its L-BFGS steps over the two
    rounds, with one history and the monitor's iterations counted over the run."""
    scene, T = calib.Shear(), 0.01
    small = Paper(width=8, depth=2, n_collocation=32, rad_rounds=2)
    sol = pinn_forward(scene, FORWARD[0.97], formulation=small, t=T, adam_steps=0,
                       lbfgs_steps=6, check_branch=False,
                       monitor=lambda s: {"peak": float(np.max(np.abs(s.u(
                           np.array([0.5 * float(scene.H)]), np.array([T])))))})
    assert sol.info.lbfgs_steps == 6 and sol.history.size == 6
    assert [i for i, _, _ in sol.info.monitored] == [3, 6]


def test_a_residual_far_larger_off_the_batch_is_named_and_not_converged():
    """`pinn_estimate`'s verdict on a network fitted to its collocation points: a
    residual term on unseen points above 1e-4 and 10x its batch's value is named (data
    terms, judged against the noise elsewhere, are not), and `pinn_estimate`'s verdict
    is not converged for it."""
    from calib._pinn import ngf

    def info(unseen):
        return pinn.TrainInfo(history=np.zeros(1), adam_steps=0, lbfgs_steps=1,
                              wall_time=1.0, steps_per_second={},
                              parts={"pde0": 1e-6, "bc0": 1e-6, "data0": 1e-6}, scalars={},
                              stopped="budget", parts_unseen=unseen)
    note = ngf._fitted_to_batch(info({"pde0": 0.5, "bc0": 1e-6, "data0": 0.3}))
    assert "pde0 0.5 (on its batch 1e-06)" in note and "n_collocation" in note
    assert "data0" not in note and "bc0" not in note
    assert ngf._fitted_to_batch(info({"pde0": 5e-6, "bc0": 1e-6, "data0": 1e-6})) == ""
    assert ngf._fitted_to_batch(info({"pde0": 5e-5, "bc0": 1e-6, "data0": 1e-6})) == ""
    assert ngf._fitted_to_batch(info({})) == ""
    # The verdict: not converged, for that reason alone (its batch terms are small).
    converged, message = ngf._verdict(info({"pde0": 0.5, "bc0": 1e-6, "data0": 1e-6}),
                                      True, "")
    assert not converged and note in message and "raise the budgets" not in message
    assert ngf._verdict(info({"pde0": 2e-6, "bc0": 1e-6, "data0": 1e-6}), True, "") == \
        (True, "budget; final loss 0.000e+00 after 0 Adam + 1 L-BFGS steps")
