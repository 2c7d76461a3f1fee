"""Calibration benchmark: wall time from `calib.fit` call to posterior.

Jobs (each in a fresh process, so that "cold" means nothing compiled yet):
  * steady_A: the paper's first shear case, 30 readings with 1 % noise, A only,
    NUTS 4 chains x 1000 draws (4000 draws) after 500 warm-up steps;
  * joint: A, mu_s, b from a shear profile and a channel profile (30 readings each);
  * transient: A from 30 readings over the start-up (t = 0.01 .. 0.2 s), 2 chains x 300
    draws after 200 warm-up steps.
Each job runs cold (an empty persistent compilation cache) and warm (the cache the cold
run filled). Reported: total wall time, the stages `calib.fit` times itself, and
effective samples per second of sampling.

Run: `python benchmarks/fit.py [--jobs steady_A joint transient] [--out DIR]`.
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


def run_job(job: str) -> dict:
    """Inside a worker process: build the data, fit, report."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import calib

    rng = np.random.default_rng(0)
    truth = dict(A=0.83, mu_s=0.205, b=1.35)

    def readings(scene, n=30, t=None):
        y = np.linspace(0.0, float(scene.H), n + 2)[1:-1]
        if t is None:
            u = np.asarray(calib.simulate(scene, truth, jnp.asarray(y)))
        else:
            grid = np.asarray(calib.simulate(scene, truth, jnp.asarray(y), jnp.asarray(t),
                                             model="quasistatic"))
            u = grid[np.arange(n) % len(t), np.arange(n)]
            t = np.asarray(t)[np.arange(n) % len(t)]
        sigma = 0.01 * np.abs(u).max()
        return calib.Data(scene, y, u + sigma * rng.standard_normal(n), t=t, sigma=sigma)

    if job == "steady_A":
        data, kw = readings(calib.Shear()), dict(infer=("A",), known=dict(mu_s=0.205, b=1.35))
    elif job == "joint":
        data = [readings(calib.Shear()), readings(calib.Channel())]
        kw = dict(infer=("A", "mu_s", "b"))
    elif job == "transient":
        data = readings(calib.Shear(), t=[0.01, 0.02, 0.05, 0.1, 0.2])
        kw = dict(infer=("A",), known=dict(mu_s=0.205, b=1.35),
                  method=calib.NUTS(num_chains=2, num_warmup=200, num_samples=300))
    else:
        raise ValueError(job)
    start = time.perf_counter()
    fit = calib.fit(data, progress=False, **kw)
    wall = time.perf_counter() - start
    diag = fit.diagnostics
    ess = min(diag["ess_bulk"].values())
    return dict(job=job, wall_s=wall, timings=fit.timings, ess_bulk_min=ess,
                ess_per_s=ess / fit.timings["sampling"], rhat=diag["rhat"],
                devices=jax.local_device_count(),
                estimate=fit.estimate, draws=int(fit.posterior["posterior"].sizes["draw"]
                                                 * fit.posterior["posterior"].sizes["chain"]))


def main(args):
    rows = []
    for job in args.jobs:
        with tempfile.TemporaryDirectory() as cache:
            for temperature in ("cold", "warm"):
                env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache,
                           JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5",
                           XLA_FLAGS="--xla_force_host_platform_device_count="
                           f"{os.cpu_count()}")
                out = subprocess.run([sys.executable, __file__, "--worker", job], env=env,
                                     capture_output=True, text=True, check=True)
                row = json.loads(out.stdout.strip().splitlines()[-1])
                row["start"] = temperature
                rows.append(row)
                print(f"{job:10s} {temperature}: {row['wall_s']:.1f} s  "
                      + "  ".join(f"{k} {v:.1f}" for k, v in row["timings"].items())
                      + f"  ESS/s {row['ess_per_s']:.0f}  draws {row['draws']}", flush=True)
    lines = ["| job | start | wall | of which compile | MAP | sampling | predictive | draws | "
             "min bulk ESS | ESS/s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = r["timings"]
        lines.append(f"| {r['job']} | {r['start']} | {r['wall_s']:.1f} s | "
                     f"{t['compile']:.1f} s | "
                     f"{t['point_estimate']:.1f} s | {t['sampling']:.1f} s | "
                     f"{t['posterior_predictive']:.1f} s | {r['draws']} | "
                     f"{r['ess_bulk_min']:.0f} | {r['ess_per_s']:.0f} |")
    md = "\n".join(lines)
    print(md)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "fit.json"), "w") as f:
            json.dump(rows, f, indent=2)
        with open(os.path.join(args.out, "fit.md"), "w") as f:
            f.write(md + "\n")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", nargs="+", default=["steady_A", "joint", "transient"])
    parser.add_argument("--out", default=None)
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = parser.parse_args()
    if a.worker:
        print(json.dumps(run_job(a.worker), default=float))
    else:
        main(a)
