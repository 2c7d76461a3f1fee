"""MAP + importance sampling (PSIS) against a long NUTS run: is the cheap path exact?

The design of benchmarks/fit.py's "joint" job: a shear profile and a channel profile
(30 readings each, 1 % noise, the paper's first inverse case), (A, mu_s, b) inferred.
Jobs, each in a fresh process with an empty persistent compilation cache:
  * nuts: the reference, NUTS 4 chains x 2000 draws after 1000 warm-up steps;
  * map: `calib.MAP()` (the importance-corrected Laplace approximation, its default
    proposals) fitted 1 + SEEDS times in the process, on the same data with fit seeds
    0, 1, ..., SEEDS: the first compiles (its compile seconds reported apart), the
    others are warm runs, whose spread is the correction's Monte Carlo error.
Reported: each parameter's posterior sd relative to the reference's (the first fit's,
and the median, range and share within 5 % of the warm ones), the forward solves
(`Fit.solves`: evaluations of the joint potential), Pareto k and efficiency, fall-backs
to NUTS, and wall times. Targets (issue #14): sd within 5 % of long NUTS, <= 1000
solves, <= 5 s warm. A 700-draw correction at an efficiency of ~0.5 has an effective
sample size of ~350, whose sd estimates scatter by ~4 % (1 / sqrt(2 ESS)); the long NUTS
run's own sd carries ~1.3 % (ESS ~2800): the median over seeds is the measure of bias.

Run: `python benchmarks/laplace.py [--jobs nuts map] [--out DIR] [--reference JSON]`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

# This folder holds benchmarks/pinn.py, which would shadow the `pinn` package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

NAMES = ("A", "mu_s", "b")
SEEDS = 24


def run_job(job: str) -> dict:
    """Inside a worker process: build the data, fit, report."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import calib

    rng = np.random.default_rng(0)
    truth = dict(A=0.83, mu_s=0.205, b=1.35)

    def readings(scene, n=30):
        y = np.linspace(0.0, float(scene.H), n + 2)[1:-1]
        u = np.asarray(calib.simulate(scene, truth, jnp.asarray(y)))
        sigma = 0.01 * np.abs(u).max()
        return calib.Data(scene, y, u + sigma * rng.standard_normal(n), sigma=sigma)

    data = [readings(calib.Shear()), readings(calib.Channel())]
    kw = dict(infer=NAMES, progress=False, check_tension=False)

    def record(fit, wall):
        post = fit.posterior["posterior"]
        return dict(wall_s=wall, timings=fit.timings, solves=fit.solves,
                    importance=fit.importance, method=fit.method,
                    mean={p: float(post[p].mean()) for p in NAMES},
                    sd={p: float(post[p].std()) for p in NAMES})

    rows = []
    if job == "nuts":
        start = time.perf_counter()
        fit = calib.fit(data, method=calib.NUTS(num_chains=4, num_warmup=1000,
                                                num_samples=2000), **kw)
        row = record(fit, time.perf_counter() - start)
        diag = fit.diagnostics
        row |= dict(rhat=diag["rhat"], ess_bulk=diag["ess_bulk"])
        rows.append(row)
    elif job == "map":
        for seed in range(SEEDS + 1):
            start = time.perf_counter()
            fit = calib.fit(data, method=calib.MAP(), seed=seed, **kw)
            rows.append(record(fit, time.perf_counter() - start) | dict(seed=seed))
    else:
        raise ValueError(job)
    return dict(job=job, devices=jax.local_device_count(), fits=rows)


def main(args):
    import numpy as np

    results = {}
    if args.reference:  # the long NUTS run of an earlier run of this script (same data)
        with open(args.reference) as f:
            results["nuts"] = json.load(f)["nuts"]
    for job in args.jobs:
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache,
                       JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5",
                       XLA_FLAGS=f"--xla_force_host_platform_device_count={os.cpu_count()}")
            out = subprocess.run([sys.executable, __file__, "--worker", job], env=env,
                                 capture_output=True, text=True, check=True)
            results[job] = json.loads(out.stdout.strip().splitlines()[-1])
            for r in results[job]["fits"]:
                print(f"{job}: {r['wall_s']:.1f} s, solves {r['solves']}, sd {r['sd']}",
                      flush=True)
    lines = []
    if "nuts" in results and "map" in results:
        ref = results["nuts"]["fits"][0]
        lines += ["| fit | sd A / NUTS | sd mu_s / NUTS | sd b / NUTS | Pareto k | efficiency "
                  "| solves (inference) | of which mode | predictive solves | wall | of which "
                  "compile |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        fits = results["map"]["fits"]
        for r in fits:
            r["sd_ratio"] = {p: r["sd"][p] / ref["sd"][p] for p in NAMES}
        r = fits[0]
        imp = r["importance"] or {}
        label = "MAP(), seed 0 (cold)" + (": fell back to NUTS" if r["method"] == "nuts"
                                          else "")
        lines.append(
            f"| {label} | " + " | ".join(f"{r['sd_ratio'][p]:.3f}" for p in NAMES) + " | "
            f"{imp.get('pareto_k', float('nan')):.2f} | "
            f"{imp.get('efficiency', float('nan')):.0%} | {r['solves']['inference']} | "
            f"{r['solves']['mode']} | {r['solves']['posterior_predictive']} | "
            f"{r['wall_s']:.2f} s | {r['timings']['compile']:.1f} s |")
        warm = fits[1:]
        ratios = np.array([[w["sd_ratio"][p] for p in NAMES] for w in warm])
        ks = np.array([(w["importance"] or {}).get("pareto_k", np.nan) for w in warm])
        eff = np.array([(w["importance"] or {}).get("efficiency", np.nan) for w in warm])
        fell = sum(w["method"] == "nuts" for w in warm)
        corrected = [w for w in warm if w["method"] != "nuts"]
        solves = np.median([w["solves"]["inference"] for w in corrected]) if corrected \
            else float("nan")
        walls = np.median([w["wall_s"] for w in corrected]) if corrected else float("nan")
        lines.append(
            f"| MAP(), seeds 1-{len(warm)} (warm): median (min-max) | "
            + " | ".join(f"{np.median(ratios[:, i]):.3f} ({ratios[:, i].min():.2f}-"
                         f"{ratios[:, i].max():.2f})" for i in range(len(NAMES)))
            + f" | {np.nanmedian(ks):.2f} (max {np.nanmax(ks):.2f}) | {np.nanmedian(eff):.0%} "
            f"| {solves:.0f} | | | {walls:.2f} s | |")
        within = np.mean(np.all(np.abs(ratios - 1) <= 0.05, axis=1))
        lines += ["", f"Warm fits: {within:.0%} have every sd within 5 % of the reference's; "
                  f"{fell} of {len(warm)} fell back to NUTS (Pareto k > 0.7 and an "
                  "efficiency below 50 %)."]
        s = ref["solves"]
        lines += [f"Reference: NUTS 4 x 2000 after 1000 warm-up, {ref['wall_s']:.0f} s, "
                  f"{s['inference']} solves ({s['nuts_warmup']} in warm-up), min bulk ESS "
                  f"{min(ref['ess_bulk'].values()):.0f}, sd "
                  + ", ".join(f"{p} {ref['sd'][p]:.4g}" for p in NAMES) + "."]
    md = "\n".join(lines)
    print(md)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "laplace.json"), "w") as f:
            json.dump(results, f, indent=2, default=float)
        with open(os.path.join(args.out, "laplace.md"), "w") as f:
            f.write(md + "\n")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", nargs="+", default=["nuts", "map"])
    parser.add_argument("--out", default=None)
    parser.add_argument("--reference", default=None,
                        help="laplace.json of an earlier run: its NUTS reference, not rerun")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = parser.parse_args()
    if a.worker:
        print(json.dumps(run_job(a.worker), default=float))
    else:
        main(a)
