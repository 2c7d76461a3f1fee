"""`calib.fit_many`: many data sets, each calibrated as `calib.fit` would, fast.

A lab's series of runs, a DEM campaign over loads and speeds, simulation-based
calibration over hundreds of synthetic sets: many fits of few designs. Compilation is
what a first fit costs, and one fit's programs leave most of the machine idle, so:

* the data sets are grouped by design: their structure only (scene types and wall
  conditions, models, padded reading counts, what is inferred, priors, noise and slip
  models: `calib._inference.programs.design_key`), not their scene values, positions or
  times, which are arguments; each design compiles its programs once;
* within a design, the data sets run in batches of `batch_size`: every program runs once
  per batch, with a leading data-set axis (`jax.vmap`; `calib._inference.fit.run_jobs`). NUTS is
  batched on an accelerator for designs whose chains are (steady shear, one device);
  elsewhere, and on a CPU (where a batched transition costs the deepest tree of all the
  batch's chains), the NUTS fits run one after another, on programs compiled once;
* with an `executor` (a `dask.distributed.Client`, or any `concurrent.futures.Executor`)
  the batches are tasks on its workers, and each worker compiles each design it meets
  once. Workers that share a disk share the persistent compilation cache and the stored
  programs (`calib._forward.aot`) when this process has one switched on.

Reference for the distributed engine: Dask Development Team, "Dask: Library for dynamic
task scheduling" (2016), https://distributed.dask.org.
"""

from __future__ import annotations

import concurrent.futures
import time
from collections.abc import Sequence

import jax

from .._solve import require_float64
from .fit import experiments_of, make_job, plan_for, run_jobs
from .programs import design_key
from .results import Fit


def fit_many(datasets, *, infer=("A",), known=None, priors=None, method="map", seed=0,
             batch_size=64, executor=None, max_predictive=1000, check_identifiability=True,
             check_tension=True, progress=True) -> list[Fit]:
    """Calibrate many data sets, each as `calib.fit(data, ...)` would, batched by design.

    Args:
        datasets: a sequence of data sets, each what `calib.fit` takes (a `calib.Data`,
            a `calib.HStopData`, or a list of them for a joint fit of one material).
        infer, known, priors, method: as for `calib.fit`, the same for every data set.
        max_predictive, check_identifiability, check_tension: as for `calib.fit`.
        seed: data set i is fitted with seed `seed + i`.
        batch_size: data sets per batched call of each program (one compiled program per
            design and batch size; a short last batch is padded with repeats of its
            last data set, whose results are dropped, so that it reuses the program).
        executor: None (this process), a `dask.distributed.Client` (e.g.
            `Client(LocalCluster(n_workers=2, threads_per_worker=1))`, or
            `Client("tcp://scheduler:8786")` for a cluster), or any
            `concurrent.futures.Executor` whose workers are separate processes started
            by spawn (e.g. `ProcessPoolExecutor(2, mp_context=multiprocessing.get_context(
            "spawn"))`: a forked JAX process can deadlock). Each worker process turns on
            float64 itself, and, when this process has a persistent compilation cache,
            points its own at the same folder.
        progress: print a line per finished batch.

    Returns:
        One `calib.Fit` per data set, in the order given. `fit.timings` holds the fit's
        share of its batch's stages and `timings["batch"]`, the batch size.
    """
    require_float64("calib.fit_many")
    if isinstance(datasets, Sequence) is False or isinstance(datasets, str) or not datasets:
        raise ValueError("calib.fit_many: `datasets` must be a non-empty sequence of data "
                         "sets (each a calib.Data or a list of them)")
    entries = list(datasets)
    for i, entry in enumerate(entries):
        try:
            experiments_of(entry)
        except ValueError:
            raise ValueError(f"calib.fit_many: `datasets[{i}]` must be a calib.Data (or "
                             "calib.HStopData) or a non-empty list of them, got "
                             f"{type(entry).__name__}") from None
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"calib.fit_many: `batch_size` must be a positive integer, got "
                         f"{batch_size!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"calib.fit_many: `seed` must be an integer, got {seed!r}")
    options = dict(infer=infer, known=known, priors=priors, method=method,
                   max_predictive=max_predictive,
                   check_identifiability=check_identifiability, check_tension=check_tension)
    plan = plan_for(method, max_predictive=max_predictive,
                    check_identifiability=check_identifiability, check_tension=check_tension,
                    progress=False)
    # Group by design: the key of the programs each data set would compile.
    jobs = [make_job(entry, infer, known, priors, plan, seed + i)
            for i, entry in enumerate(entries)]
    groups: dict = {}
    for i, job in enumerate(jobs):
        key = design_key(job.experiments, job.infer, job.known, job.priors, plan.budget)
        groups.setdefault(key, []).append(i)
    workers = 1 if executor is None else _worker_count(executor)
    batches = []
    for members in groups.values():
        # Every worker busy: a design's data sets split over the workers when they are
        # fewer than a batch each.
        size = min(batch_size, max(1, -(-len(members) // workers)))
        batches.extend((members[k:k + size], size) for k in range(0, len(members), size))
    fits: list = [None] * len(entries)
    done, start = 0, time.perf_counter()

    def report(indices):
        nonlocal done
        done += len(indices)
        if progress:
            print(f"[calib.fit_many] {done}/{len(entries)} fits ({len(groups)} design(s)), "
                  f"{time.perf_counter() - start:.1f} s", flush=True)

    if executor is None:
        for members, size in batches:
            padded = members + [members[-1]] * (size - len(members))
            results = run_jobs([_copy(jobs[i]) if n >= len(members) else jobs[i]
                                for n, i in enumerate(padded)], plan)
            for i, result in zip(members, results, strict=False):
                fits[i] = result
            report(members)
        return fits

    cache = jax.config.jax_compilation_cache_dir
    futures = {}
    for members, size in batches:
        padded = members + [members[-1]] * (size - len(members))
        future = executor.submit(_fit_batch, [entries[i] for i in padded],
                                 [seed + i for i in padded], options, cache)
        futures[future] = members
    for future in _as_completed(executor, list(futures)):
        members = futures[future]
        for i, result in zip(members, future.result(), strict=False):
            fits[i] = result
        report(members)
    return fits


def _copy(job):
    """A padding job: the same data, results dropped (its own notes and timings)."""
    import dataclasses

    return dataclasses.replace(job, timings=dict(job.timings), notes=[], points={},
                               start_values=dict(job.start_values))


def _fit_batch(entries, seeds, options, cache) -> list[Fit]:
    """On a worker: float64 on, the caller's compilation cache shared, then one batch."""
    jax.config.update("jax_enable_x64", True)
    if cache and not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache)
    options = dict(options)
    infer, known, priors = options.pop("infer"), options.pop("known"), options.pop("priors")
    plan = plan_for(options.pop("method"), progress=False, **options)
    jobs = [make_job(entry, infer, known, priors, plan, s)
            for entry, s in zip(entries, seeds, strict=True)]
    return run_jobs(jobs, plan)


def _worker_count(executor) -> int:
    """How many tasks the executor runs at once (a Dask client: its workers' threads)."""
    info = getattr(executor, "scheduler_info", None)
    if callable(info):  # dask.distributed.Client
        scheduler: dict = info()  # type: ignore[assignment]
        workers = scheduler.get("workers", {})
        return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))
    if isinstance(executor, concurrent.futures.Executor):
        return max(1, int(getattr(executor, "_max_workers", 1)))
    raise ValueError("calib.fit_many: `executor` must be a dask.distributed.Client or a "
                     f"concurrent.futures.Executor, got {type(executor).__name__}")


def _as_completed(executor, futures):
    """The futures as they finish (Dask's own `as_completed` for a Dask client)."""
    if callable(getattr(executor, "scheduler_info", None)):
        from distributed import as_completed

        return as_completed(futures)
    return concurrent.futures.as_completed(futures)
