"""calib.Incline, the inclined plane with a free surface: an independent solution by
solve_bvp in z, spectral convergence through the free-surface singularity, H_stop against the
linear stability of g = 0, files, fits (velocity and H_stop data) and bad input."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_bvp

import calib

GLASS = dict(A=0.48, mu_s=0.382, b=0.938)  # Henann & Kamrin's glass beads


def incline_bvp(scene, params, z_out, *, delta=1e-4, tol=1e-8):
    """The steady layer (g = 0 at the base, zero flux at the surface) by scipy's solve_bvp
    in z itself, no calib numerics and no change of variable: the fluidity equation's g^2
    coefficient diverges at the free surface like (H - z)^(-1/2), so the domain stops at
    z_top = H - delta H, where the solution's local series g = g_H + a3 w^3 + a4 w^4
    (w = sqrt(H - z); a3 balances the singular rate term, a4 the linear one; zero flux at
    z = H) gives the boundary condition g'(z_top) = -(3/2 a3 w + 2 a4 w^2) (its error
    there is ~delta^(5/2)). Adaptive 4th-order collocation refines the mesh near the
    surface on its own. Returns (u(z_out), g(z_out)) for z_out <= z_top. Measured against
    calib at delta = 1e-4 and 3e-5: u agrees to 1.4e-8 and 1.6e-8 of the surface speed,
    g to 2.2e-7 and 7.5e-8 of its peak (the reference's surface condition limits it).
    """
    d, rho_s, H = float(scene.d), float(scene.rho_s), float(scene.H)
    th = float(scene.theta)
    A, mu_s, b = (float(params[k]) for k in ("A", "mu_s", "b"))
    c = float(scene.phi) * rho_s * float(scene.grav) * math.cos(th)  # P = c (H - z)
    mu = math.tan(th)
    k = b * mu * math.sqrt(rho_s * d**2 / c)  # rate term: k g^2 / sqrt(H - z)
    Ad2 = (A * d) ** 2
    g_s = math.sqrt(c * H / (rho_s * d**2))  # scales: g / g_s, z / H, u / (g_s H mu)
    z_top = H - delta * H

    def rhs(x, Y):  # x = z / H; Y = (g, dg/dx, u) scaled
        g, gp, _ = Y
        G = g * g_s
        source = (mu_s - mu) * G + k * G**2 / np.sqrt(H - x * H)
        return np.vstack([gp, H**2 * source / (Ad2 * g_s), g])

    def bc(Ya, Yb):
        w = math.sqrt(H - z_top)
        g_H = Yb[0] * g_s
        a3 = 4.0 * k * g_H**2 / (3.0 * Ad2)
        a4 = (mu_s - mu) * g_H / (2.0 * Ad2)
        slope = -(1.5 * a3 * w + 2.0 * a4 * w**2) * H / g_s
        return np.array([Ya[0], Yb[1] - slope, Ya[2]])

    x = np.linspace(0.0, z_top / H, 401)
    g0 = np.sqrt(1.0 - x) * (mu - mu_s) / (b * mu) * (1.0 - np.exp(-x * H / (2 * d)))
    u0 = np.cumsum(g0) * (x[1] - x[0])
    sol = solve_bvp(rhs, bc, x, np.vstack([g0, np.gradient(g0, x), u0]), tol=tol,
                    max_nodes=200_000)
    assert sol.status == 0, sol.message
    z_out = np.asarray(z_out, dtype=float)
    assert np.all(z_out <= z_top)
    x_out = z_out / H
    Y = sol.sol(x_out)
    return Y[2] * g_s * H * mu, Y[0] * g_s


@pytest.fixture(scope="module")
def layer():
    return calib.Incline()


def _heights(scene, k):
    return np.linspace(0.0, float(scene.H), k)


def test_the_layer_matches_an_independent_solve_bvp_in_z(layer):
    z = np.linspace(0.0, 0.99 * float(layer.H), 17)
    sol = calib.solve(layer, GLASS, jnp.asarray(z), model="steady")
    u_ref, g_ref = incline_bvp(layer, GLASS, z)
    assert calib.Status(int(sol.status)) == calib.Status.SUCCESS
    assert np.max(np.abs(np.asarray(sol.u) - u_ref)) < 1e-7 * float(np.max(u_ref))
    assert np.max(np.abs(np.asarray(sol.g) - g_ref)) < 1e-6 * float(np.max(g_ref))
    sol = calib.solve(layer, GLASS, jnp.linspace(0.0, layer.H, 5), model="steady")
    # mu = tan(theta) everywhere, the free surface included (tau / P is 0 / 0 there).
    np.testing.assert_allclose(np.asarray(sol.mu), math.tan(float(layer.theta)), rtol=1e-14)
    assert float(sol.P[-1]) == 0.0


def test_convergence_is_spectral_through_the_free_surface(layer):
    """In s = sqrt(1 - z / H) the error falls geometrically with the degree: the free
    surface's (H - z)^(3/2) does not make it algebraic (in z it would be ~n^-3)."""
    z = jnp.asarray(_heights(layer, 9))
    u = {n: np.asarray(calib.solve(layer, GLASS, z, model=calib.Steady(n=n)).u)
         for n in (24, 32, 48, 64)}
    scale = float(np.max(np.abs(u[64])))
    errors = [float(np.max(np.abs(u[n] - u[64]))) / scale for n in (24, 32, 48)]
    print("incline: relative error at n = 24, 32, 48:", errors)
    assert errors[-1] < 1e-11
    # Geometric: 8 more nodes gain at least a factor 20, 16 more at least 400 (measured
    # 120 and 1.6e4: 2.5e-6, 2.1e-8, 1.3e-12).
    assert errors[1] < errors[0] / 20 and errors[2] < errors[1] / 400


def test_h_stop_is_where_the_layer_stops():
    """Below H_stop = pi A d / (2 sqrt(tan(theta) - mu_s)) (linear stability of g = 0,
    exact: no steady flow exists below it) the solver ends arrested (NO_FLOW), above it
    it flows, and the amplitude grows linearly from zero at the threshold."""
    theta = math.radians(25.0)
    hs = float(calib.h_stop(GLASS, theta, d=0.8e-3))
    assert hs == pytest.approx(math.pi * 0.48 * 0.8e-3 / (2 * math.sqrt(math.tan(theta) - 0.382)))
    peak = {}
    for f in (0.97, 1.02, 1.04):
        scene = calib.Incline(H=f * hs, theta=theta)
        sol = calib.solve(scene, GLASS, jnp.linspace(0.0, scene.H, 5), model="steady",
                          throw=False)
        status = calib.Status(int(sol.status))
        assert status == (calib.Status.NO_FLOW if f < 1 else calib.Status.SUCCESS), f
        peak[f] = float(jnp.max(sol.g))
    assert peak[0.97] == 0.0
    # Supercritical: g_max proportional to H - H_stop near the threshold (ratio 2 for 2x).
    assert peak[1.04] / peak[1.02] == pytest.approx(2.0, rel=0.05)
    # Below yield the layer never flows, whatever its thickness.
    assert float(calib.h_stop(GLASS, math.atan(0.3), d=0.8e-3)) == math.inf
    deep = calib.Incline(H=200 * 0.8e-3, theta=math.atan(0.3))
    sol = calib.solve(deep, GLASS, jnp.linspace(0.0, deep.H, 3), model="steady", throw=False)
    assert calib.Status(int(sol.status)) == calib.Status.NO_FLOW


def test_h_stop_does_not_depend_on_b_and_takes_arrays():
    theta = jnp.radians(jnp.array([22.0, 25.0, 30.0]))
    a = calib.h_stop(dict(A=0.5, mu_s=0.38), theta, d=1e-3)
    b = calib.h_stop(dict(A=0.5, mu_s=0.38, b=3.0), theta, d=1e-3)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert bool(jnp.all(jnp.diff(a) < 0))  # steeper slopes flow in thinner layers


def test_a_local_fluidity_base_always_flows():
    """g = g_loc > 0 at a base above yield: no H_stop, a thin layer flows (against the
    same shooting with g(0) = g_loc is not needed: the threshold test is enough)."""
    # Near the yield angle, so that half of H_stop (4.2 d) is still two grains deep.
    hs = float(calib.h_stop(GLASS, math.radians(22.5), d=0.8e-3))
    scene = calib.Incline(H=0.5 * hs, theta=math.radians(22.5),
                          g_bottom=calib.LocalFluidity())
    sol = calib.solve(scene, GLASS, jnp.linspace(0.0, scene.H, 5), model="steady")
    assert float(sol.u[-1]) > 0.0


def test_incline_refuses_transients_and_bad_input(layer):
    with pytest.raises(NotImplementedError, match="free surface"):
        calib.simulate(layer, GLASS, jnp.linspace(0.0, layer.H, 3), jnp.array([0.01]))
    with pytest.raises(NotImplementedError, match="free surface"):
        calib.choose_model(layer, GLASS, jnp.array([0.01]))
    with pytest.raises(ValueError, match="theta"):
        calib.Incline(theta=2.0)
    with pytest.raises(ValueError, match="theta"):
        calib.Incline(theta="25deg")
    with pytest.raises(ValueError, match="theta"):
        calib.h_stop(GLASS, 95.0, d=1e-3)
    with pytest.raises(ValueError, match="d"):
        calib.h_stop(GLASS, 0.4, d=-1.0)
    with pytest.raises(ValueError, match="y"):
        calib.simulate(layer, GLASS, jnp.array([0.0, 2.0 * layer.H]))


def _profile(scene, params, sd_fraction, seed, k=12):
    y = np.linspace(0.05, 0.95, k) * float(scene.H)
    u = np.asarray(calib.simulate(scene, params, jnp.asarray(y), model="steady"))
    sd = sd_fraction * float(u.max())
    rng = np.random.default_rng(seed)
    return calib.Data(scene, y, u + sd * rng.standard_normal(u.size), sigma=sd)


def _h_stop_data(params, seed, degrees=(22.0, 24.0, 26.0, 28.0, 30.0), rel=0.03):
    theta = np.radians(degrees)
    hs = np.asarray(calib.h_stop(params, theta, d=0.8e-3))
    rng = np.random.default_rng(seed)
    return calib.HStopData(theta, hs * (1 + rel * rng.standard_normal(hs.size)), rel * hs,
                           d=0.8e-3)


@pytest.mark.heavy
def test_one_profile_leaves_a_ridge_that_h_stop_data_remove(layer):
    """One profile's shape fixes H / H_stop ~ A^2 / (tan(theta) - mu_s) and its amplitude
    (tan(theta) - mu_s) / b, so (A^2, tan(theta) - mu_s, b) -> lambda (...) leaves it
    unchanged: the identifiability check says so and names the incline's remedies (not
    the wall stress: the base stress is tan(theta) Pw whatever the material). H_stop at
    five angles (3 % error) pins A and mu_s; with the profile, b follows."""
    prof = _profile(layer, GLASS, 0.01, 0)
    with pytest.raises(calib.NotIdentifiableError, match="second inclination") as err:
        calib.fit(prof, infer=("A", "mu_s", "b"), method="map", progress=False)
    assert "wall shear stress" not in str(err.value)
    hs = _h_stop_data(GLASS, 1)
    fit = calib.fit([prof, hs], infer=("A", "mu_s", "b"), method="map", progress=False)
    for name, true in GLASS.items():
        draws = np.asarray(fit.posterior["posterior"][name]).ravel()
        lo, hi = np.quantile(draws, [0.003, 0.997])
        assert lo < true < hi, (name, lo, hi)
        assert np.std(draws) < 0.1 * true, name  # identified, not prior-wide


def test_h_stop_data_check_their_input():
    with pytest.raises(ValueError, match="theta"):
        calib.HStopData([30.0], [5e-3], 1e-4, d=1e-3)  # degrees, not radians
    with pytest.raises(ValueError, match="h_stop"):
        calib.HStopData([0.5, 0.6], [5e-3], 1e-4, d=1e-3)
    with pytest.raises(ValueError, match="sigma"):
        calib.HStopData([0.5], [5e-3], 0.0, d=1e-3)
    with pytest.raises(ValueError, match="`d`"):
        calib.HStopData([0.5], [5e-3], 1e-4, d=0.0)


def test_an_incline_round_trips_through_its_files(layer, tmp_path):
    prof = _profile(calib.Incline(theta=0.45, H=30 * 0.8e-3), GLASS, 0.01, 2, k=6)
    path = prof.to_csv(tmp_path / "incline.csv")
    back = calib.Data.read(path)
    assert type(back.scene) is calib.Incline
    assert float(back.scene.theta) == 0.45 and float(back.scene.H) == pytest.approx(0.024)
    assert type(back.scene.g_bottom) is calib.ZeroFluidity
    np.testing.assert_allclose(back.u, prof.u, rtol=1e-15)


def test_h_stop_data_alone_give_a_and_mu_s(tmp_path):
    """H_stop at five angles: A and mu_s, with b given (it does not enter: any value)."""
    hs = _h_stop_data(GLASS, 4)
    fit = calib.fit(hs, infer=("A", "mu_s"), known=dict(b=2.0),
                    method=calib.MAP(num_draws=1000), progress=False)
    for name in ("A", "mu_s"):
        draws = np.asarray(fit.posterior["posterior"][name]).ravel()
        assert np.quantile(draws, 0.003) < GLASS[name] < np.quantile(draws, 0.997), name
    paths = fit.plot(tmp_path)
    assert any(p.endswith("posterior_predictive.png") for p in paths)
    assert list(fit.summary().index) == ["A", "mu_s"]
