"""calib.dem: the LAMMPS reader, checked against a plain parse of a committed LAMMPS
output (tests/data/lammps/, a short run of examples/dem/shear.in) and on files built
to trip each check; and the shipped processed profiles (examples/dem/profiles/)."""

import math
import pathlib
import tomllib

import numpy as np
import pytest

import calib
from calib import dem

ROOT = pathlib.Path(__file__).resolve().parent.parent
LAMMPS = ROOT / "tests" / "data" / "lammps"
PROFILES = sorted((ROOT / "examples" / "dem" / "profiles").glob("*.csv"))


def _plain_parse(profile, wall):
    """The committed files read with nothing but str.split (independent of calib.dem)."""
    blocks, steps = [], []
    for line in profile.read_text().splitlines():
        if line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) == 3:
            steps.append(int(parts[0]))
            blocks.append([])
        else:
            blocks[-1].append([float(x) for x in parts])
    prof = np.array(blocks)  # (block, bin, [chunk, coord, count, dens, vx, vy, rho])
    w = np.loadtxt(wall)  # TimeStep ftx fty fbx fby ysurf ke vtop
    return np.array(steps), prof, w


def _batch_sd(x, wts, nb):
    size = len(x) // nb
    xs, ws = x[-nb * size:].reshape(nb, size, -1), wts[-nb * size:].reshape(nb, size, -1)
    m = (xs * ws).sum(1) / ws.sum(1)
    return m, m.std(0, ddof=1) / math.sqrt(nb)


def test_reader_matches_plain_parse():
    steps, prof, w = _plain_parse(LAMMPS / "profile.txt", LAMMPS / "wall.txt")
    run = dem.read_lammps(LAMMPS / "profile.txt", LAMMPS / "wall.txt", skip=0.0)
    info, data = run.info, run.data
    n = len(steps) - len(steps) % 20
    prof, w = prof[-n:], w[-n:]
    L = 40.0
    assert info["L"] == pytest.approx(L)
    assert info["U"] == pytest.approx(w[:, 7].mean())
    H = w[:, 5].mean()
    assert data.scene.H == pytest.approx(H, rel=1e-12)
    assert data.scene.Pw == pytest.approx(w[:, 2].mean() / L, rel=1e-12)
    assert data.wall_stress == pytest.approx(-w[:, 1].mean() / L, rel=1e-12)
    assert info["tau_bottom"] == pytest.approx(w[:, 3].mean() / L, rel=1e-12)
    phi = (-w[:, 4].mean() / L - w[:, 2].mean() / L) / (4 / math.pi * H)
    assert data.scene.phi == pytest.approx(phi, rel=1e-12)
    assert (data.scene.d, data.scene.grav, data.scene.rho_s) == (1.0, 1.0, 4 / math.pi)

    # bins strictly between the surfaces are the data; every other occupied bin is a pocket
    y, cnt, vx = prof[0, :, 1], prof[:, :, 2], prof[:, :, 4]
    gap = (y - 0.5 >= -0.3) & (y + 0.5 <= H + 0.3) & (y >= 0) & (y <= H)
    occ = cnt.sum(0) > 0
    np.testing.assert_allclose(data.y, y[gap & occ])
    pockets = info["pocket_bins"]
    assert sorted(p["y"] for p in pockets) == pytest.approx(sorted(y[occ & ~gap]))
    assert {p["wall"] for p in pockets} == {"bottom", "top"}

    # speeds: count-weighted means; errors: batch means, larger of 10 and 20 batches,
    # half the halves' difference added where they differ by more than 2 of their errors
    # (everywhere if the mean z^2 over the gap exceeds 1.3 (1 + 3 sqrt(2/n)))
    k = gap & occ
    cnt, vx = cnt[:, k], vx[:, k]
    u = (cnt * vx).sum(0) / cnt.sum(0)
    np.testing.assert_allclose(data.u, u, rtol=1e-12)
    m20, s20 = _batch_sd(vx, cnt, 20)
    _, s10 = _batch_sd(vx, cnt, 10)
    bm = np.maximum(s10, s20)
    h1, h2 = m20[:10].mean(0), m20[10:].mean(0)
    z = (h2 - h1) / np.hypot(m20[:10].std(0, ddof=1), m20[10:].std(0, ddof=1)) * math.sqrt(10)
    everywhere = np.mean(z**2) > 1.3 * (1 + 3 * math.sqrt(2 / z.size))
    assert info["drifting"] == everywhere
    want = np.where((np.abs(z) > 2) | everywhere, np.hypot(bm, (h2 - h1) / 2), bm)
    np.testing.assert_allclose(data.sigma, want, rtol=1e-10)
    np.testing.assert_allclose(info["sigma_bm10"], s10, rtol=1e-10)
    assert info["slip"] == pytest.approx(data.u[-1] / info["U"])
    assert 0 < info["slip"] < 1.05


def _write(tmp, steps, y, count, vx, ysurf=10.3, fy=400.0, fby=-700.0, ftx=-100.0, vtop=0.5):
    """A minimal ave/chunk + ave/time pair in the deck's format."""
    lines = ["# Chunk-averaged data for fix prof and group flow",
             "# Timestep Number-of-chunks Total-count",
             "# Chunk Coord1 Ncount density/number vx"]
    for b, s in enumerate(steps):
        lines.append(f"{s} {len(y)} {count[b].sum():g}")
        lines += [f"  {j + 1} {y[j]:g} {count[b, j]:g} {count[b, j] / 40:g} {float(vx[b, j])!r}"
                  for j in range(len(y))]
    (tmp / "profile.txt").write_text("\n".join(lines) + "\n")
    wl = ["# Time-averaged data for fix wall",
          "# TimeStep v_ftx v_fty v_fbx v_fby v_ysurf v_kef v_vtop"]
    rng = np.random.default_rng(1)
    wl += [f"{s} {ftx + rng.normal():g} {fy + rng.normal():g} {-ftx + rng.normal():g} "
           f"{fby + rng.normal():g} {ysurf:g} 1.0 {vtop:g}" for s in steps]
    (tmp / "wall.txt").write_text("\n".join(wl) + "\n")
    return tmp / "profile.txt", tmp / "wall.txt"


def _synthetic(tmp, drift=0.0, nblocks=80, ysurf=10.3):
    rng = np.random.default_rng(0)
    y = np.arange(-0.5, 12.0, 1.0)  # bins -1..12; surfaces at 0 and 10.3
    count = np.full((nblocks, y.size), 40.0)
    count[:, -1] = 0.0  # above the top wall: never occupied
    base = 0.5 * np.exp((y - 10.3) / 2)
    trend = 1 + drift * np.linspace(-1, 1, nblocks)[:, None]
    vx = base * trend * (1 + 0.01 * rng.normal(size=(nblocks, y.size)))
    steps = 1000 * np.arange(1, nblocks + 1)
    return _write(tmp, steps, y, count, vx, ysurf=ysurf)


def test_drift_adds_half_difference(tmp_path):
    steady = dem.read_lammps(*_synthetic(tmp_path), skip=0.0)
    # stationary noise: only the few bins whose halves differ by chance (|z| > 2) get more
    bm = np.maximum(steady.info["sigma_bm10"], steady.info["sigma_bm20"])
    chance = np.abs(steady.info["profile_halves_z"]) > 2
    assert steady.info["drift_bins"] == chance.sum() <= 2
    np.testing.assert_allclose(steady.data.sigma[~chance], bm[~chance])
    assert np.all(steady.data.sigma[chance] > bm[chance])
    drifting = dem.read_lammps(*_synthetic(tmp_path, drift=0.2), skip=0.0)
    assert drifting.info["drift_bins"] == drifting.info["profile_bins"]
    assert drifting.info["profile_halves_max_z"] > 2
    assert np.all(drifting.data.sigma > 3 * steady.data.sigma)
    # a small drift of the whole profile, below the per-bin threshold in most bins: the
    # mean z^2 over the gap flags the run and every bin gets the half-difference
    slight = dem.read_lammps(*_synthetic(tmp_path, drift=0.005), skip=0.0)
    z = slight.info["profile_halves_z"]
    assert slight.info["drifting"] and np.mean(z**2) > 1.3 * (1 + 3 * math.sqrt(0.2))
    assert (np.abs(z) > 2).sum() < slight.info["profile_bins"] == slight.info["drift_bins"]
    assert np.all(slight.data.sigma > np.maximum(slight.info["sigma_bm10"],
                                                 slight.info["sigma_bm20"]))
    assert not steady.info["drifting"]
    # the pocket bins (-0.5 at the bottom, 10.5 across the top surface) are reported
    assert [p["y"] for p in steady.info["pocket_bins"]] == [-0.5, 10.5]
    assert list(steady.data.y) == [0.5 + k for k in range(10)]
    assert steady.info["edge_bins"] == []
    # a top surface at 10.75: the bin [10, 11] reaches 0.25 beyond it, is kept, and flagged
    edge = dem.read_lammps(*_synthetic(tmp_path, ysurf=10.75), skip=0.0)
    assert edge.data.y[-1] == 10.5
    assert edge.info["edge_bins"] == [dict(wall="top", y=10.5, overlap=pytest.approx(0.25))]
    assert [p["y"] for p in edge.info["pocket_bins"]] == [-0.5]
    assert steady.info["empty_bins"] == []


def test_an_empty_mid_gap_bin_is_recorded(tmp_path):
    """A bin in the gap empty in every block was dropped from the profile with no record
    in `info`: now it is listed (`empty_bins`) and written to the TOML."""
    prof, wall = _synthetic(tmp_path)
    lines = prof.read_text().splitlines()
    # Chunk 7 (Coord1 = 5.5, mid-gap between the surfaces at 0 and 10.3): empty throughout.
    emptied = []
    for line in lines:
        parts = line.split()
        if len(parts) == 5 and not line.startswith("#") and parts[0] == "7":
            parts[2], parts[3], parts[4] = "0", "0", "0.0"
            line = "  " + " ".join(parts)
        emptied.append(line)
    prof.write_text("\n".join(emptied) + "\n")
    run = dem.read_lammps(prof, wall, skip=0.0)
    assert run.info["empty_bins"] == [dict(y=5.5, lo=5.0, hi=6.0)]
    assert 5.5 not in list(run.data.y) and len(run.data) == 9
    toml = run.to_csv(tmp_path / "run.csv").with_suffix(".toml").read_text()
    assert "[dem.empty_bins]\ny = [5.5]\nlo = [5.0]\nhi = [6.0]" in toml


def test_bad_files_raise(tmp_path):
    prof, wall = _synthetic(tmp_path)
    with pytest.raises(ValueError, match="nothere.txt not found"):
        dem.read_lammps(tmp_path / "nothere.txt", wall)
    with pytest.raises(ValueError, match=r"wall\.txt is not a LAMMPS fix ave/chunk"):
        dem.read_lammps(wall, wall)
    with pytest.raises(ValueError, match=r"profile\.txt is not a LAMMPS fix ave/time"):
        dem.read_lammps(prof, prof)
    with pytest.raises(ValueError, match="blocks remain after skipping"):
        dem.read_lammps(prof, wall, skip=30.0)  # 0.5 * 7e-4 * 80000 = 28 d in all
    short = tmp_path / "short"
    short.mkdir()
    with pytest.raises(ValueError, match="short/profile.txt: 30 blocks remain"):
        dem.read_lammps(*_synthetic(short, nblocks=30), skip=0.0)
    lines = wall.read_text().splitlines()
    wall.write_text("\n".join(lines[:5] + ["3000 1 2 3"] + lines[6:]) + "\n")
    with pytest.raises(ValueError, match=r"wall\.txt, line 6: expected 8 numbers"):
        dem.read_lammps(prof, wall, skip=0.0)
    lines[1] = "# TimeStep v_ftx v_fty v_fbx v_fby v_kef v_vtop"
    wall.write_text("\n".join(line.rsplit(" ", 1)[0] if k > 1 else line
                              for k, line in enumerate(lines)) + "\n")
    with pytest.raises(ValueError, match=r"lacks the column\(s\) \['v_ysurf'\]"):
        dem.read_lammps(prof, wall, skip=0.0)


def test_truncated_last_block_is_dropped(tmp_path):
    prof, wall = _synthetic(tmp_path)
    full = dem.read_lammps(prof, wall, skip=0.0)
    text = prof.read_text()
    prof.write_text(text[: text.rindex("\n  5 ")] + "\n")  # cut inside the last block
    cut = dem.read_lammps(prof, wall, skip=0.0)
    assert cut.info["blocks_total"] == full.info["blocks_total"] - 1


def test_to_csv_round_trip(tmp_path):
    run = dem.read_lammps(LAMMPS / "profile.txt", LAMMPS / "wall.txt", skip=0.0)
    path = run.to_csv(tmp_path / "run.csv")
    back = calib.Data.read(path)
    np.testing.assert_allclose(back.y, run.data.y)
    np.testing.assert_allclose(back.u, run.data.u)
    np.testing.assert_allclose(back.sigma, run.data.sigma)
    assert back.scene.H == run.data.scene.H and back.scene.phi == run.data.scene.phi
    assert back.wall_stress == run.data.wall_stress
    doc = tomllib.loads(path.with_suffix(".toml").read_text())
    assert doc["dem"]["slip"] == run.info["slip"]
    assert doc["dem"]["I_wall"] == run.info["I_wall"]
    assert doc["dem"]["pocket_bins"]["y"] == [p["y"] for p in run.info["pocket_bins"]]


@pytest.mark.parametrize("path", PROFILES, ids=[p.stem for p in PROFILES])
def test_shipped_profiles_read(path):
    data = calib.Data.read(path)
    assert isinstance(data.scene, calib.Shear)
    assert data.scene.d == 1.0 and data.scene.rho_s == pytest.approx(4 / math.pi)
    assert 15 < data.scene.H < 25 and 0.75 < data.scene.phi < 0.9
    assert data.wall_stress > 0 and data.wall_stress_sigma > 0
    assert data.u.argmax() == len(data) - 1  # the first layer under the moving wall
    assert 0.3 < data.u[-1] / data.scene.U <= 1.0
    meta = tomllib.loads(path.with_suffix(".toml").read_text())["dem"]
    assert 0.3 < meta["slip"] <= 1.0
    assert abs(meta["tau_diff_z"]) < 4
    assert data.wall_stress == pytest.approx(meta["tau_top"])


def test_profiles_shipped():
    names = {p.stem for p in PROFILES}
    assert {"p30_slow", "p30_fast", "p10_slow", "p10_fast"} <= names


@pytest.mark.heavy
def test_a_pinn_stage_that_collapses_on_particle_data_is_replaced_by_the_mode_search():
    """p10_slow with (A, mu_s, b) inferred: the inverse PINN runs to the local-rheology
    corner (A 0.0014, b 75.5; measured). As a method it raises PinnCollapseError naming
    it; as NUTS's first stage the chains start from the mode search instead (A 0.49,
    mu_s 0.28), and the fit says why."""
    data = calib.Data.read(ROOT / "examples" / "dem" / "profiles" / "p10_slow.csv")
    infer = ("A", "mu_s", "b")
    with pytest.raises(calib.PinnCollapseError, match="local-rheology corner"):
        calib.fit(data, infer=infer, method="pinn", progress=False)
    fit = calib.fit(data, infer=infer, progress=False,
                    method=calib.NUTS(num_warmup=100, num_samples=100, num_chains=2,
                                      start=calib.PINN()))
    assert [n["kind"] for n in fit.notes].count("pinn collapse") == 1
    assert fit.point_estimates["pinn"]["A"] < 0.01
    assert 0.3 < fit.point_estimates["map"]["A"] < 0.7  # the mode search's
    assert 0.25 < fit.point_estimates["map"]["mu_s"] < 0.31
    check = next(c for c in fit.diagnostics["checks"] if c["kind"] == "pinn collapse")
    assert check["severity"] == "caution"
