"""Fluidity boundary conditions at a wall: zero flux, zero fluidity, or the local rheology.

The fluidity equation is second order in y and needs one condition per wall. Three are
in use in the NGF literature, and which fits particle data best is an empirical
question (docs/model.md, "Fluidity at the walls"), so each scene takes one per wall
(`calib.Shear(g_bottom=..., g_top=...)`, likewise `calib.Channel`):

* `ZeroFlux()`: dg/dn = 0 (the default). Henann & Kamrin's finite-element
  implementation of the 3D model (PNAS 110, 6730, 2013) imposes zero fluidity flux on
  every boundary; docs/model.md takes it from there, and the shear and channel benchmarks
  of this project use it. With it the operator linearised about g = 0 has no
  threshold from the walls (a uniform layer above mu_s flows at any height).
* `ZeroFluidity()`: g = 0. For flows down a rough incline, Kamrin & Henann (Soft Matter
  11, 179, 2015, "Nonlocal modeling of granular flows down inclines") combine g = 0 at
  the base with zero flux at the free surface; the linearised problem then has a
  threshold, H_stop = pi A d / (2 sqrt(tan(theta) - mu_s)) (docs/model.md, "Inclined plane").
  g = 0 at a wall is not "rigid": the layer next to it can flow; only the wall point has
  an infinite viscosity P / g.
* `LocalFluidity()`: g = g_loc(mu_w, P_w) = sqrt(P_w / (rho_s d^2)) (mu_w - mu_s) /
  (b mu_w) for mu_w > mu_s, else 0, with the wall's own stress ratio mu_w = |tau_w| / P_w:
  the wall sets the fluidity the local rheology would give there. Unlike the two
  above it is inhomogeneous — where the wall stress exceeds yield, g = 0 is no longer a
  solution, and a stress-driven flow cannot stop.

What we could and could not confirm about which paper uses which: `FluidityCondition`.

The objects carry no parameters; they are static fields of the scenes (so they are part
of a compiled program's identity, not traced values; `conditions_key` adds them to
`calib.fit`'s program keys), and scene TOML files name them
(`g_top = "zero_flux" | "zero" | "local"`).

Where they work (tests/test_boundary.py): the steady solver (both scenes, every
combination; against scipy's solve_bvp to ~1e-10 of the peak velocity), the quasi-static
transients (both scenes), implicit gradients. The inertial model takes all three, with
LocalFluidity at one wall at most: there its wall stress comes from the momentum row at
the wall and its fluidity relaxes to g_loc of that stress on t0 / 10
(`calib._forward.transient`; the shear start-up ends within 6.6e-10 U of the steady state at 0.2
s); two local walls leave a velocity mode without restoring force and are refused
(NotImplementedError). The reduced PINN builds ZeroFluidity and LocalFluidity into its
output as hard constraints (`ReducedProblem.fields`; at the moving wall of a shear, 0.15
% above yield, the wall stress follows from the wall's fluidity through
`LocalFluidity.wall_stress`): steady shear with g_loc at the moving wall within ~2e-3 U
of the spectral solver, the channel with it at both walls within 1e-3 of its peak (300
Adam + 700 L-BFGS); its transients take ZeroFluidity and refuse LocalFluidity
(NotImplementedError: the start-up crosses yield at the wall, `calib._pinn.ngf._problem`).
The paper-formulation PINN takes only ZeroFlux.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._forward import physics as phys


class FluidityCondition(eqx.Module):
    """A fluidity boundary condition at one wall (abstract).

    `prescribes_value` says whether the condition fixes g at the wall (Dirichlet-like:
    `ZeroFluidity`, `LocalFluidity`) or its normal derivative (`ZeroFlux`). A
    value-prescribing condition gives that value through `wall_value`.

    The fluidity equation is second order and needs one condition per wall. Three are in
    use in the NGF literature (`calib.ZeroFlux`, `calib.ZeroFluidity`,
    `calib.LocalFluidity`, each saying where it is used), and which fits particle data
    best is an empirical question (the site's *The model* page, "Fluidity at the walls").

    What we could and could not confirm. The sources searched for this project hold the
    title pages (abstracts) of Kamrin & Henann 2015 and of Zhang & Kamrin, "Microscopic
    description of the granular fluidity field in nonlocal flow modeling", PRL 118,
    058001 (2017), but not the passages that state their boundary conditions; the
    assignments for Henann & Kamrin 2013 (zero flux) and Kamrin & Henann 2015 (g = 0 at
    the base, zero flux at the surface) are those this project's *The model* page and
    issue texts give, not re-read here. Which condition Zhang & Kamrin 2017 and the heap-
    and size-effect papers of Liu & Henann (e.g. Soft Matter 13, 2017; J. Fluid Mech.
    2018) use at each wall, and where g = g_loc(wall) appears in print, we could not
    check: treat `LocalFluidity` as the third option the issue names, not as any one
    paper's choice.
    """

    prescribes_value = False
    toml_name = ""

    def wall_value(self, tau, P, material, scene):
        """g at the wall for the wall shear stress `tau` and pressure `P` (value conditions)."""
        raise NotImplementedError(f"{type(self).__name__} prescribes the flux, not a value")

    def homogeneous(self):
        """The condition of the problem linearised about g = 0 where g = 0 solves it:
        zero flux stays zero flux, a prescribed value becomes g = 0 (g_loc = 0 wherever
        the rigid state exists)."""
        return self if not self.prescribes_value else ZeroFluidity()


class ZeroFlux(FluidityCondition):
    """dg/dn = 0 at the wall (no flux of fluidity; the default).

    Henann & Kamrin's finite-element implementation of the 3D model (PNAS 110, 6730, 2013)
    imposes zero fluidity flux on every boundary; the site's *The model* page takes it from
    there, and the shear and channel benchmarks of this project use it. With it the
    operator linearised about g = 0 has no threshold from the walls (a uniform layer above
    mu_s flows at any height). Sources: `calib.FluidityCondition`."""

    toml_name = "zero_flux"


class ZeroFluidity(FluidityCondition):
    """g = 0 at the wall (Kamrin & Henann 2015 at an incline's base).

    For flows down a rough incline, Kamrin & Henann (Soft Matter 11, 179, 2015, "Nonlocal
    modeling of granular flows down inclines") combine g = 0 at the base with zero flux at
    the free surface; the linearised problem then has a threshold,
    H_stop = pi A d / (2 sqrt(tan(theta) - mu_s)) (`calib.h_stop`). g = 0 at a wall is not
    "rigid": the layer next to it can flow; only the wall point has an infinite viscosity
    P / g. Sources: `calib.FluidityCondition`."""

    prescribes_value = True
    toml_name = "zero"

    def wall_value(self, tau, P, material, scene):
        return jnp.zeros_like(jnp.asarray(tau * P, dtype=float))


class LocalFluidity(FluidityCondition):
    """g = g_loc(|tau_w| / P_w, P_w) at the wall: the local rheology at the wall's stress.

    g_loc(mu_w, P_w) = sqrt(P_w / (rho_s d^2)) (mu_w - mu_s) / (b mu_w) for mu_w > mu_s,
    else 0, with the wall's own stress ratio mu_w = |tau_w| / P_w: the wall sets the
    fluidity the local rheology would give there. Unlike `calib.ZeroFlux` and
    `calib.ZeroFluidity` it is inhomogeneous — where the wall stress exceeds yield, g = 0
    is no longer a solution, and a stress-driven flow cannot stop. Not any one paper's
    choice (`calib.FluidityCondition`)."""

    prescribes_value = True
    toml_name = "local"

    def wall_value(self, tau, P, material, scene):
        return phys.local_fluidity(phys.stress_ratio(tau, P), P, material, scene)

    def wall_stress(self, g, P, material, scene):
        """|tau_w| at which the wall's fluidity is g > 0: the inverse of `wall_value`
        above yield, mu_w = mu_s / (1 - b g sqrt(rho_s d^2 / P)), capped at
        mu_w = 1e3 mu_s (b g sqrt(rho_s d^2 / P) -> 1: the local rheology has no stress
        ratio for a fluidity beyond sqrt(P / (rho_s d^2)) / b)."""
        x = material.b * g * jnp.sqrt(scene.rho_s * scene.d**2 / P)
        return P * material.mu_s / (1.0 - jnp.minimum(x, 1.0 - 1e-3))


CONDITIONS = {cls.toml_name: cls for cls in (ZeroFlux, ZeroFluidity, LocalFluidity)}


def check_condition(where: str, name: str, value) -> None:
    """Raise a ValueError naming the field unless `value` is a fluidity condition object."""
    if not isinstance(value, FluidityCondition) or type(value) is FluidityCondition:
        raise ValueError(
            f"{where}: `{name}` must be calib.ZeroFlux(), calib.ZeroFluidity() or "
            f"calib.LocalFluidity(), got {value!r}")


def from_toml(where: str, name: str, value) -> FluidityCondition:
    """The condition named `value` in a scene file ("zero_flux", "zero" or "local")."""
    if value not in CONDITIONS:
        raise ValueError(f'{where}: `{name}` must be "zero_flux", "zero" or "local", '
                         f"got {value!r}")
    return CONDITIONS[value]()


def conditions_key(scene) -> str:
    """The scene's wall conditions as text for keys of compiled programs ("" for the
    default zero flux at both walls, so that default designs keep their keys): they are
    static fields, invisible to `jax.tree.leaves`, yet they change the program."""
    conditions = (scene.g_bottom, scene.g_top)
    if all(isinstance(c, ZeroFlux) for c in conditions):
        return ""
    return f"[g_bottom={conditions[0]!r}, g_top={conditions[1]!r}]"
