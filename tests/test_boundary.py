"""Fluidity boundary conditions at the walls (calib.ZeroFlux, ZeroFluidity, LocalFluidity):
each against scipy's solve_bvp, transients that end on the steady state, implicit
gradients, the no-flow status, scene files and compiled-program keys."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import calib
from calib._observations.data import read_scene, write_scene

from conftest import CHANNEL_CASE, SHEAR_CASE
from scipy_reference import quasistatic_fd, steady_bvp

FLUX, ZERO, LOCAL = calib.ZeroFlux(), calib.ZeroFluidity(), calib.LocalFluidity()

# (scene, bottom, top, params): every condition at a fixed and at a moving / stressed wall.
# Shear: the band is under the moving top wall; g = g_loc there pins tau_w just above
# mu_s Pw, and the bottom wall is below yield (g_loc = 0 there, like g = 0).
# Channel: zero fluidity at a wall lowers the critical A (at A = 0.48 the channel with
# g = 0 at the top does not flow; at A = 0.3 it does).
CASES = [
    ("shear", FLUX, ZERO, SHEAR_CASE),
    ("shear", ZERO, LOCAL, SHEAR_CASE),
    ("channel", LOCAL, ZERO, CHANNEL_CASE),
    ("channel", FLUX, ZERO, dict(CHANNEL_CASE, A=0.3)),
]


def _scene(name, bottom, top):
    return (calib.Shear if name == "shear" else calib.Channel)(g_bottom=bottom, g_top=top)


def _id(case):
    return f"{case[0]}-{type(case[1]).__name__}-{type(case[2]).__name__}"


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_steady_agrees_with_scipy_solve_bvp(case):
    name, bottom, top, params = case
    scene = _scene(name, bottom, top)
    y = np.linspace(0, scene.H, 33)
    u_ref, stress_ref = steady_bvp(scene, params, y, guess_cells=40)
    sol = calib.solve(scene, params, jnp.asarray(y), model="steady")
    peak = np.abs(u_ref).max()
    assert np.abs(np.asarray(sol.u) - u_ref).max() < 1e-6 * peak
    assert float(sol.tau[0]) == pytest.approx(stress_ref, rel=1e-8)
    # The condition holds: g = 0, or g = g_loc at the wall's stress, or g' = 0.
    g, mu = np.asarray(sol.g), np.asarray(sol.mu)
    for i, condition in ((0, bottom), (-1, top)):
        P = float(sol.P[i])
        if isinstance(condition, calib.ZeroFluidity):
            assert abs(g[i]) < 1e-12 * g.max()
        elif isinstance(condition, calib.LocalFluidity):
            g_loc = np.sqrt(P / (scene.rho_s * scene.d**2)) * max(
                mu[i] - params["mu_s"], 0.0) / (params["b"] * mu[i])
            assert g[i] == pytest.approx(g_loc, rel=1e-8, abs=1e-12 * g.max())


def test_conditions_change_the_solution():
    """The three conditions give three different shear profiles (the test above is not
    comparing one solution with itself), and the default is zero flux."""
    y = jnp.linspace(0, calib.Shear().H, 33)  # the scenes and heights above: no new compiles
    u = [np.asarray(calib.simulate(calib.Shear(g_bottom=b, g_top=t), SHEAR_CASE, y))
         for b, t in ((FLUX, FLUX), (FLUX, ZERO), (ZERO, LOCAL))]
    np.testing.assert_array_equal(u[0], calib.simulate(calib.Shear(), SHEAR_CASE, y))
    U = float(calib.Shear().U)
    assert np.abs(u[0] - u[1]).max() > 1e-2 * U
    assert np.abs(u[0] - u[2]).max() > 1e-2 * U
    assert np.abs(u[1] - u[2]).max() > 1e-2 * U


# The channel case (a transient of its own compile, ~85 s) runs in `make test-all`. At the
# 11 heights and 2 times of the finite-difference check below: the ZeroFluidity /
# LocalFluidity shear's quasi-static solve compiles once for both tests.
@pytest.mark.parametrize("case", [CASES[0], CASES[1], pytest.param(CASES[2],
                                                                   marks=pytest.mark.heavy)],
                         ids=_id)
def test_quasistatic_transient_ends_on_the_steady_state(case):
    name, bottom, top, params = case
    scene = _scene(name, bottom, top)
    y = jnp.linspace(0, scene.H, 11)
    steady = calib.simulate(scene, params, y, model="steady")
    t_end = 0.5 if name == "shear" else 3.0
    u = calib.simulate(scene, params, y, jnp.array([0.01, t_end]), model="quasistatic")
    scale = float(jnp.abs(steady).max())
    early, late = (float(jnp.abs(u[i] - steady).max()) / scale for i in (0, 1))
    assert early > 1e-2  # a real transient ...
    assert late < 1e-6  # ... that ends on the steady profile


def test_quasistatic_agrees_with_finite_differences_under_local_fluidity():
    """The shear start-up with g = 0 at the bottom and g = g_loc at the moving wall, against
    scipy's finite differences (which solve for the wall's stress on their own)."""
    scene = _scene("shear", ZERO, LOCAL)
    y = np.linspace(0, scene.H, 11)
    t = np.array([0.005, 0.05])
    ref = quasistatic_fd(scene, SHEAR_CASE, t, y, m=50)
    u = calib.simulate(scene, SHEAR_CASE, jnp.asarray(y), jnp.asarray(t), model="quasistatic")
    # Measured 1.1e-6 (the finite differences' own error: 6e-7 with m = 100).
    assert np.abs(np.asarray(u) - ref).max() < 3e-6 * np.abs(ref).max()


def _loglik(scene, params, y, data, sigma, names):
    def f(theta):
        p = dict(params, **dict(zip(names, theta, strict=True)))
        u = calib.simulate(scene, p, y, model="steady")
        return -0.5 * jnp.sum(((u - data) / sigma) ** 2)

    return f


@pytest.mark.parametrize("case, names", [(CASES[0], ("A",)), (CASES[2], ("A", "mu_s", "b"))],
                         ids=["shear-g0-top", "channel-local-bottom"])
def test_implicit_gradient_matches_central_differences(case, names):
    """g = 0 at the moving wall (shear), and g = g_loc at the bottom wall (channel), whose
    value depends on mu_s, b and the unknown tau0: the implicit derivative sees it."""
    name, bottom, top, params = case
    scene = _scene(name, bottom, top)
    y = jnp.linspace(0, scene.H, 33)  # the heights above: the steady solves compile nothing
    truth = calib.simulate(scene, params, y)
    sigma = 0.01 * float(jnp.abs(truth).max())
    f = _loglik(scene, params, y, truth * 1.02, sigma, names)
    theta = jnp.array([params[k] for k in names]) * jnp.array([0.98, 1.01, 0.97][:len(names)])
    grad = jax.grad(f)(theta)
    for i in range(len(names)):
        h = 1e-4 * float(theta[i])
        e = jnp.zeros(len(names)).at[i].set(h)
        fd = (f(theta + e) - f(theta - e)) / (2 * h)
        assert float(grad[i]) == pytest.approx(float(fd), rel=1e-5)


def test_zero_fluidity_wall_stops_the_channel_and_the_status_says_so():
    """With g = 0 at the top wall the channel at A = 0.48 has no flowing state: the steady
    solve says NO_FLOW (its growth rate about g = 0 uses the g = 0 row: with zero flux
    rows the same operator would grow), and an independent finite-difference transient
    decays too. g = 0 at a wall is not itself "rigid": at A = 0.3 it flows (CASES)."""
    from calib._forward.params import as_material
    from calib._forward.steady import ChannelSteady

    params = CHANNEL_CASE
    scene = calib.Channel(g_top=ZERO)
    y = jnp.linspace(0, scene.H, 11)
    sol = calib.solve(scene, params, y, model="steady", throw=False)
    assert sol.status == calib.Status.NO_FLOW
    material = as_material(params)
    tau0 = float(sol.tau[0])  # where the decaying shape settled
    arrays = jax.tree.map(jnp.asarray, scene)
    rate = float(ChannelSteady().growth_rate(arrays, material, tau0))
    default = float(ChannelSteady().growth_rate(jax.tree.map(jnp.asarray, calib.Channel()),
                                                material, tau0))
    assert rate < 0 < default
    ys = np.linspace(0, scene.H, 11)
    u = quasistatic_fd(scene, params, np.array([0.05, 2.0]), ys, m=40, richardson=False)
    peaks = np.abs(u).max(axis=1)
    assert peaks[1] < 1e-3 * peaks[0]


@pytest.mark.heavy
def test_inertial_takes_zero_or_local_fluidity_at_one_wall():
    """g = 0 or g = g_loc at the moving wall: the inertial run tends to the quasi-static one
    once the ramp, the momentum transient and (g_loc) the wall's stick-slip transition near
    0.02 s are over, as with zero flux (test_transient); with g_loc it ends on the steady
    solution, wall stress and wall fluidity included. g_loc at both walls is refused
    (module `calib._forward.transient`). Measured: zero 2.6e-5 and 1.9e-8 U; local 4.4e-6 and
    6.6e-10 U, 6.6e-10 U from the steady profile, g_w within 5e-10."""
    y = jnp.linspace(0, calib.Shear().H, 17)
    t = jnp.array([0.05, 0.2])
    for top, bounds in ((ZERO, (1e-3, 1e-6)), (LOCAL, (1e-4, 1e-8))):
        scene = calib.Shear(g_top=top)
        qs = calib.simulate(scene, SHEAR_CASE, y, t, model="quasistatic")
        inertial = calib.solve(scene, SHEAR_CASE, y, t, model="inertial")
        diff = np.abs(np.asarray(inertial.u - qs)).max(axis=1) / scene.U
        assert diff[0] < bounds[0] and diff[1] < bounds[1]
    steady = calib.solve(scene, SHEAR_CASE, y, model="steady")
    assert np.abs(np.asarray(inertial.u[-1] - steady.u)).max() < 1e-8 * scene.U
    assert float(inertial.tau[-1, -1]) == pytest.approx(float(steady.tau[-1]), rel=1e-8)
    assert float(inertial.g[-1, -1]) == pytest.approx(float(steady.g[-1]), rel=1e-8)
    with pytest.raises(NotImplementedError, match="one wall only"):
        calib.simulate(calib.Shear(g_bottom=LOCAL, g_top=LOCAL), SHEAR_CASE, y, t,
                       model="inertial")


def test_conditions_are_validated_and_travel_in_scene_files(tmp_path):
    assert isinstance(calib.Shear().g_bottom, calib.ZeroFlux)
    assert isinstance(calib.Channel().g_top, calib.ZeroFlux)
    with pytest.raises(ValueError, match="`g_top`"):
        calib.Shear(g_top="zero")
    with pytest.raises(ValueError, match="`g_bottom`"):
        calib.Channel(g_bottom=calib.FluidityCondition())
    for scene in (calib.Channel(g_bottom=LOCAL, g_top=ZERO), calib.Shear(g_top=LOCAL),
                  calib.Shear()):
        path = tmp_path / "scene.toml"
        write_scene(scene, path)
        back, _ = read_scene(path)
        assert type(back) is type(scene)
        assert back.g_bottom == scene.g_bottom and back.g_top == scene.g_top
    write_scene(calib.Shear(g_top=ZERO), path)
    assert 'g_top = "zero"' in path.read_text()
    path.write_text(path.read_text().replace('"zero"', '"dirichlet"'))
    with pytest.raises(ValueError, match="g_top"):
        read_scene(path)


def test_compiled_programs_are_keyed_by_the_conditions():
    """Static fields are not leaves: without the conditions in the key two fits that differ
    only in them would share compiled programs."""
    from calib._forward.params import as_material
    from calib._inference.programs import design_key
    from calib._observations.experiments import Experiment

    def key(scene):
        y = np.linspace(0.1, 0.9, 5) * float(scene.H)
        data = calib.Data(scene, y, np.ones(5) * 1e-5, sigma=1e-6)
        exp = Experiment.build(data, as_material(SHEAR_CASE))
        return design_key([exp], ("A",), {"mu_s": 0.2, "b": 1.0}, {"A": None}, {})

    keys = [key(calib.Shear(g_top=c)) for c in (FLUX, ZERO, LOCAL)]
    assert len(set(map(repr, keys))) == 3
    assert repr(key(calib.Shear())) == repr(keys[0])


@pytest.mark.heavy
def test_reduced_pinn_takes_zero_fluidity_as_a_hard_constraint():
    """g = 0 at the moving wall, built into the PINN's output: the forward shear matches the
    spectral solver (measured 9.7e-4 U at this budget) and g vanishes at the wall."""
    from calib._pinn.ngf import pinn_forward

    params = dict(A=0.97, mu_s=0.145, b=1.20)
    scene = calib.Shear(g_top=ZERO)
    sol = pinn_forward(scene, params, adam_steps=300, lbfgs_steps=700, seed=0)
    y = np.linspace(0.0, float(scene.H), 201)
    ref = np.asarray(calib.simulate(scene, params, jnp.asarray(y)))
    assert np.max(np.abs(sol.u(y) - ref)) <= 1e-2 * float(scene.U)
    g = sol.g(y)
    assert abs(g[-1]) < 1e-12 * g.max() and np.all(g[:-1] > 0)  # 1 - y / H: round-off


def _g_loc(scene, params, tau, P):
    mu = abs(tau) / P
    return np.sqrt(P / (scene.rho_s * scene.d**2)) * max(mu - params["mu_s"], 0.0) / (
        params["b"] * mu)


# (scene, bottom, top, params, A of the spectral seed or None, measured error / peak)
LOCAL_PINN_CASES = [
    ("shear", FLUX, LOCAL, dict(A=0.97, mu_s=0.145, b=1.20), None, "0.9-2.9e-3 (seeds 0-3)"),
    ("channel", LOCAL, LOCAL, CHANNEL_CASE, 0.3, "8.3e-4"),
]


@pytest.mark.heavy
@pytest.mark.parametrize("case", LOCAL_PINN_CASES, ids=lambda c: _id(c[:3]))
def test_reduced_pinn_takes_local_fluidity_walls(case):
    """g = g_loc(|tau_w| / P_w) built into the PINN's output: at the moving wall of a shear
    (0.15 % above yield there: the wall stress follows from the network's wall fluidity,
    `ReducedProblem.anchor`) and at both walls of a channel (the top one through its
    factor at the stress the bottom one sets), at 300 Adam + 700 L-BFGS; the channel
    from the spectral state at A = 0.3, not the truth (0.48). Against the spectral
    solver: the velocity, the wall stress, and g at each wall is g_loc at the learned
    stress."""
    from calib._pinn.ngf import pinn_forward

    name, bottom, top, params, seed_A, _ = case
    scene = _scene(name, bottom, top)
    # 96 heights, as the channel's flow-rate check solves on (one compiled program).
    y = np.linspace(0.0, float(scene.H), 96)
    warm = None if seed_A is None else calib.solve(scene, dict(params, A=seed_A),
                                                   jnp.asarray(y))
    sol = pinn_forward(scene, params, adam_steps=300, lbfgs_steps=700, seed=0,
                       warm_start=warm)
    ref = calib.solve(scene, params, jnp.asarray(y))
    peak = float(np.abs(ref.u).max())
    assert np.max(np.abs(sol.u(y) - np.asarray(ref.u))) <= 1e-2 * peak
    g, tau = sol.g(y), sol.tau(y)
    assert tau[0] == pytest.approx(float(ref.tau[0]), rel=1e-3)  # measured 2e-6, 2e-4
    for i, condition in ((0, bottom), (-1, top)):
        if isinstance(condition, calib.LocalFluidity):
            g_loc = _g_loc(scene, params, tau[i], float(scene.pressure(y[i])))
            assert g_loc > 0 and g[i] == pytest.approx(g_loc, rel=1e-9)
            assert g[i] == pytest.approx(float(ref.g[i]), rel=2e-2)  # measured <= 1e-3
    assert np.all(g > 0)


def test_reduced_pinn_transient_keeps_its_start_beside_a_zero_fluidity_wall():
    """g = 0 at the moving wall of a start-up: the hard start g(y, 0) = g_init holds but at
    the wall point (the wall's factor enters through a layer exp(-(1 - y / H) t0 / t)),
    g = 0 there at every t, and the loss is finite (with the factor 1 - y / H from t = 0
    the initial-condition term took log 0 at the wall, and training turned NaN)."""
    from calib._pinn.ngf import pinn_forward

    scene = calib.Shear(g_top=ZERO)
    sol = pinn_forward(scene, SHEAR_CASE, t=0.05, adam_steps=5, lbfgs_steps=0)
    assert sol.history.size == 5 and np.all(np.isfinite(sol.history))
    y = np.linspace(0.0, float(scene.H), 21)
    g = sol.g(y, [0.0, 0.01, 0.05])
    np.testing.assert_allclose(g[0, :-1], 1e-2 * float(scene.g_scale()), rtol=1e-12)
    assert np.all(np.abs(g[:, -1]) < 1e-12 * g.max()) and np.all(g[:, :-1] > 0)


def test_pinn_refuses_the_conditions_it_cannot_take():
    from calib._pinn.ngf import pinn_forward

    for scene in (calib.Shear(g_bottom=ZERO), calib.Shear(g_top=LOCAL)):
        with pytest.raises(ValueError, match="formulation='reduced'"):
            pinn_forward(scene, SHEAR_CASE, formulation="paper", adam_steps=1, lbfgs_steps=0)
    # Steady only: a start-up crosses yield at the wall late in the window (the message
    # gives what was measured).
    with pytest.raises(NotImplementedError, match="LocalFluidity"):
        pinn_forward(calib.Shear(g_top=LOCAL), SHEAR_CASE, t=0.05, adam_steps=1,
                     lbfgs_steps=0)
