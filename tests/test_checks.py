"""Model-against-data checks: misfit (posterior-predictive chi^2), tension between
experiments, LOO comparison, and the real-data plots.

Two designs, each compiled once for the whole file: a steady shear profile of 30
readings with a measured wall stress (1 %), A inferred, and a profile without a wall
stress jointly with one with it (the tension check's single-experiment fits reuse the
joint design's programs). Every single-experiment fit (misfit, PIT, plots, LOO
comparison) carries the wall stress, so that it shares the first design; the misfit of
a lone profile without one is checked by the diagnostics tutorial (test_docs.py,
"flagged: True")."""

import types

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

import calib
from calib._inference.checks import misfit

from conftest import SHEAR_CASE

KNOWN = dict(mu_s=SHEAR_CASE["mu_s"], b=SHEAR_CASE["b"])
# Every fit here shares these budgets (part of the compiled design): 500 Laplace draws,
# enough to resolve the misfit level of 1 %.
BUDGET = dict(method=calib.MAP(num_draws=500), progress=False)
WALL = 0.01  # the relative sd of every single-experiment fit's measured wall stress


def heights(scene, n=30):
    return np.linspace(0.0, float(scene.H), n + 2)[1:-1]


def data(scene, truth, *, seed=0, noise=0.01, declared=None, wall=None, fit_scene=None):
    """Readings made by `scene` with Gaussian noise `noise` x peak, declared as
    `declared` x peak (default: the truth); `wall`: the wall stress `scene` makes, with
    noise (and declared sd) of that relative size;
    `fit_scene`: the scene the fit is told (default: the one that made the data)."""
    y = heights(scene)
    sol = calib.solve(scene, truth, jnp.asarray(np.append(y, scene.H)))
    u, tau = np.asarray(sol.u[:-1]), float(sol.tau[-1])
    rng = np.random.default_rng(seed)
    peak = float(np.abs(u).max())
    kw = {}
    if wall:
        kw = dict(wall_stress=tau * (1 + wall * rng.standard_normal()),
                  wall_stress_sigma=wall * tau)
    return calib.Data(fit_scene or scene, y, u + noise * peak * rng.standard_normal(y.size),
                      sigma=(declared or noise) * peak, **kw)


@pytest.mark.heavy
@pytest.mark.slow
def test_false_alarms_on_model_made_data_match_the_level(shear):
    """30 data sets made by the model with the sigma the fit is told (the SBC design):
    the misfit check fires on at most 2 (binomial at 1 %: P(>= 3) = 0.3 %), and its
    p-values are spread as a calibrated test's are (mean ~0.5, not piled at 1 as a check
    too weak to fire would have them; few below 0.1)."""
    result = calib.sbc(shear, heights(shear), known=KNOWN, n_datasets=30, seed=5, **BUDGET)
    p = result.misfit_p
    assert result.misfit_level == 0.01
    assert result.misfit_flagged.sum() <= 2, p
    assert result.false_alarm_rate == pytest.approx(result.misfit_flagged.mean())
    lo, hi = result.false_alarm_range(0.999)
    assert lo <= result.misfit_flagged.sum() <= hi
    assert 0.3 < p.mean() < 0.7, p
    assert np.sum(p < 0.1) <= 8, p  # binomial(30, 0.1): P(>= 9) = 0.2 %


@pytest.mark.heavy
@pytest.mark.slow
def test_noise_declared_30_times_too_small_is_a_misfit(shear):
    """The reliability issue's case: 30 % noise declared as 1 % gave a tight wrong A and
    "all checks passed"; the chi^2 is ~900 per reading."""
    fit = calib.fit(data(shear, SHEAR_CASE, noise=0.3, declared=0.01), known=KNOWN, **BUDGET)
    diag = fit.diagnostics
    entry = diag["misfit"][0]
    assert entry["flagged"] and entry["p_value"] == 0.0
    assert entry["chi2"] > 100 * entry["n"]
    assert not diag["ok"]
    assert "misfit: experiment 0" in diag["verdict"]
    assert "residuals worst at y = " in diag["verdict"]


@pytest.mark.slow
def test_zero_fluidity_wall_data_fitted_with_zero_flux_is_a_misfit(shear):
    """Readings made with g = 0 at the moving wall (calib.ZeroFluidity), fitted with the
    default zero-flux walls: no A reproduces the profile near the wall, where the worst
    velocity residuals are named (the wall stress made with g = 0 is measured too)."""
    made = calib.Shear(g_top=calib.ZeroFluidity())
    fit = calib.fit(data(made, SHEAR_CASE, fit_scene=shear, wall=WALL), known=KNOWN,
                    **BUDGET)
    entry = fit.diagnostics["misfit"][0]
    assert entry["flagged"], entry["p_value"]
    assert not fit.diagnostics["ok"]
    assert entry["worst"][0]["y"] > 0.5 * float(shear.H)
    # The velocity readings themselves miss (measured: 14 sd), not only the wall stress.
    assert abs(entry["worst"][0]["residual"]) > 5, entry["worst"]


@pytest.fixture(scope="module")
def wall_fits():
    """Profile + wall stress (1 %), A inferred: data from the right mu_s and from
    mu_s = 0.25, each fitted with mu_s known as 0.205."""
    shear = calib.Shear()
    right = data(shear, SHEAR_CASE, seed=1, wall=WALL)
    wrong = data(shear, dict(SHEAR_CASE, mu_s=0.25), seed=1, wall=WALL)
    return {name: (d, calib.fit(d, known=KNOWN, **BUDGET))
            for name, d in (("right", right), ("wrong mu_s", wrong))}


@pytest.mark.slow
def test_a_wrong_known_mu_s_is_a_misfit_and_the_right_one_is_not(wall_fits):
    _, right = wall_fits["right"]
    _, wrong = wall_fits["wrong mu_s"]
    assert not right.diagnostics["misfit"][0]["flagged"]
    assert right.diagnostics["misfit"][0]["p_value"] > 0.01
    assert right.diagnostics["tension"] is None  # one experiment: nothing to compare
    entry = wrong.diagnostics["misfit"][0]
    assert entry["flagged"] and entry["p_value"] < 0.01
    # The wall stress is what mu_s = 0.205 cannot make (~20 % off, 1 % error bars).
    assert entry["wall_stress_residual"] > 10
    diag = wrong.diagnostics
    assert not diag["ok"]
    assert "misfit: experiment 0 (Shear)" in diag["verdict"]
    assert "wall stress" in diag["verdict"]
    # PSIS-LOO and LOO-PIT per reading.
    loo = diag["misfit"][0]["loo"]
    assert len(loo["u"]["pareto_k"]) == 30 and len(loo["u"]["pit"]) == 30
    assert max(loo["u"]["pareto_k"]) < 0.7


@pytest.mark.slow
def test_compare_ranks_fits_of_the_same_readings_by_elpd(wall_fits):
    d, right = wall_fits["right"]
    wrong_known = calib.fit(d, known=dict(KNOWN, mu_s=0.25), **BUDGET)
    table = calib.compare({"mu_s = 0.205": right, "mu_s = 0.25": wrong_known})
    assert list(table.index) == ["mu_s = 0.205", "mu_s = 0.25"]
    assert table["elpd"].iloc[0] > table["elpd"].iloc[1]
    assert table["elpd_diff"].iloc[1] < -10
    # One free parameter each (A); a clear winner by elpd is the one to report.
    assert list(table["free"]) == [1, 1] and table.attrs["preferred"] == "mu_s = 0.205"
    _, other = wall_fits["wrong mu_s"]  # other readings
    with pytest.raises(ValueError, match="same readings"):
        calib.compare([right, other])
    with pytest.raises(ValueError, match="at least two"):
        calib.compare([right])


def _table(rows):
    """A comparison table as `calib.compare` builds it: (name, elpd, dse, free) rows."""
    import pandas as pd

    rows = sorted(rows, key=lambda r: -r[1])
    best = rows[0][1]
    return pd.DataFrame({"elpd": [r[1] for r in rows], "elpd_diff": [r[1] - best for r in rows],
                         "dse": [r[2] for r in rows], "free": [r[3] for r in rows]},
                        index=[r[0] for r in rows])


def test_the_preferred_fit_is_the_simplest_within_loo_noise_and_a_clear_winner_otherwise():
    from calib._inference.checks import _preferred

    # A tie (1 nat, well within max(4, 2 se)): the fewer free parameters win.
    choice, reason = _preferred(_table([("per experiment", 779.0, 1.0, 5),
                                        ("one material", 778.0, 0.0, 1)]))
    assert choice == "one material" and "fewer free parameters" in reason
    # A clear winner by elpd (43 nats, 2 se = 32) is preferred whatever its size.
    choice, reason = _preferred(_table([("per experiment", 800.0, 0.0, 5),
                                        ("one material", 757.0, 16.0, 1)]))
    assert choice == "per experiment" and "beyond LOO's noise" in reason
    # 6 nats apart with a large standard error (2 se = 14): still a tie.
    choice, _ = _preferred(_table([("trend", 790.0, 0.0, 2), ("one material", 784.0, 7.0, 1),
                                   ("per experiment", 789.0, 1.0, 5)]))
    assert choice == "one material"
    # Of equally simple tied fits, the better elpd.
    choice, _ = _preferred(_table([("a", 790.0, 0.0, 2), ("b", 789.0, 1.0, 2)]))
    assert choice == "a"


@pytest.fixture(scope="module")
def pair_fits():
    """Two experiments of one scene, jointly, a profile alone and a profile + wall stress
    (a joint design of both kinds): A = 0.7 and 0.9 (tension; measured 17 sd), and A = 0.7
    twice (none; 1.3 sd)."""
    shear = calib.Shear()
    first = data(shear, dict(SHEAR_CASE, A=0.7), seed=2)
    fits = {}
    for name, A in (("different", 0.9), ("same", 0.7)):
        second = data(shear, dict(SHEAR_CASE, A=A), seed=3, wall=WALL)
        fits[name] = ([first, second], calib.fit([first, second], known=KNOWN, **BUDGET))
    return fits


@pytest.mark.slow
def test_two_experiments_with_different_A_are_in_tension(pair_fits):
    datasets, fit = pair_fits["different"]
    diag = fit.diagnostics
    entry = next(e for e in diag["tension"] if e["quantity"] == "A")
    assert entry["experiments"] == [0, 1] and entry["flagged"]
    assert entry["sd"] > 3
    assert entry["values"][0] == pytest.approx(0.7, rel=0.05)
    assert entry["values"][1] == pytest.approx(0.9, rel=0.05)
    assert not diag["ok"]
    assert "tension: experiments 0 and 1 alone disagree on A" in diag["verdict"]
    # Switched off: no tension entry.
    quiet = calib.fit(datasets, known=KNOWN, check_tension=False, **BUDGET)
    assert quiet.diagnostics["tension"] is None
    # Each experiment alone is the joint design's programs with the other's likelihood
    # weighted by 0: a fit with the check on adds no design and compiles nothing (it used
    # to compile one single-experiment design per experiment), and finds the same entry.
    designs = set(calib._inference.programs._CACHE)
    again = calib.fit(datasets, known=KNOWN, **BUDGET)
    assert set(calib._inference.programs._CACHE) == designs
    assert again.timings["compile"] == 0.0 and again.timings["tension"] > 0
    assert next(e for e in again.diagnostics["tension"]
                if e["quantity"] == "A")["sd"] == pytest.approx(entry["sd"], rel=1e-9)


def test_a_design_key_survives_the_prior_caching_its_inverse():
    """NumPyro's transforms keep their inverse as a weak reference once used; a prior whose
    transform has been inverted (as a fit does) keys the same programs as before."""
    from calib._inference.programs import _prior_key

    prior = calib._inference.priors.default_priors()["A"]
    before = _prior_key(prior)
    prior.transforms[0].inv  # noqa: B018 (caches `_inv` on the transform)
    assert prior.transforms[0].__dict__.get("_inv") is not None
    assert _prior_key(prior) == before


@pytest.mark.slow
def test_two_experiments_with_the_same_A_are_not(pair_fits):
    _, fit = pair_fits["same"]
    diag = fit.diagnostics
    entry = next(e for e in diag["tension"] if e["quantity"] == "A")
    assert entry["sd"] < 3 and not entry["flagged"]
    assert "tension" not in diag["verdict"] and "misfit" not in diag["verdict"]


def _fake(n=30, seed=0):
    """An experiment's readings and a predictive group whose draws are the truth (sd 1)."""
    shear = calib.Shear()
    y = heights(shear, n)
    rng = np.random.default_rng(seed)
    mean = np.linspace(0.0, 1.0, n)
    d = calib.Data(shear, y, mean + rng.standard_normal(n), sigma=1.0)
    return types.SimpleNamespace(data=d), mean, rng


def test_the_pinn_point_gets_the_plain_chi2_test():
    exp, mean, _ = _fake()
    predictive = {"u_mean_0": mean[None, :], "u_sd_0": np.ones((1, mean.size)),
                  "u_0": mean[None, :]}
    entry = misfit([exp], predictive, single_point=True)[0]
    chi2 = float(np.sum((exp.data.u - mean) ** 2))
    assert entry["chi2"] == pytest.approx(chi2)
    assert entry["p_value"] == pytest.approx(scipy.stats.chi2.sf(chi2, mean.size), rel=1e-10)
    assert "chi^2 test" in entry["method"]


def test_the_posterior_predictive_p_value_and_the_worst_reading():
    """Draws of the right model: p near the chi^2 tail probability; an outlier planted at
    one reading is named first, with its height, and makes a misfit."""
    exp, mean, rng = _fake(seed=1)
    S = 4000
    predictive = {"u_mean_0": np.tile(mean, (S, 1)), "u_sd_0": np.ones((S, mean.size)),
                  "u_0": mean + rng.standard_normal((S, mean.size))}
    entry = misfit([exp], predictive, single_point=False)[0]
    expected = scipy.stats.chi2.sf(entry["chi2"], mean.size)
    assert entry["p_value"] == pytest.approx(expected, abs=0.03)
    assert not entry["flagged"] and entry["note"] is None
    u = exp.data.u.copy()
    u[7] += 8.0
    bad = types.SimpleNamespace(data=calib.Data(exp.data.scene, exp.data.y, u, sigma=1.0))
    entry = misfit([bad], predictive, single_point=False)[0]
    assert entry["flagged"]
    assert entry["worst"][0]["y"] == exp.data.y[7] and entry["worst"][0]["residual"] > 7
    # Two experiments share the level (Bonferroni); too few draws cannot resolve it.
    both = misfit([exp, bad], {**predictive, **{k[:-1] + "1": v for k, v in
                                               predictive.items()}}, single_point=False)
    assert [e["level"] for e in both] == [0.005, 0.005]
    few = {k: v[:50] for k, v in predictive.items()}
    assert "cannot resolve" in misfit([exp], few, single_point=False)[0]["note"]


@pytest.fixture(scope="module")
def pit_fits():
    """The profile + wall stress design with the noise the fit is told ("right"), and with
    velocity readings three times noisier than declared ("noise 3x"): a model that could
    not have made them (its predictive is three times too narrow)."""
    shear = calib.Shear()
    return {name: calib.fit(data(shear, SHEAR_CASE, seed=4, noise=noise, declared=0.01,
                                 wall=WALL), known=KNOWN, **BUDGET)
            for name, noise in (("right", 0.01), ("noise 3x", 0.03))}


def _captured(monkeypatch, name, function):
    """Record what `calib._inference.results.<name>` is called with (it still runs)."""
    import calib._inference.results as results

    calls = []
    original = getattr(results, name)

    def record(*args, **kwargs):
        calls.append(function(*args, **kwargs))
        return original(*args, **kwargs)

    monkeypatch.setattr(results, name, record)
    return calls


@pytest.mark.slow
def test_pit_ecdf_flags_the_wrong_model_and_not_the_right_one(pit_fits, tmp_path, monkeypatch):
    """A diagnostic tested on a case built to fail it: the LOO-PIT of readings three times
    noisier than declared piles at 0 and 1, and the uniformity test pit.png prints
    (ArviZ's "pot_c") falls below the 1 % level; on the right noise it does not. The
    p-value tested is the one drawn on the plot. (Measured: p = 0.33 right, 1e-13 for
    noise 3x; 3e-7 for noise 2x.)"""
    checks = {name: fit.pit()[0] for name, fit in pit_fits.items()}
    right, wrong = checks["right"], checks["noise 3x"]
    for c in (right, wrong):
        assert c["pit"].shape == (30,) and np.all((c["pit"] >= 0) & (c["pit"] <= 1))
        assert c["level"] == 0.01
    assert right["p_value"] > 0.01 and not right["flagged"], right["p_value"]
    assert wrong["p_value"] < 0.01 and wrong["flagged"], wrong["p_value"]
    # The cause, in the values themselves: ~40 % beyond [0.005, 0.995] when the
    # predictive is 3x too narrow (P(|z| > 2.58 / 3) for z ~ N(0, 1)); ~1 % when right.
    tails = {n: np.mean((c["pit"] < 0.005) | (c["pit"] > 0.995)) for n, c in checks.items()}
    assert tails["noise 3x"] > 0.2 and tails["right"] < 0.1, tails
    # What pit.png shows: arviz_plots computes its printed p-value from the same values.
    texts = _captured(monkeypatch, "save_figure",
                      lambda fig, path: [t.get_text() for ax in fig.axes for t in ax.texts])
    for name, fit in pit_fits.items():
        path = fit._plot_pit(str(tmp_path), __import__("arviz_plots"))
        assert path.endswith("pit.png")
        assert any(t.startswith(f"p={checks[name]['p_value']:.2f}") for t in texts[-1]), \
            texts[-1]


@pytest.mark.slow
def test_plots_for_real_data(pit_fits, tmp_path, monkeypatch):
    """The log-velocity predictive (readings at or below zero drawn at the floor), the
    standardized residuals against height, the LOO-PIT, and one interval convention: the
    marginal's credible interval is the 94 % HDI of `fit.interval` and `fit.summary()`
    (ArviZ 1.x would draw its default 89 % equal-tailed one)."""
    fit = pit_fits["right"]
    d = fit.experiments[0].data
    assert np.any(d.u <= 0)  # noise around the creeping zone
    drawn = _captured(monkeypatch, "_arviz_figure", lambda pc: pc)
    paths = fit.plot(tmp_path)
    names = [p.rsplit("/", 1)[-1] for p in paths]
    assert names[:2] == ["posterior_predictive.png", "pit.png"]
    assert names[-2:] == ["posterior_predictive_log.png", "residuals.png"]
    for p in paths:
        assert (tmp_path / p.rsplit("/", 1)[-1]).stat().st_size > 1000
    marginal = next(pc for pc in drawn if "credible_interval" in pc.viz.children)
    lo, hi = marginal.viz["credible_interval"]["A"].item().get_xdata()
    assert (lo, hi) == pytest.approx(fit.interval("A"), rel=1e-12)
    row = fit.summary().loc["A"]
    assert (row["hdi94_lb"], row["hdi94_ub"]) == pytest.approx((lo, hi), rel=1e-12)


def test_a_transients_worst_readings_name_their_times():
    exp, mean, rng = _fake(seed=2)
    t = np.tile([0.01, 0.02, 0.05], mean.size // 3)
    u = exp.data.u.copy()
    u[4] -= 9.0
    d = calib.Data(exp.data.scene, exp.data.y, u, t=t, sigma=1.0)
    S = 1000
    predictive = {"u_mean_0": np.tile(mean, (S, 1)), "u_sd_0": np.ones((S, mean.size)),
                  "u_0": mean + rng.standard_normal((S, mean.size))}
    entry = misfit([types.SimpleNamespace(data=d)], predictive, single_point=False)[0]
    assert entry["flagged"]
    assert entry["worst"][0]["t"] == t[4] and entry["worst"][0]["residual"] < -6
    from calib._inference.checks import misfit_message

    assert f"t = {t[4]:.3g} s" in misfit_message(entry)


def test_the_verdict_leaves_out_information_but_not_cautions():
    """The method's caveat and a noise parameter at its prior's end where the readings
    fit are information (in `checks`, not the verdict); the same collapse beside a
    misfit is a caution the verdict states."""
    from calib._inference.results import _verdict

    def check(kind, severity):
        return {"kind": kind, "severity": severity, "message": f"{kind} said",
                "parameter": None, "experiment": 0}

    quiet = [check("method", "info"), check("hyperparameter collapse", "info")]
    assert _verdict(quiet, True) == "all checks passed"
    loud = [check("method", "info"), check("hyperparameter collapse", "caution")]
    assert _verdict(loud, True) == "Ok, with cautions. hyperparameter collapse said"
    assert _verdict([check("no flow", "info")], True) == "Ok. no flow said"
