"""Table 1 of the paper, recovered three ways: inverse PINN, MAP (+ Laplace), NUTS.

Reference: Zolfaghari & Jamali, arXiv 2602.16081, Table 1 (inverse shear-driven cases,
mu_s and b known, A inferred from velocity) and its pressure-driven inverse case
(A = 0.48, paper's estimate 0.476); docs/model.md, "Reference cases from the paper".

Two data sets per case: clean dense readings (the paper's setting) and 30 readings with
1 % Gaussian noise. For each: the PINN's point estimate, the MAP with its Laplace sd and
94 % interval, and the NUTS posterior mean +- sd with its 94 % HDI, beside the paper's
number. Writes table1.md / table1.csv and table1_errors.png to --out.

Run: `python studies/table1.py --budget small --out studies/results`.
"""

from __future__ import annotations

import math

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

BUDGET = {
    "tiny": dict(cases=[0], channel=False, sets=[("sparse", 30, 0.01)],
                 nuts=dict(num_warmup=20, num_samples=20, num_chains=2),
                 pinn=dict(adam_steps=20, lbfgs_steps=0, learning_rate=3e-3)),
    "small": dict(cases=[0, 2, 4], channel=True,
                  sets=[("clean dense", 60, 0.0), ("sparse", 30, 0.01)],
                  nuts=dict(num_warmup=150, num_samples=150, num_chains=2),
                  pinn=dict(adam_steps=500, lbfgs_steps=1500, learning_rate=3e-3)),
    "full": dict(cases=[0, 1, 2, 3, 4], channel=True,
                 sets=[("clean dense", 100, 0.0), ("sparse", 30, 0.01)],
                 nuts=dict(num_warmup=500, num_samples=1000, num_chains=4),
                 pinn=dict(adam_steps=2000, lbfgs_steps=8000, learning_rate=3e-3)),
}
COLUMNS = ["scene", "data", "true_A", "paper_A", "method", "A", "A_sd", "A_lo", "A_hi",
           "abs_err", "seconds", "status", "message"]


def cases(b):
    import calib

    out = [(calib.Shear(), C.TABLE1[i][0], C.TABLE1[i][1]) for i in b["cases"]]
    if b["channel"]:
        out.append((calib.Channel(), C.CHANNEL, C.CHANNEL_PAPER))
    return out


def main(argv=None):
    args = C.parser(__doc__, "studies/results/table1").parse_args(argv)
    C.setup()
    b = BUDGET[args.budget]
    rows = []
    for scene, params, paper in cases(b):
        kind = type(scene).__name__.lower()
        known = C.known_of(params, ("A",))
        for label, n, noise in b["sets"]:
            data = C.synthetic(scene, params, n=n, noise=noise, seed=args.seed)
            for method in ("pinn", "map", "nuts"):
                C.say(f"table1: {kind} A={params['A']} {label}: {method}")
                row, _ = C.run_method(data, method, ("A",), known, nuts=b["nuts"],
                                      pinn=b["pinn"], seed=args.seed)
                row.update(scene=kind, data=f"{label} ({n} pts, {noise:.0%} noise)",
                           true_A=params["A"], paper_A=paper)
                row["abs_err"] = abs(row["A"] - params["A"]) if "A" in row else math.nan
                row.setdefault("A", math.nan)
                rows.append(row)
    C.write_table(args.out, "table1", rows, COLUMNS,
                  title=f"Table 1 recovered (budget {args.budget}; {C.machine()})",
                  notes="A: PINN point estimate, MAP mode, or NUTS posterior mean; A_sd, "
                        "A_lo/A_hi: Laplace (MAP) or posterior (NUTS) sd and 94 % HDI. "
                        "paper_A: the paper's PINN estimate.")
    plot(rows, args.out)
    return rows


def plot(rows, out):
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 3.5))
    labels = sorted({(r["scene"], r["true_A"], r["data"]) for r in rows})
    for k, method in enumerate(("pinn", "map", "nuts")):
        xs, ys = [], []
        for i, lab in enumerate(labels):
            for r in rows:
                if (r["scene"], r["true_A"], r["data"]) == lab and r["method"] == method:
                    xs.append(i + 0.2 * (k - 1))
                    ys.append(max(r["abs_err"], 1e-8) if np.isfinite(r["abs_err"]) else np.nan)
        ax.semilogy(xs, ys, "o", label=method)
    paper = [abs(next(r["paper_A"] for r in rows if (r["scene"], r["true_A"], r["data"]) == lab)
                 - lab[1]) for lab in labels]
    ax.semilogy(range(len(labels)), paper, "k_", ms=14, label="paper's PINN")
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels([f"{s[:2]} {a}\n{d.split(' (')[0]}" for s, a, d in labels], fontsize=7)
    ax.set_ylabel("|A estimate - true A|")
    ax.legend(fontsize=7)
    C.savefig(fig, out, "table1_errors")


if __name__ == "__main__":
    main()
