"""The vertical chute (`calib.Chute`), added as one file: checked against an independent
solve_bvp of its equations and through every public entry point (solve, simulate, the
transient models, Data and its files, fit, design, the command line)."""

import json
import os
import types

import jax.numpy as jnp
import numpy as np
import pytest

import calib
from calib._cli import EXIT_OK, main

from scipy_reference import steady_bvp

PARAMS = calib.Chute.example_params


def _reference(chute, params, x):
    """solve_bvp (tests/scipy_reference.py) of the chute's equations: a stand-in scene
    with no gravity across the gap (so P = Pw) and the body force rho g along it."""
    stand_in = types.SimpleNamespace(
        d=float(chute.d), rho_s=float(chute.rho_s), phi=float(chute.phi), grav=0.0,
        H=float(chute.W), Pw=float(chute.Pw), G=float(chute.phi * chute.rho_s * chute.grav),
        g_bottom=chute.g_bottom, g_top=chute.g_top)
    return steady_bvp(stand_in, params, x)


@pytest.mark.parametrize("chute, params", [
    (calib.Chute(), PARAMS),
    (calib.Chute(W=0.012, Pw=25.0), dict(PARAMS, A=0.9)),
    (calib.Chute(g_bottom=calib.ZeroFluidity(), g_top=calib.ZeroFluidity()), PARAMS),
])
def test_steady_agrees_with_solve_bvp(chute, params):
    x = np.linspace(0.0, float(chute.W), 41)
    sol = calib.solve(chute, params, jnp.asarray(x))
    u_ref, tau0 = _reference(chute, params, x)
    assert calib.Status(int(sol.status)) == calib.Status.SUCCESS
    peak = np.max(np.abs(u_ref))
    assert peak > 1e-4  # it flows
    np.testing.assert_allclose(np.asarray(sol.u), u_ref, atol=1e-6 * peak)
    # Symmetric about the centre line; the wall stress is rho g W / 2 (tau0 = tau(0)).
    np.testing.assert_allclose(np.asarray(sol.u), np.asarray(sol.u)[::-1], atol=1e-9 * peak)
    rho_g = float(chute.phi * chute.rho_s * chute.grav)
    assert tau0 == pytest.approx(rho_g * float(chute.W) / 2, rel=1e-6)
    assert float(sol.tau[0]) == pytest.approx(tau0, rel=1e-6)
    np.testing.assert_allclose(np.asarray(sol.P), float(chute.Pw), rtol=1e-14)


def test_a_narrow_stiff_chute_stops():
    """A gap whose wall stress ratio is below mu_s and too narrow for the nonlocal term to
    fluidise it: no flow, and the status says so (not a silent zero)."""
    chute = calib.Chute(Pw=60.0 * 0.6 * 2450 * 9.81 * 0.8e-3)  # mu_w = 1/6 < mu_s
    sol = calib.solve(chute, PARAMS, jnp.linspace(0.0, float(chute.W), 9), throw=False)
    assert calib.Status(int(sol.status)) == calib.Status.NO_FLOW


def test_start_ups_tend_to_the_steady_flow():
    chute = calib.Chute()
    x = jnp.linspace(0.1, 0.9, 9) * chute.W
    steady = np.asarray(calib.simulate(chute, PARAMS, x))
    t = jnp.asarray([0.002, 0.5])
    quasi = np.asarray(calib.simulate(chute, PARAMS, x, t, model="quasistatic"))
    inertial = np.asarray(calib.simulate(chute, PARAMS, x, t, model="inertial"))
    for u in (quasi, inertial):
        assert np.all(u[0] < u[1])
        np.testing.assert_allclose(u[1], steady, rtol=1e-3)
    # Inertia slows the start: the falling grains accelerate from rest.
    assert inertial[0].max() < quasi[0].max()


def test_files_fit_and_design():
    """Data round-trips through its CSV and scene TOML (W by name); a MAP fit of noisy
    readings recovers A; calib.design ranks chute candidates."""
    chute = calib.Chute()
    x = np.linspace(0.05, 0.95, 16) * float(chute.W)
    u = np.asarray(calib.simulate(chute, PARAMS, jnp.asarray(x)))
    sigma = 0.01 * u.max()
    data = calib.Data(chute, x, u + sigma * np.random.default_rng(0).standard_normal(16),
                      sigma=sigma)
    import tempfile

    folder = tempfile.mkdtemp()
    path = data.to_csv(os.path.join(folder, "chute.csv"))
    text = path.with_suffix(".toml").read_text()
    assert 'kind = "chute"' in text and "W = " in text
    back = calib.Data.read(path)
    assert isinstance(back.scene, calib.Chute) and float(back.scene.W) == float(chute.W)
    fit = calib.fit(back, infer="A", known=dict(mu_s=PARAMS["mu_s"], b=PARAMS["b"]),
                    method=calib.MAP(num_draws=200, fallback="warn"), progress=False)
    lo, hi = fit.interval("A", 0.999)
    assert lo < PARAMS["A"] < hi
    belief = calib.Belief.from_fit(fit)
    candidates = [calib.Candidate(calib.Chute(Pw=pw), x[::2], noise=0.01)
                  for pw in (12.0, 20.0)]
    table = calib.design(candidates, belief, infer=("A",), progress=False)
    assert all(np.isfinite(row["gain"]) and row["gain"] > 0 for row in table.rows)


def test_bad_fields_are_named():
    with pytest.raises(ValueError, match="`W`"):
        calib.Chute(W=-1.0)
    with pytest.raises(ValueError, match="`Pw`"):
        calib.Chute(Pw="high")


def test_the_command_line_takes_it(tmp_path, cli_cache):
    csv = tmp_path / "chute.csv"
    truth = ["--A", "0.48", "--mu-s", "0.382", "--b", "0.938"]
    assert main(["simulate", "--scene", "chute", "--points", "12", *truth,
                 "--out", str(csv)]) == EXIT_OK
    assert 'kind = "chute"' in csv.with_suffix(".toml").read_text()
    out = tmp_path / "fit"
    assert main(["fit", str(csv), "--method", "map", "--samples", "100",
                 "--known", "mu_s=0.382", "b=0.938", "--out", str(out)]) == EXIT_OK
    lo, hi = json.loads((out / "summary.json").read_text())["intervals_94"]["A"]
    assert lo < 0.48 < hi
