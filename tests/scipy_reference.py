"""Independent SciPy discretisations of the NGF scenes, for checking calib's solvers.

Nothing here uses calib's numerics: steady states come from `scipy.integrate.solve_bvp`
(4th-order collocation with adaptive mesh) and quasi-static transients from second-order
finite differences on a uniform grid with `solve_ivp` (BDF, or Radau where BDF breaks
down), Richardson-extrapolated between two grids to fourth order. Only the scene and
parameter values are shared, and the kind of fluidity condition at each wall (read from
the type name of the scene's `g_bottom` / `g_top`: zero flux g' = 0, zero fluidity g = 0,
or the local rheology g = g_loc(|tau| / P) at the wall, written out again here).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.integrate import solve_bvp, solve_ivp
from scipy.sparse import diags

STIFF_METHODS = ("BDF", "Radau")  # tried in turn (see _stiff_solve)
_KINDS = {"ZeroFlux": "flux", "ZeroFluidity": "zero", "LocalFluidity": "local"}


def _conditions(scene):
    """("flux" | "zero" | "local") at the bottom and top wall."""
    return tuple(_KINDS[type(getattr(scene, w)).__name__] for w in ("g_bottom", "g_top"))


def _g_loc(c, tau, P):
    """The local rheology sqrt(P / (rho_s d^2)) (mu - mu_s) / (b mu), 0 below yield."""
    mu = abs(tau) / P
    if mu <= c["mu_s"]:
        return 0.0
    return np.sqrt(P / (c["rho_s"] * c["d"] ** 2)) * (mu - c["mu_s"]) / (c["b"] * mu)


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


def steady_bvp(scene, params, y_out, *, tol=1e-8, guess=None, guess_cells=200):
    """Steady velocity at y_out by solve_bvp. Returns (u(y_out), stress scalar).

    The unknown scalar is tau_w (shear, U given) or tau0 = tau(0) (channel, u(H) = 0).
    `guess`: optional (y, g, tau) starting point (only picks the branch); the channel's
    default guess is a finite-difference transient on `guess_cells` cells.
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

    kinds = _conditions(scene)

    def wall(kind, Y, y, p):
        if kind == "flux":
            return Y[1]
        target = 0.0 if kind == "zero" else _g_loc(c, p[0] * c["Pw"] - G * y,
                                                   _pressure(c, y)) / g_s
        return Y[0] - target

    def bc(Ya, Yb, p):
        return np.array([wall(kinds[0], Ya, 0.0, p), wall(kinds[1], Yb, H, p), Ya[2],
                         Yb[2] - u_wall / u_s])

    s = np.linspace(0, 1, 401)
    if guess is not None:
        yg, gg, tg = guess
        g0 = np.interp(s * H, yg, gg) / g_s
        p0 = tg / c["Pw"]
    elif shear:
        g0 = np.exp((s - 1) * H / (3 * c["d"])) * 1e-3
        p0 = c["mu_s"] * 1.4
        # A prescribed g = 0 at a wall: the same band, vanishing there.
        g0 = g0 * (np.sin(0.5 * np.pi * s) if kinds[0] == "zero" else 1.0) * (
            np.sin(0.5 * np.pi * (1 - s)) + 0.05 * (1 - s) if kinds[1] == "zero" else 1.0)
    else:  # the end of a coarse finite-difference transient picks the flowing branch
        yg, gg, tg = _fd_steady_guess(scene, params, m=guess_cells)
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


def _stiff_solve(rhs, t_out, y0, rtol, atol):
    """solve_ivp by BDF, or by Radau (an independent implicit Runge-Kutta method) where BDF
    breaks down. On some CPUs BDF's difference table overflows on this problem (scipy's
    bdf.py warns "invalid value encountered in subtract" and would go on with NaN); the
    warning is taken as the failure it is, and the reference is recomputed, never returned
    with NaN."""
    failures = []
    for method in STIFF_METHODS:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            try:
                sol = solve_ivp(rhs, (0.0, t_out[-1]), y0, method=method, t_eval=t_out,
                                rtol=rtol, atol=atol)
            except RuntimeWarning as warning:
                failures.append(f"{method}: {warning}")
                continue
        if sol.success and np.all(np.isfinite(sol.y)):
            return sol
        failures.append(f"{method}: {sol.message if not sol.success else 'non-finite values'}")
    raise RuntimeError("solve_ivp failed: " + "; ".join(failures))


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
    # Second difference with ghost nodes for g' = 0 at both walls (a wall with a
    # prescribed value is not evolved: its row is unused).
    lap = diags([np.ones(m), -2 * np.ones(m + 1), np.ones(m)], [-1, 0, 1]).tolil()
    lap[0, 1] = 2.0
    lap[m, m - 1] = 2.0
    lap = (lap / h**2).tocsr()
    diff = (c["A"] * c["d"]) ** 2
    kinds = _conditions(scene)
    fixed = [i for i, k in zip((0, m), kinds, strict=True) if k != "flux"]
    free = np.setdiff1d(np.arange(m + 1), fixed)
    u_wall = float(scene.U) if shear else 0.0

    def with_walls(g_free):
        """All nodes; a wall with g = g_loc(tau) takes the tau0 that solves the velocity
        constraint int g (tau0 - G y) / P dy = u_wall with that wall value: monotone and
        piecewise linear in tau0 (g_loc tau / P = sqrt(P / (rho_s d^2)) (tau / P -+ mu_s) / b
        above yield), with kinks where a wall yields, so the root is found exactly on the
        piece where the sign changes."""
        g = np.zeros(m + 1)
        g[free] = g_free

        def fill(tau0):
            for i, k in zip((0, m), kinds, strict=True):
                if k == "zero":
                    g[i] = 0.0
                elif k == "local":
                    g[i] = _g_loc(c, tau0 - G * y[i], P[i])
            return g

        def excess(tau0):
            return np.dot(w, fill(tau0) * (tau0 - G * y) / P) - u_wall

        if "local" not in kinds:
            fill(0.0)
            int_g = np.dot(w, g / P)
            return g, (u_wall + G * np.dot(w, g * y / P)) / int_g
        scale = max(float(c["Pw"]), G * H)
        kinks = [G * y[i] + sign * c["mu_s"] * P[i] for i, k in zip((0, m), kinds, strict=True)
                 if k == "local" for sign in (-1.0, 1.0)]
        lo, hi = -scale, scale
        while excess(lo) > 0:
            lo *= 2
        while excess(hi) < 0:
            hi *= 2
        points = np.array(sorted([lo, hi] + [k for k in kinks if lo < k < hi]))
        values = np.array([excess(p) for p in points])
        j = int(np.flatnonzero((values[:-1] <= 0) & (values[1:] >= 0))[0])
        a, b, fa, fb = points[j], points[j + 1], values[j], values[j + 1]
        tau0 = a if fb == fa else a - fa * (b - a) / (fb - fa)
        return fill(tau0), tau0

    def stress(g_free):
        g, tau0 = with_walls(g_free)
        return g, tau0 - G * y

    def rhs(t, g_free):
        g, tau = stress(g_free)
        mu = np.abs(tau) / P
        return ((diff * (lap @ g) - _source(c, g, mu, P)) / c["t0"])[free]

    # The stress integrals couple every node: the Jacobian is dense.
    sol = _stiff_solve(rhs, t_out, np.full(free.size, g_init), rtol, rtol * g_init * 1e-6)
    states = [stress(g_free) for g_free in sol.y.T]
    if nodal:
        return y, np.array([g for g, _ in states]), np.array([tau[0] for _, tau in states])
    idx = np.rint(np.asarray(y_out) / h).astype(int)
    if not np.allclose(y[idx], y_out, rtol=0, atol=1e-12 * H):
        raise ValueError("y_out must be nodes of the coarse grid (multiples of H / m)")
    out = []
    for g, tau in states:
        gamma = g * tau / P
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
