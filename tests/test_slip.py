"""Wall slip (`calib.Data(..., slip=...)`): a given slip is the no-slip solution with the
shear wall at s U or the channel shifted by u_s; an inferred one recovers what was
planted; files keep it; bad arguments are refused."""

import jax.numpy as jnp
import numpy as np
import pytest

import calib
from calib._forward.params import as_material
from calib._inference.programs import design_key, observations
from calib._observations.experiments import Experiment

from conftest import CHANNEL_CASE, SHEAR_CASE

N = 30


def heights(scene, n=N):
    return np.linspace(0.0, float(scene.H), n + 2)[1:-1]


def test_a_given_slip_is_the_scene_with_the_wall_at_s_U():
    """Shear: the prediction at slip s is calib.simulate of the scene with U -> s U (and its
    wall stress that scene's). Channel: the no-slip profile shifted by u_s, same stress."""
    shear = calib.Shear()
    y = heights(shear)
    mat = as_material(SHEAR_CASE)
    exp = Experiment.build(calib.Data(shear, y, np.zeros(N), sigma=1.0, slip=0.8), None)
    u, tau, ok, _ = exp.predict(mat, jnp.asarray(0.8), exp.arrays())
    u = np.asarray(u)[:N]  # the readings' (the rest is padding)
    # The fit's own solver and heights (one compiled solve serves all three).
    slower = calib.Shear(U=0.8 * float(shear.U))
    sol = calib.solve(slower, SHEAR_CASE, exp.y_eval, model=exp.model)
    assert bool(ok)
    np.testing.assert_allclose(u, sol.u[:-1], rtol=1e-9, atol=1e-12 * float(shear.U))
    assert float(tau) == pytest.approx(float(sol.tau[-1]), rel=1e-9)
    # ... and not the full-speed profile: the check can fail.
    full, _, _, _ = exp.predict(mat, None, exp.arrays())
    assert np.max(np.abs(u - np.asarray(full)[:N])) > 0.05 * float(shear.U)

    channel = calib.Channel()
    y = heights(channel)
    exp = Experiment.build(calib.Data(channel, y, np.zeros(N), sigma=1.0, slip=1e-3), None)
    u, tau, ok, _ = exp.predict(as_material(CHANNEL_CASE), jnp.asarray(1e-3), exp.arrays())
    u = np.asarray(u)[:N]
    sol = calib.solve(channel, CHANNEL_CASE, exp.y_eval, model=exp.model)
    assert bool(ok)
    np.testing.assert_allclose(u, np.asarray(sol.u[:-1]) + 1e-3, rtol=1e-9)
    assert float(tau) == pytest.approx(float(sol.tau[-1]), rel=1e-9)


@pytest.fixture(scope="module")
def slip_fit():
    """One material, two experiments, both slipping: a shear cell whose first layer moves
    at 0.85 U and a channel sliding at 10 % of its peak speed; A inferred jointly."""
    shear, channel = calib.Shear(), calib.Channel()
    rng = np.random.default_rng(0)
    data, planted = [], []
    for scene, slip in ((shear, 0.85), (channel, None)):
        y = heights(scene)
        seen = calib.Shear(U=slip * float(shear.U)) if slip else scene
        u = np.asarray(calib.simulate(seen, SHEAR_CASE, jnp.asarray(y), model="steady"))
        if slip is None:
            slip = 0.1 * np.abs(u).max()
            u = u + slip
        sigma = 0.01 * np.abs(u).max()
        data.append(calib.Data(scene, y, u + sigma * rng.standard_normal(N), sigma=sigma,
                               slip=calib.InferSlip()))
        planted.append(slip)
    fit = calib.fit(data, known=dict(mu_s=SHEAR_CASE["mu_s"], b=SHEAR_CASE["b"]),
                    method=calib.MAP(num_draws=400), max_predictive=200, progress=False)
    return fit, planted


@pytest.mark.heavy
def test_inferred_slip_recovers_the_planted_slip(slip_fit):
    fit, (fraction, speed) = slip_fit
    lo, hi = fit.interval("slip_0")
    assert lo < fraction < hi and hi - lo < 0.1, (lo, hi)
    lo, hi = fit.interval("slip_1")
    assert lo < speed < hi and hi - lo < 0.5 * speed, (lo / speed, hi / speed)
    assert fit.estimate["A"] == pytest.approx(SHEAR_CASE["A"], rel=0.05)


def test_slip_designs():
    """No slip adds nothing to a design; a given slip is an observation (new values reuse
    the programs); an inferred one a latent site."""
    shear = calib.Shear()
    y = heights(shear)
    known = dict(mu_s=0.2, b=1.0)

    def key_and_obs(slip):
        exp = Experiment.build(calib.Data(shear, y, np.ones(N), sigma=1.0, slip=slip), None)
        key = design_key([exp], ("A",), known, calib._inference.priors.default_priors(), {})
        return key, observations([exp], known)["data"][0]

    (k_none, o_none), (k_given, o_given), (k_other, o_other), (k_infer, o_infer) = (
        key_and_obs(s) for s in (None, 0.9, 0.7, calib.InferSlip()))
    assert set(o_none) == {"design", "mask", "u", "sigma", "weight"}
    assert float(o_given["slip"]) == 0.9
    assert k_given == k_other and len({k_none, k_given, k_infer}) == 3
    assert "slip" not in o_infer


def test_slip_round_trips_through_files(tmp_path):
    channel = calib.Channel()
    y = heights(channel)
    for slip in (None, 2e-3, calib.InferSlip()):
        path = calib.Data(channel, y, np.ones(N), sigma=0.1, slip=slip).to_csv(
            tmp_path / "d.csv", overwrite=True)
        assert calib.Data.read(path).slip == slip
    text = path.with_suffix(".toml").read_text()
    assert "[slip]\ninfer = true" in text
    for table, match in (("infer = false", "needs `value = <number>`"),
                         ('value = "fast"', "needs `value = <number>`"),
                         ("value = -0.5", "slip speed at the walls")):
        path.with_suffix(".toml").write_text(text.split("[slip]")[0] + "[slip]\n" + table)
        with pytest.raises(ValueError, match=match):
            calib.Data.read(path)


@pytest.mark.parametrize("scene, slip, match", [
    (calib.Shear(), 0.0, r"in \(0, 1\]; got 0.0"),
    (calib.Shear(), 1.2, r"in \(0, 1\]; got 1.2"),
    (calib.Shear(), float("nan"), r"in \(0, 1\]"),
    (calib.Channel(), -1e-3, r"finite and >= 0; got -0.001"),
    (calib.Channel(), "infer", r"pass slip=calib.InferSlip\(\)"),
    (calib.Shear(), [0.9], r"`slip` must be a number, None or calib.InferSlip\(\)"),
])
def test_bad_slip_is_refused(scene, slip, match):
    y = heights(scene)
    with pytest.raises(ValueError, match=match):
        calib.Data(scene, y, np.ones(N), sigma=0.1, slip=slip)


def test_the_pinn_takes_no_slip():
    shear = calib.Shear()
    data = calib.Data(shear, heights(shear), np.ones(N), sigma=0.1, slip=0.9)
    with pytest.raises(ValueError, match="method='pinn' takes no wall slip"):
        calib.fit(data, known=dict(mu_s=0.2, b=1.0), method="pinn", progress=False)
