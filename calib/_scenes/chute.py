"""The vertical chute: grains falling under gravity between two rough vertical walls.

Kamrin & Koval's third geometry ("Nonlocal constitutive relation for steady granular
flow", PRL 108, 178301, 2012): a gap of width W between fixed walls at x = 0 and x = W,
gravity along the flow (downwards, -z), the walls pressing with normal stress Pw. With
no gravity across the gap the pressure is uniform, P = Pw, and the momentum balance
along the flow, d tau / dx + rho g = 0, gives the shear stress

    tau(x) = tau0 - rho g x,   tau0 = rho g W / 2  (by symmetry, u(0) = u(W) = 0),

so |tau| = rho g |x - W/2|: zero on the centre line, rho g W / 2 at the walls, where
the stress ratio is mu_w = rho g W / (2 Pw). It is the pressure-driven channel with the
body force G = rho g = phi rho_s g and a uniform pressure: a local rheology flows only
where mu > mu_s, a plug in the middle, while NGF's nonlocal term fluidises the plug
(the size effect Kamrin & Koval fit to DEM). The velocity u(x) >= 0 is the downward
speed; `stress_wall` (what `calib.Data(wall_stress=...)` observes) is the wall at x = W.

Everything the chute needs is here, on the base it shares with the channel
(`calib._scenes.planar.BodyForceDriven`: walls at rest, a body force; the two-piece
steady problem, the quasi-static channel transient, the planar inertial model), which
asks the scene for its pressure, body force and walls.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .boundary import ZeroFlux
from .planar import (
    DEFAULT_D,
    DEFAULT_GRAV,
    DEFAULT_PHI,
    DEFAULT_RHO_S,
    BodyForceDriven,
    check_common,
    check_given,
)


class Chute(BodyForceDriven):
    """A vertical chute: downward flow under gravity between two rough fixed walls.

    The coordinate x runs across the gap from the wall at x = 0 to the wall at x = W;
    both walls are at rest, u(0) = u(W) = 0, and press with normal stress Pw, uniform
    across the gap (gravity acts along the flow only). The shear stress is
    tau = phi rho_s grav (W/2 - x) (module docstring).

    Args:
        d: grain diameter [m] (0.8 mm).
        rho_s: grain density [kg/m^3] (2450).
        phi: solid fraction (0.6).
        grav: gravitational acceleration along the flow [m/s^2] (9.81).
        W: gap between the walls [m] (20 d).
        Pw: normal stress of the walls [Pa] (15 phi rho_s grav d: a wall stress ratio of
            2/3 for the default gap, above any usual mu_s, so the layers at the walls
            flow and the centre creeps).
        g_bottom, g_top: fluidity conditions at x = 0 and x = W (`calib.ZeroFlux()`, the
            default; `calib.ZeroFluidity()`, `calib.LocalFluidity()`).

    The gap is stored as the scene's layer thickness `H` (every scene's coordinate range
    is [0, H]); `W` names it.
    """

    kind = "chute"
    toml_fields = ("d", "rho_s", "phi", "grav", "W", "Pw")
    coordinate = "x"
    domain_label = "[0, W]"
    example_params: ClassVar[dict] = dict(A=0.48, mu_s=0.382, b=0.938)  # glass beads

    def __init__(self, *, d=DEFAULT_D, rho_s=DEFAULT_RHO_S, phi=DEFAULT_PHI, grav=DEFAULT_GRAV,
                 W=None, Pw=None, g_bottom=ZeroFlux(), g_top=ZeroFlux()):
        check_given("Chute", d=d, rho_s=rho_s, phi=phi, grav=grav, W=W, Pw=Pw)
        self.d, self.rho_s, self.phi, self.grav = d, rho_s, phi, grav
        self.g_bottom, self.g_top = g_bottom, g_top
        self.H = 20.0 * d if W is None else W
        self.Pw = 15.0 * phi * rho_s * grav * d if Pw is None else Pw
        check_common("Chute", self, thickness="W")

    @property
    def W(self):
        """The gap between the walls [m]."""
        return self.H

    @property
    def G(self):
        """The body force along the flow, rho grav [Pa/m]: gravity drives the chute."""
        return self.rho * self.grav

    @property
    def domain(self):
        """(0, W): the coordinate x across the gap [m]."""
        return 0.0, self.H

    def pressure(self, y):
        """The uniform pressure P = Pw [Pa] (no gravity across the gap)."""
        return self.Pw + 0.0 * jnp.asarray(y)

    def stress(self, tau0, y):
        """tau(x) = tau0 - rho grav x for the stress scalar tau0 = tau(0)."""
        return tau0 - self.G * y
