"""Bad input raises ValueError naming the argument (MODEL.md, issue 2)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import calib

from conftest import SHEAR_CASE


@pytest.mark.parametrize(
    "field, value",
    [("d", 0.0), ("d", -1e-3), ("rho_s", math.nan), ("phi", 1.2), ("phi", 0.0), ("H", -0.1),
     ("Pw", math.inf), ("U", -1.0), ("grav", 0.0)],
)
def test_shear_fields_are_checked(field, value):
    with pytest.raises(ValueError, match=f"`{field}`"):
        calib.Shear(**{field: value})


@pytest.mark.parametrize("field, value", [("G", math.nan), ("G", -5.0), ("H", 0.0)])
def test_channel_fields_are_checked(field, value):
    with pytest.raises(ValueError, match=f"`{field}`"):
        calib.Channel(**{field: value})


def test_defaults_follow_the_model_contract():
    s, c = calib.Shear(), calib.Channel()
    assert s.H == pytest.approx(20 * 0.8e-3) and c.H == pytest.approx(20 * 0.8e-3)
    assert s.Pw == pytest.approx(6.67 * 0.6 * 2450 * 9.81 * 0.8e-3)
    assert c.Pw == pytest.approx(100 * 0.6 * 2450 * 9.81 * 0.8e-3)
    assert s.U == pytest.approx(1e-3 * math.sqrt(9.81 * 0.8e-3)) and c.G == 8.0e4
    # Scenes are immutable.
    with pytest.raises(AttributeError):
        s.U = 1.0


@pytest.mark.parametrize(
    "params, name",
    [
        (dict(A=math.nan, mu_s=0.2, b=1.0), "A"),
        (dict(A=-0.5, mu_s=0.2, b=1.0), "A"),
        (dict(A=0.8, mu_s=0.0, b=1.0), "mu_s"),
        (dict(A=0.8, mu_s=0.2, b=math.inf), "b"),
        (dict(A=0.8, mu_s=0.2, b=1.0, t0=-1.0), "t0"),
    ],
)
def test_bad_parameter_values(shear, params, name):
    with pytest.raises(ValueError, match=f"`{name}`"):
        calib.simulate(shear, params, np.linspace(0, shear.H, 5))


def test_missing_and_unknown_parameter_keys(shear):
    y = np.linspace(0, shear.H, 5)
    with pytest.raises(ValueError, match="missing b"):
        calib.simulate(shear, dict(A=0.8, mu_s=0.2), y)
    with pytest.raises(ValueError, match="unknown keys"):
        calib.simulate(shear, dict(A=0.8, mu_s=0.2, b=1.0, mu_2=0.5), y)
    with pytest.raises(ValueError, match="`params` must be a mapping"):
        calib.simulate(shear, [0.8, 0.2, 1.0], y)


def test_heights_outside_the_layer(shear):
    with pytest.raises(ValueError, match=r"`y` must lie in \[0, H\]"):
        calib.simulate(shear, SHEAR_CASE, np.array([0.0, 2 * shear.H]))
    with pytest.raises(ValueError, match=r"`y` must lie in \[0, H\]"):
        calib.simulate(shear, SHEAR_CASE, np.array([-1e-4, 0.0]))
    with pytest.raises(ValueError, match="`y` contains NaN"):
        calib.simulate(shear, SHEAR_CASE, np.array([0.0, math.nan]))
    with pytest.raises(ValueError, match=r"`y` must be a non-empty array of shape \(n,\) or "
                       r"\(n, 1\) \(positions in calib.Shear\), got shape \(2, 2\)"):
        calib.simulate(shear, SHEAR_CASE, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="`y` must be a non-empty array"):
        calib.simulate(shear, SHEAR_CASE, np.zeros(0))


def test_positions_are_n_by_dim(shear):
    """A 1D scene takes its positions as a vector or as an (n, 1) array, with the same
    answer; the solution and the data hold them as (n, dim)."""
    y = np.linspace(0, shear.H, 7)
    sol = calib.solve(shear, SHEAR_CASE, y[:, None])
    assert sol.positions.shape == (7, 1) and sol.y.shape == (7,)
    np.testing.assert_array_equal(sol.u, calib.simulate(shear, SHEAR_CASE, y))
    data = calib.Data(shear, y[:, None], np.asarray(sol.u), sigma=1e-6)
    assert data.positions.shape == (7, 1) and data.y.shape == (7,)
    assert shear.dim == 1


def test_bad_times(shear):
    y = np.linspace(0, shear.H, 5)
    with pytest.raises(ValueError, match="`t` must be non-negative"):
        calib.simulate(shear, SHEAR_CASE, y, np.array([-0.1, 0.1]), model="quasistatic")
    with pytest.raises(ValueError, match="`t` must be strictly increasing"):
        calib.simulate(shear, SHEAR_CASE, y, np.array([0.2, 0.1]), model="quasistatic")
    with pytest.raises(ValueError, match="`t` contains NaN"):
        calib.simulate(shear, SHEAR_CASE, y, np.array([0.1, math.nan]), model="quasistatic")


def test_bad_model_and_scene(shear):
    y = np.linspace(0, shear.H, 5)
    with pytest.raises(ValueError, match="`model` must be"):
        calib.simulate(shear, SHEAR_CASE, y, model="implicit")
    with pytest.raises(ValueError, match="takes no `t`"):
        calib.simulate(shear, SHEAR_CASE, y, np.array([0.1]), model="steady")
    with pytest.raises(ValueError, match="needs times `t`"):
        calib.simulate(shear, SHEAR_CASE, y, model="quasistatic")
    with pytest.raises(ValueError, match="`scene` must be"):
        calib.simulate("shear", SHEAR_CASE, y)


def test_float32_is_refused(shear):
    with jax.enable_x64(False), pytest.raises(RuntimeError, match="jax_enable_x64"):
        calib.simulate(shear, SHEAR_CASE, np.linspace(0, shear.H, 5))


def test_bad_initial_fluidity(shear):
    y, t = np.linspace(0, shear.H, 5), np.array([0.01])
    for bad in (0.0, -1.0, math.nan, np.ones(3)):
        with pytest.raises(ValueError, match="`g_init`"):
            calib.simulate(shear, SHEAR_CASE, y, t, model="quasistatic", g_init=bad)


def test_bad_solver_options():
    with pytest.raises(ValueError, match=r"calib.Steady\(n=...\)"):
        calib.Steady(n=1)
    with pytest.raises(ValueError, match=r"calib.Steady\(start=...\)"):
        calib.Steady(start="zero")
    with pytest.raises(ValueError, match=r"calib.Steady\(first_step=...\)"):
        calib.Steady(first_step=0.0)
    with pytest.raises(ValueError, match=r"calib.QuasiStatic\(rtol=...\)"):
        calib.QuasiStatic(rtol=-1e-6)
    with pytest.raises(ValueError, match=r"calib.Inertial\(max_steps=...\)"):
        calib.Inertial(max_steps=0)


def test_auto_inside_jit_asks_for_a_model(shear):
    y, t = jnp.linspace(0, shear.H, 5), jnp.array([0.01, 0.1])
    f = jax.jit(lambda A: calib.simulate(shear, dict(SHEAR_CASE, A=A), y, t))
    with pytest.raises(ValueError, match="model='auto'"):
        f(0.83)


def test_throw_guards_every_field_inside_jit(channel):
    y = jnp.linspace(0, channel.H, 5)
    f = jax.jit(lambda A: calib.solve(channel, dict(A=A, mu_s=0.382, b=0.938), y,
                                      model="steady").g)
    with pytest.raises(Exception, match="no flowing steady state"):
        jax.block_until_ready(f(0.9))
