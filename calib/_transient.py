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
eliminating the wall values, so the ODE state holds interior nodes only.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from . import _physics as phys
from ._chebyshev import basis, interpolation_matrix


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
    """Nodal fields at the save times (plain container, built inside jit)."""

    def __init__(self, u, g, tau, P, y_nodes, sol):
        self.u, self.g, self.tau, self.P, self.y_nodes = u, g, tau, P, y_nodes
        self.ok = sol.result == diffrax.RESULTS.successful
        self.steps = sol.stats["num_accepted_steps"]


def solve_quasistatic(scene, material, ts, g_init, *, n, rtol, atol, max_steps, adjoint):
    """Nodal u, g, tau at the times `ts` (quasi-static model) and diffrax's result code."""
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
    return TransientResult(u, g, tau, P, y, sol)


def solve_inertial(scene, material, ts, g_init, *, n, rtol, atol, max_steps, adjoint, g_floor):
    """Nodal u, g, tau at the times `ts` (inertial model) and diffrax's result code."""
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
    return TransientResult(u, g, tau, P, y, sol)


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


def interpolate(nodal, scene, n, y):
    """Values at heights y of nodal fields on the single-domain grid (last axis: nodes)."""
    E = interpolation_matrix(2.0 * y / scene.H - 1.0, n)
    return nodal @ E.T
