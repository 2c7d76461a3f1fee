"""Simulation-based calibration of `calib.fit`, the full run (tests/test_calibration.py
runs 40 data sets; this runs 300 per method).

Design: the paper's shear scene, 30 readings between the walls, 1 % noise (relative to
each truth's peak speed, known to the fit), A drawn from its default prior and mu_s, b
known (the paper's first case). For "nuts" (2 chains x 500 draws after 300 warm-up) and
"map" (Laplace): the share of data sets whose central 90 % interval holds the truth
(target 84-96 %), the 50 % coverage too, the truth's rank histogram, and the wall time
per fit (the first includes compilation; the rest reuse its programs). The same fits
measure the misfit check's false alarms (`calib._inference.checks`: posterior-predictive chi^2
p-value, level 1 %): the model made every data set with the noise the fit is told, so
the share flagged should be at most 1 % (binomial range beside it), and the p-values
close to uniform (their histogram).

Run: `python benchmarks/sbc.py [--datasets 120] [--methods nuts map] [--out DIR]`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# This folder holds benchmarks/pinn.py, which would shadow the `pinn` package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import calib  # noqa: E402

KNOWN = dict(mu_s=0.205, b=1.35)
BUDGETS = {"nuts": calib.NUTS(num_chains=2, num_warmup=300, num_samples=500),
           "map": calib.MAP(num_draws=1000)}


def run(method: str, n: int, seed: int) -> dict:
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 32)[1:-1]
    start = time.perf_counter()
    result = calib.sbc(scene, y, known=KNOWN, n_datasets=n, prob=0.9, seed=seed,
                       method=BUDGETS[method], progress=False)
    wall = time.perf_counter() - start
    truth, rank = result.truth["A"], result.rank["A"]
    # The 50 % interval from the rank: the truth inside it iff its rank is in [0.25, 0.75].
    covered50 = float(np.mean((rank >= 0.25) & (rank <= 0.75)))
    lo, hi = result.coverage_range(0.95)
    fa_lo, fa_hi = result.false_alarm_range(0.95)
    return dict(method=method, datasets=n, coverage90=result.coverage["A"],
                coverage50=covered50, binomial95=[lo / n, hi / n], wall_s=wall,
                first_fit_s=float(result.seconds[0]),
                median_fit_s=float(np.median(result.seconds[1:])),
                ranks=rank.tolist(), truths=truth.tolist(),
                misfit_level=result.misfit_level, false_alarms=int(result.misfit_flagged.sum()),
                false_alarm_rate=result.false_alarm_rate, false_alarm_binomial95=[fa_lo, fa_hi],
                misfit_p=result.misfit_p.tolist(),
                misfit_p_below=[float(np.mean(result.misfit_p < q)) for q in (0.01, 0.05, 0.1)])


def main(args):
    rows = [run(m, args.datasets, args.seed) for m in args.methods]
    lines = ["| method | data sets | 90 % coverage (target 84-96 %) | 50 % coverage | "
             "first fit (compiles) | median later fit | total |", "|---|---|---|---|---|---|---|"]
    alarms = ["| method | data sets | misfit flagged (level 1 %) | binomial 95 % count range | "
              "share p < 0.01 / 0.05 / 0.10 | mean p |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['datasets']} | {r['coverage90']:.1%} | "
                     f"{r['coverage50']:.1%} | {r['first_fit_s']:.1f} s | "
                     f"{r['median_fit_s']:.2f} s | {r['wall_s']:.0f} s |")
        below = " / ".join(f"{v:.1%}" for v in r["misfit_p_below"])
        alarms.append(f"| {r['method']} | {r['datasets']} | {r['false_alarms']} "
                      f"({r['false_alarm_rate']:.1%}) | {r['false_alarm_binomial95'][0]}-"
                      f"{r['false_alarm_binomial95'][1]} | {below} | "
                      f"{np.mean(r['misfit_p']):.3f} |")
    md = "\n".join(lines) + "\n\nMisfit check on model-made data (false alarms):\n\n" + \
        "\n".join(alarms)
    print(md)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "sbc.json"), "w") as f:
            json.dump(rows, f, indent=2)
        with open(os.path.join(args.out, "sbc.md"), "w") as f:
            f.write(md + "\n")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, len(rows), figsize=(4.5 * len(rows), 7), squeeze=False,
                                 constrained_layout=True)
        for ax, r in zip(axes[0], rows, strict=True):
            bins = 10
            ax.hist(r["ranks"], bins=bins, range=(0, 1), color="C0", edgecolor="white")
            expected = r["datasets"] / bins
            band = 2 * np.sqrt(expected * (1 - 1 / bins))
            ax.axhspan(expected - band, expected + band, color="0.85", zorder=0,
                       label="uniform, 95 %")
            ax.set(xlabel="rank of the true A among the draws", ylabel="data sets",
                   title=f"{r['method']}: 90 % coverage {r['coverage90']:.0%}")
            ax.legend(fontsize=7)
        for ax, r in zip(axes[1], rows, strict=True):
            bins = 10
            ax.hist(r["misfit_p"], bins=bins, range=(0, 1), color="C1", edgecolor="white")
            expected = r["datasets"] / bins
            band = 2 * np.sqrt(expected * (1 - 1 / bins))
            ax.axhspan(expected - band, expected + band, color="0.85", zorder=0,
                       label="uniform, 95 %")
            ax.set(xlabel="misfit p-value (posterior predictive chi^2)", ylabel="data sets",
                   title=f"{r['method']}: {r['false_alarms']} flagged of {r['datasets']}")
            ax.legend(fontsize=7)
        fig.savefig(os.path.join(args.out, "sbc_ranks.png"), dpi=110)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", type=int, default=300)
    parser.add_argument("--methods", nargs="+", default=["nuts", "map"])
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--out", default="benchmarks/results")
    main(parser.parse_args())
