"""Particle (DEM) data from LAMMPS: planar shear with gravity into a `calib.Data`.

`read_lammps` reads the two files LAMMPS itself writes in the decks of
`examples/dem/` (`shear.in`): the velocity profile of `fix ave/chunk` over bins
in y (`chunk/atom bin/1d`), and the forces on the two wall groups and the top
wall's height from `fix ave/time`, one line per block (the same blocks as the
profile). It returns a `DemRun` whose `data` is a steady `calib.Data` of the
`calib.Shear` scene in grain units, and whose `info` says how every number was
made; `DemRun.to_csv` writes calib's CSV + TOML with a `[dem]` provenance table
(`calib.Data.read` ignores it).

Grain units (docs/model.md, "Particle data, units"): mean diameter d = 1, gravity
g = 1, a grain of diameter d has mass 1, so a 2D disk material has areal density
rho_s = 4/pi and stresses are forces per length [m g / d].

Error bars: batch means (Flyvbjerg & Petersen 1989, J. Chem. Phys. 91, 461;
Allen & Tildesley, "Computer Simulation of Liquids", 2nd ed., section 8.4).
Consecutive profile blocks are correlated, so the blocks left after the transient
are grouped into N batches of consecutive blocks and the error of the mean is the
standard deviation of the N batch means over sqrt(N). This is done for N = 10 and
N = 20 and the larger error is kept: if the batches were long compared with the
correlation time, both agree; if not, the one with longer batches (N = 10) is
usually the larger. Where a run still drifts, the first-half/second-half
difference is added (see `read_lammps`).
"""

from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np

from ._observations.data import Data, write_data_files
from ._scenes.planar import Shear

RHO_S = 4.0 / math.pi  # areal density of disks whose mass is diameter^2 (grain units)

_WALL_COLUMNS = ("v_ftx", "v_fty", "v_fbx", "v_fby", "v_ysurf")


@dataclasses.dataclass(frozen=True, eq=False)
class DemRun:
    """One processed LAMMPS run.

    Attributes:
        data: the steady velocity profile as a `calib.Data` (scene `calib.Shear` in
            grain units, `sigma` from batch means, `wall_stress` the top wall's).
        info: a dict of everything else `read_lammps` measured or decided (see there):
            wall-pocket bins, slip, steadiness, the stresses at both walls, the
            inertial number at the moving wall, and the error method.
    """

    data: Data
    info: dict

    def to_csv(self, path, *, overwrite: bool = False) -> pathlib.Path:
        """Write `data` as `calib.Data.to_csv` does (CSV + scene TOML with
        `[wall_stress]`; refusing to replace either unless `overwrite=True`, each written
        atomically), the TOML with a `[dem]` table of the scalar entries of `info`, the
        wall-pocket bins (`[dem.pocket_bins]`, one array per column), the edge bins
        (`[dem.edge_bins]`) and the in-gap bins no block filled (`[dem.empty_bins]`)."""
        lines = ["", "[dem]"]
        for key, value in self.info.items():
            if isinstance(value, bool | int | float | str):
                lines.append(f"{key} = {_toml_value(value)}")
        pockets = self.info.get("pocket_bins", [])
        lines += ["", "[dem.pocket_bins]"]
        for col in ("wall", "y", "lo", "hi", "count", "u", "sigma", "u_over_U"):
            lines.append(f"{col} = [{', '.join(_toml_value(p[col]) for p in pockets)}]")
        edges = self.info.get("edge_bins", [])
        lines += ["", "[dem.edge_bins]"]
        for col in ("wall", "y", "overlap"):
            lines.append(f"{col} = [{', '.join(_toml_value(p[col]) for p in edges)}]")
        empty = self.info.get("empty_bins", [])
        lines += ["", "[dem.empty_bins]"]
        for col in ("y", "lo", "hi"):
            lines.append(f"{col} = [{', '.join(_toml_value(p[col]) for p in empty)}]")
        return write_data_files("calib.dem.DemRun.to_csv", path, self.data.csv_text(),
                                self.data.toml_text() + "\n".join(lines) + "\n",
                                overwrite=overwrite)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, int):
        return str(v)
    return repr(float(v))  # nan and inf are valid TOML floats


def read_chunk_file(path):
    """Parse a `fix ave/chunk` output file.

    Returns (columns, steps, blocks): the column names of the header's third line
    (e.g. ["Chunk", "Coord1", "Ncount", "vx"]), the timestep of each block, and an
    array of shape (n_blocks, n_chunks, n_columns). A truncated last block (a run
    stopped while writing) is dropped.

    Raises:
        ValueError: the file is missing, has not the three `#` header lines of
            ave/chunk, or its blocks differ in their number of chunks or columns.
    """
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"calib.dem: profile file {path} not found") from None
    except (UnicodeDecodeError, IsADirectoryError):
        raise ValueError(f"calib.dem: profile file {path} is not a text file (a LAMMPS "
                         "fix ave/chunk output is)") from None
    lines = text.splitlines()
    if (len(lines) < 3 or not lines[0].startswith("# Chunk-averaged data")
            or not lines[1].startswith("# Timestep Number-of-chunks")
            or not lines[2].startswith("# Chunk ")):
        raise ValueError(f"calib.dem: {path} is not a LAMMPS fix ave/chunk file (its first "
                         "three lines should be '# Chunk-averaged data ...', '# Timestep "
                         "Number-of-chunks Total-count', '# Chunk Coord1 ...')")
    columns = lines[2][1:].split()
    steps, blocks, i = [], [], 3
    while i < len(lines):
        head = lines[i].split()
        if not head:
            i += 1
            continue
        try:
            step, nchunk = int(head[0]), int(head[1])
        except (ValueError, IndexError):
            raise ValueError(f"calib.dem: {path}, line {i + 1}: expected a block header "
                             f"'timestep n_chunks total_count', got {lines[i]!r}") from None
        rows = lines[i + 1:i + 1 + nchunk]
        if len(rows) < nchunk:
            break  # truncated last block
        try:
            block = np.array([[float(x) for x in r.split()] for r in rows])
        except ValueError as err:
            raise ValueError(f"calib.dem: {path}, block at timestep {step}: {err}") from None
        if block.shape != (nchunk, len(columns)):
            raise ValueError(f"calib.dem: {path}, block at timestep {step}: rows should have "
                             f"{len(columns)} columns ({' '.join(columns)})")
        if blocks and block.shape != blocks[0].shape:
            raise ValueError(f"calib.dem: {path}: the block at timestep {step} has {nchunk} "
                             f"chunks, the first has {blocks[0].shape[0]}; the bins must not "
                             "change during the run (use a fixed box)")
        steps.append(step)
        blocks.append(block)
        i += 1 + nchunk
    if not blocks:
        raise ValueError(f"calib.dem: {path} holds no complete block")
    return columns, np.array(steps), np.array(blocks)


def read_time_file(path):
    """Parse a `fix ave/time` output file (scalar mode: one line per block).

    Returns (columns, steps, values): the quantity names of the header's second
    line (e.g. ["v_ftx", ...]), the timesteps, and an array (n_blocks, n_columns).

    Raises:
        ValueError: the file is missing or not in that format.
    """
    path = pathlib.Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise ValueError(f"calib.dem: wall file {path} not found") from None
    except (UnicodeDecodeError, IsADirectoryError):
        raise ValueError(f"calib.dem: wall file {path} is not a text file (a LAMMPS fix "
                         "ave/time output is)") from None
    if (len(lines) < 2 or not lines[0].startswith("# Time-averaged data")
            or not lines[1].startswith("# TimeStep ")):
        raise ValueError(f"calib.dem: {path} is not a LAMMPS fix ave/time file (its first two "
                         "lines should be '# Time-averaged data ...', '# TimeStep ...')")
    columns = lines[1][1:].split()[1:]
    rows = []
    for k, line in enumerate(lines[2:], start=3):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != len(columns) + 1:
            if k == len(lines):
                break  # truncated last line
            raise ValueError(f"calib.dem: {path}, line {k}: expected {len(columns) + 1} "
                             f"numbers (TimeStep {' '.join(columns)}), got {len(parts)}")
        try:
            rows.append([float(x) for x in parts])
        except ValueError as err:
            raise ValueError(f"calib.dem: {path}, line {k}: {err}") from None
    if not rows:
        raise ValueError(f"calib.dem: {path} holds no data line")
    arr = np.array(rows)
    return columns, arr[:, 0].astype(np.int64), arr[:, 1:]


def batch_means(x, n_batches, weights=None):
    """Batch-means error of the mean of a correlated series along axis 0.

    The last `n_batches * (len(x) // n_batches)` entries are split into
    `n_batches` consecutive batches (the few oldest entries left over are dropped,
    being nearest the transient). With `weights` (same shape as x) each batch mean
    is the weighted mean of its entries (for profiles: weighted by the bin's
    grain count). Returns (batch_means, error) with error = sd(batch means,
    ddof=1) / sqrt(n_batches).
    """
    x = np.asarray(x, dtype=float)
    size = len(x) // n_batches
    if size < 1:
        raise ValueError(f"batch_means: {len(x)} entries cannot make {n_batches} batches")
    xs = x[len(x) - n_batches * size:].reshape((n_batches, size) + x.shape[1:])
    if weights is None:
        means = xs.mean(axis=1)
    else:
        w = np.asarray(weights, dtype=float)
        ws = w[len(w) - n_batches * size:].reshape(xs.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            means = (ws * xs).sum(axis=1) / ws.sum(axis=1)
    return means, means.std(axis=0, ddof=1) / math.sqrt(n_batches)


def _estimate(x, weights, batches, drift_z):
    """Mean, batch-means error (larger over `batches`), halves and drift of a series."""
    if weights is None:
        mean = x.mean(axis=0)
    else:
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = (weights * x).sum(axis=0) / weights.sum(axis=0)
    errs = {nb: batch_means(x, nb, weights)[1] for nb in batches}
    err = np.max(np.stack(list(errs.values())), axis=0)
    # halves: the first and last half of the batches of the finest batching
    nb = max(batches)
    means, _ = batch_means(x, nb, weights)
    h = nb // 2
    m1, m2 = means[:h].mean(axis=0), means[h:].mean(axis=0)
    s1 = means[:h].std(axis=0, ddof=1) / math.sqrt(h)
    s2 = means[h:].std(axis=0, ddof=1) / math.sqrt(nb - h)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = (m2 - m1) / np.hypot(s1, s2)
    drifts = np.abs(z) > drift_z
    total = np.where(drifts, np.hypot(err, (m2 - m1) / 2), err)
    return dict(mean=mean, sigma=total, sigma_bm=err, errs=errs, first=m1, second=m2,
                z=z, drifts=drifts)


def read_lammps(profile_file, wall_file, *, U=None, dt=7.0e-4, skip=50.0, L=None,
                bottom_surface=0.0, pocket_tol=0.3, batches=(10, 20), drift_z=2.0,
                drift_chi2=None, min_per_batch=2) -> DemRun:
    """Turn the outputs of the `examples/dem/shear.in` deck into a `calib.Data`.

    Geometry. The bottom surface is the line tangent to the tops of the bottom
    wall's front row of glued disks (y = `bottom_surface`, 0 in the deck); the top
    surface is the line tangent to the bottoms of the top wall's front row, which
    the deck writes as `v_ysurf` (the wall is rigid, so this is its centre of mass
    minus a constant). H is the mean top surface over the blocks kept, minus the
    bottom surface; heights y are measured from the bottom surface.

    Bins. A bin (width w, centre c) is *in the gap* when c lies in [0, H] and it
    reaches at most `pocket_tol` beyond a wall surface; those bins make `data`.
    In-gap bins that do reach beyond a surface (by up to `pocket_tol`: the bins
    are fixed in space while the top wall settles or dilates) hold the first
    grain layer and some grains sitting in the wall's pockets; they are kept and
    flagged in `info["edge_bins"]` (wall, y, overlap). Every other bin that ever
    holds grains lies mostly in the layer of a wall's disks: these *wall-pocket
    bins* are not in `data` (their centre lies outside [0, H]) and are returned
    in `info["pocket_bins"]` with their speed and error. In-gap bins that no block
    ever filled have no speed: they are left out of `data` and listed in
    `info["empty_bins"]` (y, lo, hi). `DemRun.to_csv` writes the three lists to the
    TOML (`[dem.pocket_bins]`, `[dem.edge_bins]`, `[dem.empty_bins]`). Nothing is
    dropped without a record.

    Errors. Blocks before `skip` diameters of wall travel (U dt timestep) are
    discarded. The bin speeds of the blocks kept are averaged weighted by each
    block's grain count in the bin; their error is the batch-means error (see the
    module docstring), the larger of those with `batches` = (10, 20) batches. The
    two halves of the run (the first and last 10 of the 20 batches) are compared:
    z = (u_2nd - u_1st) / sqrt(s_1st^2 + s_2nd^2). Where |z| > `drift_z` the run
    still drifts there and half the difference is added in quadrature:
    sigma = sqrt(sigma_bm^2 + ((u_2nd - u_1st)/2)^2); where the mean of z^2 over
    the n in-gap bins exceeds `drift_chi2` (the whole profile drifts, each bin a
    little), this is done in every bin (`info["drifting"]`). Stationary noise
    gives a mean z^2 near 1.3 (each half's error has 9 degrees of freedom: a t
    variance of 9/7), spread about 1.3 sqrt(2/n) for independent bins, so the
    default threshold is 1.3 (1 + 3 sqrt(2/n)), 2.5 for 21 bins. The wall stresses get the
    per-value treatment, block by block.

    Stresses (forces per length L of the periodic cell): the grains push the top
    wall with sigma_top = F_y,top / L (= Pw, which the deck sets with
    `fix aveforce`) and shear it with tau_top = -F_x,top / L (`data.wall_stress`,
    positive when the wall moves to +x); the bottom wall with sigma_bottom =
    -F_y,bottom / L and tau_bottom = F_x,bottom / L. The solid fraction is
    phi = (sigma_bottom - sigma_top) / (rho_s g H): the grains' weight over the
    gap (grains in the pockets count in the weight, so phi is slightly high).

    Args:
        profile_file: the `fix ave/chunk` output (columns Coord1, Ncount, vx; and
            density/number, from which L = Ncount / density/number / w).
        wall_file: the `fix ave/time` output with columns v_ftx, v_fty (force on
            the top wall), v_fbx, v_fby (on the bottom wall), v_ysurf (top
            surface), optionally v_vtop (top wall speed); blocks at the same
            timesteps as the profile (only common timesteps are used).
        U: the wall speed; default the mean of v_vtop (an error if it is absent).
        dt: the timestep of the run (the deck's 7e-4), for the wall travel.
        skip: wall travel [d] discarded as the initial transient.
        L: the cell's length in x; default from the profile's density/number.
        bottom_surface: height of the bottom wall's surface in the run's frame.
        pocket_tol: how far [d] an in-gap bin may reach beyond a surface (0.3: a
            bin's centre then lies at least 0.2 d inside the gap).
        batches: the numbers of batches whose larger error is kept.
        drift_z: the halves' disagreement (in their errors) above which the
            half-difference is added to a bin's error.
        drift_chi2: the mean z^2 over the gap above which it is added to all
            (None: 1.3 (1 + 3 sqrt(2/n)) for n bins).
        min_per_batch: fewest blocks per batch for the largest batch count.

    Returns:
        `DemRun(data, info)`. `info` holds: `L`, `H`, `Pw` (measured, with `Pw_sigma`),
        `sigma_bottom`, `phi`, `U`, `tau_top`, `tau_bottom` (with `_sigma`),
        `mu_top` = tau_top / Pw, `mu_bottom` = tau_bottom / sigma_bottom,
        `tau_diff` = tau_top - tau_bottom with `tau_diff_sigma` (batch means of the
        block-by-block difference) and `tau_diff_z` their ratio, `slip` (speed of the
        topmost in-gap bin over U: the first layer under the moving wall) with
        `slip_y` (its centre's height) and `slip_sigma`, `shear_rate_wall` and
        `I_wall` = shear_rate d / sqrt(Pw / rho_s) (from the two topmost in-gap
        bins), steadiness (`height_drift` = fitted change of the top surface over
        the kept window [d], `height_halves_z`, `profile_halves_max_z`,
        `profile_halves_chi2` (sum of z^2 over in-gap bins) with `profile_bins`,
        `drift_bins` = in-gap bins given the half-difference, `drifting` = whether
        the whole profile was), the windows (`blocks`,
        `blocks_skipped`, `travel_skipped`, `travel_kept`), the errors
        (`sigma_bm10`, `sigma_bm20`, ... as arrays, `error_method`), and
        `pocket_bins` (a list of dicts: wall, y, lo, hi, count, u, sigma, u_over_U),
        `edge_bins` (a list of dicts: wall, y, overlap [d] beyond the surface).

    Raises:
        ValueError: a file is missing or not in the format above, the two files
            share no timesteps, U or L cannot be found, or fewer than
            `min_per_batch * max(batches)` blocks remain after `skip`; the message
            names the file and says what was wrong.
    """
    profile_file, wall_file = pathlib.Path(profile_file), pathlib.Path(wall_file)
    batches = tuple(int(b) for b in batches)
    if len(batches) < 1 or min(batches) < 4 or any(b % 2 for b in batches):
        raise ValueError("calib.dem.read_lammps: `batches` must be even numbers >= 4, got "
                         f"{batches}")
    cols, psteps, blocks = read_chunk_file(profile_file)
    for need in ("Coord1", "Ncount", "vx"):
        if need not in cols:
            raise ValueError(f"calib.dem: {profile_file} lacks the column {need} (has "
                             f"{' '.join(cols)}); the deck's ave/chunk must output vx")
    wcols, wsteps, wvals = read_time_file(wall_file)
    missing = [c for c in _WALL_COLUMNS if c not in wcols]
    if missing:
        raise ValueError(f"calib.dem: {wall_file} lacks the column(s) {missing} (has "
                         f"{' '.join(wcols)})")
    common, ip, iw = np.intersect1d(psteps, wsteps, return_indices=True)
    if common.size == 0:
        raise ValueError(f"calib.dem: {profile_file} and {wall_file} share no timestep; "
                         "write both with the same Nevery Nrepeat Nfreq")
    blocks, wvals = blocks[ip], wvals[iw]
    wall = {c: wvals[:, wcols.index(c)] for c in wcols}

    if U is None:
        if "v_vtop" not in wall:
            raise ValueError(f"calib.dem: {wall_file} has no v_vtop column: give the wall "
                             "speed as read_lammps(..., U=...)")
        U = float(np.mean(wall["v_vtop"]))
    if not (math.isfinite(U) and U > 0):
        raise ValueError(f"calib.dem.read_lammps: `U` must be positive, got {U}")

    coord = blocks[0, :, cols.index("Coord1")]
    if np.any(np.abs(blocks[:, :, cols.index("Coord1")] - coord) > 1e-9):
        raise ValueError(f"calib.dem: {profile_file}: the bin centres move between blocks")
    w = float(np.median(np.diff(coord))) if coord.size > 1 else 1.0
    count = blocks[:, :, cols.index("Ncount")]
    vx = blocks[:, :, cols.index("vx")]
    if L is None:
        if "density/number" not in cols:
            raise ValueError(f"calib.dem: {profile_file} has no density/number column: "
                             "give the cell length as read_lammps(..., L=...)")
        dens = blocks[:, :, cols.index("density/number")]
        ok = dens > 0
        if not ok.any():
            raise ValueError(f"calib.dem: {profile_file} holds no grains")
        L = float(np.median(count[ok] / dens[ok])) / w

    travel = U * dt * common
    keep = travel > skip
    n_keep = int(keep.sum())
    # the blocks that enter the batches: a multiple of every batch count (the oldest
    # few left over, nearest the transient, are dropped too)
    used = n_keep - n_keep % math.lcm(*batches)
    need = min_per_batch * max(batches)
    if used < need:
        raise ValueError(
            f"calib.dem: {profile_file}: {n_keep} blocks remain after skipping {skip:g} d of "
            f"wall travel (of {common.size}, {travel[-1]:.3g} d in all); batch means with "
            f"{max(batches)} batches need at least {need}: run longer, lower `skip`, or "
            "write blocks more often (Nfreq)")
    kept = np.flatnonzero(keep)[-used:]
    count, vx = count[kept], vx[kept]
    wall = {c: v[kept] for c, v in wall.items()}
    block_travel = U * dt * (common[1] - common[0]) if common.size > 1 else 0.0

    ysurf = wall["v_ysurf"]
    H = float(ysurf.mean()) - bottom_surface
    prof = _estimate(vx, count, batches, drift_z)
    lo, hi = coord - w / 2 - bottom_surface, coord + w / 2 - bottom_surface
    yc = coord - bottom_surface
    in_gap = (yc >= 0) & (yc <= H) & (lo >= -pocket_tol) & (hi <= H + pocket_tol)
    occupied = count.sum(axis=0) > 0
    if not np.any(in_gap & occupied):
        raise ValueError(f"calib.dem: {profile_file}: no occupied bin lies between the wall "
                         f"surfaces (0 and H = {H:g}); check `bottom_surface`")
    sel = in_gap & occupied
    pocket = occupied & ~in_gap
    # a run that drifts as a whole (the halves' mean z^2 over the gap above
    # `drift_chi2`) gets the half-difference in every bin, not only where |z| is large
    chi2_n = float(np.mean(prof["z"][sel] ** 2))
    n_sel = int(sel.sum())
    if drift_chi2 is None:
        drift_chi2 = 1.3 * (1 + 3 * math.sqrt(2 / n_sel))
    drifting = chi2_n > drift_chi2
    if drifting:
        prof["drifts"] = np.ones_like(prof["drifts"])
        prof["sigma"] = np.hypot(prof["sigma_bm"], (prof["second"] - prof["first"]) / 2)
    pocket_bins = [dict(wall="bottom" if yc[j] < H / 2 else "top", y=float(yc[j]),
                        lo=float(lo[j]), hi=float(hi[j]), count=float(count[:, j].mean()),
                        u=float(prof["mean"][j]), sigma=float(prof["sigma"][j]),
                        u_over_U=float(prof["mean"][j] / U))
                   for j in np.flatnonzero(pocket)]
    over = np.maximum(-lo, hi - H)
    edge_bins = [dict(wall="bottom" if yc[j] < H / 2 else "top", y=float(yc[j]),
                      overlap=float(over[j]))
                 for j in np.flatnonzero(sel & (over > 1e-9))]
    # Bins in the gap that no block ever filled (a bin narrower than the grains' layering,
    # or a hole in the packing): no speed to read, left out of `data`, and recorded.
    empty_bins = [dict(y=float(yc[j]), lo=float(lo[j]), hi=float(hi[j]))
                  for j in np.flatnonzero(in_gap & ~occupied)]
    if np.any(~np.isfinite(prof["sigma"][sel]) | (prof["sigma"][sel] <= 0)):
        bad = yc[sel][~(prof["sigma"][sel] > 0)]
        raise ValueError(f"calib.dem: {profile_file}: no error for the bins at y = "
                         f"{bad.tolist()} (empty in some batch, or constant speed)")

    # stresses: forces per length, block by block
    series = {"Pw": wall["v_fty"] / L, "sigma_bottom": -wall["v_fby"] / L,
              "tau_top": -wall["v_ftx"] / L, "tau_bottom": wall["v_fbx"] / L}
    est = {k: _estimate(v, None, batches, drift_z) for k, v in series.items()}
    val = {k: float(e["mean"]) for k, e in est.items()}
    sig = {k: float(e["sigma"]) for k, e in est.items()}
    # the two walls' shear stresses are strongly correlated (their sum is the rate of
    # change of the grains' momentum): the error of their difference comes from the
    # block-by-block difference, not from the two errors combined
    diff = _estimate(series["tau_top"] - series["tau_bottom"], None, batches, drift_z)
    phi = (val["sigma_bottom"] - val["Pw"]) / (RHO_S * 1.0 * H)
    if not 0 < phi < 1:
        raise ValueError(f"calib.dem: {wall_file}: the wall stresses give phi = {phi:.3g} "
                         "(bottom minus top normal stress over rho_s g H), outside (0, 1)")

    scene = Shear(d=1.0, rho_s=RHO_S, phi=phi, grav=1.0, H=H, Pw=val["Pw"], U=U)
    u, sigma = prof["mean"][sel], prof["sigma"][sel]
    data = Data(scene, yc[sel], u, sigma=sigma, wall_stress=val["tau_top"],
                wall_stress_sigma=sig["tau_top"])

    # first layer under the moving wall, and the shear rate there
    top = np.flatnonzero(sel)[-1]
    nxt = np.flatnonzero(sel)[-2]
    rate = (prof["mean"][top] - prof["mean"][nxt]) / (yc[top] - yc[nxt])
    # steadiness of the top wall: a straight line through the surface height
    t_rel = travel[kept]
    slope = np.polyfit(t_rel, ysurf, 1)[0]
    yest = _estimate(ysurf, None, batches, drift_z)
    z_prof = prof["z"][sel]
    info = dict(
        profile_file=str(profile_file), wall_file=str(wall_file),
        L=L, H=H, bin_width=w, U=U, dt=dt,
        Pw=val["Pw"], Pw_sigma=sig["Pw"],
        sigma_bottom=val["sigma_bottom"], sigma_bottom_sigma=sig["sigma_bottom"],
        phi=phi, rho_s=RHO_S,
        tau_top=val["tau_top"], tau_top_sigma=sig["tau_top"],
        tau_bottom=val["tau_bottom"], tau_bottom_sigma=sig["tau_bottom"],
        mu_top=val["tau_top"] / val["Pw"], mu_bottom=val["tau_bottom"] / val["sigma_bottom"],
        tau_diff=float(diff["mean"]), tau_diff_sigma=float(diff["sigma"]),
        tau_diff_z=float(diff["mean"] / diff["sigma"]),
        tau_top_halves_z=float(est["tau_top"]["z"]),
        slip=float(prof["mean"][top] / U), slip_sigma=float(prof["sigma"][top] / U),
        slip_y=float(yc[top]), slip_depth=float(H - yc[top]),
        shear_rate_wall=float(rate),
        I_wall=float(rate * 1.0 / math.sqrt(val["Pw"] / RHO_S)),
        blocks=int(used), blocks_total=int(common.size),
        blocks_skipped=int(common.size - n_keep),
        travel_skipped=float(travel[kept[0]] - block_travel),
        travel_kept=float(t_rel[-1] - t_rel[0] + block_travel),
        height_drift=float(slope * (t_rel[-1] - t_rel[0])),
        height_halves_z=float(yest["z"]), height_sigma=float(yest["sigma_bm"]),
        profile_bins=int(sel.sum()),
        profile_halves_max_z=float(np.max(np.abs(z_prof))),
        profile_halves_chi2=float(np.sum(z_prof**2)),
        drift_bins=int(np.sum(prof["drifts"][sel])),
        drift_z=float(drift_z), drifting=bool(drifting), drift_chi2=float(drift_chi2),
        error_method=(f"batch means over {used} blocks after {skip:g} d of wall travel: "
                      f"larger error of {', '.join(map(str, batches))} batches; where the "
                      f"halves differ by more than {drift_z:g} of their errors (in every bin "
                      f"when their mean z^2 exceeds {drift_chi2:g}), half their difference "
                      "added in quadrature"),
        pocket_bins=pocket_bins, edge_bins=edge_bins, empty_bins=empty_bins,
        profile_halves_z=z_prof,
    )
    for nb, e in prof["errs"].items():
        info[f"sigma_bm{nb}"] = e[sel]
    return DemRun(data=data, info=info)
