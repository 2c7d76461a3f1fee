"""Smoke tests of the studies (numpyro's test_examples.py pattern): every script's
`main` runs with the tiny budget into a temporary folder, writes its tables and
figures, and its tables hold finite numbers. The numbers themselves are meaningless at
this budget; `studies/README.md` shows the real runs."""

import csv
import math
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from studies import (  # noqa: E402
    dem,
    dem_gp,
    figures,
    run_all,
    speed_accuracy,
    stability,
    table1,
)

pytestmark = pytest.mark.slow


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _finite(rows, column):
    values = [float(r[column]) for r in rows if r[column] not in ("", "nan")]
    assert values, f"no values in column {column}"
    assert all(math.isfinite(v) for v in values)
    return values


def _exist(out, names):
    for n in names:
        path = os.path.join(out, n)
        assert os.path.isfile(path) and os.path.getsize(path) > 0, n


@pytest.mark.full_studies
def test_table1(tmp_path):
    table1.main(["--budget", "tiny", "--out", str(tmp_path)])
    _exist(tmp_path, ["table1.md", "table1.csv", "table1_errors.png"])
    rows = _rows(tmp_path / "table1.csv")
    assert {r["method"] for r in rows} == {"pinn", "map", "nuts"}
    _finite(rows, "A")
    _finite(rows, "seconds")
    # MAP and NUTS land near the truth even at the tiny budget
    for r in rows:
        if r["method"] in ("map", "nuts"):
            assert abs(float(r["A"]) - float(r["true_A"])) < 0.05


@pytest.mark.full_studies
def test_figures(tmp_path):
    figures.main(["--budget", "tiny", "--out", str(tmp_path)])
    _exist(tmp_path, ["figures.md", "figures.csv", "forward_A0.97.png", "inverse_A0.83.png",
                      "channel_direct.png", "posterior_A.png"])
    _finite(_rows(tmp_path / "figures.csv"), "rel_max_err")


@pytest.mark.full_studies
def test_speed_accuracy(tmp_path):
    speed_accuracy.main(["--budget", "tiny", "--out", str(tmp_path)])
    _exist(tmp_path, ["speed_accuracy.md", "speed_accuracy.csv", "spectral.csv",
                      "speed_accuracy.png"])
    rows = _rows(tmp_path / "speed_accuracy.csv")
    _finite(rows, "first_s")
    _finite(rows, "mean_abs_err")
    assert any(r["pareto"] == "yes" for r in rows)
    _finite(_rows(tmp_path / "spectral.csv"), "rel_err")


@pytest.mark.full_studies
def test_speed_accuracy_fans_its_replicates_out_to_a_cluster(tmp_path):
    """With --scheduler the MAP and NUTS replicate fits go through calib.fit_many on a
    LocalCluster: the same estimates as the fits one after another (same seeds)."""
    pytest.importorskip("distributed")
    serial, fanned = tmp_path / "serial", tmp_path / "fanned"
    speed_accuracy.main(["--budget", "tiny", "--out", str(serial)])
    speed_accuracy.main(["--budget", "tiny", "--out", str(fanned), "--scheduler", "local:1"])
    one, many = _rows(serial / "speed_accuracy.csv"), _rows(fanned / "speed_accuracy.csv")
    assert [r["budget"] for r in one] == [r["budget"] for r in many]
    for a, b in zip(one, many, strict=True):
        if a["method"] in ("map", "nuts"):
            assert float(b["mean_abs_err"]) == pytest.approx(float(a["mean_abs_err"]),
                                                             rel=1e-6, abs=1e-9)
            assert float(b["median_s"]) > 0


@pytest.mark.full_studies
def test_speed_accuracy_reruns_only_the_rows_asked_for(tmp_path):
    """--only reruns the named rows and keeps the others as the earlier run wrote them."""
    speed_accuracy.main(["--budget", "tiny", "--out", str(tmp_path)])
    before = {r["budget"]: r for r in _rows(tmp_path / "speed_accuracy.csv")}
    speed_accuracy.main(["--budget", "tiny", "--out", str(tmp_path), "--only", "MAP"])
    after = {r["budget"]: r for r in _rows(tmp_path / "speed_accuracy.csv")}
    assert list(after) == list(before)
    for label, row in after.items():
        same = row["first_s"] == before[label]["first_s"]
        assert same != label.startswith("MAP"), label  # rerun: a new wall time


def test_speed_accuracy_only_reads_back_an_earlier_table_of_its_budget(tmp_path):
    (tmp_path / "speed_accuracy.md").write_text(
        "## Speed against accuracy (budget full; machine)\n")
    (tmp_path / "speed_accuracy.csv").write_text(
        "method,budget,first_s,median_s,mean_abs_err,coverage94,replicates,pareto,status\n"
        "map,MAP + Laplace,1.5,0.25,0.01,0.9,20,yes,ok\n")
    kept = speed_accuracy._previous_rows(str(tmp_path), "full")
    assert kept["MAP + Laplace"]["median_s"] == 0.25
    assert kept["MAP + Laplace"]["replicates"] == 20
    with pytest.raises(SystemExit, match="not of budget 'small'"):
        speed_accuracy._previous_rows(str(tmp_path), "small")
    with pytest.raises(SystemExit, match="needs an earlier run"):
        speed_accuracy._previous_rows(str(tmp_path / "none"), "full")


def test_pareto():
    assert speed_accuracy.pareto([(1, 1), (2, 0.5), (3, 2), (0.5, 3)]) == [0, 1, 3]


@pytest.mark.full_studies
def test_stability(tmp_path):
    stability.main(["--budget", "tiny", "--out", str(tmp_path)])
    sections = ["noise", "points", "window", "critical", "wrong_mu", "joint"]
    _exist(tmp_path, [f"stability_{s}.csv" for s in sections] + ["stability.png"])
    for s in ("noise", "points", "wrong_mu"):  # the tiny budget runs no window fits
        _finite(_rows(tmp_path / f"stability_{s}.csv"), "A")
    # one steady shear profile cannot give (A, mu_s, b): reported, recorded, no crash
    joint = _rows(tmp_path / "stability_joint.csv")
    assert joint[0]["status"] == "NotIdentifiableError"


@pytest.mark.full_studies
def test_model_hierarchy_through_run_all(tmp_path):
    """The model-hierarchy study, run as run_all runs every study (a subprocess per
    study, its status in run_all.md): one run checks both."""
    rows = run_all.main(["--budget", "tiny", "--out", str(tmp_path), "--only",
                         "model_hierarchy"])
    assert rows[0]["status"] == "ok"
    _exist(tmp_path, ["run_all.md"])
    out = tmp_path / "model_hierarchy"
    _exist(out, ["model_hierarchy.md", "model_hierarchy.csv", "model_hierarchy.png"])
    rows = _rows(out / "model_hierarchy.csv")
    _finite(rows, "err_late")
    qs = next(r for r in rows if r["model"] == "quasistatic")
    assert float(qs["err_late"]) < 1e-4  # quasi-static = inertial once inertia is negligible


@pytest.mark.full_studies
def test_dem(tmp_path):
    """The DEM study on one shipped LAMMPS profile: two model choices, ranked by LOO."""
    dem.main(["--budget", "tiny", "--out", str(tmp_path)])
    _exist(tmp_path, ["dem_fits.md", "dem_fits.csv", "dem_compare.csv", "dem_A.png"])
    rows = _rows(tmp_path / "dem_fits.csv")
    assert [r["choice"] for r in rows] == ["baseline", "noise: scaled"]
    _finite(rows, "A")
    _finite(rows, "elpd_loo")
    # The batch-means errors alone cannot explain the particle data: the misfit check says
    # so, and an inferred noise factor above 1 is what LOO prefers.
    assert rows[0]["status"] == "flagged" and "misfit" in rows[0]["verdict"]
    ranked = _rows(tmp_path / "dem_compare.csv")
    assert ranked[0]["choice"] == "noise: scaled"


@pytest.mark.full_studies
def test_dem_gp(tmp_path):
    """The GP-discrepancy study on one shipped profile (MAP at this budget): the discrepancy
    takes up the misfit the batch-means errors leave (the baseline's p = 0; here p = 0.37,
    eta = 0.023 U, l = 4.6 d)."""
    dem_gp.main(["--budget", "tiny", "--out", str(tmp_path)])
    _exist(tmp_path, ["dem_gp.md", "dem_gp.csv", "dem_gp_loads.csv", "dem_gp.png"])
    (row,) = _rows(tmp_path / "dem_gp.csv")
    for column in ("A", "mu_s", "eta_over_U", "l_over_d", "elpd_loo"):
        _finite([row], column)
    assert float(row["p_value"]) > 0.05 and "misfit" not in row["verdict"], row
    assert 0.005 < float(row["eta_over_U"]) < 0.1 and 1.5 < float(row["l_over_d"]) < 10, row


@pytest.mark.full_studies
def test_incline(tmp_path):
    from studies import incline

    incline.main(["--budget", "tiny", "--out", str(tmp_path)])
    for name in ("incline_h_stop.md", "incline_h_stop.png", "incline_identifiability.md"):
        assert (tmp_path / name).exists()
    text = (tmp_path / "incline_h_stop.md").read_text()
    assert "Largest relative gap" in text


@pytest.mark.full_studies
def test_couette(tmp_path):
    from studies import couette

    couette.main(["--budget", "tiny", "--out", str(tmp_path)])
    for name in ("couette_creep.md", "couette_creep.png", "couette_identifiability.md"):
        assert (tmp_path / name).exists()
