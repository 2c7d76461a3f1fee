"""Per-experiment and trend parameters (`calib._inference.structure`): the request's
checks, the partially non-centred form's algebra, a trend recovered and ranked above one
material by LOO, and (heavy) a population of A recovered from experiments of one
material and of three.

Three steady shear profiles at wall pressures 0.5, 1 and 2 x the default, 20 readings
each, 1 % noise, mu_s and b known: each profile alone fixes its A to about 1 %."""

import numpy as np
import pytest

import calib
from calib._inference.structure import Structure

from conftest import SHEAR_CASE

KNOWN = dict(mu_s=SHEAR_CASE["mu_s"], b=SHEAR_CASE["b"])
PRESSURES = np.array([0.5, 1.0, 2.0]) * float(calib.Shear().Pw)


def profiles(values_of_A, *, seed=10, n=20, noise=0.01):
    out = []
    for k, (Pw, A) in enumerate(zip(PRESSURES, values_of_A, strict=True)):
        scene = calib.Shear(Pw=float(Pw))
        y = np.linspace(0, float(scene.H), n + 2)[1:-1]
        u = np.asarray(calib.simulate(scene, dict(KNOWN, A=A), y))
        sd = noise * np.abs(u).max()
        rng = np.random.default_rng(seed + k)
        out.append(calib.Data(scene, y, u + sd * rng.standard_normal(n), sigma=np.full(n, sd)))
    return out


def test_the_request_is_checked():
    sets = profiles([0.7, 0.7, 0.7])
    with pytest.raises(ValueError, match="`per_experiment` names \\['mu_s'\\], which are not"):
        calib.fit(sets, known=KNOWN, per_experiment=("mu_s",), progress=False)
    with pytest.raises(ValueError, match="both `per_experiment` and in `trend`"):
        calib.fit(sets, known=KNOWN, per_experiment="A", trend={"A": "Pw"}, progress=False)
    with pytest.raises(ValueError, match="need two or more experiments"):
        calib.fit(sets[0], known=KNOWN, per_experiment="A", progress=False)
    with pytest.raises(ValueError, match="does not have as a number"):
        calib.fit(sets, known=KNOWN, trend={"A": "R_in"}, progress=False)
    same = [calib.Data(calib.Shear(), d.y, d.u, sigma=d.sigma) for d in sets]
    with pytest.raises(ValueError, match="a trend needs experiments at different conditions"):
        calib.fit(same, known=KNOWN, trend={"A": "Pw"}, progress=False)
    with pytest.raises(ValueError, match="PINN stage fits one material"):
        calib.fit(sets, known=KNOWN, per_experiment="A", method="pinn", progress=False)


def test_reweighting_keeps_each_experiment_s_value():
    """The offsets at weight w and at w' describe the same p_k (the sampler's form and the
    reported one are the same posterior), and w -> w' -> w is the identity."""
    structure = Structure(per_experiment=("A",))
    rng = np.random.default_rng(0)
    point = {"A": np.exp(rng.normal(size=50)) * 0.7, "A_spread": np.exp(rng.normal(size=50)),
             **{f"A_offset_{k}": rng.normal(size=50) for k in range(3)}}
    before = structure.derived(point, [{}] * 3)
    for w in (0.3, 1.0):
        moved = structure.reweight(point, 3, {"A": 0.0}, {"A": w})
        back = structure.reweight(moved, 3, {"A": w}, {"A": 0.0})
        for k in range(3):
            np.testing.assert_allclose(back[f"A_offset_{k}"], point[f"A_offset_{k}"],
                                       rtol=1e-10, atol=1e-10)
        # At w = 1 the offset is log p_k itself (the centred form).
        if w == 1.0:
            for k in range(3):
                np.testing.assert_allclose(np.exp(moved[f"A_offset_{k}"]), before[f"A[{k}]"],
                                           rtol=1e-10)


@pytest.mark.slow
def test_a_pressure_trend_is_recovered_and_preferred_to_one_material():
    """A = 0.7 (Pw / Pw_ref)^0.3 at three pressures: the exponent's interval holds 0.3 and
    excludes 0, each experiment's A is within 3 sd, and LOO ranks the trend first."""
    ref = np.exp(np.mean(np.log(PRESSURES)))
    truth = 0.7 * (PRESSURES / ref) ** 0.3
    sets = profiles(truth)
    budget = dict(known=KNOWN, method=calib.MAP(), progress=False)
    trend = calib.fit(sets, trend={"A": "Pw"}, **budget)
    one = calib.fit(sets, **budget)
    lo, hi = trend.interval("A_exponent")
    assert lo < 0.3 < hi and lo > 0.1
    summary = trend.summary()
    for k, A in enumerate(truth):
        row = summary.loc[f"A[{k}]"]
        assert abs(row["mean"] - A) < 3 * row["sd"]
    table = calib.compare({"trend": trend, "one material": one})
    assert table.index[0] == "trend"
    assert table.attrs["preferred"] == "trend" and table.loc["trend", "preferred"]
    # The trend's free parameters are its A and exponent, not the A[k] they derive.
    assert table.loc["trend", "free"] == 2 and table.loc["one material", "free"] == 1
    # One material disagrees with itself (tension); the trend has no shared parameter
    # left to compare.
    assert any(e.get("flagged") for e in one.diagnostics["tension"])
    assert not any(e.get("flagged") for e in trend.diagnostics["tension"] or [])


@pytest.fixture(scope="module")
def population_fits():
    budget = dict(known=KNOWN, method=calib.NUTS(num_warmup=300, num_samples=300,
                                                 num_chains=2), progress=False)
    out = {}
    for name, values in (("one material", [0.7, 0.7, 0.7]),
                         ("40 % apart", [0.6, 0.72, 0.84])):
        sets = profiles(values)
        out[name] = (values, calib.fit(sets, per_experiment="A", **budget),
                     calib.fit(sets, **budget))
    return out


@pytest.mark.heavy
def test_a_population_of_one_material_holds_one_value(population_fits):
    values, per, one = population_fits["one material"]
    lo, hi = per.interval("A")
    assert lo < 0.7 < hi
    lo, hi = per.interval("A_spread")
    assert lo < 0.02  # the spread's interval reaches down to (almost) none
    table = calib.compare({"per experiment": per, "one material": one})
    # LOO cannot tell them apart (the population's spread is near zero: the same
    # predictions): the elpds agree within two standard errors of their difference, or
    # within one nat.
    second = table.index[1]
    assert abs(table.loc[second, "elpd_diff"]) < max(2 * table.loc[second, "dse"], 1.0)
    # So the simpler structure is the one to report.
    assert table.attrs["preferred"] == "one material", table.attrs["reason"]


@pytest.mark.heavy
def test_a_population_of_three_values_recovers_each_and_a_spread(population_fits, tmp_path):
    values, per, one = population_fits["40 % apart"]
    # Its plots show the median and spread, not every offset (ArviZ's subplot limit).
    assert any(p.endswith("posterior.png") for p in per.plot(str(tmp_path)))
    summary = per.summary()
    for k, A in enumerate(values):
        row = summary.loc[f"A[{k}]"]
        assert abs(row["mean"] - A) < 3 * row["sd"]
    lo, _ = per.interval("A_spread")
    assert lo > 0.05  # excludes zero
    assert summary.loc["A", "r_hat"] < 1.02  # sampled well in the weight the mode chose
    table = calib.compare({"per experiment": per, "one material": one})
    assert table.index[0] == "per experiment"
    assert table.attrs["preferred"] == "per experiment", table.attrs["reason"]


def test_the_pair_plot_keeps_to_the_material_when_sites_are_many():
    """Four experiments with scaled noise: (A, b, mu_s) and four noise scales, a 7 x 7
    grid over ArviZ's 40-subplot limit (the DEM study's joint plot crashed on it)."""
    from calib._inference.results import paired_names

    names = ["A", "b", "mu_s"] + [f"noise_scale_{k}" for k in range(4)]
    assert paired_names(names, ("A", "mu_s", "b")) == ["A", "b", "mu_s"]
    few = ["A", "A_spread", "mu_s", "sigma"]
    assert paired_names(few, ("A", "mu_s")) == few
    many = ["A", "A_spread"] + [f"A_offset_{k}" for k in range(6)]
    assert paired_names(many, ("A",)) == many[:6]
