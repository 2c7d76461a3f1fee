"""Many fits: batched fits on one device, Dask fan-out, and SBC (`calib.fit_many`).

Jobs (each in a fresh process; compile time reported apart from run time):
  * map: 1000 data sets of one design (the paper's first shear case, 30 readings with 1 %
    noise, A only, `calib.MAP()` defaults) by `calib.fit_many` in batches of 64, against
    the serial loop of `calib.fit` (its rate over 100 warm fits).
  * dask: 256 such data sets on a Dask LocalCluster of 1 and of 2 worker processes (one
    thread each), batches of 32, after every worker has fitted one batch (`Client.run`:
    each compiles or loads its programs); against the same 256 in this process. The
    three arms take turns ROUNDS times and their medians are reported (this machine's
    speed drifts by ~10 % between minutes), and the 2-over-1 ratio is the median of the
    rounds' ratios. Also the per-fit overhead of the fan-out, Dask's and a spawned
    one-process ProcessPoolExecutor's.
    The job reports how many cores this process keeps busy while it fits;
  * ceiling: the machine's own scaling, two processes side by side over one, for work
    that shares nothing (a pure Python loop; dense linear solves, one BLAS thread each);
  * dask_one_core: the one-worker run again with this job's processes (client,
    scheduler, worker) held to one core, the per-core baseline a cluster of one worker
    per core scales from;
  * sbc: `calib.sbc` of 300 data sets (NUTS, 2 chains x 500 draws after 300 warm-up,
    steady shear, A only; the design of benchmarks/sbc.py) one fit after another in this
    process (today's serial run) and on a LocalCluster of 2 workers (batches of 10); on
    a CPU the batched path runs NUTS fits one after another too (`calib.fit_many`);
    same seeds, so the same data sets; coverage of both, compile time included.

Run: `python benchmarks/many.py [--jobs map dask sbc] [--out DIR]`.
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

KNOWN = dict(mu_s=0.205, b=1.35)
ROUNDS = 3  # timed runs of each Dask arm, taking turns (medians reported)


def _datasets(n, seed=0):
    import jax.numpy as jnp
    import numpy as np

    import calib

    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 32)[1:-1]
    u = np.asarray(calib.simulate(scene, dict(A=0.83, **KNOWN), jnp.asarray(y)))
    sigma = 0.01 * float(u.max())
    rng = np.random.default_rng(seed)
    return [calib.Data(scene, y, u + sigma * rng.standard_normal(u.shape), sigma=sigma)
            for _ in range(n)]


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def job_map() -> dict:
    import calib

    data = _datasets(1000)
    batch = 64
    _, first_batched = _timed(lambda: calib.fit_many(data[:batch], known=KNOWN,
                                                     batch_size=batch, progress=False))
    fits, batched = _timed(lambda: calib.fit_many(data, known=KNOWN, batch_size=batch,
                                                  progress=False))
    _, first_serial = _timed(lambda: calib.fit(data[0], known=KNOWN, method="map",
                                               progress=False))
    n_serial = 100
    serial_fits, serial = _timed(lambda: [calib.fit(d, known=KNOWN, method="map", seed=i,
                                                    progress=False)
                                          for i, d in enumerate(data[:n_serial])])
    gap = max(abs(f.mode["A"] - s.mode["A"]) / s.mode["A"]
              for f, s in zip(fits, serial_fits, strict=False))
    return dict(job="map", datasets=len(data), batch=batch,
                batched_first_call_s=first_batched, batched_s=batched,
                batched_fits_per_s=len(data) / batched,
                serial_first_fit_s=first_serial, serial_fits=n_serial, serial_s=serial,
                serial_fits_per_s=n_serial / serial,
                speedup=(len(data) / batched) / (n_serial / serial),
                max_relative_mode_gap=gap)


def _cpu_seconds() -> float:
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _warm_up(data):
    """On a Dask worker (`Client.run`): one batch of the job's fits in that worker's
    process, compiling or loading the design's programs there (the worker inherits the
    job's compilation cache through JAX_COMPILATION_CACHE_DIR)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import calib

    calib.fit_many(data, known=KNOWN, batch_size=len(data), progress=False)
    return len(data)


def _pin_to_core(dask_worker=None):
    """On a Dask worker (`Client.run`): hold every thread of this process (XLA's pools
    included) to one core, the worker's own (its name modulo the cores this process may
    use). Unpinned, each worker's XLA threads roam both cores and the two workers
    preempt each other's."""
    cores = sorted(os.sched_getaffinity(0))
    core = cores[int(dask_worker.name) % len(cores)]
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), {core})
        except OSError:  # a thread that ended meanwhile
            pass
    return core


def job_dask(worker_counts=(1, 2), rounds=ROUNDS, pinned=False) -> dict:
    import contextlib

    import distributed
    import numpy as np

    import calib

    data = _datasets(256)
    batch = 32
    out = dict(job="dask", datasets=len(data), batch=batch, rounds=rounds,
               cores=len(os.sched_getaffinity(0)))
    calib.fit_many(data[:batch], known=KNOWN, batch_size=batch, progress=False)
    with contextlib.ExitStack() as stack:
        clients = {}
        for workers in worker_counts:
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address=None))
            client = stack.enter_context(distributed.Client(cluster))
            # Every worker compiles (or loads) its programs before the timing: a warm-up
            # through fit_many leaves its batches to whichever workers the scheduler
            # picks, and a worker that got none compiled inside a timed run.
            if pinned:
                out[f"workers_{workers}_cores"] = sorted(client.run(_pin_to_core).values())
            _, out[f"workers_{workers}_warm_up_s"] = _timed(lambda c=client: c.run(
                _warm_up, data[:batch]))
            if pinned:  # threads started since (by the warm-up) are held too
                client.run(_pin_to_core)
            clients[workers] = client
        # The arms take turns, `rounds` times: this machine's speed drifts by ~10 %
        # between minutes, and a ratio within one round sees the same drift.
        walls: dict = {"in_process": []} | {f"workers_{w}": [] for w in worker_counts}
        cores = []
        for _ in range(rounds):
            cpu = _cpu_seconds()
            _, wall = _timed(lambda: calib.fit_many(data, known=KNOWN, batch_size=batch,
                                                    progress=False))
            walls["in_process"].append(wall)
            cores.append((_cpu_seconds() - cpu) / wall)
            for workers, client in clients.items():
                walls[f"workers_{workers}"].append(_timed(lambda c=client: calib.fit_many(
                    data, known=KNOWN, batch_size=batch, executor=c, progress=False))[1])
    out["in_process_cores"] = float(np.median(cores))
    for arm, w in walls.items():
        out[arm] = dict(walls_s=w, wall_s=float(np.median(w)),
                        fits_per_s=len(data) / float(np.median(w)))
    if "workers_2" in out:
        ratios = np.divide(walls["workers_1"], walls["workers_2"])
        out["two_over_one_rounds"] = ratios.tolist()
        out["two_over_one"] = float(np.median(ratios))
    out["in_process_s"] = out["in_process"]["wall_s"]
    out["overhead_per_fit_s"] = float(np.median(np.subtract(walls["workers_1"],
                                                            walls["in_process"]))) / len(data)
    if worker_counts == (1, 2) and not pinned:
        # The same fan-out through a plain spawned process pool: what Dask's worker adds.
        import concurrent.futures
        import multiprocessing

        with concurrent.futures.ProcessPoolExecutor(
                1, mp_context=multiprocessing.get_context("spawn")) as pool:
            calib.fit_many(data[:batch], known=KNOWN, batch_size=batch, executor=pool,
                           progress=False)
            _, out["pool_1_s"] = _timed(lambda: calib.fit_many(
                data, known=KNOWN, batch_size=batch, executor=pool, progress=False))
    return out


def job_dask_pinned() -> dict:
    """The dask job with each worker's threads held to a core of its own."""
    return dict(job_dask(pinned=True), job="dask_pinned")


def job_dask_one_core() -> dict:
    # Set before the cluster starts: its processes inherit the mask.
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    return dict(job_dask(worker_counts=(1,)), job="dask_one_core")


def _busy_loop(n: int) -> int:
    """Pure Python integer arithmetic: no memory traffic, no library threads."""
    total = 0
    for i in range(n):
        total += i * i % 7
    return total


def _solve_loop(n: int) -> int:
    """Dense 200 x 200 linear solves (numpy, one BLAS thread)."""
    import numpy as np

    a = np.random.default_rng(0).standard_normal((200, 200))
    for _ in range(n):
        np.linalg.solve(a, a)
    return n


def job_ceiling() -> dict:
    """The machine's own scaling: one process's throughput against two processes side by
    side, for work that shares nothing (a pure Python loop, dense linear solves with one
    BLAS thread each). Two workers cannot scale past what these do."""
    import multiprocessing

    out = dict(job="ceiling", cores=len(os.sched_getaffinity(0)))
    for fn, n in ((_busy_loop, 20_000_000), (_solve_loop, 3000)):
        ratios = []
        with multiprocessing.get_context("spawn").Pool(2) as pool:
            pool.map(fn, [10, 10])
            for _ in range(ROUNDS):
                _, one = _timed(lambda fn=fn, n=n: fn(n))
                _, two = _timed(lambda fn=fn, n=n: pool.map(fn, [n, n]))
                ratios.append(2 * one / two)
        out[fn.__name__.strip("_")] = sorted(ratios)[len(ratios) // 2]
    return out


def job_sbc() -> dict:
    import numpy as np

    import calib

    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 32)[1:-1]
    import distributed

    method = calib.NUTS(num_chains=2, num_warmup=300, num_samples=500)
    out = dict(job="sbc", datasets=300)

    def run(name, batch, executor=None):
        result, wall = _timed(lambda: calib.sbc(
            scene, y, known=KNOWN, n_datasets=300, prob=0.9, seed=0, method=method,
            batch_size=batch, executor=executor, progress=False))
        out[name] = dict(batch=batch, wall_s=wall, coverage90=result.coverage["A"],
                         rank_uniformity_p=result.rank_uniformity()["A"],
                         false_alarms=int(result.misfit_flagged.sum()),
                         ranks=[float(r) for r in np.asarray(result.rank["A"])])

    run("serial", 1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        run("dask_2_workers", 10, client)
    out["speedup"] = out["serial"]["wall_s"] / out["dask_2_workers"]["wall_s"]
    out["largest_rank_gap"] = float(np.max(np.abs(np.subtract(out["serial"]["ranks"],
                                                              out["dask_2_workers"]["ranks"]))))
    return out


JOBS = {"map": job_map, "ceiling": job_ceiling, "dask": job_dask,
        "dask_pinned": job_dask_pinned, "dask_one_core": job_dask_one_core, "sbc": job_sbc}


def _each(arm) -> str:
    return ", ".join(f"{w:.1f}" for w in arm["walls_s"])


def _markdown(rows) -> str:
    lines = []
    for r in rows:
        if r["job"] == "map":
            lines += ["| batched MAP | value |", "|---|---|",
                      f"| data sets | {r['datasets']} (batches of {r['batch']}) |",
                      f"| first batched call (compiles; {r['batch']} fits) | "
                      f"{r['batched_first_call_s']:.1f} s |",
                      f"| batched, warm | {r['batched_s']:.1f} s, "
                      f"{r['batched_fits_per_s']:.0f} fits/s |",
                      f"| serial first fit (compiles) | {r['serial_first_fit_s']:.1f} s |",
                      f"| serial, warm ({r['serial_fits']} fits) | {r['serial_s']:.1f} s, "
                      f"{r['serial_fits_per_s']:.1f} fits/s |",
                      f"| speed-up (target >= 20x) | {r['speedup']:.2f}x |",
                      f"| largest relative gap of a mode to its serial fit | "
                      f"{r['max_relative_mode_gap']:.1e} |", ""]
        elif r["job"] == "ceiling":
            lines += [f"The machine's own scaling ({r['cores']} cores), two processes side by "
                      f"side over one, median of {ROUNDS}: a pure Python loop "
                      f"{r['busy_loop']:.2f}x, dense 200 x 200 solves (one BLAS thread) "
                      f"{r['solve_loop']:.2f}x: the ceiling two workers scale under.", ""]
        elif r["job"] in ("dask", "dask_pinned", "dask_one_core"):
            where = f"{r['cores']} core(s)" + {
                "dask": "", "dask_one_core": ", every process held to one",
                "dask_pinned": ", each worker held to a core of its own"}[r["job"]]
            rounds = r.get("rounds", 1)
            lines += [f"| Dask LocalCluster ({where}) | warm-up call | 256 fits: median of "
                      f"{rounds} (each) | fits/s |", "|---|---|---|---|",
                      f"| this process ({r['in_process_cores']:.2f} cores busy) | | "
                      f"{r['in_process_s']:.1f} s ({_each(r['in_process'])}) | "
                      f"{r['datasets'] / r['in_process_s']:.1f} |"]
            for w in (1, 2):
                if f"workers_{w}" not in r:
                    continue
                e = r[f"workers_{w}"]
                lines.append(f"| {w} worker(s) | {r[f'workers_{w}_warm_up_s']:.1f} s | "
                             f"{e['wall_s']:.1f} s ({_each(e)}) | {e['fits_per_s']:.1f} |")
            lines.append("")
            if "two_over_one" in r:
                lines.append(f"2 workers / 1 worker: {r['two_over_one']:.2f}x, the median of "
                             "the rounds' ratios ("
                             + ", ".join(f"{x:.2f}" for x in r["two_over_one_rounds"])
                             + "; target >= 1.7x).")
            lines += [f"Fan-out overhead {1e3 * r['overhead_per_fit_s']:.1f} ms per fit (one "
                      "worker against this process)."]
            if "pool_1_s" in r:
                lines.append(f"A spawned ProcessPoolExecutor of one process: "
                             f"{r['pool_1_s']:.1f} s, "
                             f"{1e3 * (r['pool_1_s'] - r['in_process_s']) / r['datasets']:.1f}"
                             " ms per fit over this process.")
            lines.append("")
            free = next((q for q in rows if q["job"] == "dask" and "workers_1" in q), None)
            if r["job"] == "dask_pinned" and free is not None:
                lines += [f"2 pinned workers / 1 worker left free (the dask job): "
                          f"{r['workers_2']['fits_per_s'] / free['workers_1']['fits_per_s']:.2f}x"
                          " (the runs are minutes apart).", ""]
            two = next((q for q in rows if q["job"] == "dask" and "workers_2" in q), None)
            if r["job"] == "dask_one_core" and two is not None:
                lines += [f"2 workers on 2 cores / 1 worker on one core: "
                          f"{two['workers_2']['fits_per_s'] / r['workers_1']['fits_per_s']:.2f}x"
                          " (the per-core scaling).", ""]
        elif r["job"] == "sbc":
            lines += ["| SBC, 300 data sets, NUTS | wall | 90 % coverage | rank uniformity p |"
                      " misfit false alarms |", "|---|---|---|---|---|"]
            for name in ("serial", "dask_2_workers"):
                e = r[name]
                lines.append(f"| {name.replace('_', ' ')} (batch {e['batch']}) | "
                             f"{e['wall_s']:.0f} s | {e['coverage90']:.1%} | "
                             f"{e['rank_uniformity_p']:.2f} | {e['false_alarms']} |")
            lines += ["", f"speed-up {r['speedup']:.2f}x; largest difference between the "
                      f"two runs' ranks of one data set: {r['largest_rank_gap']:.2g}", ""]
    return "\n".join(lines)


def main(args):
    rows = []
    for job in args.jobs:
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache,
                       JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5")
            if job == "ceiling":  # one BLAS thread per process
                env |= dict(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
            out = subprocess.run([sys.executable, __file__, "--worker", job], env=env,
                                 capture_output=True, text=True)
            if out.returncode:
                print(out.stderr[-3000:], file=sys.stderr)
                raise SystemExit(f"job {job} failed")
            row = json.loads(out.stdout.strip().splitlines()[-1])
            print(json.dumps(row), flush=True)
            rows.append(row)
    if args.out and os.path.exists(os.path.join(args.out, "many.json")):
        # Jobs not rerun keep their earlier rows (in the usual order).
        with open(os.path.join(args.out, "many.json")) as f:
            kept = {r["job"]: r for r in json.load(f)}
        kept.update({r["job"]: r for r in rows})
        rows = [kept[j] for j in JOBS if j in kept]
    md = _markdown(rows)
    print(md)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "many.json"), "w") as f:
            json.dump(rows, f, indent=2)
        with open(os.path.join(args.out, "many.md"), "w") as f:
            f.write(md + "\n")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", nargs="+", default=list(JOBS))
    parser.add_argument("--out", default=None)
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = parser.parse_args()
    if a.worker:
        import jax

        jax.config.update("jax_enable_x64", True)
        print(json.dumps(JOBS[a.worker](), default=float))
    else:
        main(a)
