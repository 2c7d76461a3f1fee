"""Input and output scaling, and hard constraints through output transforms.

A PINN trains well only when its inputs are O(1) and every output it produces is O(1)
before scaling (Wang, Teng & Perdikaris, SIAM J. Sci. Comput. 43, A3055 (2021)). `Field`
wraps a network so that callers work in physical units: x -> affine -> network ->
transform(x, raw) -> physical outputs. The transform is where hard constraints live
(e.g. u = U y/H + y (H - y) raw, which meets both Dirichlet conditions for any raw).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


class Affine(eqx.Module):
    """z = (x - shift) / scale, elementwise; `inverse` maps back.

    shift and scale are constants, not trained: a stop-gradient keeps the optimisers off
    them (Adam's unit-sized steps would otherwise wreck a scale of, say, 1e-2 m).
    """

    shift: Float[Array, " n"]
    scale: Float[Array, " n"]

    def __init__(self, shift, scale):
        shift, scale = jnp.atleast_1d(jnp.asarray(shift, float)), jnp.atleast_1d(
            jnp.asarray(scale, float))
        if shift.shape != scale.shape:
            raise ValueError(f"pinn.Affine: `shift` {shift.shape} and `scale` {scale.shape} "
                             "must have the same shape")
        self.shift, self.scale = shift, scale

    @classmethod
    def from_bounds(cls, lower, upper) -> Affine:
        """The map of the box [lower, upper] onto [-1, 1]."""
        lower, upper = jnp.atleast_1d(jnp.asarray(lower, float)), jnp.atleast_1d(
            jnp.asarray(upper, float))
        return cls((lower + upper) / 2, (upper - lower) / 2)

    def __call__(self, x):
        shift, scale = jax.lax.stop_gradient((self.shift, self.scale))
        return (x - shift) / scale

    def inverse(self, z):
        shift, scale = jax.lax.stop_gradient((self.shift, self.scale))
        return z * scale + shift


def _identity(x, raw):
    return raw


class Field(eqx.Module):
    """A network seen in physical units.

    Args:
        network: maps scaled inputs (O(1)) to raw outputs (O(1)).
        inputs: the `Affine` that scales physical inputs x.
        transform: `transform(x, raw) -> outputs` in physical units, with x the physical
            input; put output scales and hard constraints here (default: raw as is).
    """

    network: eqx.Module
    inputs: Affine
    transform: Callable = eqx.field(static=True, default=_identity)

    def __call__(self, x: Float[Array, " n_in"]) -> Float[Array, " n_out"]:
        return self.transform(x, self.network(self.inputs(x)))
