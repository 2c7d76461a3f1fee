"""What the hunt for every mode costs a unimodal fit (`calib._inference.modes`).

One process, one design: steady shear, (A, b) inferred with mu_s known (a unimodal
posterior), 24 readings with 1 % noise, `calib.MAP()` and `calib.NUTS(2 chains x 300
after 300)`. Each data set is new (its own positions and noise, as a user's are), so the
warm fits time what users do. The two arms take turns data set by data set: the fit as
it is, and the same fit with the hunt switched off (the search from the starting values
only, as before the hunt existed). Reported: the median wall time of the warm fits of
each arm, their ratio, the potential evaluations of the mode search, and the cold fit
(compilation included) with the hunt.

Run: `python benchmarks/modes.py [--fits 5] [--out benchmarks/results]`.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

# This folder holds benchmarks/pinn.py, which would shadow the `pinn` package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import calib  # noqa: E402
from calib._inference import fit as fit_module  # noqa: E402

CASE = dict(A=0.83, mu_s=0.205, b=1.35)


def data_set(seed: int) -> calib.Data:
    """24 readings at positions of this data set's own (a random span of the layer)."""
    rng = np.random.default_rng(seed)
    scene = calib.Shear()
    lo, hi = rng.uniform(0.02, 0.1), rng.uniform(0.9, 0.98)
    y = np.linspace(lo, hi, 24) * float(scene.H)
    u = np.asarray(calib.simulate(scene, CASE, jnp.asarray(y)))
    sigma = 0.01 * float(np.abs(u).max())
    return calib.Data(scene, y, u + sigma * rng.standard_normal(y.size), sigma=sigma)


def timed_fit(data, method, hunt: bool):
    original = fit_module.Stages._every_mode
    if not hunt:
        fit_module.Stages._every_mode = lambda self, job, first: first
    try:
        start = time.perf_counter()
        fit = calib.fit(data, infer=("A", "b"), known={"mu_s": CASE["mu_s"]}, method=method,
                        progress=False)
        return time.perf_counter() - start, fit
    finally:
        fit_module.Stages._every_mode = original


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--fits", type=int, default=5)
    parser.add_argument("--out", default=os.path.join(_HERE, "results"))
    args = parser.parse_args(argv)
    methods = {"MAP": calib.MAP(), "NUTS": calib.NUTS(num_chains=2, num_warmup=300,
                                                      num_samples=300)}
    rows = {}
    for label, method in methods.items():
        # Cold: compiles the design's programs, the screen's included; then the arm without
        # the hunt once, so that neither arm's timed fits compile.
        cold, fit = timed_fit(data_set(1000), method, hunt=True)
        timed_fit(data_set(1001), method, hunt=False)
        times = {True: [], False: []}
        solves = {True: [], False: []}
        for i in range(args.fits):
            for hunt in (True, False):
                seconds, fit = timed_fit(data_set(i), method, hunt)
                times[hunt].append(seconds)
                solves[hunt].append(fit.solves["mode"])
        with_hunt, without = statistics.median(times[True]), statistics.median(times[False])
        rows[label] = {"cold_with_hunt_s": cold, "warm_with_hunt_s": with_hunt,
                       "warm_without_s": without, "ratio": with_hunt / without,
                       "mode_solves_with": statistics.median(solves[True]),
                       "mode_solves_without": statistics.median(solves[False]),
                       "times_with": times[True], "times_without": times[False]}
        print(label, json.dumps({k: v for k, v in rows[label].items()
                                 if not k.startswith("times")}), flush=True)
    os.makedirs(args.out, exist_ok=True)
    lines = ["# The hunt for every mode: cost on a unimodal fit", "",
             f"`benchmarks/modes.py`, {args.fits} new data sets per arm (the arms take turns), "
             "steady shear, (A, b) inferred, 24 readings, 1 % noise; one process, 2-core "
             "CPU.", "",
             "| method | warm, with the hunt | warm, without | ratio | mode-search solves "
             "(with / without) | cold, with the hunt |", "|---|---|---|---|---|---|"]
    for label, r in rows.items():
        lines.append(f"| {label} | {r['warm_with_hunt_s']:.2f} s | {r['warm_without_s']:.2f} s "
                     f"| **{r['ratio']:.2f}x** | {r['mode_solves_with']:.0f} / "
                     f"{r['mode_solves_without']:.0f} | {r['cold_with_hunt_s']:.1f} s |")
    with open(os.path.join(args.out, "modes.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(os.path.join(args.out, "modes.json"), "w") as f:
        json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
