"""Transient solvers: an independent finite-difference discretisation, the approach to the
steady state, the inertial -> quasi-static limit and forward-mode gradients."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import calib

import scipy_reference
from conftest import CHANNEL_CASE, SHEAR_CASE
from scipy_reference import quasistatic_fd

START_UP = np.array([0.002, 0.01, 0.05, 0.2])
# The quasi-static programs are compiled per scene and per number of heights and times:
# the tests below solve at these 11 heights and at 4 times each, so that a scene's
# quasi-static solve compiles once for the file.
HEIGHTS = 11


@pytest.mark.slow
@pytest.mark.parametrize("scene_name, params", [("shear", SHEAR_CASE), ("channel", CHANNEL_CASE)])
def test_quasistatic_agrees_with_finite_differences(scene_name, params):
    """Both scenes, over the start-up; the channel's split follows the moving kink."""
    scene = calib.Shear() if scene_name == "shear" else calib.Channel()
    y = np.linspace(0, scene.H, HEIGHTS)  # nodes of the finite-difference grids
    ref = quasistatic_fd(scene, params, START_UP, y, m=200)
    sol = calib.solve(scene, params, jnp.asarray(y), jnp.asarray(START_UP), model="quasistatic")
    assert sol.model == "quasistatic" and sol.u.shape == (len(START_UP), len(y))
    assert np.abs(np.asarray(sol.u) - ref).max() < 1e-6 * np.abs(ref).max()


def test_the_reference_recomputes_by_radau_where_bdf_breaks_down(monkeypatch):
    """On some CPUs scipy's BDF warns of an overflow in its difference table on the
    channel's start-up (seen in CI). The reference takes that warning as a failure and
    recomputes by Radau, which agrees with BDF where BDF is sound; it never returns NaN."""
    scene = calib.Shear()
    y = np.linspace(0, scene.H, HEIGHTS)
    bdf = quasistatic_fd(scene, SHEAR_CASE, START_UP, y, m=50, richardson=False)
    solve_ivp = scipy_reference.solve_ivp

    def breaking_bdf(*args, method, **kwargs):
        if method == "BDF":
            raise RuntimeWarning("invalid value encountered in subtract")
        return solve_ivp(*args, method=method, **kwargs)

    monkeypatch.setattr(scipy_reference, "solve_ivp", breaking_bdf)
    radau = quasistatic_fd(scene, SHEAR_CASE, START_UP, y, m=50, richardson=False)
    assert np.abs(radau - bdf).max() < 1e-8 * np.abs(bdf).max()
    monkeypatch.setattr(scipy_reference, "STIFF_METHODS", ("BDF",))
    with pytest.raises(RuntimeError, match="BDF: invalid value"):
        quasistatic_fd(scene, SHEAR_CASE, START_UP, y, m=50, richardson=False)


@pytest.mark.parametrize("scene_name, params, t_end", [
    ("shear", SHEAR_CASE, 0.5),
    pytest.param("channel", CHANNEL_CASE, 3.0, marks=pytest.mark.heavy)])
def test_transient_tends_to_the_steady_state(scene_name, params, t_end):
    scene = calib.Shear() if scene_name == "shear" else calib.Channel()
    y = jnp.linspace(0, scene.H, HEIGHTS)
    steady = calib.simulate(scene, params, y)
    t = jnp.array([0.01, 0.1 * t_end, 0.5 * t_end, t_end])
    u = calib.simulate(scene, params, y, t, model="quasistatic")
    scale = float(jnp.abs(steady).max())
    early, late = (float(jnp.abs(u[i] - steady).max()) / scale for i in (0, -1))
    assert early > 1e-2  # a real transient ...
    assert late < 1e-6  # ... that ends on the steady profile


def test_inertial_tends_to_quasistatic_when_inertia_is_negligible(shear):
    """Default shear: momentum relaxes ~50x faster than the fluidity (choose_model's
    ratio 0.019). The inertial run, with its wall ramp of 1 ms, differs from the
    quasi-static one early on and not once the ramp and the momentum transient are over."""
    y = jnp.linspace(0, shear.H, HEIGHTS)
    t = jnp.array([0.001, 0.01, 0.05, 0.2])
    qs = calib.simulate(shear, SHEAR_CASE, y, t, model="quasistatic")
    inertial = calib.solve(shear, SHEAR_CASE, y, t, model="inertial")
    assert inertial.model == "inertial"
    diff = np.abs(np.asarray(inertial.u - qs)).max(axis=1) / shear.U
    # Measured: 0.37, 8.1e-5, 1.8e-5, 4.7e-10.
    assert diff[0] > 0.1  # the wall is still ramping up
    assert np.all(diff[1:3] < 1e-4) and diff[3] < 1e-6
    # The stress it carries is the quasi-static one: tau = P u_y / g is uniform.
    tau = np.asarray(inertial.tau[-1])
    assert np.ptp(tau) < 1e-4 * np.abs(tau).mean()


@pytest.mark.heavy
def test_inertial_channel_start_up_lags_the_quasistatic_one(channel):
    """The channel's flow needs ~ rho u / G = 1.6 ms to accelerate: inertia matters here and
    `choose_model` says so."""
    y = jnp.linspace(0, channel.H, 17)
    t = jnp.array([0.002, 0.5])
    model, reason = calib.choose_model(channel, CHANNEL_CASE, t)
    assert isinstance(model, calib.Inertial) and reason.startswith("inertial:")
    sol = calib.solve(channel, CHANNEL_CASE, y, t)
    assert sol.model == "inertial" and sol.reason.startswith("auto: inertial")
    qs = calib.simulate(channel, CHANNEL_CASE, y, t, model="quasistatic")
    peak = float(jnp.abs(qs[-1]).max())
    assert float(jnp.abs(sol.u[0] - qs[0]).max()) > 0.05 * float(jnp.abs(qs[0]).max())
    assert float(jnp.abs(sol.u[1] - qs[1]).max()) < 1e-3 * peak


def test_auto_picks_quasistatic_for_the_default_shear(shear):
    model, reason = calib.choose_model(shear, SHEAR_CASE, START_UP)
    assert isinstance(model, calib.QuasiStatic) and "below the threshold" in reason
    assert isinstance(calib.choose_model(shear, SHEAR_CASE)[0], calib.Steady)


def test_forward_mode_gradient_of_a_transient(shear):
    y = jnp.linspace(0, shear.H, 9)
    t = jnp.array([0.01, 0.05])
    model = calib.QuasiStatic(adjoint=diffrax.ForwardMode())

    def f(theta):
        params = dict(A=theta[0], mu_s=theta[1], b=theta[2])
        return jnp.sum(calib.simulate(shear, params, y, t, model=model) / shear.U)

    theta = jnp.array([SHEAR_CASE["A"], SHEAR_CASE["mu_s"], SHEAR_CASE["b"]])
    jac = jax.jit(jax.jacfwd(f))(theta)
    for i in range(3):
        h = 1e-4 * float(theta[i])
        e = jnp.zeros(3).at[i].set(h)
        fd = (f(theta + e) - f(theta - e)) / (2 * h)
        assert float(jac[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-6)


def test_channel_flow_dies_out_above_the_critical_amplitude(channel):
    """Long quasi-static run at A = 0.9 > A_c: the flow decays to rest and the solver
    says NO_FLOW (not NaN, not a convergence failure)."""
    y = jnp.linspace(0, channel.H, HEIGHTS)
    sol = calib.solve(channel, dict(CHANNEL_CASE, A=0.9), y,
                      jnp.array([0.5, 1.0, 3.0, 6.0]), model="quasistatic", throw=False)
    assert sol.status == calib.Status.NO_FLOW
    peaks = np.abs(np.asarray(sol.u)).max(axis=1)
    assert np.all(np.isfinite(peaks)) and peaks[0] > 1e3 * peaks[-1]


def test_a_transient_fit_solves_to_a_tolerance_that_follows_the_noise(shear):
    """`calib.fit` sets a transient's step tolerance from the data's noise (a tenth of
    sigma / max|u|, to the nearest power of ten, in [1e-8, 1e-3]); the velocity error it
    leaves at the readings is below a tenth of sigma (measured: 0.02 sigma at 1 % noise,
    rtol 1e-3), checked against a solve at rtol 1e-9, and the fit says which it used."""
    from calib._observations.experiments import Experiment, noise_tolerance

    y = np.linspace(0, float(shear.H), HEIGHTS)[1:-1]
    t = START_UP[np.arange(y.size) % START_UP.size]
    grid = np.asarray(calib.simulate(shear, SHEAR_CASE, jnp.asarray(y),
                                     jnp.asarray(START_UP), model="quasistatic"))
    u = grid[np.arange(y.size) % START_UP.size, np.arange(y.size)]
    peak = float(np.abs(u).max())
    for noise, expected in ((0.01, 1e-3), (1e-4, 1e-5), (1e-12, 1e-8), (0.5, 1e-3)):
        data = calib.Data(shear, y, u, t=t, sigma=noise * peak)
        assert noise_tolerance(data) == pytest.approx(expected)
    assert noise_tolerance(calib.Data(shear, y, u, t=t)) is None  # unknown noise
    # No flow anywhere (a channel below its critical A): no scale to relate sigma to.
    assert noise_tolerance(calib.Data(shear, y, 0.0 * u, t=t, sigma=1e-6)) is None

    data = calib.Data(shear, y, u, t=t, sigma=0.01 * peak)
    exp = Experiment.build(data, calib.Material(**SHEAR_CASE, t0=1e-3))
    assert exp.model.rtol == pytest.approx(1e-3) and "rtol 1e-03, from the noise" in exp.reason
    loose = np.asarray(calib.simulate(shear, SHEAR_CASE, jnp.asarray(y), jnp.asarray(START_UP),
                                      model=calib.QuasiStatic(rtol=exp.model.rtol,
                                                              atol=exp.model.atol)))
    tight = np.asarray(calib.simulate(shear, SHEAR_CASE, jnp.asarray(y), jnp.asarray(START_UP),
                                      model=calib.QuasiStatic(n=32, rtol=1e-9, atol=1e-11,
                                                              max_steps=100000)))
    assert np.abs(loose - tight).max() < 0.1 * 0.01 * peak


def test_a_plain_solve_leaves_no_raising_check_for_a_fit_to_reuse(shear):
    """The libraries' jitted pieces (lineax's solves, equinox's checks) cache their traces
    by shapes, not by the failure mode: plain transient solves (a user's data, the model
    choice) left raising host callbacks for a fit's programs to reuse, which then could
    neither reject a failed solve as NaN nor be stored (`jax.export`: "serialization of
    host_callbacks is not yet implemented"; every transient program of a fit was traced
    again in each process). Every calib solve now traces its checks as NaN (this test
    fails on the code before)."""
    from calib._forward.status import solver_errors_as_nan

    y, t = jnp.linspace(0.0, shear.H, 5), jnp.array([0.01, 0.05])
    # A degree no other test solves at: a derivative taken outside a fit (as the
    # forward-mode test above takes one) still traces its tangent checks as raising
    # (`solver_errors_as_nan`), and at the same degree this test would reuse them.
    model = calib.QuasiStatic(n=19, adjoint=diffrax.ForwardMode(), rtol=1e-3, atol=1e-5)

    def tangent(A):
        f = lambda a: calib.simulate(shear, dict(SHEAR_CASE, A=a), y, t, model=model,  # noqa: E731
                                     throw=False)
        return jax.jvp(f, (A,), (jnp.ones_like(A),))

    A = jnp.asarray(SHEAR_CASE["A"])
    # Plain solves first, as a user makes data and the model choice runs (outside a fit).
    calib.simulate(shear, SHEAR_CASE, y, t, model=calib.QuasiStatic(n=19))
    calib.simulate(shear, SHEAR_CASE, y, t, model=model)
    with solver_errors_as_nan():  # as a fit's programs are traced
        exported = jax.export.export(jax.jit(tangent))(A)
    assert "callback" not in exported.mlir_module()
    value, derivative = exported.call(A)
    assert np.all(np.isfinite(np.asarray(derivative))) and float(jnp.abs(derivative).max()) > 0

