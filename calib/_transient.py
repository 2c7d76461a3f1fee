"""Transient NGF flows by the method of lines: Chebyshev in y, a stiff diffrax solver in t.

Quasi-static model: the fluidity evolves, the stress is algebraic,

    t0 dg/dt = A^2 d^2 g'' - (mu_s - mu) g - b sqrt(rho_s d^2 / P) mu g^2,  g'(0) = g'(H) = 0,
    shear:   tau = tau_w(t) = U / int_0^H g / P dy,
    channel: tau = tau0(t) - G y,  tau0 = G int g y / P dy / int g / P dy   (u(H) = 0).

Inertial model: the velocity evolves too, rho du/dt = d tau / dy + G, with the
NGF viscosity tau = (P / g) du/dy. Where g -> 0 that viscosity is infinite; we
regularise it by a smooth floor on the fluidity,

    g_eff = (g + sqrt(g^2 + 4 g_floor^2)) / 2   (-> g for g >> g_floor, -> g_floor for g -> 0),

so tau = P u_y / g_eff, mu = |u_y| / g_eff. The floor adds creep of relative size
about g_floor / g where g is smallest; the default g_floor = 1e-9 sqrt(Pw / (rho_s d^2))
is far below any fluidity a flowing state reaches (checked in the tests by the
inertial -> quasi-static limit).

Neumann conditions on g and Dirichlet conditions on u are imposed by
eliminating the wall values, so the ODE state holds interior nodes only. The
quasi-static channel keeps the steady solver's split at the kink of |tau| while the
kink moves (`solve_quasistatic_channel`); the other transients use one domain.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from . import _physics as phys
from ._chebyshev import basis, interpolation_matrix
from ._steady import ChannelSteady


def _neumann_extension(n: int) -> np.ndarray:
    """Matrix X with g = X g_interior satisfying (D g)_0 = (D g)_n = 0."""
    D = basis(n).D
    ends = np.array([0, n])
    inner = np.arange(1, n)
    X = np.zeros((n + 1, n - 1))
    X[inner, np.arange(n - 1)] = 1.0
    X[ends] = -np.linalg.solve(D[np.ix_(ends, ends)], D[np.ix_(ends, inner)])
    return X


def wall_velocity(scene, t, ramp: bool):
    """u(H, t): U (or U (1 - exp(-t / ramp)) with the ramp) for shear; 0 for the channel."""
    if not hasattr(scene, "U"):
        return 0.0
    return scene.U * (-jnp.expm1(-t / scene.ramp)) if ramp else scene.U


def _grid(scene, n):
    cb = basis(n)
    y = 0.5 * scene.H * (cb.x + 1.0)
    return cb, y, scene.pressure(y), 2.0 / scene.H


def quasistatic_stress(g, scene, y, P, weights, t):
    """tau(y) fixed by the wall velocity (shear) or by u(H) = 0 (channel)."""
    int_g = jnp.dot(weights, g / P)
    if hasattr(scene, "U"):
        return jnp.full_like(y, wall_velocity(scene, t, ramp=False) / int_g)
    tau0 = scene.G * jnp.dot(weights, g * y / P) / int_g
    return tau0 - scene.G * y


def fluidity_floor(scene, g_floor):
    return g_floor * scene.g_scale()


def effective_fluidity(g, floor):
    """Smooth max(g, floor) that tends to g where g >> floor (see module docstring)."""
    return 0.5 * (g + jnp.sqrt(g**2 + 4.0 * floor**2))


def _scales(scene, material):
    """Scales of g and u so that the ODE state is O(1)."""
    if hasattr(scene, "U"):
        return scene.U / (scene.H * material.mu_s), scene.U
    g_s = scene.g_scale()
    return g_s, g_s * material.mu_s * scene.H


class TransientResult:
    """Fields at the requested heights and save times, with what the status needs:
    the nodal fluidity and tau(0) at the last time (plain container, built inside jit)."""

    def __init__(self, u, g, tau, g_last_nodes, tau0_last, sol):
        self.u, self.g, self.tau = u, g, tau
        self.g_last_nodes, self.tau0_last = g_last_nodes, tau0_last
        self.ok = sol.result == diffrax.RESULTS.successful
        self.steps = sol.stats["num_accepted_steps"]


def _at_heights(u, g, tau, scene, n, y_out, sol):
    """Interpolate single-domain nodal fields (times x nodes) to the heights y_out."""
    E = interpolation_matrix(2.0 * y_out / scene.H - 1.0, n)
    return TransientResult(u @ E.T, g @ E.T, tau @ E.T, g[-1], tau[-1, 0], sol)


def solve_quasistatic(scene, material, ts, y_out, g_init, *, n, rtol, atol, max_steps, adjoint):
    """u, g, tau at times `ts` and heights `y_out` (quasi-static model, one domain)."""
    cb, y, P, jac = _grid(scene, n)
    X = jnp.asarray(_neumann_extension(n))
    D2 = jnp.asarray(cb.D2) * jac**2
    w = jnp.asarray(cb.weights) / jac
    g_s, _ = _scales(scene, material)

    def vector_field(t, z, args):
        g = g_s * (X @ z)
        tau = quasistatic_stress(g, scene, y, P, w, t)
        mu = phys.stress_ratio(tau, P)
        rate = phys.fluidity_rate(g, D2 @ g, mu, P, material, scene) / material.t0
        return rate[1:-1] / g_s

    z0 = jnp.broadcast_to(g_init / g_s, (n - 1,))
    sol = _integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material)

    def nodal(z, t):
        g = g_s * (X @ z)
        tau = quasistatic_stress(g, scene, y, P, w, t)
        u = (cb.cumulative @ phys.shear_rate(g, tau, P)) / jac
        return u, g, tau

    u, g, tau = jax.vmap(nodal)(sol.ys, ts)
    return _at_heights(u, g, tau, scene, n, y_out, sol)


def solve_inertial(scene, material, ts, y_out, g_init, *, n, rtol, atol, max_steps, adjoint,
                   g_floor):
    """u, g, tau at times `ts` and heights `y_out` (inertial model, one domain)."""
    cb, y, P, jac = _grid(scene, n)
    X = jnp.asarray(_neumann_extension(n))
    D = jnp.asarray(cb.D) * jac
    D2 = jnp.asarray(cb.D2) * jac**2
    g_s, u_s = _scales(scene, material)
    floor = fluidity_floor(scene, g_floor)
    m = n - 1

    def fields(z, t):
        u_wall = wall_velocity(scene, t, ramp=True)
        u = u_s * jnp.concatenate([jnp.zeros(1), z[:m], jnp.full(1, u_wall / u_s)])
        g = g_s * (X @ z[m:])
        u_y = D @ u
        g_eff = effective_fluidity(g, floor)
        return u, g, P * u_y / g_eff, jnp.abs(u_y) / g_eff

    def vector_field(t, z, args):
        u, g, tau, mu = fields(z, t)
        accel = (D @ tau + scene.G) / scene.rho
        rate = phys.fluidity_rate(g, D2 @ g, mu, P, material, scene) / material.t0
        return jnp.concatenate([accel[1:-1] / u_s, rate[1:-1] / g_s])

    z0 = jnp.concatenate([jnp.zeros(m), jnp.broadcast_to(g_init / g_s, (m,))])
    sol = _integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material)
    u, g, tau, _ = jax.vmap(fields)(sol.ys, ts)
    return _at_heights(u, g, tau, scene, n, y_out, sol)


def _integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material):
    t_end = ts[-1]
    return diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        diffrax.Kvaerno5(),
        t0=0.0,
        t1=t_end,
        dt0=1e-3 * material.t0,
        y0=z0,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
        adjoint=adjoint,
        throw=False,
    )


def solve_quasistatic_channel(scene, material, ts, y_out, g_init, *, n, rtol, atol, max_steps,
                              adjoint):
    """Quasi-static channel on two Chebyshev pieces split at the moving kink y* = tau0 / G.

    Each piece maps [-1, 1] onto [0, s(t)] or [s(t), H]; the ODE state is the fluidity at
    the interior nodes of both pieces and s. Values on moving nodes change by
    d g~/dt = dg/dt + (dy/ds) ds/dt dg/dy (arbitrary Lagrangian-Eulerian form), with
    dy/ds = y / s below and (H - y) / (H - s) above. s follows tau0 = G N / D,
    N = int g y / P dy and D = int g / P dy: ds/dt = (N' D - N D') / D^2 with N', D' the
    same integrals of dg/dt, plus a relaxation (tau0[g] / G - s) / t0 that removes drift
    (zero on the exact solution). The wall and interface values follow from
    g'(0) = g'(H) = 0 and continuity of g and g' at s.
    """
    cb = basis(n)
    D, D2, w, x = (jnp.asarray(a) for a in (cb.D, cb.D2, cb.weights, cb.x))
    g_s = scene.g_scale()
    m = n - 1
    H, G = scene.H, scene.G

    def pieces(s):
        lo = 0.5 * s * (x + 1.0)
        hi = s + 0.5 * (H - s) * (x + 1.0)
        return (lo, hi), (2.0 / s, 2.0 / (H - s))

    def nodal_fluidity(z):
        """Full nodal g of both pieces from the interiors (wall and interface eliminated)."""
        lo_in, hi_in, s = z[:m], z[m:2 * m], jnp.clip(z[-1], 0.02, 0.98) * H
        _, (jl, jh) = pieces(s)
        # Unknowns b = (g_lo[0], g_interface, g_hi[n]); three linear conditions.
        A = jnp.array([
            [D[0, 0], D[0, n], 0.0],
            [jl * D[n, 0], jl * D[n, n] - jh * D[0, 0], -jh * D[0, n]],
            [0.0, D[n, 0], D[n, n]],
        ])
        rhs = -jnp.stack([
            D[0, 1:n] @ lo_in,
            jl * (D[n, 1:n] @ lo_in) - jh * (D[0, 1:n] @ hi_in),
            D[n, 1:n] @ hi_in,
        ])
        b = jnp.linalg.solve(A, rhs)
        lo = jnp.concatenate([b[:1], lo_in, b[1:2]])
        hi = jnp.concatenate([b[1:2], hi_in, b[2:]])
        return g_s * lo, g_s * hi, s

    def integrals(parts, ys, jacs, weight):
        return sum(jnp.dot(w, f * weight(y) / scene.pressure(y)) / j
                   for f, y, j in zip(parts, ys, jacs, strict=True))

    def vector_field(t, z, args):
        lo, hi, s = nodal_fluidity(z)
        ys, jacs = pieces(s)
        rates, slopes = [], []
        for g, y, j in zip((lo, hi), ys, jacs, strict=True):
            P = scene.pressure(y)
            mu = phys.stress_ratio(G * (s - y), P)
            rates.append(phys.fluidity_rate(g, j**2 * (D2 @ g), mu, P, material, scene)
                         / material.t0)
            slopes.append(j * (D @ g))
        N = integrals((lo, hi), ys, jacs, lambda y: y)
        Dn = integrals((lo, hi), ys, jacs, lambda y: 1.0)
        N_dot = integrals(rates, ys, jacs, lambda y: y)
        D_dot = integrals(rates, ys, jacs, lambda y: 1.0)
        s_dot = (N_dot * Dn - N * D_dot) / Dn**2 + (N / Dn - s) / material.t0
        # Once g has decayed to the solver's absolute tolerance (flow dying out above the
        # critical A) N / D is a ratio of round-off: hold the split still.
        s_dot = jnp.where(jnp.max(jnp.abs(z[:-1])) > 1e3 * atol, s_dot, 0.0)
        moving = (ys[0] / s, (H - ys[1]) / (H - s))
        d_lo, d_hi = (r + v * s_dot * sl for r, v, sl in zip(rates, moving, slopes, strict=True))
        return jnp.concatenate([d_lo[1:-1] / g_s, d_hi[1:-1] / g_s, (s_dot / H)[None]])

    # Uniform g: tau0 / G is the 1/P-weighted mean height, smooth on any split.
    ones = (jnp.ones(n + 1), jnp.ones(n + 1))
    ys0, jacs0 = pieces(0.5 * H)
    s0 = integrals(ones, ys0, jacs0, lambda y: y) / integrals(ones, ys0, jacs0, lambda y: 1.0)
    z0 = jnp.concatenate([jnp.broadcast_to(g_init / g_s, (2 * m,)), (s0 / H)[None]])
    sol = _integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material)

    steady = ChannelSteady(n=n)
    theta = (scene, material)

    def at_heights(z):
        lo, hi, s = nodal_fluidity(z)
        state = jnp.concatenate([lo / g_s, hi / g_s, (G * s / steady._scales(*theta)[1])[None]])
        u, g, tau, _ = steady.fields(state, theta, y_out)
        return u, g, tau, jnp.concatenate([lo, hi]), G * s

    u, g, tau, g_nodes, tau0 = jax.vmap(at_heights)(sol.ys)
    return TransientResult(u, g, tau, g_nodes[-1], tau0[-1], sol)
