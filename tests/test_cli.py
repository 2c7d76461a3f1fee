"""The command line and the Fit outputs, end to end with small budgets."""

import errno
import json
import resource

import matplotlib.figure
import numpy as np
import pytest

import calib
import calib._files as calib_files
from calib._cli import EXIT_FAILED, EXIT_NOT_OK, EXIT_OK, EXIT_USAGE, main
from calib._scenes.planar import SCENES


@pytest.fixture(autouse=True)
def _private_cache(cli_cache):
    """Every test here runs the command line: its cache is the test's own (conftest)."""


@pytest.mark.slow
def test_simulate_then_fit_writes_summary_posterior_and_plots(tmp_path, capsys, monkeypatch):
    csv = tmp_path / "data.csv"
    assert main(["simulate", "--points", "12", "--out", str(csv)]) == EXIT_OK
    assert csv.exists() and csv.with_suffix(".toml").exists()
    out = tmp_path / "fit"
    known = ["--known", "mu_s=0.205", "b=1.35"]
    assert main(["fit", str(csv), "--method", "map", "--out", str(out), *known]) == EXIT_OK
    summary = json.loads((out / "summary.json").read_text())
    lo, hi = summary["intervals_94"]["A"]
    assert lo < 0.83 < hi
    assert summary["method"] == "map" and set(summary["timings"]) >= {"sampling", "total"}
    for name in ("posterior.nc", "posterior_predictive.png", "pit.png", "posterior.png",
                 "trace.png"):
        assert (out / name).stat().st_size > 1000
    # One interval convention: the printed summary shows the same 94 % HDI.
    printed = capsys.readouterr().out
    assert "hdi94" in printed and "eti" not in printed

    # The disk fills while the last figure is written: no truncated file under its name,
    # no temporary left behind, one line and a non-zero exit.
    full = tmp_path / "full"
    original = matplotlib.figure.Figure.savefig

    def savefig(fig, path, *args, **kwargs):
        if "trace" in str(path):
            with open(path, "wb") as f:
                f.write(b"\x89PNG")  # a partial write, then the disk is full
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(fig, path, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    assert main(["fit", str(csv), "--method", "map", "--out", str(full), *known]) \
        == EXIT_FAILED
    assert not (full / "trace.png").exists()
    assert sorted(p.name for p in full.iterdir()) == [
        "pit.png", "posterior.nc", "posterior.png", "posterior_predictive.png", "summary.json"]
    assert "No space left" in capsys.readouterr().err
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", original)

    # A file-size limit (`ulimit -f 60`) or a disk too full for posterior.nc: HDF5 crashed
    # there (rc 139) leaving a hidden partial file. Now the room is checked first: one
    # line, exit 3, no posterior.nc and no temporary file.
    limited = (resource, "getrlimit", lambda which: (60 * 1024, resource.RLIM_INFINITY))
    full_disk = (calib_files, "_free_bytes", lambda folder: 1000)
    for name, patch, said in (("limited", limited, "file-size limit (ulimit -f)"),
                              ("full_disk", full_disk, "MB free")):
        folder = tmp_path / name
        with monkeypatch.context() as m:
            m.setattr(*patch)
            assert main(["fit", str(csv), "--method", "map", "--out", str(folder),
                         *known]) == EXIT_FAILED
        err = capsys.readouterr().err
        errors = [line for line in err.splitlines() if line.startswith("calib fit:")]
        assert len(errors) == 1 and said in errors[0] and "posterior.nc" in errors[0], err
        assert not any(folder.iterdir()), sorted(p.name for p in folder.iterdir())


@pytest.mark.slow
@pytest.mark.heavy
def test_a_fit_whose_diagnostics_fail_writes_its_outputs_and_exits_1(tmp_path):
    """A NUTS run far too short for its ESS: outputs written, exit 1 (a NUTS design of its
    own, so `make test-all` runs it)."""
    csv = tmp_path / "data.csv"
    assert main(["simulate", "--points", "12", "--out", str(csv)]) == EXIT_OK
    known = ["--known", "mu_s=0.205", "b=1.35"]
    short = tmp_path / "short"
    assert main(["fit", str(csv), "--samples", "20", "--chains", "2", "--out", str(short),
                 *known]) == EXIT_NOT_OK
    assert (short / "summary.json").exists()
    assert not json.loads((short / "summary.json").read_text())["diagnostics"]["ok"]


@pytest.mark.slow
@pytest.mark.heavy
def test_couette_cell_round_trip(tmp_path):
    """Simulate readings of the annular Couette cell (radii across the gap), fit them from
    the files: the scene comes back from its TOML and the 94 % interval holds the truth;
    the plots take the radius and the inner wall."""
    csv = tmp_path / "cell.csv"
    truth = ["--A", "0.48", "--mu-s", "0.382", "--b", "0.938"]
    assert main(["simulate", "--scene", "couette", "--points", "12", *truth,
                 "--out", str(csv)]) == EXIT_OK
    assert 'kind = "couette"' in csv.with_suffix(".toml").read_text()
    data = calib.Data.read(csv)
    cell = data.scene
    assert isinstance(cell, calib.Couette)
    assert float(cell.R_in) < data.y.min() and data.y.max() < float(cell.R_out)
    assert np.argmax(data.u) == np.argmin(data.y)  # the band hugs the moving inner wall
    out = tmp_path / "fit"
    assert main(["fit", str(csv), "--method", "map", "--samples", "100", "--chains", "2",
                 "--known", "mu_s=0.382", "b=0.938", "--out", str(out)]) == EXIT_OK
    summary = json.loads((out / "summary.json").read_text())
    lo, hi = summary["intervals_94"]["A"]
    assert lo < 0.48 < hi, (lo, hi)
    for name in ("posterior.nc", "posterior_predictive.png", "pit.png", "residuals.png",
                 "posterior_predictive_log.png"):
        assert (out / name).stat().st_size > 1000


def test_an_unknown_scene_kind_is_a_usage_error(tmp_path, capsys):
    assert main(["simulate", "--scene", "annulus", "--out", str(tmp_path / "d.csv")]) \
        == EXIT_USAGE
    err = capsys.readouterr().err
    assert "--scene 'annulus' is not a scene kind" in err and "couette" in err
    assert err.count("\n") == 1


@pytest.mark.parametrize("args, message", [
    # No hidden material values: what the fit needs must be given or inferred.
    (["--infer", "A"], "--known mu_s=VALUE b=VALUE"),
    (["--infer", "A", "mu_s"], "no value for b"),
    (["--infer", "A", "--known", "A=0.8", "mu_s=0.2", "b=1"], "both in --infer and in --known"),
    (["--known", "mu_s"], "NAME=VALUE"),
])
def test_fit_refuses_incomplete_requests_in_one_line(tmp_path, capsys, args, message):
    csv = tmp_path / "data.csv"
    csv.write_text("y,u\n0.001,1e-5\n")
    assert main(["fit", str(csv), "--out", str(tmp_path / "out"), *args]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_fit_user_errors_are_one_line_before_any_work(tmp_path, capsys):
    known = ["--known", "mu_s=0.2", "b=1"]
    assert main(["fit", str(tmp_path / "missing.csv"), *known]) == EXIT_USAGE
    assert "not found" in capsys.readouterr().err
    csv = tmp_path / "data.csv"
    csv.write_text("y,u\n0.001,1e-5\n")
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["fit", str(csv), "--out", str(blocker / "out"), *known]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "--out" in err and "not a writable folder" in err and err.count("\n") == 1
    # A data file calib.Data.read refuses (here: no scene TOML beside it).
    assert main(["fit", str(csv), "--out", str(tmp_path / "out"), *known]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "scene file" in err and "Traceback" not in err


def test_help_documents_every_command(capsys):
    for command in ("demo", "forward", "simulate", "fit"):
        with pytest.raises(SystemExit) as exit_info:
            main([command, "--help"])
        assert exit_info.value.code == 0
        printed = capsys.readouterr().out
        assert "--out" in printed
        if command in ("forward", "simulate"):
            # The scene kinds come from the registry: every registered scene is listed.
            listed = " ".join(printed.split())
            assert all(kind in listed for kind in SCENES), (command, sorted(SCENES))


@pytest.mark.slow
def test_forward_solves_a_scene_without_a_transient_model(tmp_path, capsys):
    """`calib forward --scene incline`: the steady layer with its example material (glass
    beads at 25 deg), and the start-up said to be missing, with the scene's reason."""
    assert main(["forward", "--scene", "incline", "--out", str(tmp_path)]) == EXIT_OK
    printed = capsys.readouterr().out
    assert "NGF incline scene" in printed and "transient model: none" in printed
    assert "free surface" in printed
    assert (tmp_path / "incline_profile.png").stat().st_size > 1000
