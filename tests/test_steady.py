"""Steady solver: spectral convergence, an independent discretisation, physical limits,
branches, the channel bifurcation and implicit gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.stats import linregress

import calib

from conftest import CHANNEL_CASE, PAPER_SHEAR_CASES, SHEAR_CASE
from scipy_reference import steady_bvp

# The default steady solve compiles once per scene and number of heights: the tests that
# need no particular heights solve at these 41 (as the branch and continuation tests do).
HEIGHTS = 41


def _steady(scene, params, y, n, *, status=None):
    sol = calib.solve(scene, params, jnp.asarray(y), model=calib.Steady(n=n), throw=False)
    if status is not None:
        status.append(calib.Status(int(sol.status)))
    return np.asarray(sol.u)


@pytest.mark.parametrize("scene_name, params, degrees, per_node",
                         [("shear", SHEAR_CASE, [6, 9, 12, 16], 0.4),
                          ("channel", CHANNEL_CASE, [8, 14, 20, 24], 0.3)])
def test_error_falls_exponentially_with_resolution(scene_name, params, degrees, per_node):
    """log(error) is linear in n (exponential convergence); for the channel this holds
    because the domain is split at the kink of |tau|."""
    scene = calib.Shear() if scene_name == "shear" else calib.Channel()
    y = np.linspace(0, scene.H, 41)
    ref = _steady(scene, params, y, 48)
    peak = np.abs(ref).max()
    status = []
    errors = np.array([np.abs(_steady(scene, params, y, n, status=status) - ref).max() / peak
                       for n in degrees])
    # The coarse degrees are reported, never passed off as solutions: the resolution
    # check (the Chebyshev tail) flags every degree whose error exceeds 1e-3 of the peak,
    # and the finest one is a success.
    assert all(s == calib.Status.UNDERRESOLVED for s, e in zip(status, errors, strict=True)
               if e > 1e-3), (status, errors)
    assert status[-1] == calib.Status.SUCCESS
    fit = linregress(degrees, np.log10(errors))
    algebraic = linregress(np.log10(degrees), np.log10(errors))
    assert fit.rvalue**2 > 0.95, errors  # a straight line on a semi-log scale ...
    assert fit.rvalue**2 > algebraic.rvalue**2, errors  # ... straighter than a power law
    assert fit.slope < -per_node, errors  # at least `per_node` digits per added node
    assert errors[-1] < 1e-6


@pytest.mark.parametrize("scene_name, params", [("shear", SHEAR_CASE), ("channel", CHANNEL_CASE)])
def test_agrees_with_scipy_solve_bvp(scene_name, params):
    scene = calib.Shear() if scene_name == "shear" else calib.Channel()
    y = np.linspace(0, scene.H, HEIGHTS)
    u_ref, stress_ref = steady_bvp(scene, params, y)
    sol = calib.solve(scene, params, jnp.asarray(y))
    peak = np.abs(u_ref).max()
    assert np.abs(np.asarray(sol.u) - u_ref).max() < 1e-6 * peak
    # The stress scalar: the uniform wall stress (shear) or tau(0) (channel).
    assert float(sol.tau[0]) == pytest.approx(stress_ref, rel=1e-8)


@pytest.mark.parametrize("params", PAPER_SHEAR_CASES)
def test_paper_shear_cases_land_on_the_positive_ground_state(shear, params):
    y = jnp.linspace(0, shear.H, 200)
    sol = calib.solve(shear, params, y)
    assert sol.status == calib.Status.SUCCESS and sol.iterations < 10
    g = np.asarray(sol.g)
    assert g.min() > -1e-6 * g.max()
    assert np.all(np.diff(np.asarray(sol.u)) >= -1e-12 * shear.U)  # monotone profile
    assert float(sol.u[-1]) == pytest.approx(shear.U, rel=1e-12)


def test_creep_decays_with_the_wkb_log_slope(shear):
    """Below the band (mu < mu_s), ln g rises as int sqrt(mu_s - mu) / (A d) dy (Kamrin &
    Koval 2012); the next WKB order multiplies g by (mu_s - mu)^(-1/4)."""
    y = jnp.linspace(4 * shear.d, 14 * shear.d, 401)
    sol = calib.solve(shear, SHEAR_CASE, y)
    mu = np.asarray(sol.mu)
    assert mu.max() < SHEAR_CASE["mu_s"]
    kappa = np.sqrt(SHEAR_CASE["mu_s"] - mu) / (SHEAR_CASE["A"] * shear.d)
    leading = np.sum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(np.asarray(y)))
    rise = np.log(float(sol.g[-1]) / float(sol.g[0]))
    assert rise == pytest.approx(leading, rel=0.05)
    assert rise == pytest.approx(leading - 0.25 * np.log(kappa[-1] / kappa[0]), rel=0.01)


def _local_channel_velocity(scene, mu_s, b, y):
    """The local rheology (A = 0) channel, with tau0 from u(H) = 0: quadrature + brentq."""
    P = scene.Pw + scene.phi * scene.rho_s * scene.grav * (scene.H - y)

    def velocity(tau0):
        tau = tau0 - scene.G * y
        mu = np.abs(tau) / P
        g = np.sqrt(P / (scene.rho_s * scene.d**2)) * np.maximum(mu - mu_s, 0) / (b * mu)
        rate = g * tau / P
        return np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(y))])

    tau0 = brentq(lambda t: velocity(t)[-1], 0.2 * scene.G * scene.H, 0.8 * scene.G * scene.H)
    return velocity(tau0)


def test_small_amplitude_tends_to_the_local_rheology(channel):
    y = np.linspace(0, channel.H, 20001)
    u_loc = _local_channel_velocity(channel, CHANNEL_CASE["mu_s"], CHANNEL_CASE["b"], y)
    errors = []
    for A in (0.2, 0.1, 0.05):
        params = dict(CHANNEL_CASE, A=A)
        u = _steady(channel, params, y[::100], 48)
        errors.append(np.abs(u - u_loc[::100]).max() / u_loc.max())
    # The nonlocal boundary layers have width ~ A d: the error falls like A.
    assert errors[0] > 1.8 * errors[1] > 3.2 * errors[2]
    assert errors[-1] < 0.03


def test_channel_bifurcation_in_A(channel):
    """MODEL.md: peak speed 0.087 m/s at A = 0.48, 0.0026 m/s at A = 0.82, no flow beyond
    A_c near 0.83."""
    y = jnp.linspace(0, channel.H, 401)
    peak = {A: float(calib.simulate(channel, dict(CHANNEL_CASE, A=A), y).max()) for A in
            (0.48, 0.82)}
    assert peak[0.48] == pytest.approx(0.087, rel=0.01)
    assert peak[0.82] == pytest.approx(0.0026, rel=0.03)
    beyond = calib.solve(channel, dict(CHANNEL_CASE, A=0.86), y, throw=False)
    assert beyond.status == calib.Status.NO_FLOW
    assert float(jnp.abs(beyond.u).max()) == 0.0
    with pytest.raises(Exception, match="no flowing steady state"):
        calib.simulate(channel, dict(CHANNEL_CASE, A=0.86), y)

    def flows(A):
        s = calib.solve(channel, dict(CHANNEL_CASE, A=A), y, throw=False)
        return int(s.status) == calib.Status.SUCCESS

    lo, hi = 0.82, 0.86
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if flows(mid) else (lo, mid)
    assert 0.825 < lo < 0.835  # A_c


def test_growth_rate_matches_dense_eigenvalues_and_changes_sign(channel):
    """The growth rate of small g about the rigid state against scipy's dense generalized
    eigenvalues of the same operator, and its sign change at A_c."""
    from scipy.linalg import eig

    from calib._forward.params import as_material
    from calib._forward.steady import ChannelSteady

    problem = ChannelSteady()
    scene = jax.tree.map(jnp.asarray, channel)
    for A, fraction in ((0.48, 0.4), (0.83, 0.53), (0.2, 0.53), (0.9, 0.6)):
        material = as_material(dict(CHANNEL_CASE, A=A))
        tau0 = fraction * channel.G * channel.H
        L, B = problem._operator(scene, material, tau0)
        w = eig(np.asarray(L), np.asarray(B), right=False)
        dense = w[np.isfinite(w)].real.max()
        assert float(problem.growth_rate(scene, material, tau0)) == pytest.approx(dense,
                                                                                   abs=1e-9)
    # At the tau0 where a decaying channel flow settles (~0.53 G H):
    tau0 = 0.53 * channel.G * channel.H
    rates = [float(problem.growth_rate(scene, as_material(dict(CHANNEL_CASE, A=A)), tau0))
             for A in (0.6, 0.8, 0.9)]
    assert rates[0] > rates[1] > 0 > rates[2]


def _loglik(scene, y, data, sigma):
    def f(theta):
        params = dict(A=theta[0], mu_s=theta[1], b=theta[2])
        u = calib.simulate(scene, params, y, model="steady")
        return -0.5 * jnp.sum(((u - data) / sigma) ** 2)

    return f


@pytest.mark.parametrize("scene_name, params", [("shear", SHEAR_CASE), ("channel", CHANNEL_CASE)])
def test_implicit_gradient_matches_finite_differences(scene_name, params):
    scene = calib.Shear() if scene_name == "shear" else calib.Channel()
    y = jnp.linspace(0, scene.H, HEIGHTS)
    truth = calib.simulate(scene, params, y)
    sigma = 0.01 * float(jnp.abs(truth).max())
    f = _loglik(scene, y, truth * 1.02, sigma)
    theta = jnp.array([params["A"] * 0.98, params["mu_s"] * 1.01, params["b"] * 0.97])
    grad = jax.jit(jax.grad(f))(theta)
    fwd = jax.jacfwd(f)(theta)
    for i in range(3):
        h = 1e-4 * float(theta[i])  # central differences: O(h^2) error, little round-off
        e = jnp.zeros(3).at[i].set(h)
        fd = (f(theta + e) - f(theta - e)) / (2 * h)
        assert float(grad[i]) == pytest.approx(float(fd), rel=1e-5)
        assert float(fwd[i]) == pytest.approx(float(grad[i]), rel=1e-10)


def test_jit_and_vmap_over_parameter_sets(shear):
    y = jnp.linspace(0, shear.H, HEIGHTS)
    A = jnp.array([0.83, 0.9, 1.0])

    @jax.jit
    @jax.vmap
    def batch(A):
        return calib.simulate(shear, dict(SHEAR_CASE, A=A), y, model="steady")

    out = batch(A)
    for i in range(3):
        one = calib.simulate(shear, dict(SHEAR_CASE, A=float(A[i])), y)
        np.testing.assert_allclose(out[i], one, rtol=1e-10, atol=1e-14)


def test_wrong_branch_is_reported(shear):
    """Newton from the second mode of the linearised operator converges to a sign-changing
    solution; the status check flags it (MODEL.md, "Wrong branches")."""
    from scipy.linalg import eig

    from calib._forward.chebyshev import basis
    from calib._forward.models import _flow_status
    from calib._forward.newton import root
    from calib._forward.params import as_material
    from calib._forward.steady import ShearSteady

    class SecondMode(ShearSteady):
        """Starts from the second eigenpair of the linearised operator (one sign change)."""

        def guess(self, theta):
            scene, material = theta
            cb = basis(self.n)
            y = 0.5 * float(scene.H) * (cb.x + 1)
            P = np.asarray(scene.pressure(y))
            jac = 2 / float(scene.H)
            K = -((float(material.A) * float(scene.d) * jac) ** 2) * cb.D2 + float(
                material.mu_s) * np.eye(self.n + 1)
            K[0], K[-1] = cb.D[0], cb.D[-1]
            M = np.diag(1 / P)
            M[0, 0] = M[-1, -1] = 0
            vals, vecs = eig(K, M)
            keep = np.isfinite(vals)
            order = np.argsort(vals[keep].real)
            tau2, phi2 = vals[keep][order[1]].real, vecs[:, keep][:, order[1]].real
            area = (float(scene.H) / 2) * cb.weights @ (phi2 / P)
            g = phi2 * float(scene.U) / (tau2 * area)
            g_s, tau_s = self._scales(scene, material)
            return jnp.concatenate([jnp.asarray(g) / g_s, jnp.array([tau2]) / tau_s]), jnp.inf

    problem = SecondMode(n=32)
    theta = (shear, as_material(SHEAR_CASE))
    z, info = root(problem, theta)
    g = problem.nodal_fluidity(z, theta)
    assert float(jnp.abs(problem.residual(z, theta)).max()) < 1e-8  # a true solution ...
    assert float(g.min()) < -0.1 * float(g.max())  # ... that changes sign
    assert int(_flow_status(g, 1.0, False)) == calib.Status.WRONG_BRANCH


def test_wrong_branch_through_the_public_solve(shear):
    """The same status from `calib.solve` alone: plain Newton (first_step=inf) from a
    uniform fluidity at A = 0.3 lands on a sign-changing state (min g = -0.70 max g,
    measured); the default start finds the positive one, and throw=True raises."""
    y = jnp.linspace(0.0, float(shear.H), 41)
    params = dict(SHEAR_CASE, A=0.3)
    poor = calib.Steady(start="flat", first_step=float("inf"))
    sol = calib.solve(shear, params, y, model=poor, throw=False)
    assert int(sol.status) == calib.Status.WRONG_BRANCH
    assert float(sol.g.min()) < -0.1 * float(sol.g.max())
    good = calib.solve(shear, params, y)
    assert int(good.status) == calib.Status.SUCCESS and float(good.g.min()) > 0
    with pytest.raises(calib.SolverError, match="WRONG_BRANCH"):
        calib.solve(shear, params, y, model=poor)


@pytest.mark.parametrize("scene_name, params, start", [
    ("shear", SHEAR_CASE, "local"), ("shear", SHEAR_CASE, "flat"),
    ("channel", CHANNEL_CASE, "flat")])  # the channel's default start is "local"
def test_poor_starts_reach_the_same_state_by_continuation(scene_name, params, start, request):
    """From a poor guess the pseudo-transient continuation follows the physical transient
    to the same state as the default start (a check of branch selection by another path:
    a different starting point and 2-10x more steps)."""
    scene = request.getfixturevalue(scene_name)
    y = jnp.linspace(0.0, float(scene.H), 41)
    ref = calib.solve(scene, params, y, model=calib.Steady())
    sol = calib.solve(scene, params, y, model=calib.Steady(start=start), throw=False)
    assert int(sol.status) == calib.Status.SUCCESS
    assert int(sol.iterations) > int(ref.iterations)  # it did start somewhere else
    np.testing.assert_allclose(sol.u, ref.u, rtol=0, atol=1e-9 * float(jnp.max(jnp.abs(ref.u))))


def test_newton_from_a_flat_channel_start_collapses_and_says_so(channel):
    """Plain Newton (first_step=inf) from a uniform g_init falls onto g = 0 while a flowing
    state exists; the growth rate of small g tells it apart from NO_FLOW."""
    y = jnp.linspace(0.0, float(channel.H), 41)
    newton = calib.Steady(start="flat", first_step=float("inf"))
    sol = calib.solve(channel, CHANNEL_CASE, y, model=newton, throw=False)
    assert int(sol.status) == calib.Status.COLLAPSED
    with pytest.raises(Exception, match="collapsed onto the rigid branch"):
        calib.solve(channel, CHANNEL_CASE, y, model=newton)
