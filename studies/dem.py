"""Calibrating NGF on particle (DEM) data: is it one material across loads and speeds?

The profiles are LAMMPS runs of 2D planar shear with gravity between rough walls
(`examples/dem/`, read by `calib.dem.read_lammps` into calib's CSV + TOML in
`examples/dem/profiles/`): velocity with batch-means errors and the measured wall shear
stress, at two wall pressures and two wall speeds. NGF is an approximation of such a
flow, so this study asks what real-data calibration must ask (the real-data issue):

1. Each run alone, (A, mu_s, b) from velocity + wall stress, under one model choice at
   a time: the noise model (the batch-means sigma as given, scaled by an inferred factor,
   with an inferred floor, or Student-t), the wall slip (none, the first layer's measured
   speed, inferred) and the fluidity wall conditions (zero flux, g = 0, g = g_loc(wall
   stress)). MAP + Laplace for every choice (calib's misfit check on each), ranked by
   PSIS-LOO (`calib.compare`).
2. The runs jointly, under the baseline and under the best choice of each kind: do the
   runs agree (`diagnostics["tension"]`), and does the model fit them (`["misfit"]`)?
3. At budget "full", NUTS for the baseline and the best joint model.
4. What is true instead of one material: the runs jointly under the best model, with A
   per run (a log-normal population, mu_s and b shared), A as a power law in the wall
   pressure, and in the nominal inertial number, ranked against one material by
   PSIS-LOO (`calib.fit(per_experiment=..., trend=...)`, `calib.compare`).

Writes dem_fits.md/.csv (every run x choice), dem_compare.md (LOO per run), dem_joint.md
(joint fits with tension), dem_structure.md (one material, per run, trends; ranked),
dem_A.png (A by run and choice) and the best joint fit's plots
(posterior_predictive_log.png, residuals.png) to --out.

Reference: D. L. Henann & K. Kamrin, PNAS 110, 6730 (2013) (the NGF model and its
calibration on DEM); A. Gelman, X.-L. Meng & H. Stern, Statistica Sinica 6 (1996)
(posterior-predictive checks); A. Vehtari, A. Gelman & J. Gabry, Stat. Comput. 27 (2017)
(PSIS-LOO).

Run: `python studies/dem.py --budget small --out studies/results/dem`.
"""

from __future__ import annotations

import glob
import math
import os
import time
import tomllib

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

_PROFILES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                         "examples", "dem", "profiles")
INFER = ("A", "mu_s", "b")

BUDGET = {
    "tiny": dict(runs=1, choices=("baseline", "noise: scaled"), joint=False, nuts=None,
                 draws=200),
    "small": dict(runs=None, choices=None, joint=True, nuts=None, draws=1000),
    "full": dict(runs=None, choices=None, joint=True, draws=2000,
                 nuts=dict(num_warmup=500, num_samples=500, num_chains=4)),
}


def _choices():
    """Model choices, one kind at a time from the baseline: name -> (noise, slip, walls)."""
    import calib

    zero_flux = (calib.ZeroFlux(), calib.ZeroFlux())
    return {
        "baseline": (calib.KnownNoise(), "none", zero_flux),
        "noise: scaled": (calib.ScaledNoise(), "none", zero_flux),
        "noise: floor": (calib.NoiseFloor(), "none", zero_flux),
        "noise: student-t 4": (calib.StudentT(nu=4.0), "none", zero_flux),
        "slip: measured": (calib.KnownNoise(), "measured", zero_flux),
        "slip: inferred": (calib.KnownNoise(), "inferred", zero_flux),
        "walls: g = 0": (calib.KnownNoise(), "none",
                         (calib.ZeroFluidity(), calib.ZeroFluidity())),
        "walls: g = g_loc": (calib.KnownNoise(), "none",
                             (calib.LocalFluidity(), calib.LocalFluidity())),
    }


def load_runs(folder=_PROFILES):
    """(name, calib.Data, the TOML's [dem] provenance table) of every shipped profile."""
    import calib

    runs = []
    for path in sorted(glob.glob(os.path.join(folder, "*.csv"))):
        with open(path[:-4] + ".toml", "rb") as f:
            dem = tomllib.load(f).get("dem", {})
        runs.append((os.path.basename(path)[:-4], calib.Data.read(path), dem))
    return runs


def variant(data, dem, choice):
    """`data` under one model choice: a new scene (wall conditions), noise and slip."""
    import calib

    noise, slip, (bottom, top) = choice
    scene = data.scene
    fields = {f: float(getattr(scene, f)) for f in ("d", "rho_s", "phi", "grav", "H", "Pw",
                                                     "U", "ramp")}
    scene = calib.Shear(**fields, g_bottom=bottom, g_top=top)
    slip_value = {"none": None, "inferred": calib.InferSlip(),
                  "measured": _measured_slip(dem)}[slip]
    return calib.Data(scene, data.y, data.u, sigma=data.sigma, wall_stress=data.wall_stress,
                      wall_stress_sigma=data.wall_stress_sigma, noise=noise, slip=slip_value)


def _measured_slip(dem):
    """The first layer's speed at the moving wall over the wall's (`[dem]` of the TOML)."""
    for key in ("slip", "slip_top", "first_layer_over_U"):
        if key in dem:
            return min(1.0, float(dem[key]))
    raise KeyError("the profile's [dem] table has no measured slip")


def fit_row(label, datasets, *, method, draws, nuts, seed):
    """Fit (A, mu_s, b) and flatten the result: estimates, sd, misfit per experiment,
    tension, LOO, verdict."""
    import numpy as np

    import calib

    C.free_compiled_if_many()
    # "map": `draws` Laplace draws; "nuts": the `nuts` budget (num_warmup, num_samples,
    # num_chains), or draws // 2 per chain on two chains.
    budget = nuts or dict(num_samples=draws // 2, num_chains=2)
    kw = dict(infer=INFER, method=C.method_object(method, budget), seed=seed, progress=False)
    row = dict(fit=label, method=method)
    start = time.perf_counter()
    try:
        fit = calib.fit(datasets, **kw)
    except C.reported_errors() as err:
        row.update(seconds=time.perf_counter() - start, status=type(err).__name__,
                   verdict=C._one_line(err))
        return row, None
    row["seconds"] = time.perf_counter() - start
    post = fit.posterior["posterior"].to_dataset()
    for name in INFER:
        row[name] = fit.estimate[name]
        row[f"{name}_sd"] = float(np.std(np.asarray(post[name])))
    for name in fit.estimate:
        if name.startswith(("slip", "noise")):
            row[name] = fit.estimate[name]
    diag = fit.diagnostics
    misfit = diag.get("misfit") or []
    row["chi2_per_reading"] = " / ".join(f"{m['chi2'] / m['n']:.2f}" for m in misfit)
    row["p_value"] = " / ".join(f"{m['p_value']:.2g}" for m in misfit)
    tension = diag.get("tension") or []
    compared = [e for e in tension if isinstance(e, dict) and e.get("sd") is not None]
    row["tension_sd"] = max((float(e["sd"]) for e in compared), default=math.nan)
    row["tension"] = "; ".join(
        f"{e['quantity']} {e['sd']:.1f} sd (experiments {e['experiments']})"
        for e in compared if e.get("flagged"))
    # PSIS-LOO of every reading (velocities and wall stress), from the misfit entries.
    loo = [m.get("loo") or {} for m in misfit]
    parts = [part for entry in loo for part in entry.values()]
    row["elpd_loo"] = sum(part["elpd"] for part in parts) \
        if all(loo) and all("elpd" in part for part in parts) else math.nan
    row["status"] = "ok" if diag["ok"] else "flagged"
    row["verdict"] = C._one_line(diag["verdict"], 400)
    return row, fit


def main(argv=None):
    args = C.parser(__doc__, "studies/results/dem").parse_args(argv)
    C.setup()
    import matplotlib.pyplot as plt
    import numpy as np

    import calib

    budget = BUDGET[args.budget]
    runs = load_runs()
    if not runs:
        raise SystemExit(f"no DEM profiles in {_PROFILES}: run examples/dem (README there)")
    runs = runs[: budget["runs"]] if budget["runs"] else runs
    choices = _choices()
    names = budget["choices"] or list(choices)
    C.say(f"DEM study: {len(runs)} runs x {len(names)} model choices ({args.budget})")

    rows, fits = [], {}
    for run, data, dem in runs:
        for name in names:
            label = f"{run} | {name}"
            try:
                d = variant(data, dem, choices[name])
            except (KeyError, ValueError) as err:
                rows.append(dict(fit=label, status="skipped", verdict=C._one_line(err)))
                continue
            row, fit = fit_row(label, [d], method="map", draws=budget["draws"], nuts=None,
                               seed=args.seed)
            row.update(run=run, choice=name, Pw=float(data.scene.Pw), U=float(data.scene.U),
                       I_wall=dem.get("I_wall", math.nan))
            rows.append(row)
            fits[(run, name)] = fit
            C.say(f"{label}: A = {row.get('A', math.nan):.4g}, chi2/n = "
                  f"{row.get('chi2_per_reading', '-')}, {row['status']}")
    columns = ["run", "choice", "Pw", "U", "I_wall", "A", "A_sd", "mu_s", "mu_s_sd", "b",
               "b_sd", "chi2_per_reading", "p_value", "elpd_loo", "status", "seconds",
               "verdict"]
    C.write_table(args.out, "dem_fits", rows, columns,
                  title=f"DEM runs one by one, MAP + Laplace ({C.machine()})")

    # LOO per run (calib.compare): which choice of each kind predicts the readings best.
    best, compare_rows = {}, []
    by_row = {(r.get("run"), r.get("choice")): r for r in rows}
    for run, _, _ in runs:
        named = {name: fits[(run, name)] for name in names if fits.get((run, name))}
        table = None
        while len(named) >= 2:
            try:
                table = calib.compare(named, round_to="none")
                break
            except ValueError as err:  # a fit without a LOO (e.g. many failed solves)
                bad = next((n for n in named if repr(n) in str(err)), None)
                if bad is None:
                    raise
                C.say(f"{run}: left out of the LOO comparison: {C._one_line(err)}")
                compare_rows.append(dict(run=run, choice=bad, status="no LOO",
                                         chi2_per_reading=by_row[(run, bad)].get(
                                             "chi2_per_reading", "")))
                named.pop(bad)
        if table is None:
            continue
        ranked = list(table.index)
        for rank, name in enumerate(ranked):
            r = by_row[(run, name)]
            compare_rows.append(dict(run=run, rank=rank, choice=name,
                                     elpd_loo=float(table.loc[name, "elpd"]),
                                     d_elpd=float(table.loc[name, "elpd_diff"]),
                                     d_se=float(table.loc[name, "dse"]),
                                     weight=float(table.loc[name, "weight"]),
                                     chi2_per_reading=r["chi2_per_reading"],
                                     status=r["status"]))
        for kind in ("noise", "slip", "walls"):
            of_kind = [n for n in ranked if n.startswith(kind) or n == "baseline"]
            if of_kind:
                best.setdefault(kind, []).append(of_kind[0])
    C.write_table(args.out, "dem_compare", compare_rows,
                  title="PSIS-LOO per run (higher elpd predicts better; d_elpd from the best)")

    if budget["joint"] and len(runs) > 1:
        joint_rows = []
        # The choice of each kind that most runs rank first.
        pick = {k: max(set(v), key=v.count) for k, v in best.items()}
        combined = _combine(choices, pick)
        sets = {"baseline": choices["baseline"], "best of each kind": combined}
        # All runs, and the pairs that differ in one thing: the load at one speed, the
        # speed at one load (runs named p<load>_<speed>, as examples/dem ships them).
        pairs = [(a, b) for i, a in enumerate(runs) for b in runs[i + 1:]
                 if a[0].split("_")[0] == b[0].split("_")[0]
                 or a[0].split("_")[-1] == b[0].split("_")[-1]]
        groups = [("all runs", runs)] + [(f"{a[0]} + {b[0]}", [a, b]) for a, b in pairs]
        best_fit = None
        for set_name, choice in sets.items():
            for group, members in groups:
                label = f"{group} | {set_name}"
                try:
                    ds = [variant(d, dem, choice) for _, d, dem in members]
                except (KeyError, ValueError) as err:
                    joint_rows.append(dict(fit=label, status="skipped",
                                           verdict=C._one_line(err)))
                    continue
                row, fit = fit_row(label, ds, method="map", draws=budget["draws"],
                                   nuts=None, seed=args.seed)
                row.update(group=group, model=set_name)
                joint_rows.append(row)
                if group == "all runs" and set_name == "best of each kind":
                    best_fit = fit
                C.say(f"{label}: A = {row.get('A', math.nan):.4g}, tension "
                      f"{row.get('tension_sd', math.nan):.3g} sd, {row['status']}")
        joint_columns = ["group", "model", "method", "A", "A_sd", "mu_s", "mu_s_sd", "b",
                         "b_sd", "chi2_per_reading", "p_value", "tension_sd", "tension",
                         "status", "seconds", "verdict"]
        # Written now and again after NUTS, so a run cut short keeps the MAP table.
        C.write_table(args.out, "dem_joint", joint_rows, joint_columns,
                      title="DEM runs jointly", notes=f"best of each kind: {pick}")
        if budget["nuts"]:
            for set_name, choice in sets.items():
                ds = [variant(d, dem, choice) for _, d, dem in runs]
                row, fit = fit_row(f"all runs | {set_name} | NUTS", ds, method="nuts",
                                   draws=budget["draws"], nuts=budget["nuts"], seed=args.seed)
                row.update(group="all runs", model=f"{set_name} (NUTS)")
                joint_rows.append(row)
                if set_name == "best of each kind" and fit is not None:
                    best_fit = fit
        C.write_table(args.out, "dem_joint", joint_rows, joint_columns,
                      title="DEM runs jointly", notes=f"best of each kind: {pick}")
        if best_fit is not None:
            best_fit.plot(os.path.join(args.out, "best_joint"))
        structures(args, runs, combined, budget, pick)

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for j, (run, _, _) in enumerate(runs):
        sel = [r for r in rows if r.get("run") == run and "A" in r]
        x = np.arange(len(sel)) + 0.12 * j
        ax.errorbar(x, [r["A"] for r in sel], [2 * r["A_sd"] for r in sel], fmt="o", ms=4,
                    label=run)
        ax.set_xticks(np.arange(len(sel)), [r["choice"] for r in sel], rotation=40,
                      ha="right", fontsize=7)
    ax.set(ylabel="A (MAP +- 2 sd)", title="A from each DEM run under each model choice")
    ax.legend(fontsize=7)
    C.savefig(fig, args.out, "dem_A")
    return rows


STRUCTURES = {
    "one material": {},
    "A per run": dict(per_experiment=("A",)),
    "A ~ Pw^alpha": dict(trend={"A": "Pw"}),
    "A ~ I^alpha": dict(trend={"A": "I"}),
}


def structures(args, runs, choice, budget, pick):
    """The runs jointly under `choice` with each of `STRUCTURES`, ranked by PSIS-LOO."""
    import numpy as np

    import calib

    ds = [variant(d, dem, choice) for _, d, dem in runs]
    method = "nuts" if budget["nuts"] else "map"
    rows, fits = [], {}
    for name, structure in STRUCTURES.items():
        C.free_compiled_if_many()
        start = time.perf_counter()
        try:
            fit = calib.fit(ds, infer=INFER, seed=args.seed, progress=False,
                            method=C.method_object(method, budget["nuts"] or dict(
                                num_samples=budget["draws"] // 2, num_chains=2)),
                            **structure)
        except C.reported_errors() as err:
            rows.append(dict(structure=name, status=type(err).__name__,
                             verdict=C._one_line(err)))
            continue
        fits[name] = fit
        summary = fit.summary()
        row = dict(structure=name, method=method, seconds=time.perf_counter() - start)
        for p in ("A", "A_spread", "A_exponent", "mu_s", "b"):
            if p in summary.index:
                lo, hi = fit.interval(p)
                row[p] = f"{summary.loc[p, 'mean']:.3g} [{lo:.3g}, {hi:.3g}]"
        row["A per run"] = " / ".join(
            f"{summary.loc[f'A[{k}]', 'mean']:.3g}" for k in range(len(ds))
            if f"A[{k}]" in summary.index)
        tension = [e for e in fit.diagnostics["tension"] or [] if e.get("flagged")]
        row["tension"] = "; ".join(f"{e['quantity']} {e['sd']:.1f} sd" for e in tension)
        row["status"] = "ok" if fit.diagnostics["ok"] else "flagged"
        row["verdict"] = C._one_line(fit.diagnostics["verdict"], 300)
        rows.append(row)
        C.say(f"structure {name}: {row.get('A')}, {row['status']}")
    if len(fits) >= 2:
        table = calib.compare(fits, round_to="none")
        for row in rows:
            if row["structure"] in table.index:
                row["rank"] = int(list(table.index).index(row["structure"]))
                row["elpd_loo"] = float(table.loc[row["structure"], "elpd"])
                row["d_elpd"] = float(table.loc[row["structure"], "elpd_diff"])
                row["d_se"] = float(table.loc[row["structure"], "dse"])
        rows.sort(key=lambda r: r.get("rank", np.inf))
    columns = ["structure", "rank", "elpd_loo", "d_elpd", "d_se", "A", "A_spread",
               "A_exponent", "A per run", "mu_s", "b", "tension", "status", "seconds",
               "verdict"]
    names = ", ".join(r for r, _, _ in runs)
    C.write_table(args.out, "dem_structure", rows, columns,
                  title="One material or not: the runs jointly, ranked by PSIS-LOO",
                  notes=f"runs {names} (A per run in this order); model: best of each "
                        f"kind {pick}; {method}; A is the population median (per run) or "
                        "the value at the geometric-mean condition (trends); intervals "
                        "94 % HDI")


def _combine(choices, pick):
    """One choice made of the best noise model, slip and wall conditions."""
    noise = choices[pick.get("noise", "baseline")][0]
    slip = choices[pick.get("slip", "baseline")][1]
    walls = choices[pick.get("walls", "baseline")][2]
    return noise, slip, walls


if __name__ == "__main__":
    main()
