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

Fluidity conditions at the walls (`calib._scenes.boundary`) and Dirichlet conditions on u
are imposed by eliminating the wall values, so the ODE state holds interior nodes
only: a zero-flux wall's value follows linearly from the other nodes, a prescribed
one is set — 0, or g_loc at the wall's stress. Quasi-statically that stress depends on
the wall value itself through the velocity constraint; the constraint is then solved
for the stress scalar by Newton's method, exact in a few steps because
g_loc(tau) tau is piecewise linear in tau. The inertial model takes zero flux and
g = 0 as they stand (its stress is tau = P u_y / g_eff at every node, walls included:
at a g = 0 wall the floor carries it). A `LocalFluidity` wall (one at most) needs more:

* Its stress. Written through the wall's shear rate the condition is g_w = |u_y| /
  (mu_s + b I), i.e. tau_w = P (mu_s + b I) sign(u_y) — a sign function of u_y,
  regularised by the floor over |u_y| ~ mu_s g_floor. A stuck wall sits inside that
  width with a stiffness P / g_floor, and the implicit stage solves diverge. So the
  wall stress is not taken from u_y: it is the one the momentum equation gives at the
  wall node, the wall row of rho du/dt = d tau/dy + G solved for tau_w with the wall's
  known acceleration. At a steady state tau is then exactly tau0 - G y at every node.
* Its fluidity. g_w = g_loc(|tau_w| / P_w) taken algebraically couples the wall value
  to the near-wall stresses with a large gain (g_loc rises by sqrt(P / (rho_s d^2)) /
  (b mu_s) per unit mu, and the near-wall stresses vary as 1 / g), and the stage solves
  diverge at g_loc's yield kink. g_w is instead an ODE state relaxing to g_loc on
  t_w = 0.1 t0 (`_WALL_TIME`), with the kink rounded by a softplus over 1e-4 mu_s
  (`_YIELD_WIDTH`). The lag vanishes at a steady state, the rounding once mu_w is more
  than ~10 widths from mu_s. What was measured for both choices (where the alternatives
  diverge, how close the result comes to the steady and quasi-static solutions):
  docs/reference/numerics.md, "Local-fluidity walls in the inertial model".
* Not both walls: with both wall stresses from the momentum balance nothing restores
  the velocity mode 1 - T_n(x) (zero shear rate at every interior node); the Jacobian
  is singular and the run fails at once, so that case raises NotImplementedError.

The quasi-static channel keeps the steady solver's split at the kink of |tau| while the
kink moves (`solve_quasistatic_channel`); the other transients use one domain.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from . import physics as phys
from .chebyshev import basis, interpolation_matrix
from .steady import ChannelSteady


def _neumann_extension(n: int) -> np.ndarray:
    """Matrix X with g = X g_interior satisfying (D g)_0 = (D g)_n = 0."""
    return wall_extension(n, False, False)[0]


def wall_extension(n: int, value_bottom: bool, value_top: bool):
    """Matrices X, Y with g = X g_interior + Y (g_0, g_n): the walls that prescribe a value
    take it from the second vector, the zero-flux walls satisfy (D g)_wall = 0."""
    D = basis(n).D
    inner = np.arange(1, n)
    ends = np.array([0, n])
    values = np.array([value_bottom, value_top])
    X = np.zeros((n + 1, n - 1))
    Y = np.zeros((n + 1, 2))
    X[inner, np.arange(n - 1)] = 1.0
    Y[ends[values], np.flatnonzero(values)] = 1.0
    flux = ends[~values]
    if flux.size:
        Dff = D[np.ix_(flux, flux)]
        X[flux] = -np.linalg.solve(Dff, D[np.ix_(flux, inner)])
        Y[flux] = -np.linalg.solve(Dff, D[np.ix_(flux, ends)] * values[None, :])
    return X, Y


def _conditions(scene):
    return scene.g_bottom, scene.g_top


def _wall_values(scene, material, tau_walls, P_walls):
    """(g_0, g_n) prescribed at the walls for the wall stresses (0 at zero-flux walls,
    whose entries `wall_extension` ignores)."""
    return jnp.stack([c.wall_value(t, p, material, scene) if c.prescribes_value
                      else jnp.zeros_like(jnp.asarray(t, dtype=float))
                      for c, t, p in zip(_conditions(scene), tau_walls, P_walls, strict=True)])


def _stress_dependent(scene) -> bool:
    """Whether a prescribed wall value depends on the stress (the local rheology)."""
    return any(c.homogeneous() != c for c in _conditions(scene))


_STRESS_NEWTON_STEPS = 8  # Newton on a monotone piecewise-linear function: exact in <= 3


def quasistatic_state(g_in, scene, material, y, P, weights, X, Y, t):
    """Nodal g and tau from the interior fluidity: the wall values and tau0 = tau(0) that
    satisfy int_0^H g (tau0 - G y) / P dy = u(H, t) (shear: tau0 = tau_w, G = 0)."""
    G = getattr(scene, "G", 0.0)
    u_wall = wall_velocity(scene, t, ramp=False)
    P_walls = (P[0], P[-1])

    def full(tau0):
        v = _wall_values(scene, material, (tau0, tau0 - G * scene.H), P_walls)
        return X @ g_in + Y @ v

    def excess(tau0):
        return jnp.dot(weights, full(tau0) * (tau0 - G * y) / P) - u_wall

    g = full(0.0)  # exact unless a wall value depends on tau0
    tau0 = (u_wall + G * jnp.dot(weights, g * y / P)) / jnp.dot(weights, g / P)
    if _stress_dependent(scene):
        def newton(_, tau0):
            f, df = jax.jvp(excess, (tau0,), (jnp.ones_like(tau0),))
            return tau0 - f / df

        tau0 = jax.lax.fori_loop(0, _STRESS_NEWTON_STEPS, newton, tau0)
        g = full(tau0)
    return g, tau0 - G * y


def wall_velocity(scene, t, ramp: bool):
    """u(H, t) of the scene's top wall (`scene.wall_velocity`)."""
    return scene.wall_velocity(t, ramp)


def _grid(scene, n):
    cb = basis(n)
    y = 0.5 * scene.H * (cb.x + 1.0)
    return cb, y, scene.pressure(y), 2.0 / scene.H


def fluidity_floor(scene, g_floor):
    return g_floor * scene.g_scale()


def effective_fluidity(g, floor):
    """Smooth max(g, floor) that tends to g where g >> floor (see module docstring)."""
    return 0.5 * (g + jnp.sqrt(g**2 + 4.0 * floor**2))


def _scales(scene, material):
    """Scales of g and u so that the ODE state is O(1) (`scene.transient_scales`)."""
    return scene.transient_scales(material)


class TransientResult:
    """Fields at the requested heights and save times, with what the status needs:
    the nodal fluidity and tau(0) at the last time (plain container, built inside jit)."""

    def __init__(self, u, g, tau, g_last_nodes, tau0_last, sol):
        self.u, self.g, self.tau = u, g, tau
        self.g_last_nodes, self.tau0_last = g_last_nodes, tau0_last
        self.ok = sol.result == diffrax.RESULTS.successful
        self.steps = sol.stats["num_accepted_steps"]


def _at_points(u, g, tau, E, sol):
    """Single-domain nodal fields (times x nodes) at the points of the interpolation
    matrix E (`InertialGeometry.to_points`)."""
    return TransientResult(u @ E.T, g @ E.T, tau @ E.T, g[-1], tau[-1, 0], sol)


def solve_quasistatic(scene, material, ts, y_out, g_init, *, n, rtol, atol, max_steps, adjoint):
    """u, g, tau at times `ts` and heights `y_out` (quasi-static model, one domain)."""
    cb, y, P, jac = _grid(scene, n)
    X, Y = (jnp.asarray(a) for a in wall_extension(
        n, *(c.prescribes_value for c in _conditions(scene))))
    D2 = jnp.asarray(cb.D2) * jac**2
    w = jnp.asarray(cb.weights) / jac
    g_s, _ = _scales(scene, material)

    def state(z, t):
        return quasistatic_state(g_s * z, scene, material, y, P, w, X, Y, t)

    def vector_field(t, z, args):
        g, tau = state(z, t)
        mu = phys.stress_ratio(tau, P)
        rate = phys.fluidity_rate(g, D2 @ g, mu, P, material, scene) / material.t0
        return rate[1:-1] / g_s

    z0 = jnp.broadcast_to(g_init / g_s, (n - 1,))
    sol = integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material)

    def nodal(z, t):
        g, tau = state(z, t)
        u = (cb.cumulative @ phys.shear_rate(g, tau, P)) / jac
        return u, g, tau

    u, g, tau = jax.vmap(nodal)(sol.ys, ts)
    return _at_points(u, g, tau, planar_geometry(scene, n).to_points(y_out), sol)


# A LocalFluidity wall in the inertial model (module docstring): the wall fluidity relaxes
# to g_loc on this fraction of t0, and g_loc's yield kink is rounded over this fraction of
# mu_s. Both measured on the default shear (tests/test_boundary.py): without the rounding
# (or with 1e-5) the implicit stage solves diverge as the wall passes yield; without the
# relaxation (the wall value algebraic) they diverge later in the run at n = 32.
_WALL_TIME = 0.1
_YIELD_WIDTH = 1e-4


def _rounded_local_fluidity(mu, P, material, scene):
    """g_loc with its kink at mu = mu_s rounded by a softplus of width `_YIELD_WIDTH` mu_s:
    sqrt(P / (rho_s d^2)) w softplus((mu - mu_s) / w) / (b mu). Within e^-k of g_loc
    (relative to the excess) once mu - mu_s > k w, and below 1.5 e^-k of its value at
    yield once mu_s - mu > k w."""
    w = _YIELD_WIDTH * material.mu_s
    scale = jnp.sqrt(P / (scene.rho_s * scene.d**2))
    excess = w * jax.nn.softplus((mu - material.mu_s) / w)
    return scale * excess / (material.b * jnp.maximum(mu, 1e-300))


def wall_acceleration(scene, t):
    """(du/dt at y = 0, at y = H) of the inertial model's walls: the ramped top wall of the
    shear, U exp(-t / ramp) / ramp; 0 otherwise."""
    return scene.wall_acceleration(t)


class InertialGeometry(NamedTuple):
    """The operators the inertial model needs on a scene's Chebyshev nodes 0..n (a scene's
    `inertial_solver` picks them; `planar_geometry` for the planar scenes):

    * `nodes`, `P`: the coordinate and the pressure at the nodes;
    * `rate`: the shear rate the constitutive law sees from the nodal velocity (planar
      du/dy; in the annulus -r d(v/r)/dr), so that tau = P (rate @ u) / g;
    * `divergence`: the momentum balance, rho du/dt = divergence @ tau + G (planar d/dy;
      in the annulus -(1/r^2) d(r^2 .)/dr);
    * `laplacian`: the fluidity equation's Laplacian (planar d^2/dy^2; g'' + g'/r);
    * `to_points`: the interpolation matrix from the nodes to given coordinates.
    """

    nodes: jax.Array
    P: jax.Array
    rate: jax.Array
    divergence: jax.Array
    laplacian: jax.Array
    to_points: Callable


def planar_geometry(scene, n) -> InertialGeometry:
    """Heights y = H (x + 1) / 2 on [0, H]: rate = divergence = d/dy, laplacian d^2/dy^2."""
    cb, y, P, jac = _grid(scene, n)
    D = jnp.asarray(cb.D) * jac
    return InertialGeometry(y, P, D, D, jnp.asarray(cb.D2) * jac**2,
                            lambda y_out: interpolation_matrix(2.0 * y_out / scene.H - 1.0, n))


def solve_inertial(scene, material, ts, y_out, g_init, *, n, rtol, atol, max_steps, adjoint,
                   g_floor, geometry=planar_geometry):
    """u, g, tau at times `ts` and coordinates `y_out` (inertial model, one domain, on the
    scene's `geometry`; the walls' ramped speeds from `scene.ramped_wall_speeds`).

    At a `LocalFluidity` wall (at most one) the stress is the one the momentum equation
    gives at the wall node and the wall fluidity is an ODE state (module docstring)."""
    conditions = _conditions(scene)
    stressed = [c.homogeneous() != c for c in conditions]
    if all(stressed):
        raise NotImplementedError(
            "calib.Inertial takes calib.LocalFluidity() at one wall only (`g_bottom` or "
            "`g_top`, not both): with both wall stresses taken from the momentum balance "
            "nothing restores the velocity mode 1 - T_n(x) (zero shear rate at every interior "
            "node; the Jacobian's smallest singular value is 2e-17 of its largest), and the "
            "default shear with both walls local fails before 0.01 s. Use "
            "model='quasistatic' or 'steady', or ZeroFlux / ZeroFluidity at one wall.")
    geo = geometry(scene, n)
    P, rate_of, div, lap = geo.P, geo.rate, geo.divergence, geo.laplacian
    values = [c.prescribes_value for c in conditions]
    X, Y = (jnp.asarray(a) for a in wall_extension(n, *values))
    g_s, u_s = _scales(scene, material)
    floor = fluidity_floor(scene, g_floor)
    m = n - 1
    local = next((k for k in (0, 1) if stressed[k]), None)
    # The local wall's node and its momentum row (unused without one).
    w = (0, n)[local or 0]
    others = np.setdiff1d(np.arange(n + 1), [w])
    div_wall, div_others = div[w, w], div[w, others]
    t_wall = _WALL_TIME * material.t0

    def fields(z, t):
        """u, g, tau, mu at the nodes, and the local wall's target fluidity (or None)."""
        lo, hi = scene.ramped_wall_speeds(t)
        u = jnp.concatenate([jnp.full(1, lo), u_s * z[:m], jnp.full(1, hi)])
        g_in = g_s * z[m:2 * m]
        walls = jnp.zeros(2) if local is None else jnp.zeros(2).at[local].set(g_s * z[2 * m])
        g = X @ g_in + Y @ walls  # ZeroFluidity walls: 0
        tau = P * (rate_of @ u) / effective_fluidity(g, floor)
        target = None
        if local is not None:
            # The wall row of rho du/dt = divergence tau + G, solved for the wall stress.
            a_wall = wall_acceleration(scene, t)[local]
            tau = tau.at[w].set((scene.rho * a_wall - scene.G - div_others @ tau[others])
                                / div_wall)
            target = _rounded_local_fluidity(phys.stress_ratio(tau[w], P[w]), P[w], material,
                                             scene)
        return u, g, tau, phys.stress_ratio(tau, P), target

    def vector_field(t, z, args):
        u, g, tau, mu, target = fields(z, t)
        accel = (div @ tau + scene.G) / scene.rho
        rate = phys.fluidity_rate(g, lap @ g, mu, P, material, scene) / material.t0
        parts = [accel[1:-1] / u_s, rate[1:-1] / g_s]
        if local is not None:
            parts.append(((target - g[w]) / t_wall / g_s)[None])
        return jnp.concatenate(parts)

    k = 0 if local is None else 1
    z0 = jnp.concatenate([jnp.zeros(m), jnp.broadcast_to(g_init / g_s, (m + k,))])
    sol = integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material)
    u, g, tau, _, _ = jax.vmap(fields)(sol.ys, ts)
    return _at_points(u, g, tau, geo.to_points(y_out), sol)


def integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material):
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
    (zero on the exact solution). The wall and interface values follow from the wall
    conditions (g' = 0, or the prescribed value at the wall stress tau0 = G s at the
    bottom and G (s - H) at the top: s is state, so the value is explicit) and
    continuity of g and g' at s. A prescribed wall value changes at the rate
    (d g_wall / ds) ds/dt, which enters N' and D': ds/dt solves a linear equation.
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
        rows = [[D[0, 0], D[0, n], 0.0],
                [jl * D[n, 0], jl * D[n, n] - jh * D[0, 0], -jh * D[0, n]],
                [0.0, D[n, 0], D[n, n]]]
        rhs = [-(D[0, 1:n] @ lo_in),
               -(jl * (D[n, 1:n] @ lo_in) - jh * (D[0, 1:n] @ hi_in)),
               -(D[n, 1:n] @ hi_in)]
        walls = wall_values(s)
        for k, i, prescribed in ((0, 0, values[0]), (2, 2, values[1])):
            if prescribed:
                rows[k] = [1.0 if j == i else 0.0 for j in range(3)]
                rhs[k] = walls[k // 2] / g_s
        A = jnp.array([[jnp.asarray(a, dtype=float) for a in r] for r in rows])
        b = jnp.linalg.solve(A, jnp.stack(rhs))
        lo = jnp.concatenate([b[:1], lo_in, b[1:2]])
        hi = jnp.concatenate([b[1:2], hi_in, b[2:]])
        return g_s * lo, g_s * hi, s

    values = [c.prescribes_value for c in _conditions(scene)]

    def wall_values(s):
        """Prescribed g at the bottom and top wall for the split s (tau0 = G s)."""
        return _wall_values(scene, material, (G * s, G * (s - H)),
                            (scene.pressure(0.0), scene.Pw))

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
        # A prescribed wall value does not follow the fluidity equation: it moves with s.
        # Its rate per unit ds/dt enters N' and D' linearly (`per_s`).
        _, dwall = jax.jvp(wall_values, (s,), (jnp.ones_like(s),))
        zero = jnp.zeros(n + 1)
        per_s = (zero.at[0].set(dwall[0] if values[0] else 0.0),
                 zero.at[-1].set(dwall[1] if values[1] else 0.0))
        if values[0]:
            rates[0] = rates[0].at[0].set(0.0)
        if values[1]:
            rates[1] = rates[1].at[-1].set(0.0)
        N = integrals((lo, hi), ys, jacs, lambda y: y)
        Dn = integrals((lo, hi), ys, jacs, lambda y: 1.0)
        N_dot = integrals(rates, ys, jacs, lambda y: y)
        D_dot = integrals(rates, ys, jacs, lambda y: 1.0)
        N_s = integrals(per_s, ys, jacs, lambda y: y)
        D_s = integrals(per_s, ys, jacs, lambda y: 1.0)
        # s' = (N' D - N D') / D^2 + relaxation, with N' = N_dot + N_s s' (likewise D').
        s_dot = ((N_dot * Dn - N * D_dot) / Dn**2 + (N / Dn - s) / material.t0) / (
            1.0 - (N_s * Dn - N * D_s) / Dn**2)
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
    sol = integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material)

    steady = ChannelSteady(n=n)
    theta = (scene, material)

    def at_heights(z):
        lo, hi, s = nodal_fluidity(z)
        state = jnp.concatenate([lo / g_s, hi / g_s, (G * s / steady._scales(*theta)[1])[None]])
        u, g, tau, _ = steady.fields(state, theta, y_out)
        return u, g, tau, jnp.concatenate([lo, hi]), G * s

    u, g, tau, g_nodes, tau0 = jax.vmap(at_heights)(sol.ys)
    return TransientResult(u, g, tau, g_nodes[-1], tau0[-1], sol)
