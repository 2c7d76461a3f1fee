"""Trainable scalar parameters (e.g. a PDE coefficient learned with the network).

A positive parameter is stored as its logarithm: gradient steps then change it by
relative amounts, it can never cross zero, and its scale does not matter.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


class Positive(eqx.Module):
    """A trainable positive scalar, stored as `log_value`; call it for the value."""

    log_value: Float[Array, ""]

    def __init__(self, value):
        value = jnp.asarray(value, float)
        if value.ndim != 0:
            raise ValueError(f"pinn.Positive: the value must be a scalar, got shape {value.shape}")
        if not bool(value > 0):
            raise ValueError(f"pinn.Positive: the value must be positive, got {float(value)}")
        self.log_value = jnp.log(value)

    def __call__(self):
        return jnp.exp(self.log_value)


class Real(eqx.Module):
    """A trainable real scalar stored as `value / scale`, so that the raw number the
    optimiser moves is O(1); call it for the value."""

    raw: Float[Array, ""]
    scale: float = eqx.field(static=True, default=1.0)

    def __init__(self, value, scale: float = 1.0):
        if not scale > 0:
            raise ValueError(f"pinn.Real: `scale` must be positive, got {scale}")
        self.raw = jnp.asarray(value, float) / scale
        self.scale = float(scale)

    def __call__(self):
        return self.raw * self.scale


Scalar = Positive | Real


def is_scalar(x) -> bool:
    return isinstance(x, Positive | Real)


def values(scalars: dict) -> dict:
    """{name: value} of a dict of trainable scalars (plain numbers pass through)."""
    return {k: (v() if is_scalar(v) else v) for k, v in scalars.items()}
