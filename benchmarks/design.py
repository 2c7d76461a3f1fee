"""Experiment-design benchmark: rank 100 candidates against a 1000-draw belief.

The belief is what a user has after one steady shear profile (the paper's first case,
A = 0.83, mu_s = 0.205, b = 1.35; 30 readings, 1 % noise): the MAP + Laplace posterior of
(A, mu_s, b), 1000 draws (the fit is not timed). The candidates are a grid of 100:

* shear: wall speed U = U0 x {1, 3, 10, 30, 100, 300, 1000, 3000} (inertial number at the
  wall ~2e-3 to ~3), wall pressure Pw0 x {1, 3}, with and without the wall stress
  (1 % noise), 10 or 30 readings: 64 candidates;
* channel: driving force G = {3, 4, 5, 6, 8, 10, 12, 15, 20} x 1e4 Pa/m, wall pressure
  Pw0 x {1, 0.5}, 10 or 30 readings: 36 candidates (some predict no flow: reported).

Timed in one process with 2 host devices (the draws split over the cores): the default
`calib.Fisher()` (256 of the draws, evenly thinned; the covariance from all 1000),
compile apart from solving; `calib.Fisher(draws=None)` (all 1000 draws); the default once
more (compiled: solving only); and how far the thinned ranking is from the full one.
Target: under 30 s, compile included.

Run: `python benchmarks/design.py [--out benchmarks/results]`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# One host device per core, before JAX is imported (the draws are split over them).
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                           + " --xla_force_host_platform_device_count=2")
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]  # not ./pinn.py


# The quiet-machine medians of the same two solves in benchmarks/results/forward.md (one
# steady solve, 30 heights): the shared machine's slowdown is measured against them.
_QUIET_MS = {"shear": 0.218, "channel": 0.609}


def _reference_ms(calib, jax, jnp, np):
    """Median ms of one jitted steady solve of each default scene, as forward.py times it."""
    import time as _time

    out = {}
    for name, scene, params in (("shear", calib.Shear(), dict(A=0.83, mu_s=0.205, b=1.35)),
                                ("channel", calib.Channel(),
                                 dict(A=0.48, mu_s=0.382, b=0.938))):
        y = jnp.linspace(0.0, scene.H, 30)
        fn = jax.jit(lambda A, scene=scene, params=params, y=y: calib.simulate(
            scene, dict(params, A=A), y, model="steady"))
        A = jnp.asarray(params["A"])
        jax.block_until_ready(fn(A))
        times = []
        for _ in range(60):
            start = _time.perf_counter()
            jax.block_until_ready(fn(A))
            times.append(_time.perf_counter() - start)
        out[name] = 1e3 * float(np.median(times))
    return out


def _spearman(a, b):
    import numpy as np

    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def main(argv=None):
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--out", default=os.path.join(_HERE, "results"))
    p.add_argument("--belief-draws", type=int, default=1000)
    args = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import calib

    truth = dict(A=0.83, mu_s=0.205, b=1.35)
    rng = np.random.default_rng(0)
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 32)[1:-1]
    u = np.asarray(calib.simulate(scene, truth, jnp.asarray(y)))
    sigma = 0.01 * np.abs(u).max()
    data = calib.Data(scene, y, u + sigma * rng.standard_normal(y.size), sigma=sigma)
    t = time.perf_counter()
    fit = calib.fit(data, infer=("A", "mu_s", "b"), method=calib.MAP(
        num_draws=args.belief_draws), check_identifiability=False, progress=False)
    fit_seconds = time.perf_counter() - t
    belief = calib.Belief.from_fit(fit)

    U0, Pw_shear = float(scene.U), float(scene.Pw)
    Pw_channel = float(calib.Channel().Pw)
    candidates = calib.design_grid(
        "shear", U=[U0 * f for f in (1, 3, 10, 30, 100, 300, 1000, 3000)],
        Pw=[Pw_shear, 3 * Pw_shear], wall_stress=[False, True], points=[10, 30],
        noise=0.01, wall_stress_noise=0.01)
    candidates += calib.design_grid(
        "channel", G=[f * 1e4 for f in (3, 4, 5, 6, 8, 10, 12, 15, 20)],
        Pw=[Pw_channel, 0.5 * Pw_channel], points=[10, 30], noise=0.01)
    assert len(candidates) == 100

    reference = [_reference_ms(calib, jax, jnp, np)]
    runs = {}
    for name, method in (("default (256 draws)", calib.Fisher()),
                         ("all 1000 draws", calib.Fisher(draws=None)),
                         ("default again (compiled)", calib.Fisher())):
        t, cpu = time.perf_counter(), time.process_time()
        table = calib.design(candidates, belief, method=method)
        wall = time.perf_counter() - t
        table.timings["cpu"] = time.process_time() - cpu
        table.timings["load_average"] = os.getloadavg()[0]
        runs[name] = (table, wall)
        print(f"{name}: {wall:.1f} s ({table.timings})", flush=True)

    reference.append(_reference_ms(calib, jax, jnp, np))
    # How much slower than quiet this shared machine ran the reference solves, before and
    # after (the mean over both scenes and both times).
    slowdown = float(np.mean([r[k] / _QUIET_MS[k] for r in reference for k in _QUIET_MS]))
    default, full = runs["default (256 draws)"][0], runs["all 1000 draws"][0]

    def gains(table):
        out = np.full(len(candidates), np.nan)
        for row in table.rows:
            out[row["index"]] = row["gain"]
        return out

    g_def, g_full = gains(default), gains(full)
    se = np.array([r["gain_se"] for r in sorted(default.rows, key=lambda r: r["index"])])
    scored = np.isfinite(g_def) & np.isfinite(g_full)
    top5 = len({r["index"] for r in default.rows[:5]} & {r["index"] for r in full.rows[:5]})
    agreement = {
        "spearman": _spearman(g_def[scored], g_full[scored]),
        "top5_shared": top5,
        "same_best": default.rows[0]["index"] == full.rows[0]["index"],
        "max_abs_diff": float(np.max(np.abs(g_def - g_full)[scored])),
        "max_diff_over_se": float(np.max((np.abs(g_def - g_full) / se)[scored])),
        # What the thinned choice loses, judged by all draws.
        "regret": float(np.nanmax(g_full) - g_full[default.rows[0]["index"]]),
        "unscored": int(np.sum(~np.isfinite(g_def))),
    }
    doc = {
        "machine": f"{os.cpu_count()} cores, {jax.device_count()} host devices, jax "
                   f"{jax.__version__}",
        "belief": {"draws": len(belief), "fit_seconds": fit_seconds,
                   "source": belief.source},
        "candidates": len(candidates),
        "runs": {name: {"wall": wall, **table.timings, "used_draws": table.belief["used"]}
                 for name, (table, wall) in runs.items()},
        "agreement": agreement,
        "reference_ms": reference, "quiet_reference_ms": _QUIET_MS, "slowdown": slowdown,
        "best": [{k: r[k] for k in ("label", "gain", "gain_se", "status")}
                 for r in default.rows[:5]],
    }
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "design.json"), "w") as f:
        json.dump(doc, f, indent=2, default=str)
    lines = [
        "# Experiment design: 100 candidates against a 1000-draw belief",
        "",
        f"Machine: {doc['machine']} (`benchmarks/design.py`). Belief: the MAP + Laplace "
        f"posterior of (A, mu_s, b) from one shear profile, {len(belief)} draws (fit "
        f"{fit_seconds:.1f} s, not timed). 64 shear + 36 channel candidates.",
        "",
        "The machine is shared: the same process timed one steady solve of each default "
        "scene before and after, as `benchmarks/forward.py` does, at "
        + ", ".join(f"{k} {r[k]:.3f} ms" for r in reference for k in r)
        + f" against the quiet medians {_QUIET_MS} ms: {slowdown:.1f} x slower. The last "
        "column divides the wall time by that factor (an estimate of a quiet machine).",
        "",
        "| run | draws used | wall [s] | compile [s] | solve [s] | score [s] | CPU [s] | "
        "load average | wall / slowdown [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, (table, wall) in runs.items():
        tm = table.timings
        lines.append(f"| {name} | {table.belief['used']} | {wall:.1f} | {tm['compile']:.1f} "
                     f"| {tm['solve']:.1f} | {tm['score']:.2f} | {tm['cpu']:.1f} | "
                     f"{tm['load_average']:.1f} | {wall / slowdown:.1f} |")
    lines += [
        "",
        f"Thinned (256) against all 1000 draws: Spearman {agreement['spearman']:.4f} over the "
        f"scored candidates, {agreement['top5_shared']} of the top 5 shared, same best: "
        f"{agreement['same_best']}; largest gain difference {agreement['max_abs_diff']:.3f} "
        f"nats ({agreement['max_diff_over_se']:.1f} of its Monte Carlo se); "
        f"{agreement['unscored']} candidates unscored (no flow at every draw); the thinned "
        f"best loses {agreement['regret']:.3f} nats against the best by all draws.",
        "",
        "Best five (default):",
        "",
        default.to_markdown(top=5),
    ]
    with open(os.path.join(args.out, "design.md"), "w") as f:
        f.write("\n".join(lines))
    default.plot(os.path.join(args.out, "design.png"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
