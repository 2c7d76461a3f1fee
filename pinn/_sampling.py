"""Collocation points: where the residuals are evaluated.

Adam resamples them every step (an unbiased estimate of the integral of the squared
residual over the domain); L-BFGS needs one fixed set, or its line search compares
losses of different functions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray


def _bounds(where, lower, upper):
    lower, upper = jnp.atleast_1d(jnp.asarray(lower, float)), jnp.atleast_1d(
        jnp.asarray(upper, float))
    if lower.shape != upper.shape or lower.ndim != 1:
        raise ValueError(f"{where}: `lower` and `upper` must be equal-length vectors, got "
                         f"shapes {lower.shape} and {upper.shape}")
    return lower, upper


def uniform(key: PRNGKeyArray, lower, upper, n: int) -> Float[Array, "n dim"]:
    """n points drawn uniformly in the box [lower, upper]."""
    lower, upper = _bounds("pinn.uniform", lower, upper)
    return lower[None, :] + (upper - lower)[None, :] * jax.random.uniform(key, (n, lower.size))


def stratified(key: PRNGKeyArray, lower, upper, n: int) -> Float[Array, "n dim"]:
    """One uniform point in each of n equal slices of the first coordinate (the others
    uniform): lower-variance than `uniform`, still random, no gaps."""
    lower, upper = _bounds("pinn.stratified", lower, upper)
    k1, k2 = jax.random.split(key)
    first = (jnp.arange(n) + jax.random.uniform(k1, (n,))) / n
    rest = jax.random.uniform(k2, (n, lower.size - 1))
    unit = jnp.concatenate([first[:, None], rest], axis=1)
    return lower[None, :] + (upper - lower)[None, :] * unit


def grid(lower, upper, n) -> Float[Array, "m dim"]:
    """A tensor grid with n[i] evenly spaced points (ends included) along axis i."""
    lower, upper = _bounds("pinn.grid", lower, upper)
    n = [n] * lower.size if isinstance(n, int) else list(n)
    axes = [jnp.linspace(lo, hi, k) for lo, hi, k in zip(lower, upper, n, strict=True)]
    mesh = jnp.meshgrid(*axes, indexing="ij")
    return jnp.stack([m.ravel() for m in mesh], axis=1)
