"""Wall slip, given or inferred per experiment (`calib.Data(..., slip=...)`).

Grains next to a wall do not move with it: in the issue's DEM runs the first layer at the
moving wall of a shear cell moved at 0.79-0.95 of the wall's speed. The NGF scenes assume
no slip; a slip condition replaces it.

* Shear: `slip` is the fraction s in (0, 1] of the wall speed U at which the first layer
  moves: the layer sees a wall moving at s U (`Experiment.predict` solves the scene with
  U -> s U, in the steady and both transient models; an inertial transient's ramp then
  brings the layer, not the wall, to s U). The shear stress the layer transmits, and so the
  wall stress where it is measured, is that of the flow at s U: slip changes which speed
  the layer sees, not the stress law.
* Channel: `slip` is a slip speed u_s >= 0 [m/s] at both walls, in the direction of the
  flow (the sign of G): u = sign(G) u_s + u_noslip. This is exact for the steady model and
  the quasi-static transient: the NGF fields depend on the velocity only through du/dy,
  and the wall stress tau0 is fixed by u(H) - u(0) = int_0^H du/dy dy = 0, which a common
  offset does not change; so the stress distribution tau = tau0 - G y and the fluidity are
  those without slip. It is not exact for the inertial transient (rho du/dt = dtau/dy + G
  from rest: walls sliding at u_s from t = 0 are not a shift of the no-slip solution), so
  a transient channel with slip must be served by the quasi-static model (`calib.fit`
  refuses it otherwise).

Inferred (`slip=calib.InferSlip()`): a latent `slip` (`slip_k` for experiment k of several)
with the prior

* shear: s ~ Uniform(0, 1), every fraction equally likely; the readings near the moving
  wall decide it (it is the ratio of their speed to U).
* channel: u_s ~ HalfNormal(u_max), u_max the largest observed speed: nearly flat over
  [0, u_max] (a slip faster than every reading is not possible with u_noslip >= 0), and
  no preference for a slip of zero over a small one.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist


class InferSlip(eqx.Module):
    """`calib.Data(..., slip=calib.InferSlip())`: infer the experiment's wall slip (the
    shear fraction s or the channel's slip speed u_s, see `calib.Data`'s `slip`), with the
    default prior of its scene: a shear fraction s ~ Uniform(0, 1); a slip speed
    u_s ~ HalfNormal(u_max), u_max the largest observed speed."""


def check_slip(scene, slip):
    """Validate `calib.Data(..., slip=...)`: None (no slip), a number, or InferSlip()."""
    if slip is None or isinstance(slip, InferSlip):
        return slip
    if isinstance(slip, str):
        raise ValueError(f"calib.Data: `slip` must be a number, None or calib.InferSlip(), "
                         f"got the string {slip!r} (to infer it, pass slip=calib.InferSlip())")
    try:
        value = float(slip)
    except (TypeError, ValueError):
        raise ValueError("calib.Data: `slip` must be a number, None or calib.InferSlip(), got "
                         f"{type(slip).__name__}") from None
    if is_shear(scene):
        if not (math.isfinite(value) and 0.0 < value <= 1.0):
            raise ValueError("calib.Data: a shear scene's `slip` is the fraction of the wall "
                             f"speed the first layer moves at, in (0, 1]; got {value}")
    elif not (math.isfinite(value) and value >= 0.0):
        raise ValueError("calib.Data: a channel's `slip` is the slip speed at the walls "
                         f"[m/s] along the flow, finite and >= 0; got {value}")
    return value


def is_shear(scene) -> bool:
    """Whether the scene's slip is a fraction of a moving wall's speed (else a slip speed
    at fixed walls)."""
    return scene.moving_wall


def slip_support(scene):
    return dist.constraints.interval(0.0, 1.0) if is_shear(scene) else \
        dist.constraints.positive


def slip_observe(data) -> dict:
    """The observation entries of an experiment's slip (traced, so that new values reuse
    the compiled programs)."""
    if data.slip is None:
        return {}
    if isinstance(data.slip, InferSlip):
        if is_shear(data.scene):
            return {}
        return {"slip_scale": jnp.asarray(max(float(np.abs(data.u).max()), 1e-30))}
    return {"slip": jnp.asarray(data.slip, dtype=float)}


def slip_prior(scene, o):
    if is_shear(scene):
        return dist.Uniform(0.0, 1.0)
    return dist.HalfNormal(o["slip_scale"])


def slip_start(scene, o) -> float:
    """Where the mode search starts: a little slip (the prior's median, 0.5 of the wall
    speed or 0.67 u_max, is far from the usual few to twenty per cent)."""
    return 0.95 if is_shear(scene) else 0.05 * float(o["slip_scale"])


def apply_slip_to_scene(scene, slip):
    """The scene the solver sees: a shear wall at s U."""
    if slip is None or not is_shear(scene):
        return scene
    return scene.with_wall_speed(slip)


def apply_slip_to_velocity(scene, u, slip):
    """The channel's velocity with the slip speed added along the flow."""
    if slip is None or is_shear(scene):
        return u
    return u + jnp.sign(scene.G) * slip


def slip_toml(slip) -> dict | None:
    if slip is None:
        return None
    if isinstance(slip, InferSlip):
        return {"infer": True}
    return {"value": float(slip)}


def slip_from_toml(table, where):
    table = dict(table)
    if table == {"infer": True}:
        return InferSlip()
    if set(table) == {"value"} and isinstance(table["value"], int | float) \
            and not isinstance(table["value"], bool):
        return float(table["value"])
    raise ValueError(f"calib: {where}: [slip] needs `value = <number>` or `infer = true`, got "
                     f"{table}")
