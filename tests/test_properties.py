"""Properties that hold for every physical parameter set (hypothesis), and batching."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import calib

from conftest import SHEAR_CASE

_SHEAR = calib.Shear()
_Y = jnp.linspace(0.0, _SHEAR.H, 64)


@settings(max_examples=12, deadline=None)
@given(A=st.floats(0.3, 1.5), mu_s=st.floats(0.1, 0.5), b=st.floats(0.5, 2.0),
       U_factor=st.floats(0.1, 100.0))
def test_steady_shear_is_a_positive_monotone_profile(A, mu_s, b, U_factor):
    """Any material, any wall speed from 0.1 to 100 times the default: the solver lands on
    the physical branch (g >= 0 up to ringing, u rising from 0 to U)."""
    scene = calib.Shear(U=_SHEAR.U * U_factor)
    sol = calib.solve(scene, dict(A=A, mu_s=mu_s, b=b), _Y)
    assert sol.status == calib.Status.SUCCESS
    g, u = np.asarray(sol.g), np.asarray(sol.u)
    assert g.min() > -1e-6 * g.max()
    assert np.all(np.diff(u) >= -1e-9 * scene.U)  # monotone to the solver's accuracy
    assert u[0] == 0.0 or abs(u[0]) < 1e-12 * scene.U
    assert abs(u[-1] - scene.U) < 1e-10 * scene.U
    # The wall stress sits above the static yield stress at the top wall.
    assert float(sol.mu[-1]) > mu_s


def test_quasistatic_transient_vmaps_over_parameters():
    t = jnp.array([0.01, 0.1])
    A = jnp.array([0.83, 1.0])

    @jax.jit
    @jax.vmap
    def batch(A):
        return calib.simulate(_SHEAR, dict(SHEAR_CASE, A=A), _Y, t, model="quasistatic")

    out = batch(A)
    for i in range(2):
        one = calib.simulate(_SHEAR, dict(SHEAR_CASE, A=float(A[i])), _Y, t, model="quasistatic")
        np.testing.assert_allclose(out[i], one, rtol=1e-6, atol=1e-9 * _SHEAR.U)
