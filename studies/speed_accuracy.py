"""Speed against accuracy: every method at a ladder of budgets, one run, one machine.

Question: for the paper's first shear case (A = 0.83, mu_s = 0.205, b = 1.35 known) and
30 readings with 1 % noise, what does each method cost (wall time, compilation
included, in a fresh design) and how accurate is it?

* inverse PINN, reduced formulation, Adam + L-BFGS budgets; the paper's 2D formulation
  at one budget;
* MAP with its Laplace approximation;
* NUTS at a ladder of (warm-up, draws);
* the spectral forward solver at a ladder of Chebyshev resolutions (calib.Steady(n)):
  the cost of the forward model every likelihood evaluation pays, against its error.

Error in A is |estimate - truth| averaged over R replicate data sets (different noise);
coverage is the share of the R 94 % intervals holding the truth (R is small at the
small budget: coverage is then a rough check, not a calibration test; `calib.sbc` is
that). The log-log charts mark the Pareto front (no other point both faster and more
accurate). Writes speed_accuracy.md/.csv, spectral.md/.csv, speed_accuracy.png.

Run: `python studies/speed_accuracy.py --budget small --out studies/results/speed_accuracy`.
"""

from __future__ import annotations

import math
import time

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

BUDGET = {
    "tiny": dict(R=1, pinn=[(20, 0)], paper=None, nuts=[(20, 20)], spectral=[8, 16],
                 chains=2),
    "small": dict(R=3, pinn=[(200, 300), (500, 1500), (1000, 4000)], paper=(300, 100),
                  paper_R=1, nuts=[(50, 50), (200, 200), (500, 500)],
                  spectral=[8, 12, 16, 24, 32, 48], chains=2),
    # The paper formulation costs minutes a fit here: fewer replicates of it.
    "full": dict(R=20, pinn=[(200, 300), (500, 1500), (1000, 4000), (2000, 8000)],
                 paper=(8000, 300), paper_R=2,
                 nuts=[(50, 50), (200, 200), (500, 1000), (1000, 2000)],
                 spectral=[8, 12, 16, 24, 32, 48, 64], chains=4),
}
CASE = C.TABLE1[0][0]


def pareto(points):
    """Indices of the non-dominated (time, error) points."""
    keep = []
    for i, (t, e) in enumerate(points):
        if not (math.isfinite(t) and math.isfinite(e)):
            continue
        if not any(t2 <= t and e2 <= e and (t2, e2) != (t, e)
                   for t2, e2 in points if math.isfinite(t2) and math.isfinite(e2)):
            keep.append(i)
    return keep


def spectral(b):
    import jax.numpy as jnp
    import numpy as np

    import calib

    scene = calib.Shear()
    y = jnp.asarray(C.heights(scene, 30))
    ref = np.asarray(calib.simulate(scene, CASE, y, model=calib.Steady(n=96)))
    rows = []
    for n in b["spectral"]:
        model = calib.Steady(n=n)
        sol = calib.solve(scene, CASE, y, model=model, throw=False)
        u = np.asarray(sol.u)
        reps = 20
        start = time.perf_counter()
        for _ in range(reps):
            np.asarray(calib.solve(scene, CASE, y, model=model, throw=False).u)
        rows.append(dict(n=n, status=calib.Status(int(sol.status)).name,
                         ms_per_solve=1e3 * (time.perf_counter() - start) / reps,
                         rel_err=float(np.max(np.abs(u - ref)) / np.max(ref))))
    return rows


def main(argv=None):

    import calib

    parser = C.parser(__doc__, "studies/results/speed_accuracy")
    parser.add_argument("--only", nargs="+", metavar="BUDGET_LABEL",
                        help="rerun only the rows whose budget label starts so (e.g. "
                        "'paper 2D'); the others are read back from --out's table, which "
                        "must be of the same --budget")
    args = parser.parse_args(argv)
    C.setup()
    b = BUDGET[args.budget]
    kept = _previous_rows(args.out, args.budget) if args.only else {}
    scene = calib.Shear()
    known = C.known_of(CASE, ("A",))
    sets = [C.synthetic(scene, CASE, n=30, noise=0.01, seed=args.seed + r)
            for r in range(b["R"])]
    configs = [("pinn", f"reduced {a}+{lb}", dict(pinn=dict(adam_steps=a, lbfgs_steps=lb,
                                                           learning_rate=3e-3)))
               for a, lb in b["pinn"]]
    if b["paper"]:
        a, lb = b["paper"]
        configs.append(("pinn", f"paper 2D {a}+{lb}",
                        dict(pinn=dict(adam_steps=a, lbfgs_steps=lb, learning_rate=1e-3,
                                       formulation="paper"))))  # the paper's rate
    configs.append(("map", "MAP + Laplace", dict(nuts=dict(num_warmup=0, num_samples=500,
                                                           num_chains=b["chains"]))))
    configs += [("nuts", f"NUTS {w}+{s} x{b['chains']}",
                 dict(nuts=dict(num_warmup=w, num_samples=s, num_chains=b["chains"])))
                for w, s in b["nuts"]]
    rows = []
    with C.executor(args.scheduler) as client:
        for method, label, kw in configs:
            if args.only and not label.startswith(tuple(args.only)):
                if label not in kept:
                    raise SystemExit(f"speed_accuracy: --only: no row {label!r} in "
                                     f"{args.out}/speed_accuracy.csv to keep")
                rows.append(kept[label])
                continue
            rows.append(_replicates(method, label, kw, sets, known, b, args, client))
    finish(rows, spectral(b), args.out, args.budget)
    return rows


def _previous_rows(out, budget):
    """The rows of an earlier run's table in `out` ({budget label: row}), which must have
    been run at `budget` (its title says which)."""
    import csv
    import os

    path = os.path.join(out, "speed_accuracy.csv")
    try:
        with open(os.path.join(out, "speed_accuracy.md")) as f:
            title = f.readline()
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError as exc:
        raise SystemExit(f"speed_accuracy: --only needs an earlier run's table: {exc}") from None
    if f"budget {budget};" not in title:
        raise SystemExit(f"speed_accuracy: --only: {path} is not of budget {budget!r} "
                         f"({title.strip()})")
    for r in rows:
        for k in ("first_s", "median_s", "mean_abs_err", "coverage94"):
            r[k] = float(r[k])
        r["replicates"] = int(r["replicates"])
    return {r["budget"]: r for r in rows}


def _replicates(method, label, kw, sets, known, b, args, client):
    """One method's row: its fits of the replicate data sets, one after another, or with
    `--scheduler` (MAP and NUTS) all at once on the cluster by `calib.fit_many` (a
    fit's seconds are then its share of its batch's)."""
    import numpy as np

    errs, secs, covered, statuses = [], [], [], []
    n_sets = b.get("paper_R", len(sets)) if label.startswith("paper") else len(sets)
    if client is not None and method != "pinn":
        C.say(f"speed_accuracy: {label}, {n_sets} data sets on {args.scheduler}")
        results = C.run_many(sets[:n_sets], method, ("A",), known, seed=args.seed,
                             executor=client, **kw)
    else:
        results = []
        for r, data in enumerate(sets[:n_sets]):
            C.say(f"speed_accuracy: {label}, data set {r + 1}/{n_sets}")
            results.append(C.run_method(data, method, ("A",), known, seed=args.seed + r,
                                        **kw))
    for row, _ in results:
        secs.append(row["seconds"])
        statuses.append(row["status"])
        if "A" in row:
            errs.append(abs(row["A"] - CASE["A"]))
            if method != "pinn":
                covered.append(row["A_lo"] <= CASE["A"] <= row["A_hi"])
    return dict(method=method, budget=label, first_s=secs[0], median_s=float(np.median(secs)),
                mean_abs_err=float(np.mean(errs)) if errs else math.nan,
                coverage94=float(np.mean(covered)) if covered else math.nan,
                replicates=n_sets, status=",".join(sorted(set(statuses))))


def finish(rows, spec, out, budget):
    """Mark the Pareto front (median time per fit against error), write tables, plot."""
    front = pareto([(r["median_s"], r["mean_abs_err"]) for r in rows])
    for i, r in enumerate(rows):
        r["pareto"] = "yes" if i in front else ""
    C.write_table(out, "speed_accuracy", rows,
                  ["method", "budget", "first_s", "median_s", "mean_abs_err", "coverage94",
                   "replicates", "pareto", "status"],
                  title=f"Speed against accuracy, A = 0.83, 30 points, 1 % noise "
                        f"(budget {budget}; {C.machine()})",
                  notes="first_s: wall time of the first fit (compilation included); "
                        "median_s: over the replicates (later ones reuse the compiled "
                        "programs); mean_abs_err: |A - 0.83| averaged over replicates; "
                        "coverage94: share of 94 % intervals holding 0.83; pareto: no "
                        "other budget has both a smaller median time and a smaller error.")
    C.write_table(out, "spectral", spec, ["n", "ms_per_solve", "rel_err", "status"],
                  title="Spectral resolution of the forward solve (steady shear)",
                  notes="rel_err: max |u_n - u_96| / max u_96 at the 30 data heights.")
    plot(rows, spec, front, out)


def plot(rows, spec, front, out):
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), layout="constrained")
    marks = {"pinn": "s", "map": "D", "nuts": "o"}
    for i, r in enumerate(rows):
        e = max(r["mean_abs_err"], 1e-8) if np.isfinite(r["mean_abs_err"]) else np.nan
        axes[0].loglog(r["median_s"], e, marks[r["method"]], ms=7,
                       mfc="none" if i not in front else None, label=r["budget"])
        axes[1].semilogx(r["median_s"], r["coverage94"], marks[r["method"]], ms=7)
    pts = sorted((rows[i]["median_s"], max(rows[i]["mean_abs_err"], 1e-8)) for i in front)
    if pts:
        axes[0].loglog(*zip(*pts, strict=True), "k--", lw=0.8, label="Pareto front")
    axes[0].set_xlabel("wall time per fit, median [s] (PINN: compiles each fit)")
    axes[0].set_ylabel("mean |A - truth|")
    axes[0].legend(fontsize=6)
    axes[1].axhline(0.94, color="k", lw=0.8)
    axes[1].set_ylim(-0.05, 1.05)
    axes[1].set_xlabel("wall time, median fit [s]")
    axes[1].set_ylabel("94 % interval coverage")
    axes[2].semilogy([s["n"] for s in spec], [max(s["rel_err"], 1e-16) for s in spec], "o-")
    for s in spec:
        axes[2].annotate(f"{s['ms_per_solve']:.1f} ms", (s["n"], max(s["rel_err"], 1e-16)),
                         fontsize=7)
    axes[2].set_xlabel("Chebyshev degree n (labels: ms per steady solve)")
    axes[2].set_ylabel("relative error in u")
    axes[2].set_title("spectral resolution", fontsize=8)
    C.savefig(fig, out, "speed_accuracy")


if __name__ == "__main__":
    main()
