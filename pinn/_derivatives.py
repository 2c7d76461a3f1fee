"""Derivatives of a pointwise field by forward-mode automatic differentiation.

For a field f: R^n -> R^m evaluated at one point, `derivative(f, i)` is the function
x -> df/dx_i, computed by one Jacobian-vector product; nesting it gives higher
derivatives (`derivative(derivative(f, 0), 0)` is d^2 f / dx_0^2). Forward mode costs
one extra pass per derivative, which beats reverse mode for the few-input fields of a PINN.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp


def derivative(f: Callable, i: int) -> Callable:
    """x -> d f(x) / d x_i for a function of one point x (a 1-D array)."""

    def df(x):
        tangent = jnp.zeros_like(x).at[i].set(1.0)
        return jax.jvp(f, (x,), (tangent,))[1]

    return df


def value_and_derivatives(f: Callable, x, i: int):
    """(f, df/dx_i, d^2f/dx_i^2) at x in one nested forward pass."""
    df = derivative(f, i)
    tangent = jnp.zeros_like(x).at[i].set(1.0)
    (value, first), (_, second) = jax.jvp(lambda z: (f(z), df(z)), (x,), (tangent,))
    return value, first, second
