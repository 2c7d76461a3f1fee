"""The annular (cylindrical) Couette cell: a scene whose coordinate is the radius.

Granular material fills the gap R_in <= r <= R_out between two coaxial cylinders; the
inner one turns, its wall moving azimuthally at speed V, the outer one is fixed. The
annular shear cell is one of the geometries in which Henann & Kamrin (PNAS 110, 6730,
2013, "A predictive, size-dependent continuum model for dense granular flows") tested
the nonlocal model against discrete-element data: the shear band hugs the inner wall and
the velocity creeps, roughly exponentially, far into the gap where the stress is below
yield, a profile the local rheology cannot give (docs/model.md, "Annular Couette cell").

Physics (planar NGF of docs/model.md in polar coordinates; in-plane gravity neglected, so the
pressure is the wall pressure Pw everywhere; per unit height):

    torque balance     tau(r) = tau_in (R_in / r)^2           (d(r^2 tau)/dr = 0)
    constitutive       gamma_dot = -r d(omega)/dr = g tau / P,  omega = v / r
    walls              omega(R_in) = V / R_in,  omega(R_out) = 0
                       => V / R_in = int_{R_in}^{R_out} g tau / (P r) dr  (fixes tau_in)
    fluidity           t0 dg/dt = A^2 d^2 (g'' + g' / r) - (mu_s - mu) g
                                  - b sqrt(rho_s d^2 / P) mu g^2,   mu = tau / P

with one fluidity condition per wall (`calib._scenes.boundary`): `g_bottom` at the inner wall
(r = R_in), `g_top` at the outer one (r = R_out). The shear rate is positive (omega falls
outward) and so is tau. The wall stress a `calib.Data(wall_stress=...)` observes is the
inner wall's tau_in = torque / (2 pi R_in^2) per unit height (`Couette.stress_wall`).

Steady model (`CouetteSteady`): Chebyshev collocation on [R_in, R_out] with the
unknowns g at the nodes and tau_in, solved by `calib._forward.newton.root` like the planar shear
(`calib._forward.steady.ShearSteady`): linearised about g = 0 the fluidity equation is the
generalised eigenproblem K g = tau_in M g, K = -A^2 d^2 (D^2 + (1/r) D) + mu_s,
M = diag(R_in^2 / (P r^2)); Newton starts from its positive ground state (inverse
iteration), whose eigenvalue fixes tau_in and V its amplitude, so the sign-changing
higher modes are never approached (docs/model.md, "Four things", wrong branches). The
scene is velocity driven and cannot stop (`can_stop = False`).

Quasi-static transient (`solve_quasistatic_couette`): the method of lines of
`calib._forward.transient.solve_quasistatic` on the same grid, tau_in(t) algebraic from the
velocity constraint.

Inertial transient: `calib._forward.transient.solve_inertial` on the annulus's operators
(`inertial_geometry`). The azimuthal momentum balance is

    rho dv/dt = -(1/r^2) d(r^2 tau)/dr,   tau = P gamma_dot / g,  gamma_dot = v/r - dv/dr,

(tau the magnitude of the shear stress, positive where omega falls outward) with the
same fluidity floor as the planar scenes, the inner wall ramped up from rest as
V (1 - exp(-t / ramp)) and the outer one fixed. Its steady state is the torque balance
tau = tau_in (R_in / r)^2 of the steady model. The PINN does not take the cell
(`pinn = False`: its problems are planar; `Couette.pinn_refusal` says what it would
need).

Defaults (in grain diameters d = 0.8 mm): R_in = 30 d, R_out = 55 d (a gap of 25 d,
Henann & Kamrin's cell had an inner radius and a gap of a few tens of grains);
Pw = 6.67 phi rho_s grav d (77 Pa, the pressure of the planar shear's top wall) and
V = 1e-3 sqrt(Pw / rho_s) (1.8e-4 m/s), the speed at which a band one grain wide would
shear at inertial number 1e-3; the band is a few grains wide, so the inertial number at
the inner wall comes out at 3.8e-4 (glass beads, A = 0.48, mu_s = 0.382, b = 0.938;
tau_in / Pw = 0.44): dense, slow flow. `grav` is kept as a field for uniformity with the
planar scenes (files, pressures of other scenes) and enters nothing here.

The coordinate `y` of every public position argument (`calib.simulate(scene, params, y)`,
`calib.Data(scene, y, u)`) is the radius r in [R_in, R_out] [m], and `u` is the azimuthal
velocity v(r) [m/s].
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .._forward import physics as phys
from .._forward.chebyshev import basis, interpolation_matrix
from .._forward.steady import WallDrivenSteady, linear_row, wall_row
from .._forward.transient import (
    InertialGeometry,
    TransientResult,
    integrate,
    solve_inertial,
    wall_extension,
)
from .._validate import finite_scalar, is_concrete
from .boundary import ZeroFlux
from .planar import (
    DEFAULT_D,
    DEFAULT_GRAV,
    DEFAULT_PHI,
    DEFAULT_RHO_S,
    AbstractScene,
    check_common,
    check_given,
)


class Couette(AbstractScene):
    """Annular Couette cell: the inner wall (r = R_in) moves at speed V, the outer one is
    fixed; uniform pressure Pw (the physics: the site's *The model* page, "Annular Couette
    cell"; the solvers: *How it solves* in the reference).

    Args:
        d: grain diameter [m] (0.8 mm).
        rho_s: grain density [kg/m^3] (2450).
        phi: solid fraction, in (0, 1) (0.6).
        grav: gravity [m/s^2] (9.81); unused (no in-plane gravity), kept for uniformity.
        R_in: radius of the inner, moving wall [m] (30 d).
        R_out: radius of the outer, fixed wall [m] (55 d); must exceed R_in.
        Pw: wall pressure, uniform across the gap [Pa] (6.67 phi rho_s grav d).
        V: speed of the inner wall [m/s], positive (1e-3 sqrt(Pw / rho_s)).
        ramp: inertial model only: the inner wall speeds up as V (1 - exp(-t / ramp)) [s]
            (1e-3, as the planar shear's).
        g_bottom, g_top: fluidity boundary condition at the inner (r = R_in) and the outer
            (r = R_out) wall: `calib.ZeroFlux()` (the default), `calib.ZeroFluidity()` or
            `calib.LocalFluidity()` (see `calib.FluidityCondition`).

    Attributes:
        H: the gap R_out - R_in [m] (derived; the layer size that scales and the planar
            scenes' code read as `scene.H`).
    """

    R_in: float
    R_out: float
    V: float
    ramp: float
    kind = "couette"
    toml_fields = ("d", "rho_s", "phi", "grav", "R_in", "R_out", "Pw", "V", "ramp")
    moving_wall = True
    coordinate: ClassVar[str] = "r"
    domain_label: ClassVar[str] = "[R_in, R_out]"
    example_params: ClassVar[dict] = dict(A=0.48, mu_s=0.382, b=0.938)  # glass beads
    pinn_refusal: ClassVar[str] = (
        "its problems are written in planar coordinates (du/dy = g tau / P, the Laplacian "
        "g'', tau = tau0 - G y, heights in [0, H]), while the cell needs the polar forms "
        "(-r d(v/r)/dr = g tau / P, g'' + g'/r, tau = tau_in (R_in / r)^2 on [R_in, R_out]); "
        "use method=calib.MAP(...) or calib.NUTS(...) without a PINN start")
    # Measured (tests/test_couette.py, glass beads): degree 32 resolves the default cell's
    # profile to 2e-13 of V, a fit's 24 nodes to 1.7e-9 of V (far below any noise).
    steady_degree = 32
    fit_degree = 24

    def __init__(self, *, d=DEFAULT_D, rho_s=DEFAULT_RHO_S, phi=DEFAULT_PHI, grav=DEFAULT_GRAV,
                 R_in=None, R_out=None,
                 Pw=None, V=None, ramp=1e-3, g_bottom=ZeroFlux(), g_top=ZeroFlux()):
        check_given("Couette", d=d, rho_s=rho_s, phi=phi, grav=grav, R_in=R_in, R_out=R_out,
                     Pw=Pw, V=V, ramp=ramp)
        self.d, self.rho_s, self.phi, self.grav = d, rho_s, phi, grav
        self.g_bottom, self.g_top = g_bottom, g_top
        self.R_in = 30.0 * d if R_in is None else R_in
        self.R_out = 55.0 * d if R_out is None else R_out
        self.Pw = 6.67 * phi * rho_s * grav * d if Pw is None else Pw
        finite_scalar("Couette", "R_in", self.R_in)
        finite_scalar("Couette", "R_out", self.R_out)
        if is_concrete(self.R_in) and is_concrete(self.R_out) and not (
                float(self.R_out) > float(self.R_in)):
            raise ValueError(f"Couette: `R_out` must exceed `R_in`, got R_out = "
                             f"{float(self.R_out):g} m <= R_in = {float(self.R_in):g} m")
        # Stored, not a property: the base class declares H a field.
        self.H = self.R_out - self.R_in
        finite_scalar("Couette", "Pw", self.Pw)
        finite_scalar("Couette", "rho_s", self.rho_s)
        self.V = 1e-3 * (self.Pw / self.rho_s) ** 0.5 if V is None else V
        check_common("Couette", self, thickness="R_out - R_in")
        finite_scalar("Couette", "V", self.V)
        self.ramp = ramp
        finite_scalar("Couette", "ramp", self.ramp)

    @property
    def G(self):
        """Body force along the flow [Pa/m]: none in this scene."""
        return 0.0

    @property
    def domain(self):
        """(R_in, R_out): the radii [m] of the gap."""
        return self.R_in, self.R_out

    @property
    def stress_wall(self):
        """The inner wall, r = R_in: a measured wall stress is tau_in (the torque)."""
        return self.R_in

    def pressure(self, y):
        """Pw at every radius (no in-plane gravity)."""
        return self.Pw + 0.0 * jnp.asarray(y, dtype=float)

    def stress(self, tau0, y):
        """tau(r) = tau_in (R_in / r)^2 for the stress scalar tau0 = tau_in (torque balance)."""
        return tau0 * (self.R_in / y) ** 2

    def speed_scale(self):
        """The scene's velocity scale [m/s]: the inner wall's speed V."""
        return self.V

    def wall_speeds(self) -> tuple:
        """(V, 0): the inner wall moves, the outer one is fixed."""
        return self.V, 0.0

    def stress_scale(self, mu):
        """mu Pw: the yield stress at the inner wall, where the band sits."""
        return mu * self.Pw

    def wall_velocity(self, t, ramp: bool):
        """V at the inner wall (the outer one is fixed), or V (1 - exp(-t / ramp)) with
        the ramp (the inertial model)."""
        return self.V * (-jnp.expm1(-t / self.ramp)) if ramp else self.V

    def ramped_wall_speeds(self, t) -> tuple:
        """(v at R_in, at R_out) in the inertial model: the ramped inner wall, 0."""
        return self.wall_velocity(t, True), 0.0

    def wall_acceleration(self, t) -> tuple:
        """The ramped inner wall: d/dt V (1 - exp(-t / ramp)) = V exp(-t / ramp) / ramp."""
        return self.V * jnp.exp(-t / self.ramp) / self.ramp, 0.0

    def with_wall_speed(self, fraction):
        return eqx.tree_at(lambda s: s.V, self, self.V * fraction)

    def transient_scales(self, material):
        return self.V / ((self.R_out - self.R_in) * material.mu_s), self.V

    def steady_problem(self, n=None, **options):
        return CouetteSteady(n=n or self.steady_degree, **options)

    def quasistatic_solver(self):
        return solve_quasistatic_couette

    def inertial_solver(self):
        return functools.partial(solve_inertial, geometry=inertial_geometry)


def _grid(scene, n):
    """Nodes r, pressure, and d/dr = jac d/dx on [R_in, R_out]."""
    cb = basis(n)
    gap = scene.R_out - scene.R_in
    r = scene.R_in + 0.5 * gap * (cb.x + 1.0)
    return cb, r, scene.pressure(r), 2.0 / gap


def _laplacian(cb, r, jac):
    """The polar Laplacian d^2/dr^2 + (1/r) d/dr on the nodes (a matrix)."""
    return jac**2 * jnp.asarray(cb.D2) + (jac / r)[:, None] * jnp.asarray(cb.D)


def _wall_stresses(scene, tau_in):
    """tau at the inner and the outer wall for the stress scalar tau_in."""
    return tau_in, tau_in * (scene.R_in / scene.R_out) ** 2


def _interpolate(scene, n, r):
    return interpolation_matrix(2.0 * (r - scene.R_in) / (scene.R_out - scene.R_in) - 1.0, n)


def inertial_geometry(scene, n):
    """The annulus's operators for `calib._forward.transient.solve_inertial`: the shear rate
    v/r - dv/dr, the momentum divergence -(d/dr + 2/r) (that is -(1/r^2) d(r^2 .)/dr)
    and the polar Laplacian, on the radii of `_grid`."""
    cb, r, P, jac = _grid(scene, n)
    D = jnp.asarray(cb.D) * jac
    return InertialGeometry(r, P, jnp.diag(1.0 / r) - D, -(D + jnp.diag(2.0 / r)),
                            _laplacian(cb, r, jac), lambda y: _interpolate(scene, n, y))


@dataclasses.dataclass(frozen=True)
class CouetteSteady(WallDrivenSteady):
    """Steady annular Couette flow: unknowns z = (g / g_s at n + 1 nodes, tau_in / tau_s),
    node 0 at the inner wall (module `calib._scenes.couette`)."""

    n: int = 32
    max_iter: int = 60
    tol: float = 1e-13
    start: str = "auto"
    first_step: float | None = None

    @staticmethod
    def _scales(scene, material):
        # As the planar shear's: the wall speed over the gap and the yield stress.
        return scene.V / ((scene.R_out - scene.R_in) * material.mu_s), material.mu_s * scene.Pw

    def _omega_in(self, g, tau_in, scene, cb, r, P, jac):
        """int g tau / (P r) dr: the inner wall's angular velocity the profile gives."""
        return jnp.dot(cb.weights, phys.shear_rate(g, scene.stress(tau_in, r), P) / r) / jac

    def residual(self, z, theta):
        scene, material = theta
        cb, r, P, jac = _grid(scene, self.n)
        g_s, tau_s = self._scales(scene, material)
        g, tau_in = g_s * z[:-1], tau_s * z[-1]
        mu = phys.stress_ratio(scene.stress(tau_in, r), P)
        lap = _laplacian(cb, r, jac)
        rate = phys.fluidity_rate(g, lap @ g, mu, P, material, scene) / g_s
        dg = (cb.D[[0, -1]] @ z[:-1]) / self.n**2
        walls = [wall_row(c, z[:-1][i], dg[k], tau, P[i], g_s, material, scene)
                 for k, (i, c, tau) in enumerate(zip((0, -1), (scene.g_bottom, scene.g_top),
                                                     _wall_stresses(scene, tau_in),
                                                     strict=True))]
        omega = self._omega_in(g, tau_in, scene, cb, r, P, jac)
        # Rows line up with the unknowns (see `mass`): wall, interior, wall, constraint.
        return jnp.concatenate([walls[0][None], rate[1:-1], walls[1][None],
                                (omega * scene.R_in / scene.V - 1.0)[None]])

    def _poor_guess(self, theta):
        """"flat" (g uniform at g_s) or "local" (the local rheology at tau_in = 1.2 mu_s Pw,
        floored at 1e-2 g_s), each with the tau_in that meets the wall speed."""
        scene, material = theta
        cb, r, P, jac = _grid(scene, self.n)
        g_s, tau_s = self._scales(scene, material)
        if self.start == "flat":
            g = jnp.full_like(r, g_s)
        else:
            mu = phys.stress_ratio(scene.stress(1.2 * material.mu_s * scene.Pw, r), P)
            g = jnp.maximum(phys.local_fluidity(mu, P, material, scene), 1e-2 * g_s)
        # The wall speed is linear in tau_in for a given g.
        tau = (scene.V / scene.R_in) / self._omega_in(g, 1.0, scene, cb, r, P, jac)
        return jnp.concatenate([g / g_s, (tau / tau_s)[None]]), jnp.asarray(1.0)

    def _ground_guess(self, theta):
        scene, material = theta
        n = self.n
        cb, r, P, jac = _grid(scene, n)
        # Linearised about g = 0: (-A^2 d^2 Lap + mu_s) g = tau_in (R_in / r)^2 / P g, a
        # generalised eigenproblem whose smallest eigenvalue has the positive ground state.
        eye = jnp.eye(n + 1)
        K = -((material.A * scene.d) ** 2) * _laplacian(cb, r, jac) + material.mu_s * eye
        K = K.at[0].set(linear_row(scene.g_bottom, eye[0], cb.D[0]))
        K = K.at[-1].set(linear_row(scene.g_top, eye[-1], cb.D[-1]))
        M = jnp.diag((scene.R_in / r) ** 2 / P).at[0, 0].set(0.0).at[-1, -1].set(0.0)
        return self._wall_driven_start(
            theta, K, M, r, P, lambda g, tau: self._omega_in(g, tau, scene, cb, r, P, jac),
            scene.V / scene.R_in)

    def fields(self, z, theta, y):
        """v, g, tau, P at radii y."""
        scene, material = theta
        cb, r, P, jac = _grid(scene, self.n)
        g = self.nodal_fluidity(z, theta)
        tau_in = self.stress(z, theta)
        omega = _angular_velocity(scene, cb, r, P, jac, g, scene.stress(tau_in, r))
        E = _interpolate(scene, self.n, y)
        return y * (E @ omega), E @ g, scene.stress(tau_in, y), scene.pressure(y)


def _angular_velocity(scene, cb, r, P, jac, g, tau):
    """omega(r) = V / R_in - int_{R_in}^r g tau / (P r') dr' at the nodes."""
    rate = phys.shear_rate(g, tau, P) / r
    return scene.V / scene.R_in - (jnp.asarray(cb.cumulative) @ rate) / jac


def solve_quasistatic_couette(scene, material, ts, y_out, g_init, *, n, rtol, atol, max_steps,
                              adjoint):
    """v, g, tau at times `ts` and radii `y_out`: the quasi-static model in the annulus.

    The state is g at the interior nodes; the wall values follow from the wall conditions
    (`calib._forward.transient.wall_extension`), and tau_in(t) from the velocity constraint
    V / R_in = tau_in int g R_in^2 / (P r^3) dr, linear in tau_in unless a wall prescribes
    g_loc at its stress (then Newton's method on it, exact in a few steps: g_loc tau is
    piecewise linear in tau).
    """
    cb, r, P, jac = _grid(scene, n)
    conditions = (scene.g_bottom, scene.g_top)
    X, Y = (jnp.asarray(a) for a in wall_extension(n, *(c.prescribes_value
                                                          for c in conditions)))
    lap = _laplacian(cb, r, jac)
    w = jnp.asarray(cb.weights) / jac
    kernel = (scene.R_in / r) ** 2 / (P * r)  # omega_in = tau_in int g kernel dr
    omega_target = scene.V / scene.R_in
    g_s, _ = scene.transient_scales(material)
    stress_dependent = any(c.homogeneous() != c for c in conditions)

    def full(g_in, tau_in):
        walls = jnp.stack([
            c.wall_value(tau, p, material, scene) if c.prescribes_value
            else jnp.zeros_like(jnp.asarray(tau, dtype=float))
            for c, tau, p in zip(conditions, _wall_stresses(scene, tau_in), (P[0], P[-1]),
                                 strict=True)])
        return X @ g_in + Y @ walls

    def state(z):
        g_in = g_s * z
        g = full(g_in, 0.0)  # exact unless a wall value depends on tau_in
        tau_in = omega_target / jnp.dot(w, g * kernel)
        if stress_dependent:
            def newton(_, tau):
                excess = lambda s: s * jnp.dot(w, full(g_in, s) * kernel) - omega_target  # noqa: E731
                f, df = jax.jvp(excess, (tau,), (jnp.ones_like(tau),))
                return tau - f / df

            tau_in = jax.lax.fori_loop(0, 8, newton, tau_in)
            g = full(g_in, tau_in)
        return g, scene.stress(tau_in, r)

    def vector_field(t, z, args):
        g, tau = state(z)
        mu = phys.stress_ratio(tau, P)
        rate = phys.fluidity_rate(g, lap @ g, mu, P, material, scene) / material.t0
        return rate[1:-1] / g_s

    z0 = jnp.broadcast_to(g_init / g_s, (n - 1,))
    sol = integrate(vector_field, z0, ts, rtol, atol, max_steps, adjoint, material)
    E = _interpolate(scene, n, y_out)

    def at_radii(z):
        g, tau = state(z)
        omega = _angular_velocity(scene, cb, r, P, jac, g, tau)
        return y_out * (E @ omega), E @ g, E @ tau, g, tau[0]

    v, g, tau, g_nodes, tau_in = jax.vmap(at_radii)(sol.ys)
    return TransientResult(v, g, tau, g_nodes[-1], tau_in[-1], sol)
