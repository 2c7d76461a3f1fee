"""The planar NGF scenes of docs/model.md: wall-driven shear and pressure-driven channel.

Both are immutable pytrees (`eqx.Module`) whose float fields may be traced, so a
batch of experiments can be vmapped. SI units. y runs from the bottom wall
(y = 0) to the top wall (y = H); gravity points to -y, so the lithostatic
pressure is P(y) = Pw + rho grav (H - y) with rho = phi rho_s.

A scene owns its physics: besides its fields it says how it is driven (the wall
kinematics `wall_velocity`, the body force `G`, the stress law `stress`), its natural
scales, whether it can stop (`can_stop`, and the growth rate of small g about the rigid
state that tells NO_FLOW from COLLAPSED), the steady problem and Chebyshev layout it
needs (`steady_problem`: one domain, or split at the kink of |tau|), its default
resolutions, its coordinate (`coordinate`, `domain`) and the wall where a measured wall
stress is read (`stress_wall`), its momentum closure (`moving_wall`: a wall's speed fixes
the stress, or a body force does; `wall_speeds`, `stress_scale`, `stress_scalar`),
whether the PINN problems take it (`pinn`, `check_pinn`), an example material for its
defaults (`example_params`), and its name in scene files (`kind`, `toml_fields`). The
forward models, the experiments, the PINN problems, the plots, the command line and the
files ask the scene and do not branch on its type. Every scene class registers itself
by `kind` (`SCENES`), which is how files and the command line find it; a new scene is one
module that subclasses `AbstractScene` (e.g. `calib._scenes.couette`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._forward import physics as phys
from .._forward.steady import ChannelSteady, ShearSteady
from .._forward.transient import solve_inertial, solve_quasistatic, solve_quasistatic_channel
from .._validate import finite_scalar, is_concrete, real_array
from .boundary import FluidityCondition, ZeroFlux, check_condition

SCENES: dict = {}
"""Scene classes by their `kind` (the name in scene files), filled as they are defined
(alphabetical by kind)."""

DEFAULT_D = 0.8e-3
DEFAULT_RHO_S = 2450.0
DEFAULT_PHI = 0.6
DEFAULT_GRAV = 9.81


def check_given(name: str, **fields) -> None:
    """Each given field is a real number: checked before the defaults (H = 20 d, ...) are
    computed from them, so that `Shear(d="0.8mm")` names `d` instead of failing in an
    arithmetic expression."""
    for field, value in fields.items():
        if value is not None:
            finite_scalar(name, field, value, positive=False)


# A layer (gap) thinner than this many grain diameters is refused: NGF is a continuum
# model, and across fewer than two grains there is no continuum to describe.
MIN_GRAINS = 2.0


def check_common(name: str, scene, *, thickness: str = "H") -> None:
    """The checks every scene shares; `thickness` names the layer's field in messages
    (the chute's gap `W`, the Couette cell's radii)."""
    # The given fields first: H and Pw default to expressions in them.
    finite_scalar(name, "phi", scene.phi)
    if is_concrete(scene.phi) and not 0.0 < float(scene.phi) < 1.0:
        raise ValueError(f"{name}: `phi` must lie in (0, 1), got {float(scene.phi)}")
    for field in ("d", "rho_s", "grav", "H", "Pw"):
        finite_scalar(name, thickness if field == "H" else field, getattr(scene, field))
    for field in ("g_bottom", "g_top"):
        check_condition(name, field, getattr(scene, field))
    if is_concrete(scene.H) and is_concrete(scene.d) and \
            float(scene.H) < MIN_GRAINS * float(scene.d):
        raise ValueError(
            f"{name}: `{thickness}` = {float(scene.H):g} m is {float(scene.H / scene.d):.2g} "
            f"grain diameters (d = {float(scene.d):g} m): fewer than {MIN_GRAINS:g} grains "
            "across, the continuum (NGF) does not hold; check the units of H and d")


class AbstractScene(eqx.Module):
    """Fields shared by every scene, and the physics each scene supplies (abstract).

    Class attributes a scene sets: `kind` (its name in scene files), `toml_fields` (the
    float fields a file holds), `can_stop` (whether g = 0 can be its steady state),
    `moving_wall` (its momentum closure: True when a moving wall drives the flow, whose
    speed then fixes the stress scalar tau0 and wall slip is a fraction of that speed;
    False when a body force drives it between fixed walls, tau0 then fixed by u = 0 at
    both), `pinn` (whether `calib._pinn.ngf`'s problems take it; `pinn_refusal` says why not),
    its coordinate's name (`coordinate`: "y" for a height) and range in error messages
    (`domain_label`), `example_params` (a material its defaults were chosen for: what
    `calib forward` shows), and its Chebyshev degrees: `steady_degree`, `fit_degree`
    (a fit's steady solves), `quasistatic_degree`, `inertial_degree`.
    """

    kind: ClassVar[str] = ""
    toml_fields: ClassVar[tuple] = ()
    can_stop: ClassVar[bool] = False
    moving_wall: ClassVar[bool] = False
    pinn: ClassVar[bool] = False
    # Why `calib._pinn.ngf` refuses a scene whose `pinn` is False (ends a sentence).
    pinn_refusal: ClassVar[str] = ("calib's PINN problems are not written for it; use "
                                   "method=calib.MAP(...) or calib.NUTS(...)")
    coordinate: ClassVar[str] = "y"
    example_params: ClassVar[dict] = {}
    steady_degree: ClassVar[int] = 32
    fit_degree: ClassVar[int | None] = None
    quasistatic_degree: ClassVar[int] = 24
    inertial_degree: ClassVar[int] = 32
    # What would identify the parameters where this scene's data alone leave a ridge
    # (`calib.fit`'s identifiability check): (key, advice) pairs; the keys
    # "stress_driven", "wall_stress" and "transient" are dropped when the data have one.
    identifiability_hints: ClassVar[tuple] = (
        ("stress_driven", "a channel (stress-driven) experiment"),
        ("wall_stress", "a measured wall shear stress"),
        ("transient", "transient data"))
    # The keys of those hints that an experiment in this scene supplies by itself (a
    # stress-driven scene: "stress_driven"); the check asks the scene, not its type.
    supplies: ClassVar[tuple] = ()
    # Whether a fit's chains of steady solves may run batched on one device: not when a
    # solve makes a host call (the channel's eigenvalue check) or is costly to batch.
    batches_chains: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.kind:
            # Kept in alphabetical order, so that every listing of the kinds (error
            # messages, help) is the same whichever module was imported first.
            entries = sorted({**SCENES, cls.kind: cls}.items())
            SCENES.clear()
            SCENES.update(entries)

    d: float
    rho_s: float
    phi: float
    grav: float
    H: float
    Pw: float
    # Static: a condition is part of a compiled program's identity, never a traced value.
    g_bottom: FluidityCondition = eqx.field(static=True)
    g_top: FluidityCondition = eqx.field(static=True)

    @property
    def rho(self):
        """Bulk density phi * rho_s [kg/m^3]."""
        return self.phi * self.rho_s

    # The coordinate y of every position argument (heights here, radii in `calib.Couette`)
    # and its range as error messages spell it.
    domain_label: ClassVar[str] = "[0, H]"
    # The number of coordinates of a position. Positions travel as (n, dim) arrays through
    # `Data.positions`, the experiments, the noise models and `Solution.positions`; a
    # scene of more dimensions overrides `dim`, `check_positions` and its discretisation.
    dim: ClassVar[int] = 1

    @property
    def domain(self):
        """(lo, hi): the range of the coordinate y, here the heights [0, H] [m]."""
        return 0.0, self.H

    def check_positions(self, where: str, name: str, x):
        """`x` as an (n, dim) float array of positions inside the scene, else a ValueError
        from `where` naming the argument `name`. A 1D scene also takes a vector of n
        coordinates. Traced values are only reshaped (they cannot be checked)."""
        if not is_concrete(x):
            x = jnp.asarray(x, dtype=float)
            return x[:, None] if x.ndim == 1 and self.dim == 1 else x
        shapes = "(n,) or (n, 1)" if self.dim == 1 else f"(n, {self.dim})"
        if np.size(x) == 0:
            raise ValueError(f"{where}: `{name}` must be a non-empty array of shape {shapes} "
                             f"(positions in calib.{type(self).__name__}), got shape "
                             f"{np.shape(x)}")
        arr = real_array(where, name, x, f"shape {shapes}")
        if arr.ndim == 1 and self.dim == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[1] != self.dim:
            raise ValueError(f"{where}: `{name}` must be a non-empty array of shape {shapes} "
                             f"(positions in calib.{type(self).__name__}), got shape "
                             f"{arr.shape}")
        lo, hi = self.domain
        if is_concrete(lo) and is_concrete(hi):
            lo, hi = float(lo), float(hi)
            if arr.min() < lo * (1 - 1e-12) or arr.max() > hi * (1 + 1e-12):
                raise ValueError(f"{where}: `{name}` must lie in {self.domain_label} = "
                                 f"[{lo:g}, {hi:g}] m, got values in [{arr.min():g}, "
                                 f"{arr.max():g}]")
        return arr

    @property
    def stress_wall(self):
        """The coordinate of the wall whose shear stress `calib.Data(wall_stress=...)`
        observes: the top wall, y = H."""
        return self.H

    def pressure(self, y):
        """Lithostatic pressure P(y) = Pw + rho grav (H - y) [Pa]."""
        return self.Pw + self.rho * self.grav * (self.H - y)

    def stress_ratio(self, tau, P):
        """mu = |tau| / P (a scene whose stress and pressure vanish together, the
        incline's free surface, gives the limit)."""
        return phys.stress_ratio(tau, P)

    def shear_rate(self, g, tau, P):
        """The constitutive law du/dy = g tau / P."""
        return phys.shear_rate(g, tau, P)

    def wall_speeds(self) -> tuple:
        """(speed of the wall at `domain[0]`, of the wall at `domain[1]`) in the steady
        state [m/s]: u(0) = 0 and the top wall's `wall_velocity` in the planar scenes."""
        return 0.0, self.wall_velocity(0.0, False)

    def stress_scale(self, mu):
        """The scale of the stress scalar tau0 [Pa] for a material of friction `mu`
        (mu_s): the scene's `stress` law with tau0 at this scale is its typical stress."""
        raise NotImplementedError

    def stress_scalar(self, tau, y):
        """The stress scalar tau0 whose `stress` law gives the shear stress `tau` at `y`
        (the law is affine in tau0 in every scene: solved exactly)."""
        offset = self.stress(0.0, y)
        return (tau - offset) / (self.stress(1.0, y) - offset)

    def check_pinn(self, where: str) -> None:
        """Raise a ValueError from `where` unless `calib._pinn.ngf`'s problems take this scene
        (`pinn`), saying why not (`pinn_refusal`)."""
        if not self.pinn:
            raise ValueError(f"{where}: the PINN takes the planar scenes only, not "
                             f"calib.{type(self).__name__}: {self.pinn_refusal}")

    def g_scale(self):
        """The fluidity scale sqrt(Pw / (rho_s d^2)) [1/s] of the local rheology."""
        return jnp.sqrt(self.Pw / (self.rho_s * self.d**2))

    def stress(self, tau0, y):
        """The quasi-static shear stress tau(y) = tau0 - G y for the stress scalar tau0 =
        tau(0) (momentum balance with the body force G)."""
        return tau0 - self.G * y

    # --- what each scene supplies
    def wall_velocity(self, t, ramp: bool):
        """u(H, t) of the top wall (u(0) = 0 in every planar scene)."""
        raise NotImplementedError

    def transient_scales(self, material):
        """(g, u) scales of a transient's ODE state, so that it is O(1)."""
        raise NotImplementedError

    def ramped_wall_speeds(self, t) -> tuple:
        """(u at `domain[0]`, at `domain[1]`) at time t in the inertial model, whose moving
        wall is ramped up from rest: u(0) = 0 and the top wall's ramped `wall_velocity`."""
        return 0.0, self.wall_velocity(t, True)

    def wall_acceleration(self, t) -> tuple:
        """(du/dt at `domain[0]`, at `domain[1]`) in the inertial model (ramped walls)."""
        return 0.0, 0.0

    def steady_problem(self, n=None, **options):
        """The steady problem (unknowns, residual, guess; `calib._forward.steady`) at degree n."""
        raise NotImplementedError

    def quasistatic_solver(self):
        """The quasi-static transient solver function of `calib._forward.transient`."""
        raise NotImplementedError

    def inertial_solver(self):
        """The inertial transient solver function: `calib._forward.transient.solve_inertial` on the
        planar geometry (a scene in other coordinates passes its own `geometry`)."""
        return solve_inertial

    def with_wall_speed(self, fraction):
        """The scene whose moving wall runs at `fraction` of its speed (wall slip,
        `calib._forward.slip`; scenes with `moving_wall`)."""
        raise NotImplementedError(f"calib.{type(self).__name__} has no moving wall")

    def growth_rate_if(self, material, tau0, wanted):
        """Growth rate of small g about the rigid state at the stress scalar tau0 where
        `wanted` (a scene that can stop), else 1.0."""
        return jnp.asarray(1.0)


class Shear(AbstractScene):
    """Wall-driven planar shear with gravity (Henann & Kamrin's ShearGrav setup).

    The bottom wall is fixed, u(0) = 0; the top wall moves at u(H) = U and
    presses with normal stress Pw. No body force along x (G = 0), so the
    quasi-static shear stress is uniform and fixed by the wall velocity.

    Args:
        d: grain diameter [m] (0.8 mm).
        rho_s: grain density [kg/m^3] (2450).
        phi: solid fraction, in (0, 1) (0.6).
        grav: gravity [m/s^2] (9.81).
        H: layer height [m] (20 d).
        Pw: normal stress of the top wall [Pa] (6.67 phi rho_s grav d).
        U: top-wall velocity [m/s] (1e-3 sqrt(grav d)).
        ramp: inertial model only: the wall speeds up as U (1 - exp(-t / ramp)) [s]
            (1e-3 s), so that u(y, 0) = 0 is consistent.
        g_bottom, g_top: fluidity boundary condition at the bottom (y = 0) and top
            (y = H) wall: `calib.ZeroFlux()` (dg/dy = 0, the default),
            `calib.ZeroFluidity()` (g = 0) or `calib.LocalFluidity()` (g = g_loc at the
            wall's stress); see `calib.FluidityCondition` for which papers use which.
    """

    U: float
    ramp: float
    kind = "shear"
    toml_fields = ("d", "rho_s", "phi", "grav", "H", "Pw", "U", "ramp")
    moving_wall = True
    batches_chains = True
    pinn = True
    example_params: ClassVar[dict] = dict(A=0.83, mu_s=0.205, b=1.35)  # the paper's case 1
    # 24 nodes resolve a fit's profile to ~2e-12 of U (studies/results/speed_accuracy/
    # spectral.md), far below any noise, for less per NUTS step than the default 32.
    fit_degree = 24

    def __init__(self, *, d=DEFAULT_D, rho_s=DEFAULT_RHO_S, phi=DEFAULT_PHI, grav=DEFAULT_GRAV,
                 H=None, Pw=None, U=None,
                 ramp=1e-3, g_bottom=ZeroFlux(), g_top=ZeroFlux()):
        check_given("Shear", d=d, rho_s=rho_s, phi=phi, grav=grav, H=H, Pw=Pw, U=U)
        self.d, self.rho_s, self.phi, self.grav = d, rho_s, phi, grav
        self.g_bottom, self.g_top = g_bottom, g_top
        self.H = 20.0 * d if H is None else H
        self.Pw = 6.67 * phi * rho_s * grav * d if Pw is None else Pw
        self.U = 1e-3 * (grav * d) ** 0.5 if U is None else U
        self.ramp = ramp
        check_common("Shear", self)
        finite_scalar("Shear", "U", self.U)
        finite_scalar("Shear", "ramp", self.ramp)

    @property
    def G(self):
        """Body force along x [Pa/m]: none in this scene."""
        return 0.0

    def speed_scale(self):
        """The scene's velocity scale [m/s]: the wall speed U."""
        return self.U

    def stress_scale(self, mu):
        """mu Pw: the yield stress under the moving wall, where the band sits."""
        return mu * self.Pw

    def wall_velocity(self, t, ramp: bool):
        """U, or U (1 - exp(-t / ramp)) with the ramp (the inertial model)."""
        return self.U * (-jnp.expm1(-t / self.ramp)) if ramp else self.U

    def transient_scales(self, material):
        return self.U / (self.H * material.mu_s), self.U

    def wall_acceleration(self, t) -> tuple:
        """The ramped top wall: d/dt U (1 - exp(-t / ramp)) = U exp(-t / ramp) / ramp."""
        return 0.0, self.U * jnp.exp(-t / self.ramp) / self.ramp

    def with_wall_speed(self, fraction):
        return eqx.tree_at(lambda s: s.U, self, self.U * fraction)

    def steady_problem(self, n=None, **options):
        return ShearSteady(n=n or self.steady_degree, **options)

    def quasistatic_solver(self):
        return solve_quasistatic


class BodyForceDriven(AbstractScene):
    """A flow between walls at rest, driven by a body force `G` along it (abstract): the
    channel (a pressure gradient) and the vertical chute (gravity, `calib.Chute`).

    Quasi-statically tau = tau0 - G y, tau0 fixed by u = 0 at both walls; |tau| has a
    kink where tau = 0, so the steady problem is the two-piece Chebyshev one
    (`calib._forward.steady.ChannelSteady`), and below a critical A the state is rigid
    (`can_stop`). A subclass supplies `G` (a field or a property) and its pressure.
    """

    if TYPE_CHECKING:  # a field of the channel, a property of the chute: not one here
        G: Any
    can_stop = True
    supplies = ("stress_driven",)
    steady_degree = 24  # on each of the two pieces split at the kink of |tau|
    inertial_degree = 64  # one domain across the kink: algebraic convergence there

    def speed_scale(self):
        """The scene's velocity scale [m/s]: no wall moves, so the speed of a layer of
        thickness H sheared at inertial number 1e-3, 1e-3 sqrt(Pw / rho_s) H / d (0.014
        m/s for the default channel, whose peak speed is 0.087 m/s at A = 0.48 and
        0.0026 m/s at A = 0.82)."""
        return 1e-3 * jnp.sqrt(self.Pw / self.rho_s) * self.H / self.d

    def wall_velocity(self, t, ramp: bool):
        """0: both walls are at rest."""
        return 0.0

    def stress_scale(self, mu):
        """G H / 2: the wall stress of a flow symmetric about the middle (tau0 = G H / 2
        puts the kink of |tau| there)."""
        return self.G * self.H / 2

    def transient_scales(self, material):
        g_s = self.g_scale()
        return g_s, g_s * material.mu_s * self.H

    def steady_problem(self, n=None, **options):
        return ChannelSteady(n=n or self.steady_degree, **options)

    def quasistatic_solver(self):
        return solve_quasistatic_channel

    def growth_rate_if(self, material, tau0, wanted):
        return ChannelSteady(n=24).growth_rate_if(self, material, tau0, wanted)


class Channel(BodyForceDriven):
    """Pressure-driven planar channel: a uniform driving force G along x.

    Both walls are fixed, u(0) = u(H) = 0; the top wall presses with normal
    stress Pw. Quasi-statically tau = tau0 - G y, with tau0 fixed by u(H) = 0;
    |tau| has a kink where tau = 0.

    Args:
        d, rho_s, phi, grav: as for `Shear`.
        H: layer height [m] (20 d).
        Pw: normal stress of the top wall [Pa] (100 phi rho_s grav d).
        G: driving force per volume along x [Pa/m] (8.0e4).
        g_bottom, g_top: fluidity boundary conditions at the walls, as for `Shear`.
    """

    G: float
    kind = "channel"
    toml_fields = ("d", "rho_s", "phi", "grav", "H", "Pw", "G")
    pinn = True
    example_params: ClassVar[dict] = dict(A=0.48, mu_s=0.382, b=0.938)  # glass beads

    def __init__(self, *, d=DEFAULT_D, rho_s=DEFAULT_RHO_S, phi=DEFAULT_PHI, grav=DEFAULT_GRAV,
                 H=None, Pw=None, G=8.0e4,
                 g_bottom=ZeroFlux(), g_top=ZeroFlux()):
        check_given("Channel", d=d, rho_s=rho_s, phi=phi, grav=grav, H=H, Pw=Pw, G=G)
        self.d, self.rho_s, self.phi, self.grav = d, rho_s, phi, grav
        self.g_bottom, self.g_top = g_bottom, g_top
        self.H = 20.0 * d if H is None else H
        self.Pw = 100.0 * phi * rho_s * grav * d if Pw is None else Pw
        self.G = G
        check_common("Channel", self)
        finite_scalar("Channel", "G", self.G)


Scene = AbstractScene
"""Any scene (the type of `scene` arguments)."""


def check_scene(where: str, scene) -> None:
    """Raise a ValueError naming `scene` unless it is one of calib's scenes."""
    if not isinstance(scene, AbstractScene) or not type(scene).kind:
        names = " or ".join(f"calib.{cls.__name__}" for cls in SCENES.values())
        raise ValueError(f"{where}: `scene` must be {names}, got {type(scene).__name__}")
