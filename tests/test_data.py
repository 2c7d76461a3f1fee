"""calib.Data: validation that names what is wrong, and the CSV + TOML round trip."""

import math

import numpy as np
import pytest

import calib


def _data(**kw):
    scene = calib.Shear()
    y = np.linspace(0.1, 0.9, 5) * scene.H
    args = dict(scene=scene, y=y, u=np.linspace(0, 1, 5) * scene.U, sigma=1e-6)
    args.update(kw)
    return calib.Data(**args)


@pytest.mark.parametrize("kw, match", [
    (dict(y=np.array([])), "no points"),
    (dict(u=np.array([0.0, math.nan, 0, 0, 0])), "`u` contains NaN"),
    (dict(y=np.array([0.0, 1.0, 2.0, 3.0, 4.0])), r"`y` must lie in \[0, H\]"),
    (dict(u=np.zeros(4)), "`u` has 4 values but `y` has 5"),
    (dict(sigma=-1.0), "`sigma` must be positive"),
    (dict(sigma=np.array([1e-6, 1e-6])), "`sigma` has 2 values"),
    (dict(t=np.array([-1.0, 0, 0, 0, 0])), "`t` must be non-negative"),
    (dict(t=np.array([0.1, math.inf, 0.1, 0.1, 0.1])), "`t` contains NaN or infinite"),
    (dict(wall_stress=10.0), "together"),
    (dict(wall_stress=10.0, wall_stress_sigma=0.0), "`wall_stress_sigma` must be positive"),
    (dict(scene="shear"), "`scene` must be"),
])
def test_bad_data_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        _data(**kw)


def test_csv_and_toml_round_trip(tmp_path):
    scene = calib.Shear(U=2e-4, H=0.02)
    data = calib.Data(scene, np.array([0.001, 0.01, 0.015]), np.array([1e-6, 2e-5, 1e-4]),
                      t=np.array([0.01, 0.02, 0.03]), sigma=np.array([1e-6, 2e-6, 3e-6]),
                      wall_stress=12.5, wall_stress_sigma=0.1)
    path = data.to_csv(tmp_path / "exp.csv")
    assert (tmp_path / "exp.toml").exists()
    back = calib.Data.read(path)
    for name in ("y", "u", "t", "sigma"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.scene == scene
    assert (back.wall_stress, back.wall_stress_sigma) == (12.5, 0.1)


def test_reading_bad_files(tmp_path):
    (tmp_path / "a.csv").write_text("y,v\n0.001,1e-6\n")
    with pytest.raises(ValueError, match=r"lacks the column\(s\) \['u'\]"):
        calib.Data.read(tmp_path / "a.csv", scene=calib.Shear())
    (tmp_path / "b.csv").write_text("y,u\n0.001,abc\n")
    with pytest.raises(ValueError, match="column `u`"):
        calib.Data.read(tmp_path / "b.csv", scene=calib.Shear())
    (tmp_path / "c.csv").write_text("y,u\n0.001,1e-6\n")
    (tmp_path / "c.toml").write_text('[scene]\nkind = "silo"\n')
    # Every registered kind, in the registry's (alphabetical) order.
    from calib._scenes.planar import SCENES

    kinds = " or ".join(f'"{k}"' for k in SCENES)
    assert {"channel", "chute", "couette", "incline", "shear"} <= set(SCENES)
    with pytest.raises(ValueError, match=f"kind = {kinds}, got .silo"):
        calib.Data.read(tmp_path / "c.csv")
    (tmp_path / "c.toml").write_text('[scene]\nkind = "shear"\nG = 5.0\n')
    with pytest.raises(ValueError, match=r"unknown shear fields \['G'\]"):
        calib.Data.read(tmp_path / "c.csv")


@pytest.mark.parametrize("body, match", [
    ("y,u\n0.001,1e-6\n0.002,2e-6,5\n", r"line 3: 3 field\(s\), but the header has 2"),
    ("y,u,sigma\n0.001,1e-6,1e-7\n0.002,2e-6\n", r"line 3: 2 field\(s\), but the header has 3"),
    ("y,u\n0.001,\n", r"line 2, column `u`: '' is not a number"),
    ("y,u\n", "has no data rows"),
    ("", "is empty"),
    ("y,u,u\n0.001,1e-6,1e-6\n", "names a column twice"),
])
def test_malformed_rows_name_the_file_line_and_columns(tmp_path, body, match):
    path = tmp_path / "rows.csv"
    path.write_text(body)
    with pytest.raises(ValueError, match=match) as info:
        calib.Data.read(path, scene=calib.Shear())
    assert "rows.csv" in str(info.value)


def test_blank_lines_are_skipped_and_every_reading_is_kept(tmp_path):
    path = tmp_path / "blank.csv"
    path.write_text("y,u\n0.001,1e-6\n\n0.002,2e-6\n\n")
    data = calib.Data.read(path, scene=calib.Shear())
    np.testing.assert_array_equal(data.y, [0.001, 0.002])


def test_missing_data_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="data file .*nothing.csv not found"):
        calib.Data.read(tmp_path / "nothing.csv", scene=calib.Shear())


@pytest.mark.parametrize("kw, match", [
    (dict(y="abc"), "`y` must be numbers"),
    (dict(u=np.array([1, 2, 3, 4, 5]) * (1 + 1j) * 1e-6), "`u` must be real"),
    (dict(sigma="small"), "`sigma` must be numbers"),
])
def test_wrong_kinds_of_values_name_the_argument(kw, match):
    with pytest.raises(ValueError, match=match):
        _data(**kw)
