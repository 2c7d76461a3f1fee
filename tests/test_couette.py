"""calib.Couette, the annular Couette cell: an independent discretisation, spectral
convergence, the uniform-fluidity limit, fits, files, the quasi-static transient and
bad input."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_bvp
from scipy.stats import linregress

import calib

GLASS = dict(A=0.48, mu_s=0.382, b=0.938)  # Henann & Kamrin's glass beads


@pytest.fixture(scope="module")
def cell():
    return calib.Couette()


def _radii(scene, k):
    return np.linspace(float(scene.R_in), float(scene.R_out), k)


def couette_bvp(scene, params, r_out, *, tol=1e-10):
    """The steady cell by scipy's solve_bvp, written out again from the equations (no calib
    numerics): on s = (r - R_in) / gap, unknowns g / g_s, d(g / g_s)/ds, omega / omega_in
    and the parameter tau_in / (mu_s Pw). Returns (v(r_out), tau_in)."""
    d, rho_s, Pw = float(scene.d), float(scene.rho_s), float(scene.Pw)
    R1, R2, V = float(scene.R_in), float(scene.R_out), float(scene.V)
    A, mu_s, b = (float(params[k]) for k in ("A", "mu_s", "b"))
    gap, w_s = R2 - R1, V / R1
    g_s = np.sqrt(Pw / (rho_s * d**2))
    beta = b * np.sqrt(rho_s * d**2 / Pw)
    kinds = tuple(type(getattr(scene, w)).__name__ for w in ("g_bottom", "g_top"))

    def rhs(s, Y, p):
        r = R1 + gap * s
        g, h, _ = Y
        mu = p[0] * mu_s * (R1 / r) ** 2  # tau = tau_in (R_in / r)^2, P = Pw
        G = g * g_s
        source = (mu_s - mu) * G + beta * mu * G**2  # = A^2 d^2 (g'' + g' / r)
        return np.vstack([h, -gap * h / r + gap**2 * source / ((A * d) ** 2 * g_s),
                          -gap * G * mu / (r * w_s)])  # -r d(omega)/dr = g mu

    def wall(kind, Y, tau):
        if kind == "ZeroFlux":
            return Y[1]
        mu = tau / Pw
        g_loc = g_s * (mu - mu_s) / (b * mu) if mu > mu_s else 0.0
        return Y[0] - (0.0 if kind == "ZeroFluidity" else g_loc / g_s)

    def bc(Ya, Yb, p):
        tau_in = p[0] * mu_s * Pw
        return np.array([wall(kinds[0], Ya, tau_in), wall(kinds[1], Yb, tau_in * (R1 / R2) ** 2),
                         Ya[2] - 1.0, Yb[2]])

    s = np.linspace(0.0, 1.0, 801)
    band = np.exp(-s * gap / (3 * d))  # a band at the inner wall picks the branch
    Y0 = np.vstack([1e-2 * band, np.gradient(1e-2 * band, s), band * (1 - s)])
    sol = solve_bvp(rhs, bc, s, Y0, p=[1.15], tol=tol, max_nodes=500000)
    assert sol.success, sol.message
    r_out = np.asarray(r_out)
    return r_out * w_s * sol.sol((r_out - R1) / gap)[2], sol.p[0] * mu_s * Pw


@pytest.mark.parametrize("walls", [
    (calib.ZeroFlux(), calib.ZeroFlux()),
    (calib.LocalFluidity(), calib.ZeroFluidity()),
])
def test_agrees_with_scipy_solve_bvp(walls):
    """Two materials per wall pair, every kind of wall condition; the LocalFluidity inner
    wall is above yield (tau_in / Pw = 0.44 > mu_s = 0.382), so g_loc > 0 there.
    (Measured also with g = 0 at both walls: 8e-13 of V.)"""
    scene = calib.Couette(g_bottom=walls[0], g_top=walls[1])
    r = _radii(scene, 41)
    V = float(scene.V)
    for params in (GLASS, dict(A=0.83, mu_s=0.205, b=1.35)):
        v_ref, tau_ref = couette_bvp(scene, params, r)
        sol = calib.solve(scene, params, jnp.asarray(r), model="steady")
        # Measured: 2e-13 to 8e-13 of V; tau_in to 2e-13.
        assert np.abs(np.asarray(sol.u) - v_ref).max() < 1e-9 * V
        assert float(sol.tau[0]) == pytest.approx(tau_ref, rel=1e-9)
        np.testing.assert_allclose(np.asarray(sol.tau), tau_ref * (r[0] / r) ** 2, rtol=1e-9)
        assert sol.u[0] == pytest.approx(V, rel=1e-12) and abs(float(sol.u[-1])) < 1e-12 * V


def test_error_falls_geometrically_with_the_degree(cell):
    """log(error) linear in n (spectral convergence), and the coarse degrees flagged."""
    r = jnp.asarray(_radii(cell, 41))
    V = float(cell.V)
    ref = calib.solve(cell, GLASS, r, model="steady")  # n = 32: 2e-13 of V from n = 64
    degrees = [12, 16, 20, 24]
    errors, status = [], []
    for n in degrees:
        sol = calib.solve(cell, GLASS, r, model=calib.Steady(n=n), throw=False)
        errors.append(np.abs(np.asarray(sol.u - ref.u)).max() / V)
        status.append(calib.Status(int(sol.status)))
    # Measured: 3.7e-4, 9.8e-6, 1.6e-7, 1.7e-9 of V: 0.45 digits per degree.
    fit = linregress(degrees, np.log10(errors))
    algebraic = linregress(np.log10(degrees), np.log10(errors))
    assert fit.rvalue**2 > 0.99 and fit.rvalue**2 > algebraic.rvalue**2, errors
    assert fit.slope < -0.4, errors
    assert errors[-1] < 1e-8
    # The resolution check: the ones far off are UNDERRESOLVED, the fine ones succeed.
    assert all(s == calib.Status.UNDERRESOLVED for s, e in zip(status, errors, strict=True)
               if e > 1e-4), (status, errors)
    assert status[-2:] == [calib.Status.SUCCESS] * 2 and int(ref.status) == 0


def test_large_A_tends_to_uniform_fluidity_and_the_newtonian_profile(cell):
    """A -> infinity with zero-flux walls: g -> a uniform g0, so omega follows the
    Newtonian Couette profile v = V (R_in / r) (R_out^2 - r^2) / (R_out^2 - R_in^2), and
    the fluidity equation integrated over the gap (r dr) fixes tau_in: <mu> - mu_s =
    b sqrt(rho_s d^2 / Pw) <mu> g0 with <mu> = tau_in m, m = R_in^2 ln(R_out / R_in) /
    (Pw (R_out^2 - R_in^2) / 2), and g0 tau_in (1 - R_in^2 / R_out^2) / (2 Pw) = V / R_in
    from the wall speed: tau_in = mu_s / m + b sqrt(rho_s d^2 / Pw) 2 Pw V / (R_in (1 -
    R_in^2 / R_out^2)). The corrections are O(1 / A^2)."""
    R1, R2, V, P = float(cell.R_in), float(cell.R_out), float(cell.V), float(cell.Pw)
    r = _radii(cell, 41)
    mu_s, b = GLASS["mu_s"], GLASS["b"]
    m = R1**2 * np.log(R2 / R1) / (P * (R2**2 - R1**2) / 2)
    beta = b * np.sqrt(float(cell.rho_s) * float(cell.d) ** 2 / P)
    tau_limit = mu_s / m + beta * 2 * P * V / (R1 * (1 - R1**2 / R2**2))
    v_limit = V * (R1 / r) * (R2**2 - r**2) / (R2**2 - R1**2)
    A = np.array([10.0, 20.0, 40.0, 80.0])
    dv, dtau = [], []
    for a in A:
        sol = calib.solve(cell, dict(GLASS, A=a), jnp.asarray(r), model="steady")
        dv.append(np.abs(np.asarray(sol.u) - v_limit).max() / V)
        dtau.append(abs(float(sol.tau[0]) / tau_limit - 1))
    # Measured: dv = 4.4e-2, 1.1e-2, 2.9e-3, 7.2e-4; dtau = 2.8e-2 ... 4.5e-4.
    for err in (dv, dtau):
        order = -linregress(np.log(A), np.log(err)).slope
        assert order == pytest.approx(2.0, abs=0.1), err
    assert dv[-1] < 1e-3 and dtau[-1] < 1e-3


def _synthetic(scene, truth, n=25, noise=0.01, seed=0, wall=None):
    """n readings across the gap with Gaussian noise `noise` x V; `wall`: relative sd of a
    measured inner-wall stress."""
    rng = np.random.default_rng(seed)
    # Readings where the band is (the velocity falls to 1e-9 V by the outer wall).
    r = np.linspace(float(scene.R_in), float(scene.R_in) + 12 * float(scene.d), n + 1)[1:]
    sol = calib.solve(scene, truth, jnp.asarray(r), model="steady")
    sigma = noise * float(scene.V)
    kw = {}
    if wall:
        tau = float(sol.tau[0] * (r[0] / float(scene.R_in)) ** 2)  # the inner wall's
        kw = dict(wall_stress=tau * (1 + wall * rng.standard_normal()),
                  wall_stress_sigma=wall * tau)
    return calib.Data(scene, r, np.asarray(sol.u) + sigma * rng.standard_normal(n),
                      sigma=sigma, **kw)


def test_steady_fit_recovers_A_and_mu_s_with_the_wall_stress(cell):
    """One steady profile fixes mu_s / A^2 only (MODEL.md, "Identifiability"); its
    inner-wall stress (the torque) measured to 0.2 % separates them. One fit of the
    profile with its torque (MAP + Laplace) recovers A and mu_s. (A joint fit of a profile
    without and one with a wall stress is test_checks.py's `pair_fits`.)"""
    torque = _synthetic(cell, GLASS, seed=2, wall=0.002)
    tau_in = float(calib.solve(cell, GLASS, jnp.asarray([float(cell.R_in)])).tau[0])
    assert torque.wall_stress == pytest.approx(tau_in, rel=0.01)
    fit = calib.fit(torque, infer=("A", "mu_s"), known=dict(b=GLASS["b"]),
                    method=calib.MAP(num_draws=400), progress=False)
    post = fit.posterior["posterior"]
    # Measured: A = 0.4816 +- 0.0062, mu_s = 0.3820 +- 0.0009 (truth 0.48, 0.382).
    for name in ("A", "mu_s"):
        x = np.asarray(post[name]).ravel()
        assert abs(x.mean() - GLASS[name]) < 3 * x.std(), (name, x.mean(), x.std())
        # Identified, not a ridge: the log-normal prior alone has sd ~ 55 % of the median.
        assert x.std() < 0.02 * GLASS[name], (name, x.std())
    assert fit.diagnostics["solver_failures"] == 0


def test_scene_file_round_trip(tmp_path):
    scene = calib.Couette(R_in=0.03, R_out=0.05, V=2e-4, Pw=90.0,
                          g_bottom=calib.LocalFluidity())
    r = np.linspace(0.03, 0.05, 7)
    data = calib.Data(scene, r, np.linspace(2e-4, 0.0, 7), sigma=1e-6, wall_stress=35.0,
                      wall_stress_sigma=0.1)
    path = data.to_csv(tmp_path / "cell.csv")
    assert 'kind = "couette"' in path.with_suffix(".toml").read_text()
    back = calib.Data.read(path)
    assert isinstance(back.scene, calib.Couette)
    for name in calib.Couette.toml_fields + ("H",):
        assert float(getattr(back.scene, name)) == float(getattr(scene, name)), name
    assert isinstance(back.scene.g_bottom, calib.LocalFluidity)
    assert isinstance(back.scene.g_top, calib.ZeroFlux)
    np.testing.assert_array_equal(back.y, r)
    assert (back.wall_stress, back.wall_stress_sigma) == (35.0, 0.1)
    # A field of another scene is refused by name.
    bad = tmp_path / "bad.toml"
    bad.write_text('[scene]\nkind = "couette"\nH = 0.02\n')
    with pytest.raises(ValueError, match=r"unknown couette fields \['H'\]"):
        calib.Data.read(path, scene=bad)


def test_quasistatic_start_up_settles_on_the_steady_state(cell):
    r = jnp.asarray(_radii(cell, 41))
    t = jnp.array([0.0, 0.05, 2.0])
    sol = calib.solve(cell, GLASS, r, t, model="quasistatic")  # n = 24
    steady = calib.solve(cell, GLASS, r, model="steady")  # n = 32
    g_init = 1e-2 * float(cell.g_scale())
    np.testing.assert_allclose(np.asarray(sol.g[0]), g_init, rtol=1e-10)
    # The wall speed holds at every time; after 2000 t0 the steady state is reached.
    np.testing.assert_allclose(np.asarray(sol.u[:, 0]), float(cell.V), rtol=1e-10)
    assert np.abs(np.asarray(sol.u[-1] - steady.u)).max() < 1e-6 * float(cell.V)
    assert float(sol.tau[-1, 0]) == pytest.approx(float(steady.tau[0]), rel=1e-6)
    # In between the band is still forming: further from the steady state.
    assert np.abs(np.asarray(sol.u[1] - steady.u)).max() > 1e-3 * float(cell.V)


def test_inertial_start_up_keeps_the_torque_balance_and_ends_on_the_steady_state(cell):
    """The inertial model on the annulus's operators: once momentum has relaxed it carries
    the quasi-static (torque-balanced) stress, tau r^2 uniform, which only a right
    -(1/r^2) d(r^2 tau)/dr gives, and it ends on the steady profile."""
    r = jnp.asarray(_radii(cell, 41))
    t = jnp.array([0.0005, 0.01, 0.05, 2.0])
    V = float(cell.V)
    inertial = calib.solve(cell, GLASS, r, t, model="inertial")  # n = 32
    qs = calib.solve(cell, GLASS, r, t, model="quasistatic")
    steady = calib.solve(cell, GLASS, r, model="steady")
    assert inertial.model == "inertial" and bool(jnp.all(inertial.status == 0))
    diff = np.abs(np.asarray(inertial.u - qs.u)).max(axis=1) / V
    # Measured: 0.65, 1.7e-3, 4.1e-5, 8.2e-7; 8.2e-7 V from the steady profile; tau r^2
    # uniform to 2e-9, tau_in to 7e-10 of the steady one.
    assert diff[0] > 0.3  # the inner wall is still ramping up (39 % of V at 0.5 ms)
    assert diff[1] < 5e-3 and diff[2] < 1e-4 and diff[3] < 3e-6
    assert np.abs(np.asarray(inertial.u[-1] - steady.u)).max() < 3e-6 * V
    torque = np.asarray(inertial.tau[-1]) * np.asarray(r) ** 2
    assert np.ptp(torque) < 1e-7 * torque.mean()
    assert float(inertial.tau[-1, 0]) == pytest.approx(float(steady.tau[0]), rel=1e-7)


def test_inertial_cell_of_large_radius_is_the_planar_shear(cell):
    """With R_in = 1000 gaps the cell is a planar shear layer without gravity (mirrored:
    its inner wall moves) up to O(gap / R_in): checked during the momentum transient,
    where the inertial and quasi-static start-ups differ."""
    planar = calib.Shear(grav=1e-12, Pw=float(cell.Pw), U=float(cell.V))
    H, V = float(planar.H), float(cell.V)
    big = calib.Couette(R_in=1e3 * H, R_out=1e3 * H + H, Pw=float(cell.Pw), V=V)
    s = np.linspace(0.0, H, 21)
    t = jnp.array([0.001, 0.003])
    u_planar = calib.simulate(planar, GLASS, jnp.asarray(H - s), t, model="inertial")
    u_cell = calib.simulate(big, GLASS, jnp.asarray(big.R_in + s), t, model="inertial")
    u_qs = calib.simulate(big, GLASS, jnp.asarray(big.R_in + s), t, model="quasistatic")
    # Measured: 3.7e-5 and 1.2e-4 V apart; 0.46 and 0.060 V from the quasi-static run.
    assert np.abs(np.asarray(u_cell - u_planar)).max() < 1e-3 * V
    assert np.abs(np.asarray(u_cell - u_qs)).max(axis=1).min() > 0.03 * V


def test_models_it_lacks_refuse_by_name(cell):
    r = jnp.asarray(_radii(cell, 5))
    # The refusal and its reason come from the scene (`pinn`, `pinn_refusal`).
    with pytest.raises(ValueError, match=r"planar scenes only, not calib.Couette: .*polar"):
        calib.pinn_forward(cell, GLASS)
    data = calib.Data(cell, np.asarray(r), np.zeros(5), sigma=1e-6)
    with pytest.raises(ValueError, match=r"experiment 0\): the PINN takes the planar scenes "
                                         r"only, not calib.Couette: .*calib.MAP"):
        calib.fit(data, known=dict(mu_s=GLASS["mu_s"], b=GLASS["b"]),
                  method=calib.PINN(adam_steps=2, lbfgs_steps=2), progress=False)
    with pytest.raises(ValueError, match="not calib.Couette"):
        calib.pinn_estimate(data, ("A",), dict(mu_s=GLASS["mu_s"], b=GLASS["b"]))


def test_bad_input_names_the_argument(cell):
    with pytest.raises(ValueError, match="`R_out` must exceed `R_in`"):
        calib.Couette(R_in=0.05, R_out=0.05)
    with pytest.raises(ValueError, match="`R_out` must exceed `R_in`"):
        calib.Couette(R_in=0.05, R_out=0.04)
    with pytest.raises(ValueError, match="`R_in` must be positive"):
        calib.Couette(R_in=-0.01)
    with pytest.raises(ValueError, match="`V` must be positive"):
        calib.Couette(V=-1e-4)
    with pytest.raises(ValueError, match="`V` must be a real number"):
        calib.Couette(V="fast")
    outside = np.array([float(cell.R_in) * 0.9, float(cell.R_out)])
    with pytest.raises(ValueError, match=r"`y` must lie in \[R_in, R_out\] = \[0.024, 0.044\]"):
        calib.simulate(cell, GLASS, outside)
    with pytest.raises(ValueError, match=r"`y` must lie in \[R_in, R_out\]"):
        calib.Data(cell, outside, np.zeros(2), sigma=1e-6)
    with pytest.raises(ValueError, match=r"`y` must lie in \[R_in, R_out\]"):
        calib.Data(cell, [float(cell.R_out) * 1.01], [0.0], sigma=1e-6)


@pytest.mark.heavy
def test_nuts_interval_holds_the_truth_and_sbc_takes_the_radii(cell):
    """NUTS (a small budget) on one profile, A inferred: the truth lies in the 94 % HDI,
    with no divergences or failed solves and a misfit check that stays quiet. Then
    calib.sbc of the same design (radii in [R_in, R_out]; it used to solve at H, the gap,
    which is no radius of the cell, and refused), one data set drawn from the prior and
    fitted with the programs just compiled (test_calibration.py holds the statistical
    SBC of the method)."""
    data = _synthetic(cell, GLASS, seed=3)
    known = dict(mu_s=GLASS["mu_s"], b=GLASS["b"])
    method = calib.NUTS(num_warmup=100, num_samples=100, num_chains=2)
    fit = calib.fit(data, known=known, method=method, progress=False)
    lo, hi = fit.interval("A")
    # Measured: [0.4619, 0.4879] around 0.48 (seed 3), R-hat 1.025 at this budget.
    assert lo < GLASS["A"] < hi and hi - lo < 0.1 * GLASS["A"], (lo, hi)
    diag = fit.diagnostics
    assert diag["divergences"] == 0 and diag["solver_failures"] == 0
    assert diag["rhat"]["A"] < 1.1
    assert not fit.misfit[0]["flagged"]

    result = calib.sbc(cell, data.y, known=known, n_datasets=1, method=method, seed=1,
                       progress=False)
    assert result.seconds.size == 1 and result.skipped == 0
    assert result.coverage["A"] == 1.0, (result.truth, result.lower, result.upper)
    assert 0.05 < result.rank["A"][0] < 0.95, result.rank
    assert not result.misfit_flagged[0], result.misfit_p


@pytest.mark.heavy
def test_inner_wall_slip_is_recovered(cell):
    """Slip at the moving (inner) wall, `calib.InferSlip()`: the first layer moves at a
    fraction s of V. Readings made by a cell whose wall turns at 0.85 V (built anew, not
    by the slip code), fitted with the no-slip cell: s and A come back."""
    made = calib.Couette(V=0.85 * float(cell.V))
    data = _synthetic(made, GLASS, seed=4)
    data = calib.Data(cell, data.y, data.u, sigma=data.sigma, slip=calib.InferSlip())
    fit = calib.fit(data, known=dict(mu_s=GLASS["mu_s"], b=GLASS["b"]),
                    method=calib.MAP(num_draws=400), progress=False)
    # Measured: slip [0.8315, 0.8641], A [0.4595, 0.4951].
    lo, hi = fit.interval("slip")
    assert lo < 0.85 < hi and hi - lo < 0.05, (lo, hi)
    lo, hi = fit.interval("A")
    assert lo < GLASS["A"] < hi, (lo, hi)
