"""Independent SciPy discretisations of the NGF scenes, for checking calib's solvers.

Nothing here uses calib's numerics: steady states come from `scipy.integrate.solve_bvp`
(4th-order collocation with adaptive mesh) and quasi-static transients from second-order
finite differences on a uniform grid with `solve_ivp` (BDF), Richardson-extrapolated
between two grids to fourth order. Only the scene and parameter values are shared.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_bvp, solve_ivp
from scipy.sparse import diags


def _numbers(scene, params):
    return dict(
        d=float(scene.d), rho_s=float(scene.rho_s), rho=float(scene.phi * scene.rho_s),
        grav=float(scene.grav), H=float(scene.H), Pw=float(scene.Pw),
        A=float(params["A"]), mu_s=float(params["mu_s"]), b=float(params["b"]),
        t0=float(params.get("t0", 1e-3)),
    )


def _pressure(c, y):
    return c["Pw"] + c["rho"] * c["grav"] * (c["H"] - y)


def _source(c, g, mu, P):
    """(mu_s - mu) g + b sqrt(rho_s d^2 / P) mu g^2 (so that A^2 d^2 g'' = source)."""
    return (c["mu_s"] - mu) * g + c["b"] * np.sqrt(c["rho_s"] * c["d"] ** 2 / P) * mu * g**2


def steady_bvp(scene, params, y_out, *, tol=1e-8, guess=None):
    """Steady velocity at y_out by solve_bvp. Returns (u(y_out), stress scalar).

    The unknown scalar is tau_w (shear, U given) or tau0 = tau(0) (channel, u(H) = 0).
    `guess`: optional (y, g, tau) starting point (only picks the branch).
    """
    c = _numbers(scene, params)
    H = c["H"]
    shear = hasattr(scene, "U")
    G = 0.0 if shear else float(scene.G)
    u_wall = float(scene.U) if shear else 0.0
    g_s = np.sqrt(c["Pw"] / (c["rho_s"] * c["d"] ** 2))
    u_s = u_wall if shear else g_s * H
    lam2 = (c["A"] * c["d"] / H) ** 2

    def rhs(s, Y, p):
        y = s * H
        g, h, u = Y
        tau = p[0] * c["Pw"] - G * y
        P = _pressure(c, y)
        mu = np.abs(tau) / P
        return np.vstack([h, _source(c, g * g_s, mu, P) / g_s / lam2, g * g_s * tau / P * H / u_s])

    def bc(Ya, Yb, p):
        return np.array([Ya[1], Yb[1], Ya[2], Yb[2] - u_wall / u_s])

    s = np.linspace(0, 1, 401)
    if guess is not None:
        yg, gg, tg = guess
        g0 = np.interp(s * H, yg, gg) / g_s
        p0 = tg / c["Pw"]
    elif shear:
        g0 = np.exp((s - 1) * H / (3 * c["d"])) * 1e-3
        p0 = c["mu_s"] * 1.4
    else:  # the end of a coarse finite-difference transient picks the flowing branch
        yg, gg, tg = _fd_steady_guess(scene, params)
        g0 = np.interp(s * H, yg, gg) / g_s
        p0 = tg / c["Pw"]
    h0 = np.gradient(g0, s)
    u0 = np.interp(s, [0, 1], [0, u_wall / u_s]) if shear else 0.1 * np.sin(np.pi * s)
    sol = solve_bvp(rhs, bc, s, np.vstack([g0, h0, u0]), p=[p0], tol=tol, max_nodes=200000)
    if not sol.success:
        raise RuntimeError(f"solve_bvp failed: {sol.message}")
    return sol.sol(np.asarray(y_out) / H)[2] * u_s, sol.p[0] * c["Pw"]


def _fd_steady_guess(scene, params, m=200, t_end=0.5):
    g_init = 1e-2 * np.sqrt(float(scene.Pw) / (float(scene.rho_s) * float(scene.d) ** 2))
    y, g, tau0 = _fd_transient(scene, params, np.array([t_end]), None, m, g_init, 1e-6,
                               nodal=True)
    return y, g[-1], tau0[-1]


def _fd_transient(scene, params, t_out, y_out, m, g_init, rtol, nodal=False):
    c = _numbers(scene, params)
    H = c["H"]
    shear = hasattr(scene, "U")
    G = 0.0 if shear else float(scene.G)
    y = np.linspace(0.0, H, m + 1)
    h = H / m
    P = _pressure(c, y)
    w = np.full(m + 1, h)
    w[[0, -1]] = h / 2  # trapezoid
    # Second difference with ghost nodes for g' = 0 at both walls.
    lap = diags([np.ones(m), -2 * np.ones(m + 1), np.ones(m)], [-1, 0, 1]).tolil()
    lap[0, 1] = 2.0
    lap[m, m - 1] = 2.0
    lap = (lap / h**2).tocsr()
    diff = (c["A"] * c["d"]) ** 2

    def stress(g):
        int_g = np.dot(w, g / P)
        if shear:
            return np.full_like(y, float(scene.U) / int_g)
        return G * np.dot(w, g * y / P) / int_g - G * y

    def rhs(t, g):
        mu = np.abs(stress(g)) / P
        return (diff * (lap @ g) - _source(c, g, mu, P)) / c["t0"]

    # The stress integrals couple every node: the Jacobian is dense.
    sol = solve_ivp(rhs, (0.0, t_out[-1]), np.full(m + 1, g_init), method="BDF",
                    t_eval=t_out, rtol=rtol, atol=rtol * g_init * 1e-6)
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    if nodal:
        return y, sol.y.T, np.array([stress(g)[0] for g in sol.y.T])
    idx = np.rint(np.asarray(y_out) / h).astype(int)
    if not np.allclose(y[idx], y_out, rtol=0, atol=1e-12 * H):
        raise ValueError("y_out must be nodes of the coarse grid (multiples of H / m)")
    out = []
    for g in sol.y.T:
        gamma = g * stress(g) / P
        u = np.concatenate([[0.0], np.cumsum(0.5 * h * (gamma[1:] + gamma[:-1]))])
        out.append(u[idx])
    return np.array(out)


def quasistatic_fd(scene, params, t_out, y_out, *, m=400, g_init=None, rtol=1e-10,
                   richardson=True):
    """Quasi-static transient velocity (len(t), len(y)) by FD on m cells (second order);
    with `richardson`, extrapolated from m and 2m cells (fourth order)."""
    if g_init is None:
        g_init = 1e-2 * np.sqrt(float(scene.Pw) / (float(scene.rho_s) * float(scene.d) ** 2))
    t_out = np.asarray(t_out, dtype=float)
    coarse = _fd_transient(scene, params, t_out, y_out, m, g_init, rtol)
    if not richardson:
        return coarse
    fine = _fd_transient(scene, params, t_out, y_out, 2 * m, g_init, rtol)
    return (4 * fine - coarse) / 3
