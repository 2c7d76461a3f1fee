"""The inclined plane: a gravity-driven layer with a free surface, and its H_stop.

A layer of thickness H lies on a rough base inclined at angle theta; z is measured from
the base (z = 0) up to the free surface (z = H). Steady, uniform flow along the slope
has (docs/model.md, "Inclined plane"; Kamrin & Henann, Soft Matter 11, 179 (2015), "Nonlocal
modeling of granular flows down inclines"):

    pressure       P(z) = phi rho_s grav cos(theta) (H - z)
    shear stress   tau(z) = tan(theta) P(z),  so mu = tan(theta) at every height
    constitutive   du/dz = g mu,  u(0) = 0  (no slip at the base)
    fluidity       0 = A^2 d^2 g'' - (mu_s - mu) g - b sqrt(rho_s d^2 / P) mu g^2

with one fluidity condition per boundary (`calib._scenes.boundary`): by default g = 0 at the
base (`g_bottom = ZeroFluidity()`) and zero flux at the free surface
(`g_top = ZeroFlux()`), Kamrin & Henann's choice. The stress is known everywhere, so
unlike the planar shear and channel there is no stress unknown: the fluidity alone
decides whether and how the layer flows.

The free surface (P -> 0). sqrt(rho_s d^2 / P) diverges there like (H - z)^(-1/2), so g
is not smooth in z: g = g_H + c (H - z)^(3/2) + ... (the g'' it balances), and
Chebyshev collocation in z converges only algebraically. In s = sqrt(1 - z / H) the
solution is a power series (s^0, s^3, s^4, ...), and written for g and its flux
q = dg/dz the equations have polynomial coefficients, with no singular term left:

    dg/ds = -2 H s q,    (A d)^2 dq/ds = -2 H [(mu_s - mu) s g + b mu k g^2],
    k = sqrt(rho_s d^2 / (phi rho_s grav cos(theta) H))   (sqrt(rho_s d^2 / P) = k / s).

`InclineSteady` collocates this first-order system on Chebyshev nodes in s (node 0 at
the base, s = 1; node n at the surface, s = 0), so the convergence is spectral
(tests/test_incline.py measures it against scipy's solve_bvp and across degrees).

Flowing or arrested: H_stop. g = 0 solves the problem at every H and theta. Linearised
about it, t0 dg/dt = A^2 d^2 g'' + (tan(theta) - mu_s) g has constant coefficients
(P drops out of the linear terms) and, with g(0) = 0 and g'(H) = 0, the ground mode
sin(pi z / (2 H)) grows when tan(theta) - mu_s > (pi A d / (2 H))^2, i.e. above

    H_stop(theta) = pi A d / (2 sqrt(tan(theta) - mu_s))          (`h_stop`),

independent of b (the rate term is quadratic in g). No steady flow exists below it,
not only no stable one: multiplying the fluidity equation by g >= 0 and integrating
(the boundary terms vanish under both conditions) gives
int b mu sqrt(rho_s d^2 / P) g^3 dz = (mu - mu_s) int g^2 - A^2 d^2 int g'^2
<= [(mu - mu_s) - (pi A d / (2 H))^2] int g^2 (Poincare), which is negative for
H < H_stop unless g = 0. Above it the flowing branch grows from g = 0 continuously (its
amplitude is proportional to H - H_stop near the threshold). The steady solver starts
from the local rheology and follows pseudo-time (`calib._forward.newton`): below H_stop the
iterate decays to g = 0 and the status is NO_FLOW (the growth rate above is negative:
the layer is arrested, a valid outcome that fits treat as the channel's NO_FLOW);
tan(theta) <= mu_s never flows (H_stop = inf). A `LocalFluidity` base prescribes
g = g_loc > 0 above yield: such a layer flows at every thickness (no H_stop).

Transients are not implemented for this scene: at the free surface the singular terms
of t0 dg/dt cancel only in the steady state, so the surface row of a transient becomes
an algebraic constraint (a DAE), which `calib._forward.transient`'s methods of lines are not
written for. `calib.Incline` refuses the quasi-static and inertial models, and the PINN.

Defaults: glass beads of d = 0.8 mm at phi = 0.6, H = 20 d, theta = 25 degrees
(tan(theta) = 0.466 against mu_s = 0.382: H_stop = 2.6 d at A = 0.48).
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax.numpy as jnp

from .._forward.chebyshev import basis, interpolation_matrix
from .._forward.params import as_material
from .._validate import finite_scalar, is_concrete
from .boundary import ZeroFluidity, ZeroFlux
from .planar import (
    DEFAULT_D,
    DEFAULT_GRAV,
    DEFAULT_PHI,
    DEFAULT_RHO_S,
    AbstractScene,
    check_common,
    check_given,
)

_THETA = math.radians(25.0)


class Incline(AbstractScene):
    """A layer of thickness H on a rough base inclined at `theta`, free surface on top
    (the physics: the site's *The model* page, "Inclined plane"; H_stop: `calib.h_stop`).
    Steady profiles only, by Chebyshev collocation in s = sqrt(1 - z / H), in which the
    free surface (P -> 0) leaves no singular term; the quasi-static and inertial models and
    the PINN are refused.

    Args:
        d: grain diameter [m] (0.8 mm).
        rho_s: grain density [kg/m^3] (2450).
        phi: solid fraction, in (0, 1) (0.6).
        grav: gravity [m/s^2] (9.81).
        H: layer thickness [m] (20 d).
        theta: inclination [rad], in (0, pi/2) (25 degrees).
        g_bottom: fluidity condition at the base: `calib.ZeroFluidity()` (g = 0, the
            default), `calib.ZeroFlux()` or `calib.LocalFluidity()` (see
            `calib.FluidityCondition`).
        g_top: fluidity condition at the free surface: `calib.ZeroFlux()` (the default)
            or `calib.ZeroFluidity()`; `calib.LocalFluidity()` means g = 0 there as well
            (g_loc vanishes with the pressure).

    Attributes:
        Pw: the pressure on the base, phi rho_s grav cos(theta) H [Pa] (derived; the
            pressure scale that the other scenes' wall pressure is).
    """

    theta: float
    kind = "incline"
    toml_fields = ("d", "rho_s", "phi", "grav", "H", "theta")
    # Glass beads (Henann & Kamrin): tan(25 deg) = 0.466 > mu_s, H_stop = 2.6 d < H.
    example_params: ClassVar[dict] = dict(A=0.48, mu_s=0.382, b=0.938)
    can_stop = True
    coordinate = "z"
    pinn_refusal = ("its problems have no free surface: at z = H the pressure vanishes and "
                    "the fluidity equation's rate term diverges, which the planar problems' "
                    "collocation in y does not resolve; fit it with calib.fit's steady "
                    "solver (method='nuts' or 'map')")
    # One profile's shape fixes H / H_stop, i.e. A^2 / (tan(theta) - mu_s), and its
    # amplitude (tan(theta) - mu_s) / b: (A^2, tan(theta) - mu_s, b) -> lambda (...) is
    # exact. The base stress is tan(theta) Pw whatever the material.
    identifiability_hints = (
        ("angles", "a profile at a second inclination"),
        ("h_stop", "H_stop data at several angles (calib.HStopData)"))
    # Measured (tests/test_incline.py, against degree 80): the default layer's velocity is
    # off by 2.5e-6, 2.1e-8 and 1.3e-12 of its surface speed at degrees 24, 32 and 48: a
    # fit's 24 nodes are 1/4000 of a 1 % noise off.
    steady_degree = 40
    fit_degree = 24

    def __init__(self, *, d=DEFAULT_D, rho_s=DEFAULT_RHO_S, phi=DEFAULT_PHI, grav=DEFAULT_GRAV,
                 H=None, theta=_THETA,
                 g_bottom=ZeroFluidity(), g_top=ZeroFlux()):
        check_given("Incline", d=d, rho_s=rho_s, phi=phi, grav=grav, H=H, theta=theta)
        self.d, self.rho_s, self.phi, self.grav = d, rho_s, phi, grav
        self.g_bottom, self.g_top = g_bottom, g_top
        self.H = 20.0 * d if H is None else H
        self.theta = theta
        finite_scalar("Incline", "theta", self.theta)
        if is_concrete(theta) and not 0.0 < float(theta) < 0.5 * math.pi:
            raise ValueError(f"Incline: `theta` is the inclination in radians and must lie "
                             f"in (0, pi/2), got {float(theta)!r}")
        # Stored, not a property: the base class declares Pw a field.
        cos = math.cos(float(theta)) if is_concrete(theta) else jnp.cos(theta)
        self.Pw = phi * rho_s * grav * cos * self.H  # pyright: ignore[reportAttributeAccessIssue]
        check_common("Incline", self)

    @property
    def G(self):
        """No body force beyond gravity's along-slope part, which `stress` carries."""
        return 0.0

    @property
    def mu(self):
        """The stress ratio tan(theta), the same at every height."""
        return jnp.tan(self.theta)

    @property
    def stress_wall(self):
        """The base, z = 0: its shear stress is tan(theta) Pw whatever the material, so a
        measured base stress carries no information on A, mu_s or b."""
        return 0.0

    def pressure(self, y):
        """P(z) = phi rho_s grav cos(theta) (H - z) [Pa]: zero at the free surface."""
        return self.Pw * (1.0 - jnp.asarray(y, dtype=float) / self.H)

    def stress(self, tau0, y):
        """tau(z) = tan(theta) P(z), for the stress scalar tau0 = tau(0) = tan(theta) Pw."""
        return tau0 * (1.0 - jnp.asarray(y, dtype=float) / self.H)

    def stress_ratio(self, tau, P):
        """tan(theta) at every height, the free surface included (where tau / P is 0 / 0)."""
        return jnp.broadcast_to(self.mu, jnp.shape(jnp.asarray(P)))

    def shear_rate(self, g, tau, P):
        """du/dz = g tan(theta), the free surface included."""
        return g * self.mu

    def speed_scale(self):
        """The scene's velocity scale [m/s], as the channel's: a layer of height H sheared
        at inertial number 1e-3 at the base pressure, 1e-3 sqrt(Pw / rho_s) H / d."""
        return 1e-3 * jnp.sqrt(self.Pw / self.rho_s) * self.H / self.d

    def wall_velocity(self, t, ramp: bool):
        """0: the base is fixed (the surface is free)."""
        return 0.0

    def steady_problem(self, n=None, **options):
        return InclineSteady(n=n or self.steady_degree, **options)

    def quasistatic_solver(self):
        raise NotImplementedError(_NO_TRANSIENT)

    def inertial_solver(self):
        raise NotImplementedError(_NO_TRANSIENT)

    def growth_rate_if(self, material, tau0, wanted):
        """Growth rate t0 dg/dt / g of the ground mode of the linearised problem (exact:
        constant coefficients), tan(theta) - mu_s - (A d kappa)^2, with kappa = pi / (2 H)
        for one value and one flux condition, pi / H for two values, 0 for two fluxes."""
        values = sum(c.homogeneous().prescribes_value for c in (self.g_bottom, self.g_top))
        kappa = (0.0, 0.5 * jnp.pi / self.H, jnp.pi / self.H)[values]
        return jnp.where(wanted, self.mu - material.mu_s - (material.A * self.d * kappa) ** 2,
                         1.0)


_NO_TRANSIENT = (
    "calib.Incline has no transient model: at the free surface (P = 0) the singular terms "
    "of the fluidity equation cancel only in the steady state, so a transient's surface "
    "row is an algebraic constraint that calib's methods of lines do not handle. Fit "
    "steady profiles (model='steady') and H_stop data (calib.HStopData).")


def h_stop(params, theta, *, d):
    """The thickness [m] below which a layer on an incline at `theta` [rad] does not flow.

    For the default conditions (g = 0 at the base, zero flux at the free surface) the
    linear stability of g = 0 gives H_stop = pi A d / (2 sqrt(tan(theta) - mu_s)): b does
    not enter. No steady flow exists below it, not only no stable one: multiplied by
    g >= 0 and integrated, the fluidity equation gives int b mu sqrt(rho_s d^2 / P) g^3 dz
    <= [(mu - mu_s) - (pi A d / (2 H))^2] int g^2 dz (Poincare), negative below H_stop
    unless g = 0. inf where tan(theta) <= mu_s (the layer never flows). Reference: Kamrin
    & Henann, Soft Matter 11, 179 (2015), who found NGF's H_stop(theta) to follow the size
    effect of Pouliquen's inclined-plane data (Phys. Fluids 11, 542, 1999).

    Args:
        params: a `calib.Material` or a mapping with "A" and "mu_s" (others ignored).
        theta: inclination(s) [rad], a number or an array (any shape).
        d: grain diameter [m].
    """
    from collections.abc import Mapping

    if isinstance(params, Mapping) and "b" not in params:
        params = {**params, "b": 1.0}  # b does not enter H_stop
    material = as_material(params, "calib.h_stop: params")
    finite_scalar("calib.h_stop", "d", d)
    theta = jnp.asarray(theta, dtype=float)
    if is_concrete(theta) and not bool(jnp.all((theta > 0) & (theta < 0.5 * jnp.pi))):
        raise ValueError("calib.h_stop: `theta` is the inclination in radians and must lie "
                         f"in (0, pi/2), got {theta}")
    excess = jnp.tan(theta) - material.mu_s
    flows = excess > 0
    root = jnp.sqrt(jnp.where(flows, excess, 1.0))
    return jnp.where(flows, 0.5 * jnp.pi * material.A * d / root, jnp.inf)


def _grid(scene, n):
    """Chebyshev nodes x, the map's s = (1 - x) / 2 = sqrt(1 - z / H) and the heights."""
    cb = basis(n)
    s = 0.5 * (1.0 - jnp.asarray(cb.x))
    return cb, s, scene.H * (1.0 - s**2)


@dataclasses.dataclass(frozen=True)
class InclineSteady:
    """Steady incline flow on nodes in s (module `calib._scenes.incline`): unknowns
    z = (g / g_s at n + 1 nodes, H q / g_s at n + 1 nodes, tau(0) / tau_s), with
    g_s = sqrt(Pw / (rho_s d^2)) and tau_s = tan(theta) Pw; node 0 is the base.

    Rows: the flux equation at each node (time-dependent: it is s t0 dg/dt / g_s, the
    mass of row j is s_j), the definition of the flux at each node (algebraic), the
    stress scalar's trivial row. Each boundary condition replaces, at its node, the row
    of the quantity it prescribes' partner: a prescribed g replaces the flux-definition
    row there, a zero flux the flux equation (as collocation of y' = f drops the node
    where y is given).
    """

    n: int = 32
    max_iter: int = 200
    tol: float = 1e-13
    start: str = "auto"
    first_step: float | None = None

    @staticmethod
    def _scales(scene, material):
        return jnp.sqrt(scene.Pw / (scene.rho_s * scene.d**2)), scene.mu * scene.Pw

    def _surface_value(self):
        return 0.0  # g_loc at P = 0, and ZeroFluidity

    def residual(self, z, theta):
        scene, material = theta
        n, N = self.n, self.n + 1
        cb, s, _ = _grid(scene, n)
        D = -2.0 * jnp.asarray(cb.D)  # d/ds = -2 d/dx
        g_s, _ = self._scales(scene, material)
        g, q = z[:N], z[N:2 * N]
        eps2 = (material.A * scene.d / scene.H) ** 2
        mu = scene.mu
        # (A d / H)^2 dq/ds = -2 [(mu_s - mu) s g + b mu g^2]   (k g_s = 1), times -1/2.
        flux_eq = -0.5 * eps2 * (D @ q) - (material.mu_s - mu) * s * g - material.b * mu * g**2
        # dg/ds = -2 s q  (q here is H q / g_s).
        flux_def = D @ g + 2.0 * s * q
        base, surface = scene.g_bottom, scene.g_top
        if base.prescribes_value:
            P0 = scene.Pw
            value = base.wall_value(mu * P0, P0, material, scene) / g_s
            flux_def = flux_def.at[0].set(g[0] - value)
        else:
            flux_eq = flux_eq.at[0].set(q[0])
        if surface.prescribes_value:
            flux_def = flux_def.at[n].set(g[n] - self._surface_value())
        else:
            flux_eq = flux_eq.at[n].set(q[n])
        return jnp.concatenate([flux_eq, flux_def, (z[-1] - 1.0)[None]])

    def mass(self):
        n, N = self.n, self.n + 1
        s = 0.5 * (1.0 - basis(n).x)
        return jnp.concatenate([jnp.asarray(s), jnp.zeros(N + 1)])

    def guess(self, theta):
        """The local rheology g_loc = g_s s (mu - mu_s) / (b mu), floored at 1e-2 g_s, and
        zero flux ("auto" and "local"), or g uniform at 1e-2 g_s ("flat"); pseudo-time
        from a step of one relaxation time unless `first_step`, as for the channel:
        the transient selects the flowing branch where one exists."""
        scene, material = theta
        _, s, _ = _grid(scene, self.n)
        floor = 1e-2
        if self.start == "flat":
            g = jnp.full_like(s, floor)
        else:
            excess = jnp.maximum(scene.mu - material.mu_s, 0.0)
            g = jnp.maximum(s * excess / (material.b * scene.mu), floor)
        if scene.g_bottom.prescribes_value:  # start on the base condition
            g_s, _ = self._scales(scene, material)
            P0 = scene.Pw
            g = g.at[0].set(scene.g_bottom.wall_value(scene.mu * P0, P0, material, scene) / g_s)
        z = jnp.concatenate([g, jnp.zeros_like(s), jnp.ones(1)])
        dt = jnp.asarray(1.0 if self.first_step is None else self.first_step, float)
        return z, dt

    def is_rigid(self, z, theta):
        return jnp.max(jnp.abs(z[:self.n + 1])) < 1e-10

    def stress(self, z, theta):
        scene, material = theta
        return self._scales(scene, material)[1] * z[-1]

    def nodal_fluidity(self, z, theta):
        scene, material = theta
        return self._scales(scene, material)[0] * z[:self.n + 1]

    def fields(self, z, theta, y):
        """u, g, tau, P at heights y (u(0) = 0; du/dz = g mu)."""
        scene, material = theta
        cb, s, _ = _grid(scene, self.n)
        g_s, _ = self._scales(scene, material)
        g_hat = z[:self.n + 1]
        # du/ds = -2 H s mu g, integrated from the base (node 0, x = -1; ds = -dx / 2).
        u_nodes = scene.H * scene.mu * g_s * (jnp.asarray(cb.cumulative) @ (s * g_hat))
        y = jnp.asarray(y, dtype=float)
        s_out = jnp.sqrt(jnp.maximum(1.0 - y / scene.H, 0.0))
        E = interpolation_matrix(1.0 - 2.0 * s_out, self.n)
        P = scene.pressure(y)
        return E @ u_nodes, g_s * (E @ g_hat), scene.mu * P, P

