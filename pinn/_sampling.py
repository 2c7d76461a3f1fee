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


def residual_adaptive(key: PRNGKeyArray, points: Float[Array, "m dim"],
                      residual: Float[Array, " m"], n: int, *, k: float = 1.0,
                      c: float = 1.0) -> Float[Array, "n dim"]:
    """n of the candidate `points` drawn (without replacement) with probability
    proportional to residual^k / mean(residual^k) + c: residual-based adaptive
    distribution, RAD (Wu, Zhu, Tan, Kartha & Lu, "A comprehensive study of non-adaptive
    and residual-based adaptive sampling for physics-informed neural networks", CMAME
    403, 115671 (2023); k = 1, c = 1 is their default). `residual`: a non-negative size
    of the residual at each candidate (e.g. its norm). c -> infinity is uniform
    sampling; c = 0 follows the residual alone (uniform where it is 0 everywhere)."""
    points, residual = jnp.asarray(points), jnp.asarray(residual)
    if points.ndim != 2 or residual.shape != points.shape[:1]:
        raise ValueError("pinn.residual_adaptive: `points` must be (m, dim) and `residual` "
                         f"(m,), got shapes {points.shape} and {residual.shape}")
    if not 0 < n <= points.shape[0]:
        raise ValueError(f"pinn.residual_adaptive: `n` must be in [1, {points.shape[0]}] "
                         f"(the candidates), got {n}")
    if k < 0 or c < 0:
        raise ValueError(f"pinn.residual_adaptive: `k` and `c` must be >= 0, got {k}, {c}")
    weight = residual**k
    density = weight / jnp.maximum(jnp.mean(weight), jnp.finfo(weight.dtype).tiny) + c
    # c = 0 and a residual of 0 everywhere leave nothing to follow: draw uniformly.
    density = jnp.where(jnp.sum(density) > 0, density, 1.0)
    chosen = jax.random.choice(key, points.shape[0], (n,), replace=False,
                               p=density / jnp.sum(density))
    return points[chosen]
