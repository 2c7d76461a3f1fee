"""The collocation matrices against exact calculus on polynomials and smooth functions."""

import jax.numpy as jnp
import numpy as np
import pytest

from calib._forward.chebyshev import basis, interpolation_matrix


@pytest.mark.parametrize("n", [4, 9, 24])
def test_exact_on_polynomials_of_degree_n(n):
    b = basis(n)
    rng = np.random.default_rng(n)
    coeffs = rng.normal(size=n + 1)
    p = np.polynomial.Polynomial(coeffs)
    x = b.x
    np.testing.assert_allclose(b.D @ p(x), p.deriv()(x), atol=1e-9 * np.abs(coeffs).sum() * n**2)
    np.testing.assert_allclose(b.D2 @ p(x), p.deriv(2)(x), atol=1e-8 * np.abs(coeffs).sum() * n**4)
    anti = p.integ()
    np.testing.assert_allclose(b.cumulative @ p(x), anti(x) - anti(-1.0), atol=1e-12 * n)
    np.testing.assert_allclose(b.weights @ p(x), anti(1.0) - anti(-1.0), atol=1e-12 * n)
    xs = np.linspace(-1, 1, 13)
    np.testing.assert_allclose(interpolation_matrix(jnp.asarray(xs), n) @ p(x), p(xs), atol=1e-11)


def test_spectral_accuracy_on_an_entire_function():
    errors = []
    for n in (4, 8, 12, 16):
        x = basis(n).x
        errors.append(np.abs(basis(n).D @ np.exp(2 * x) - 2 * np.exp(2 * x)).max())
    # Each 4 extra nodes buy at least three digits until round-off.
    assert errors[1] < 1e-3 * errors[0] and errors[2] < 1e-3 * errors[1]
    assert errors[3] < 1e-11


def test_nodes_ascend_and_reject_tiny_degree():
    assert np.all(np.diff(basis(8).x) > 0)
    with pytest.raises(ValueError, match="at least 2"):
        basis(1)
