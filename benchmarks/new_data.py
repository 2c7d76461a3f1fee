"""New data sets, as users bring them: what a fit costs once its kind has compiled.

A user never repeats a design: every lab profile, DEM run or planned candidate has its
own reading positions, scene values and size. This benchmark fits, in one process, a
first data set of each kind of experiment (which compiles), then a *repeat* of it (the
same design, new noise: nothing to compile) and a stream of *new* data sets of the same
kind (readings moved, other H / Pw / U / phi / G, other reading counts, the four
`examples/dem` profiles, ...), each fit timed as a whole `calib.fit` call. Reported per
kind: the median repeat, the median new data set and their ratio (target: new <= 3x
repeat), with the compile seconds each fit reports.

Then the same in fresh processes that find the programs in the persistent store: each
fits a data set of a stored kind that no process has seen, and reports its compile time
and where its programs came from (`Fit.programs`: "loaded" means no tracing).

Then the import cost: `import calib` against the JAX stack it needs, in fresh
processes (medians).

Run: `python benchmarks/new_data.py [--out DIR] [--repeats N] [--kinds ...]`.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

# This folder holds benchmarks/pinn.py, which would shadow the `pinn` package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
_ROOT = os.path.dirname(_HERE)
DEM = os.path.join(_ROOT, "examples", "dem", "profiles")
KINDS = ("shear", "channel", "couette", "dem", "transient", "shear_nuts", "channel_nuts",
         "couette_nuts", "dem_nuts", "transient_nuts")
# NUTS of the kinds whose default run takes long here, at a smaller budget (the ratio of
# a new data set to a repeat is what is measured).
_SMALL_NUTS = dict(num_warmup=200, num_samples=300, num_chains=2)
TRUTH = dict(A=0.83, mu_s=0.205, b=1.35)


def _datasets(kind: str, rng):
    """(fit options, first data set, repeat data sets, new data sets) of one kind; a kind
    "<base>_nuts" is <base>'s data sets fitted by NUTS (the default `calib.NUTS()` for the
    steady single-parameter kinds, `_SMALL_NUTS` for the DEM and transient ones)."""
    import calib

    if kind.endswith("_nuts"):
        base = kind[:-len("_nuts")]
        options, first, repeat, new = _datasets(base, rng)
        small = base in ("dem", "transient")
        options = dict(options, method=calib.NUTS(**_SMALL_NUTS) if small else calib.NUTS())
        return options, first, repeat, new[:3]
    return _map_datasets(kind, rng)


def _map_datasets(kind: str, rng):
    import jax.numpy as jnp
    import numpy as np

    import calib

    def readings(scene, n=30, shift=0.0, t=None, lo=0.02, hi=0.98):
        y = np.linspace(lo, hi, n) * float(scene.H)
        y = y + shift * (y[1] - y[0])
        if t is None:
            u = np.asarray(calib.simulate(scene, TRUTH, jnp.asarray(y)))
            tt = None
        else:
            grid = np.asarray(calib.simulate(scene, TRUTH, jnp.asarray(y), jnp.asarray(t),
                                             model="quasistatic"))
            u = grid[np.arange(n) % len(t), np.arange(n)]
            tt = np.asarray(t)[np.arange(n) % len(t)]
        sigma = 0.01 * np.abs(u).max()
        return lambda: calib.Data(scene, y, u + sigma * rng.standard_normal(n), t=tt,
                                  sigma=sigma)

    known = dict(mu_s=TRUTH["mu_s"], b=TRUTH["b"])
    a_only = dict(infer=("A",), known=known, method=calib.MAP())
    if kind == "shear":
        sh = calib.Shear()
        first = readings(sh)
        new = [readings(sh, shift=0.25), readings(calib.Shear(H=1.03 * sh.H, Pw=0.9 * sh.Pw)),
               readings(sh, n=28), readings(calib.Shear(U=0.8 * sh.U), shift=-0.3),
               readings(calib.Shear(phi=0.58), n=25)]
        return dict(a_only), first, [first] * 3, new
    if kind == "channel":
        ch = calib.Channel()
        first = readings(ch)
        new = [readings(ch, shift=0.25), readings(calib.Channel(H=1.05 * ch.H)),
               readings(ch, n=26), readings(calib.Channel(G=1.1 * ch.G), shift=-0.3)]
        return a_only, first, [first] * 3, new
    if kind == "couette":
        cc = calib.Couette()
        lo, hi = cc.domain

        def couette(n=30, shift=0.0, scene=cc):
            lo, hi = scene.domain
            r = lo + (hi - lo) * np.linspace(0.05, 0.95, n)
            r = r + shift * (r[1] - r[0])
            u = np.asarray(calib.simulate(scene, TRUTH, jnp.asarray(r)))
            sigma = 0.01 * np.abs(u).max()
            return lambda: calib.Data(scene, r, u + sigma * rng.standard_normal(n),
                                      sigma=sigma)

        first = couette()
        new = [couette(shift=0.25), couette(n=27), couette(shift=-0.2)]
        return a_only, first, [first] * 3, new
    if kind == "dem":
        files = [os.path.join(DEM, f"{name}.csv")
                 for name in ("p10_slow", "p10_fast", "p30_slow", "p30_fast")]
        profiles = [calib.Data.read(f) for f in files]

        def noisy(d):  # the same design, readings redrawn within their error bars
            return lambda: calib.Data(d.scene, d.y, d.u + d.sigma * rng.standard_normal(
                len(d)), sigma=d.sigma, wall_stress=d.wall_stress,
                wall_stress_sigma=d.wall_stress_sigma)

        # MAP alone (no fall-back to NUTS where the Laplace correction cannot be
        # trusted): what is timed is one method, not a mix of MAP and NUTS fits.
        options = dict(infer=("A", "mu_s", "b"), method=calib.MAP(fallback="warn"))
        return options, noisy(profiles[0]), [noisy(profiles[0])] * 3, \
            [lambda d=d: d for d in profiles[1:]]
    if kind == "transient":
        sh = calib.Shear()
        times = np.linspace(0.01, 0.2, 6)
        first = readings(sh, t=times)
        new = [readings(sh, t=times, shift=0.25), readings(sh, t=times * 1.1),
               readings(calib.Shear(U=0.9 * sh.U), t=np.linspace(0.01, 0.2, 5), n=28)]
        return (dict(a_only, method=calib.MAP(num_draws=600, fallback="warn")), first,
                [first] * 3, new)
    raise ValueError(kind)


def _unseen(kind: str, rng):
    """(fit options, a data set of `kind` whose positions and scene values no other run
    of this benchmark used)."""
    import jax.numpy as jnp
    import numpy as np

    import calib

    options = _datasets(kind, rng)[0]
    if kind == "dem":
        d = calib.Data.read(os.path.join(DEM, "p30_fast.csv"))
        keep = slice(1, None)  # drop the first bin: 20 readings
        return options, lambda: calib.Data(
            d.scene, d.y[keep], d.u[keep], sigma=d.sigma[keep], wall_stress=d.wall_stress,
            wall_stress_sigma=d.wall_stress_sigma)
    sh = calib.Shear()
    scene = calib.Shear(H=1.07 * sh.H, U=1.1 * sh.U)
    n = 29
    y = (np.linspace(0.03, 0.97, n) + 0.004) * float(scene.H)
    t = None if kind != "transient" else np.linspace(0.012, 0.19, 6)[np.arange(n) % 6]
    if t is None:
        u = np.asarray(calib.simulate(scene, TRUTH, jnp.asarray(y)))
    else:
        grid = np.asarray(calib.simulate(scene, TRUTH, jnp.asarray(y),
                                         jnp.asarray(np.unique(t)), model="quasistatic"))
        u = grid[np.arange(n) % 6, np.arange(n)]
    sigma = 0.01 * np.abs(u).max()
    return options, lambda: calib.Data(scene, y, u + sigma * rng.standard_normal(n), t=t,
                                       sigma=sigma)


def _timed_fit(make, options):
    import calib

    data = make()
    start = time.perf_counter()
    fit = calib.fit(data, progress=False, seed=0, **options)
    seconds = time.perf_counter() - start
    return {"seconds": seconds, "compile": float(fit.timings.get("compile", 0.0)),
            "programs": dict(fit.programs),
            "estimate": {k: float(v) for k, v in fit.estimate.items()}}


def in_process(kinds, repeats: int) -> dict:
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(1)
    out = {}
    for kind in kinds:
        options, first, repeat, new = _datasets(kind, rng)
        row = {"first": _timed_fit(first, options)}
        row["repeat"] = [_timed_fit(m, options) for m in repeat[:repeats]]
        row["new"] = [_timed_fit(m, options) for m in new]
        rep = statistics.median(r["seconds"] for r in row["repeat"])
        nw = statistics.median(r["seconds"] for r in row["new"])
        row["summary"] = {"first_s": row["first"]["seconds"], "repeat_median_s": rep,
                          "new_median_s": nw, "new_max_s": max(r["seconds"] for r in row["new"]),
                          "ratio_median": nw / rep,
                          "new_compile_s": [round(r["compile"], 3) for r in row["new"]]}
        print(f"[new_data] {kind}: first {row['first']['seconds']:.1f} s, repeat {rep:.2f} s, "
              f"new {nw:.2f} s (max {row['summary']['new_max_s']:.2f} s), "
              f"ratio {nw / rep:.2f}, new compiles {row['summary']['new_compile_s']}",
              flush=True)
        out[kind] = row
    return out


def campaigns() -> dict:
    """`calib.fit_many` on the four `examples/dem` profiles (other H, Pw, U, readings):
    one batch, one compile; then `calib.design` on 100 shear candidates of random
    positions (10-14 readings) and wall speeds, and again on 100 others."""
    import jax.numpy as jnp
    import numpy as np

    import calib

    out = {}
    profiles = [calib.Data.read(os.path.join(DEM, f"{name}.csv"))
                for name in ("p10_slow", "p10_fast", "p30_slow", "p30_fast")]
    start = time.perf_counter()
    fits = calib.fit_many(profiles, infer=("A", "mu_s", "b"),
                          method=calib.MAP(fallback="warn"), check_identifiability=False)
    out["fit_many_dem"] = {
        "seconds": time.perf_counter() - start,
        "batches": sorted({int(f.timings.get("batch", 1)) for f in fits}),
        "compile_s": sum(float(f.timings["compile"]) for f in fits),
        "programs": fits[0].programs,
        "A": [float(f.estimate["A"]) for f in fits]}
    print(f"[new_data] fit_many on the 4 DEM profiles: {out['fit_many_dem']['seconds']:.1f} s, "
          f"batch sizes {out['fit_many_dem']['batches']}, compile "
          f"{out['fit_many_dem']['compile_s']:.1f} s", flush=True)

    scene = calib.Shear()
    rng = np.random.default_rng(3)
    y = np.linspace(0.0, float(scene.H), 32)[1:-1]
    u = np.asarray(calib.simulate(scene, TRUTH, jnp.asarray(y)))
    sigma = 0.01 * np.abs(u).max()
    fit = calib.fit(calib.Data(scene, y, u + sigma * rng.standard_normal(y.size),
                               sigma=sigma), infer=("A", "mu_s", "b"),
                    method=calib.MAP(num_draws=1000), check_identifiability=False,
                    progress=False)
    belief = calib.Belief.from_fit(fit)

    def candidates():
        made = []
        for _ in range(100):
            U = float(scene.U) * 10 ** rng.uniform(0, 1)
            n = int(rng.integers(10, 15))
            ys = np.sort(rng.uniform(0.02, 0.98, n)) * float(scene.H)
            made.append(calib.Candidate(calib.Shear(U=U), ys, noise=0.01))
        return made

    for label in ("design", "design_again"):
        start = time.perf_counter()
        table = calib.design(candidates(), belief, progress=False)
        out[label] = {"seconds": time.perf_counter() - start,
                      "compile_s": float(table.timings["compile"])}
        print(f"[new_data] calib.design, 100 new candidates ({label}): "
              f"{out[label]['seconds']:.1f} s, compile {out[label]['compile_s']:.1f} s",
              flush=True)
    return out


def fresh_process(kind: str) -> dict:
    """In a fresh process with a warm store: a data set of `kind` no process has seen
    (new positions and scene values), then a repeat of it."""
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(12345)
    options, unseen = _unseen(kind, rng)
    data = unseen()  # one data set, fitted twice: the second is the repeat
    a = _timed_fit(lambda: data, options)
    b = _timed_fit(lambda: data, options)
    return {"new": a, "repeat": b, "ratio": a["seconds"] / b["seconds"]}


def _import_seconds(statement: str, runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", statement], check=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    parser.add_argument("--fresh-kinds", nargs="*", default=["shear", "dem", "transient"])
    parser.add_argument("--import-runs", type=int, default=5)
    parser.add_argument("--no-campaigns", action="store_true")
    parser.add_argument("--store", default=None,
                        help="the compilation cache to use (default: a new temporary one)")
    parser.add_argument("--previous", default=None,
                        help="with --fresh-only: the JSON of a run whose store --store is")
    parser.add_argument("--fresh-only", action="store_true",
                        help="only the fresh-process and import sections, on --store")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print("RESULT " + json.dumps(fresh_process(args.worker)))
        return
    import jax

    cache = args.store or tempfile.mkdtemp(prefix="ngf-new-data-")
    jax.config.update("jax_compilation_cache_dir", cache)
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache)
    if args.fresh_only:
        with open(args.previous) as f:
            results = json.load(f)
        results["fresh"] = {}
        args.kinds = list(results["in_process"])
    else:
        results = {"in_process": in_process(args.kinds, args.repeats), "fresh": {}}
        if not args.no_campaigns:
            results["campaigns"] = campaigns()
    for kind in args.fresh_kinds:
        if kind not in args.kinds:
            continue
        proc = subprocess.run([sys.executable, __file__, "--worker", kind], env=env,
                              capture_output=True, text=True, check=True)
        line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
        row = json.loads(line[len("RESULT "):])
        results["fresh"][kind] = row
        print(f"[new_data] fresh process, {kind}: new {row['new']['seconds']:.2f} s (compile "
              f"{row['new']['compile']:.2f} s, programs {row['new']['programs']}), repeat "
              f"{row['repeat']['seconds']:.2f} s, ratio {row['ratio']:.2f}", flush=True)
    stack = "import jax, jax.numpy, numpyro, equinox, diffrax, optax"
    results["import"] = {
        "jax_stack_s": _import_seconds(stack, args.import_runs),
        "calib_s": _import_seconds("import calib", args.import_runs)}
    results["import"]["extra_s"] = results["import"]["calib_s"] - results["import"][
        "jax_stack_s"]
    print(f"[new_data] import: JAX stack {results['import']['jax_stack_s']:.2f} s, calib "
          f"{results['import']['calib_s']:.2f} s (+{results['import']['extra_s']:.2f} s)",
          flush=True)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "new_data.json"), "w") as f:
            json.dump(results, f, indent=1)
        _write_markdown(results, os.path.join(args.out, "new_data.md"))


def _write_markdown(results, path):
    lines = ["# New data sets after the first fit of their kind (benchmarks/new_data.py)", "",
             "Wall time of whole `calib.fit` calls, one process; medians.", "",
             "| kind | first fit (compiles) | repeat (same design) | new data sets | ratio "
             "new / repeat | compile s of each new fit |", "|---|---|---|---|---|---|"]
    for kind, row in results["in_process"].items():
        s = row["summary"]
        lines.append(f"| {kind} | {s['first_s']:.1f} s | {s['repeat_median_s']:.2f} s | "
                     f"{s['new_median_s']:.2f} s (max {s['new_max_s']:.2f}) | "
                     f"{s['ratio_median']:.2f} | {s['new_compile_s']} |")
    if results["fresh"]:
        lines += ["", "Fresh processes with a warm store, each fitting a data set no process "
                  "had seen:", "", "| kind | new data set | compile | programs | repeat in "
                  "that process | ratio |", "|---|---|---|---|---|---|"]
        for kind, row in results["fresh"].items():
            origins = sorted(set(row["new"]["programs"].values()))
            lines.append(f"| {kind} | {row['new']['seconds']:.2f} s | "
                         f"{row['new']['compile']:.2f} s | {', '.join(origins) or 'none'} | "
                         f"{row['repeat']['seconds']:.2f} s | {row['ratio']:.2f} |")
    camp = results.get("campaigns")
    if camp:
        many = camp["fit_many_dem"]
        lines += ["", f"`calib.fit_many` on the four `examples/dem` profiles (A, mu_s, b; MAP): "
                  f"{many['seconds']:.1f} s, batch sizes {many['batches']}, compile "
                  f"{many['compile_s']:.1f} s in all. `calib.design` on 100 shear candidates "
                  f"of random positions (10-14 readings) and wall speeds: "
                  f"{camp['design']['seconds']:.1f} s ({camp['design']['compile_s']:.1f} s "
                  f"compiling); on 100 other such candidates: "
                  f"{camp['design_again']['seconds']:.1f} s "
                  f"({camp['design_again']['compile_s']:.1f} s compiling)."]
    imp = results["import"]
    lines += ["", f"Import (fresh processes, median): the JAX stack {imp['jax_stack_s']:.2f} s, "
              f"`import calib` {imp['calib_s']:.2f} s: +{imp['extra_s']:.2f} s.", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))


if __name__ == "__main__":
    main()
