"""A user's first fit of a kind of experiment: what it compiles, in a fresh process.

Every kind of experiment a user brings (a scene, the parameters inferred, a noise
model) compiles its programs once; with no persistent cache (a fresh machine, a new
version of the library) that is most of the first fit. This benchmark runs each job in
a fresh process with the persistent cache off, `--runs` times, and reports the medians
of the fit's wall time, its compile seconds and each program's (`Programs.compile_log`).

`--baseline DIR` runs the same jobs against another checkout's `calib` (e.g. a `git
worktree` of an earlier commit) in the same invocation, alternating with this one, and
reports the ratios: the machine's speed drifts over minutes, so runs are interleaved.

Run: `python benchmarks/cold_fit.py [--runs N] [--baseline DIR] [--out DIR] [JOB ...]`.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(_HERE)
TRUTH = dict(A=0.83, mu_s=0.205, b=1.35)

# Each job: the code a user would run (after the readings), in a fresh process.
JOBS = {
    "shear_map_A": "calib.fit(shear, infer='A', known={'mu_s': 0.205, 'b': 1.35}, "
                   "method='map', check_tension=False, progress=False)",
    "joint_map_A_mu_s_b": "calib.fit([shear, channel], infer=('A', 'mu_s', 'b'), "
                          "method='map', check_tension=False, progress=False)",
    "shear_nuts_A": "calib.fit(shear, infer='A', known={'mu_s': 0.205, 'b': 1.35}, "
                    "method=calib.NUTS(num_warmup=200, num_samples=200, num_chains=2), "
                    "check_tension=False, progress=False)",
    "joint_nuts_A_mu_s_b": "calib.fit([shear, channel], infer=('A', 'mu_s', 'b'), "
                           "method=calib.NUTS(num_warmup=200, num_samples=200, "
                           "num_chains=2), check_tension=False, progress=False)",
}

_CHILD = """
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import calib
from calib._inference import programs as P
def readings(scene, seed):  # 20 readings with 1 % noise
    y = np.linspace(*scene.domain, 22)[1:-1]
    u = np.asarray(calib.simulate(scene, {truth}, y))
    sigma = 0.01 * np.abs(u).max()
    rng = np.random.default_rng(seed)
    return calib.Data(scene, y, u + sigma * rng.standard_normal(u.size), sigma=sigma)
shear, channel = readings(calib.Shear(U=8.8589e-05), 1), readings(calib.Channel(), 2)
start = time.perf_counter()
fit = {job}
wall = time.perf_counter() - start
log = {{}}
for programs in P._CACHE.values():
    for name, seconds in programs.compile_log.items():
        log[name] = log.get(name, 0.0) + seconds
print(json.dumps(dict(wall=wall, compile=fit.timings["compile"], programs=log,
                      A=float(fit.estimate["A"]))))
"""


def run_once(job: str, source: str) -> dict:
    """One fresh process fitting `job` with the `calib` of checkout `source`, no
    persistent cache."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["PYTHONPATH"] = source
    env["MPLBACKEND"] = "Agg"
    code = _CHILD.format(truth=TRUTH, job=JOBS[job])
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=source,
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"cold_fit: job {job!r} failed in {source}:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def summarise(runs: list[dict]) -> dict:
    names = sorted({n for r in runs for n in r["programs"]})
    return dict(wall=statistics.median(r["wall"] for r in runs),
                compile=statistics.median(r["compile"] for r in runs),
                programs={n: statistics.median(r["programs"].get(n, 0.0) for r in runs)
                          for n in names},
                A=runs[0]["A"], runs=len(runs))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("jobs", nargs="*", default=list(JOBS), help="jobs (default: all)")
    parser.add_argument("--runs", type=int, default=3, help="fresh processes per job")
    parser.add_argument("--baseline", help="another checkout's root folder")
    parser.add_argument("--out", default=os.path.join(_HERE, "results"))
    args = parser.parse_args(argv)
    unknown = set(args.jobs) - set(JOBS)
    if unknown:
        parser.error(f"no job named {sorted(unknown)}; jobs: {list(JOBS)}")
    if args.runs < 1:
        parser.error(f"--runs must be at least 1, got {args.runs}")
    sources = {"this": _ROOT} | ({"baseline": os.path.abspath(args.baseline)}
                                 if args.baseline else {})
    results = {}
    for job in args.jobs:
        runs = {label: [] for label in sources}
        for i in range(args.runs):
            for label, source in sources.items():  # interleaved: the machine drifts
                runs[label].append(run_once(job, source))
                r = runs[label][-1]
                print(f"[cold_fit] {job} {label} run {i + 1}: {r['wall']:.2f} s, compile "
                      f"{r['compile']:.2f} s", file=sys.stderr, flush=True)
        results[job] = {label: summarise(r) for label, r in runs.items()}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "cold_fit.json"), "w") as f:
        json.dump(results, f, indent=2)
    lines = ["| job | checkout | wall | compile | programs (compile s) |", "|---|---|---|---|---|"]
    for job, by in results.items():
        for label, s in by.items():
            programs = ", ".join(f"{n} {v:.2f}" for n, v in s["programs"].items())
            lines.append(f"| {job} | {label} | {s['wall']:.2f} s | {s['compile']:.2f} s | "
                         f"{programs} |")
        if "baseline" in by:
            lines.append(f"| {job} | ratio | {by['this']['wall'] / by['baseline']['wall']:.2f}"
                         f" | {by['this']['compile'] / by['baseline']['compile']:.2f} | |")
    text = (f"Medians of {args.runs} fresh processes per job, no persistent cache "
            "(`benchmarks/cold_fit.py`).\n\n" + "\n".join(lines) + "\n")
    with open(os.path.join(args.out, "cold_fit.md"), "w") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
