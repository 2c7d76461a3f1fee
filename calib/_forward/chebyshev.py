"""Chebyshev–Gauss–Lobatto collocation on [-1, 1].

The nodes run upwards, x_j = -cos(pi j / n), j = 0..n, so that node 0 is the
bottom wall in every scene. All matrices are built once in NumPy (float64) for
a static `n` and enter JAX as constants.

Reference: L. N. Trefethen, *Spectral Methods in MATLAB* (SIAM, 2000), ch. 6
(differentiation matrix) and ch. 12 (Clenshaw–Curtis quadrature).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


class ChebyshevBasis:
    """Collocation matrices of degree `n` (n + 1 nodes) on [-1, 1].

    Attributes (NumPy arrays):
        x: nodes, ascending.
        D, D2: first and second differentiation matrices.
        weights: Clenshaw–Curtis quadrature weights, sum 2.
        cumulative: matrix Q with (Q f)_j = integral of the interpolant of f from -1 to x_j.
        to_coeffs: matrix C with Chebyshev coefficients c = C f.
    """

    def __init__(self, n: int):
        if n < 2:
            raise ValueError(f"Chebyshev degree must be at least 2, got {n}")
        self.n = n
        j = np.arange(n + 1)
        x = -np.cos(np.pi * j / n)
        self.x = x
        # Trefethen's cheb(), for ascending nodes.
        c = np.where((j == 0) | (j == n), 2.0, 1.0) * (-1.0) ** j
        dx = x[:, None] - x[None, :]
        D = np.outer(c, 1.0 / c) / (dx + np.eye(n + 1))
        D -= np.diag(D.sum(axis=1))
        self.D = D
        self.D2 = D @ D
        # Values -> coefficients: T_k(x_j) = cos(k theta_j), theta_j = pi - pi j / n.
        theta = np.pi - np.pi * j / n
        T = np.cos(np.outer(theta, j))  # T[j, k] = T_k(x_j)
        self.to_coeffs = np.linalg.inv(T)
        # Indefinite integral of T_k in coefficient space, with value 0 at x = -1.
        integ = np.zeros((n + 2, n + 1))
        integ[1, 0] = 1.0
        integ[2, 1] = 0.25
        integ[0, 1] = -0.25  # int T_1 = T_2/4 + const
        for k in range(2, n + 1):
            integ[k + 1, k] += 1.0 / (2 * (k + 1))
            integ[k - 1, k] -= 1.0 / (2 * (k - 1))
        kk = np.arange(n + 2)
        T_ext = np.cos(np.outer(theta, kk))
        at_minus_one = (-1.0) ** kk
        antideriv = (T_ext - at_minus_one[None, :]) @ integ  # values of antiderivative
        self.cumulative = antideriv @ self.to_coeffs
        self.weights = self.cumulative[-1].copy()


@functools.cache
def basis(n: int) -> ChebyshevBasis:
    """Cached collocation matrices of degree `n`."""
    return ChebyshevBasis(n)


def vandermonde(x: jax.Array, n: int) -> jax.Array:
    """T_k(x) for k = 0..n by the three-term recurrence (stable, differentiable at +-1)."""
    x = jnp.asarray(x)

    def step(carry, _):
        t_prev, t_curr = carry
        t_next = 2.0 * x * t_curr - t_prev
        return (t_curr, t_next), t_next

    t0 = jnp.ones_like(x)
    _, rest = jax.lax.scan(step, (t0, x), None, length=n - 1)
    return jnp.concatenate([t0[None], x[None], rest], axis=0).T  # (len(x), n + 1)


def interpolation_matrix(x: jax.Array, n: int) -> jax.Array:
    """Matrix E with E @ f = the degree-n interpolant of nodal values f at points x."""
    return vandermonde(x, n) @ jnp.asarray(basis(n).to_coeffs)
