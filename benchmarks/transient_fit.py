"""Transient-posterior benchmark: A from 30 start-up readings, against an exact posterior.

The case of `benchmarks/fit.py`'s transient job: the paper's first shear case (A = 0.83,
mu_s = 0.205, b = 1.35 known), 30 readings at heights spread over the layer, each at one of
t = 0.01, 0.02, 0.05, 0.1, 0.2 s, 1 % noise (the same data: numpy seed 0), quasi-static
model. Each method runs in two fresh processes: "cold" with an empty persistent
compilation cache (compilation included), "warm" with the cache and the stored programs
the cold one left, as `benchmarks/fit.py` runs them.

* today: NUTS 2 chains x 300 draws after 200 warm-up steps with the step tolerance of
  before (rtol 1e-6, atol 1e-8; forced here by narrowing the tolerance range of
  `calib._observations.experiments`);
* nuts: the same NUTS budget with the step tolerance from the noise (rtol 1e-3 here);
* map: `calib.MAP(num_draws=600)`, the importance-corrected Laplace approximation (PSIS),
  tolerance from the noise.

The reference posterior of A is exact for this one-parameter problem: the log posterior on
a grid of 241 values of A (+-6 Laplace sd about the mode), solved at rtol 1e-9 with 32
nodes, integrated by the trapezoid rule. Today's tolerance gives the same moments to far
below the Monte Carlo error (both are reported).

Target (the issue): 600 draws in <= 20 s, the posterior within 0.1 sd of today's.

Run: `python benchmarks/transient_fit.py [--jobs today nuts map] [--out benchmarks/results]`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]  # not ./pinn.py

TRUTH = dict(A=0.83, mu_s=0.205, b=1.35)
TIMES = (0.01, 0.02, 0.05, 0.1, 0.2)


def _data(calib, jnp, np):
    """30 readings, each at one of TIMES, 1 % noise (as benchmarks/fit.py makes them)."""
    rng = np.random.default_rng(0)
    scene, n = calib.Shear(), 30
    y = np.linspace(0.0, float(scene.H), n + 2)[1:-1]
    grid = np.asarray(calib.simulate(scene, TRUTH, jnp.asarray(y), jnp.asarray(TIMES),
                                     model="quasistatic"))
    u = grid[np.arange(n) % len(TIMES), np.arange(n)]
    t = np.asarray(TIMES)[np.arange(n) % len(TIMES)]
    sigma = 0.01 * np.abs(u).max()
    return calib.Data(scene, y, u + sigma * rng.standard_normal(n), t=t, sigma=sigma)


def _setup():
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import calib

    return jax, jnp, np, calib


def reference() -> dict:
    """The exact posterior moments of A by quadrature, at two step tolerances."""
    jax, jnp, np, calib = _setup()
    from calib._inference.priors import default_priors

    data = _data(calib, jnp, np)
    prior = default_priors()["A"]
    t_idx = np.searchsorted(np.asarray(TIMES), data.t)
    out = {}
    for name, model in (("rtol 1e-9, n 32", calib.QuasiStatic(n=32, rtol=1e-9, atol=1e-11,
                                                              max_steps=100000)),
                        ("rtol 1e-6, n 24 (today)", calib.QuasiStatic())):
        @jax.jit
        def log_post(A, model=model):
            u = calib.simulate(data.scene, dict(TRUTH, A=A), jnp.asarray(data.y),
                               jnp.asarray(TIMES), model=model)
            pred = u[jnp.asarray(t_idx), jnp.arange(len(data.y))]
            r = (pred - data.u) / data.sigma
            return prior.log_prob(A) - 0.5 * jnp.sum(r**2)

        # Bracket: the mode and a Laplace sd by a coarse scan, then the fine grid.
        coarse = np.linspace(0.78, 0.88, 41)
        lp = np.array([float(log_post(a)) for a in coarse])
        k = int(np.argmax(lp))
        h = coarse[1] - coarse[0]
        curvature = -(lp[k + 1] - 2 * lp[k] + lp[k - 1]) / h**2
        sd0 = 1.0 / np.sqrt(curvature)
        grid = np.linspace(coarse[k] - 6 * sd0, coarse[k] + 6 * sd0, 241)
        lp = np.array([float(log_post(a)) for a in grid])
        w = np.exp(lp - lp.max())
        z = np.trapezoid(w, grid)
        mean = np.trapezoid(w * grid, grid) / z
        sd = np.sqrt(np.trapezoid(w * (grid - mean) ** 2, grid) / z)
        out[name] = dict(mean=float(mean), sd=float(sd))
    return out


def run_job(job: str) -> dict:
    jax, jnp, np, calib = _setup()
    from calib._inference import experiments

    data = _data(calib, jnp, np)
    if job == "today":
        experiments._RTOL_RANGE = (1e-6, 1e-6)  # the tolerance before it followed the noise
        method = calib.NUTS(num_chains=2, num_warmup=200, num_samples=300)
    elif job == "nuts":
        method = calib.NUTS(num_chains=2, num_warmup=200, num_samples=300)
    elif job == "map":
        method = calib.MAP(num_draws=600)
    else:
        raise ValueError(job)
    start = time.perf_counter()
    fit = calib.fit(data, infer=("A",), known=dict(mu_s=TRUTH["mu_s"], b=TRUTH["b"]),
                    method=method, progress=False)
    wall = time.perf_counter() - start
    draws = np.asarray(fit.posterior["posterior"]["A"]).ravel()
    diag = fit.diagnostics
    return dict(job=job, wall_s=wall, timings=fit.timings, solves=fit.solves,
                draws=int(draws.size), mean=float(draws.mean()), sd=float(draws.std(ddof=1)),
                ess_bulk=float(min(diag["ess_bulk"].values())),
                pareto_k=(fit.importance or {}).get("pareto_k"), model=fit.models[0])


def main(args):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count="
               f"{os.cpu_count()}")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)

    def worker(name, cache=None):
        extra = {} if cache is None else dict(JAX_COMPILATION_CACHE_DIR=cache,
                                               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5")
        out = subprocess.run([sys.executable, __file__, "--worker", name], env=env | extra,
                             capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    ref = worker("reference")
    exact = ref["rtol 1e-9, n 32"]
    print("reference", ref, flush=True)
    rows = []
    for job in args.jobs:
        with tempfile.TemporaryDirectory() as cache:
            # cold: an empty persistent cache; warm: a fresh process with the cache (and
            # the stored programs) the cold one filled, as benchmarks/fit.py runs them.
            runs = [dict(worker(job, cache), start=s) for s in ("cold", "warm")]
        for row in runs:
            row["mean_shift_sd"] = (row["mean"] - exact["mean"]) / exact["sd"]
            row["sd_ratio"] = row["sd"] / exact["sd"]
            # The Monte Carlo error of a mean from ess_bulk draws, in sd.
            row["mc_error_sd"] = 1.0 / row["ess_bulk"] ** 0.5
            rows.append(row)
            print(f"{job} {row['start']}: {row['wall_s']:.1f} s, shift "
                  f"{row['mean_shift_sd']:+.3f} sd, sd ratio {row['sd_ratio']:.3f}, "
                  f"solves {row['solves'].get('inference')}", flush=True)
    lines = [
        "# Transient posterior: A from 30 start-up readings",
        "",
        f"Machine: {os.cpu_count()} cores (`benchmarks/transient_fit.py`). Exact posterior "
        f"(quadrature, rtol 1e-9, n 32): A = {exact['mean']:.5f} +- {exact['sd']:.5f}; at "
        f"today's tolerance (rtol 1e-6, n 24): {ref['rtol 1e-6, n 24 (today)']['mean']:.5f} "
        f"+- {ref['rtol 1e-6, n 24 (today)']['sd']:.5f}.",
        "",
        "| method | start | wall | compile | solves (inference) | draws | mean shift [sd] "
        "| sd / exact | MC error of the mean [sd] | Pareto k | tolerance |",
        "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        k = "" if r["pareto_k"] is None else f"{r['pareto_k']:.2f}"
        tol = r["model"].split("rtol ")[1].split(",")[0] if "rtol " in r["model"] else "1e-06"
        lines.append(
            f"| {r['job']} | {r['start']} | {r['wall_s']:.1f} s | "
            f"{r['timings'].get('compile', 0.0):.1f} s | {r['solves'].get('inference')} | "
            f"{r['draws']} | {r['mean_shift_sd']:+.3f} | {r['sd_ratio']:.3f} | "
            f"{r['mc_error_sd']:.3f} | {k} | {tol} |")
    md = "\n".join(lines) + "\n"
    print(md)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "transient_fit.json"), "w") as f:
            json.dump(dict(reference=ref, rows=rows), f, indent=2, default=float)
        with open(os.path.join(args.out, "transient_fit.md"), "w") as f:
            f.write(md)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--jobs", nargs="+", default=["today", "nuts", "map"])
    parser.add_argument("--out", default=None)
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = parser.parse_args()
    if a.worker == "reference":
        print(json.dumps(reference(), default=float))
    elif a.worker:
        print(json.dumps(run_job(a.worker), default=float))
    else:
        main(a)
