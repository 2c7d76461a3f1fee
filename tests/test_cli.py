"""The command line and the Fit outputs, end to end with small budgets."""

import json

import pytest

from calib._cli import main


@pytest.mark.slow
def test_simulate_then_fit_writes_summary_posterior_and_plots(tmp_path):
    csv = tmp_path / "data.csv"
    assert main(["simulate", "--points", "12", "--out", str(csv)]) == 0
    assert csv.exists() and csv.with_suffix(".toml").exists()
    out = tmp_path / "fit"
    assert main(["fit", str(csv), "--method", "map", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    lo, hi = summary["intervals_94"]["A"]
    assert lo < 0.83 < hi
    assert summary["method"] == "map" and set(summary["timings"]) >= {"sampling", "total"}
    for name in ("posterior.nc", "posterior_predictive.png", "posterior.png", "trace.png"):
        assert (out / name).stat().st_size > 1000


def test_help_documents_every_command(capsys):
    for command in ("demo", "forward", "simulate", "fit"):
        with pytest.raises(SystemExit) as exit_info:
            main([command, "--help"])
        assert exit_info.value.code == 0
        assert "--out" in capsys.readouterr().out
