"""Shared helpers of the studies: the paper's cases, synthetic data, timing, tables.

Every study script imports this module, builds its data from `synthetic`, runs the
methods through `run_method` (which turns the toolkit's reported failures into table
rows instead of crashes) and writes its tables with `write_table` (CSV + markdown).
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import platform
import sys
import time
import traceback
import warnings

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:  # run as `python studies/x.py` from anywhere
    sys.path.insert(0, _ROOT)

import jax  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")

BUDGETS = ("tiny", "small", "full")

# docs/model.md, "Reference cases from the paper": Table 1 (true A, paper's estimate).
TABLE1 = [
    (dict(A=0.83, mu_s=0.205, b=1.35), 0.8307),
    (dict(A=0.84, mu_s=0.290, b=1.50), 0.8410),
    (dict(A=0.85, mu_s=0.245, b=1.35), 0.8498),
    (dict(A=1.03, mu_s=0.145, b=1.20), 1.0314),
    (dict(A=1.05, mu_s=0.106, b=1.25), 1.0492),
]
FORWARD = [dict(A=0.97, mu_s=0.145, b=1.20), dict(A=1.05, mu_s=0.106, b=1.25)]
CHANNEL = dict(A=0.48, mu_s=0.382, b=0.938)  # paper's inverse estimate: 0.476
CHANNEL_PAPER = 0.476
DPI = 100


def setup():
    """Entry-point configuration (never done at import, STYLE.md): float64 on."""
    jax.config.update("jax_enable_x64", True)


def parser(doc, default_out):
    import argparse

    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--budget", choices=BUDGETS, default="small",
                   help="tiny: smoke test (seconds, numbers meaningless); small: a "
                        "2-core laptop in minutes; full: the paper-sized budgets")
    p.add_argument("--out", default=default_out, help="output folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scheduler", default=None,
                   help="fan the replicate fits of one design out with calib.fit_many: a "
                        "Dask scheduler's address (tcp://host:8786), or local:N for a "
                        "LocalCluster of N worker processes on this machine")
    return p


@contextlib.contextmanager
def executor(scheduler):
    """A `dask.distributed.Client` for `--scheduler` (None: none, the fits run here one
    after another), closed on exit; "local:N" starts a LocalCluster of N processes with
    one thread each."""
    if not scheduler:
        yield None
        return
    try:
        import distributed
    except ImportError:
        raise SystemExit("--scheduler needs dask.distributed: pip install -e '.[dask]'") \
            from None
    if scheduler.startswith("local:"):
        workers = int(scheduler.split(":", 1)[1])
        with distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                      processes=True, dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            yield client
        return
    with distributed.Client(scheduler) as client:
        yield client


def say(*msg):
    print("[studies]", *msg, flush=True)


def machine():
    return (f"{platform.machine()} {os.cpu_count()} cores, jax {jax.__version__}, "
            f"{jax.devices()[0].platform}")


def heights(scene, n):
    """n interior heights, evenly spread (the walls themselves carry no information)."""
    import numpy as np

    return np.linspace(0.0, float(scene.H), n + 2)[1:-1]


def synthetic(scene, params, n=30, noise=0.0, seed=0, t=None, y=None):
    """`calib.Data` from the spectral solution at n heights (and times t), with Gaussian
    noise of `noise` x peak speed (sigma given to the fit; a clean set gets a sigma of
    1e-4 x peak so the likelihood stays proper)."""
    import jax.numpy as jnp
    import numpy as np

    import calib

    y = heights(scene, n) if y is None else np.asarray(y, float)
    if t is None:
        u = np.asarray(calib.simulate(scene, params, jnp.asarray(y)))
        tt = None
    else:
        t = np.asarray(t, float)
        grid = np.asarray(calib.simulate(scene, params, jnp.asarray(y), jnp.asarray(t)))
        # one reading per (t, y) pair, flattened
        T, Y = np.meshgrid(t, y, indexing="ij")
        y, tt, u = Y.ravel(), T.ravel(), grid.ravel()
    peak = float(np.max(np.abs(u)))
    sigma = max(noise, 1e-4) * peak
    rng = np.random.default_rng(seed)
    u_obs = u + (noise * peak * rng.standard_normal(u.shape) if noise > 0 else 0.0)
    return calib.Data(scene, y, u_obs, t=tt, sigma=sigma)


def known_of(params, infer):
    return {k: v for k, v in params.items() if k not in infer and k in ("A", "mu_s", "b")}


_REPORTED = None


def reported_errors():
    """The failures the toolkit reports by design (recorded as findings)."""
    global _REPORTED
    if _REPORTED is None:
        import equinox as eqx

        import calib

        _REPORTED = (calib.NotIdentifiableError, calib.PinnCollapseError,
                     eqx.EquinoxRuntimeError, RuntimeError, FloatingPointError)
    return _REPORTED


def free_compiled_if_many(limit=20000):
    """`calib.clear_caches()` once this process holds `limit` memory maps: a study fits
    and trains hundreds of programs, and the kernel caps maps at vm.max_map_count."""
    import calib

    try:
        with open("/proc/self/maps") as f:
            count = sum(1 for _ in f)
    except OSError:
        return
    if count > limit:
        calib.clear_caches()


def method_object(method, nuts=None, pinn=None, point="map"):
    """The `calib.fit` method object of a study's budget dicts: `nuts` holds num_warmup,
    num_samples, num_chains (for "map": num_samples * num_chains draws), `pinn` the
    calib.PINN options, `point` "pinn" to start from the PINN's estimate."""
    import calib

    nuts = nuts or {}
    warmup, samples = nuts.get("num_warmup", 200), nuts.get("num_samples", 200)
    chains = nuts.get("num_chains", 2)
    start = calib.PINN(**(pinn or {})) if (method == "pinn" or point == "pinn") else None
    if method == "pinn":
        return start
    if method == "map":
        return calib.MAP(num_draws=samples * chains, start=start)
    return calib.NUTS(num_warmup=warmup, num_samples=samples, num_chains=chains,
                      start=start or calib.MAP())


def run_method(data, method, infer=("A",), known=None, *, nuts=None, pinn=None, seed=0,
               prob=0.94, point="map"):
    """Fit with one method; return a flat row (estimate, sd, interval, seconds, status).

    A failure the toolkit reports (NotIdentifiableError, PinnCollapseError, a solver
    failure) becomes the row's `status`; its message is kept in `message`.
    """

    import calib

    free_compiled_if_many()
    nuts = nuts or {}
    kw = dict(infer=infer, known=known, method=method_object(method, nuts, pinn, point),
              seed=seed, progress=False)
    row = dict(method=method if point == "map" else f"{method} (from pinn)")
    start = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fit = calib.fit(data, **kw)
    except reported_errors() as err:
        row.update(seconds=time.perf_counter() - start, status=type(err).__name__,
                   message=_one_line(err))
        return row, None
    return _row(row, fit, method, infer, prob, time.perf_counter() - start, caught), fit


def run_many(datasets, method, infer=("A",), known=None, *, nuts=None, pinn=None, seed=0,
             prob=0.94, point="map", executor=None):
    """`run_method` on each of `datasets` (one design), all in one `calib.fit_many` call
    (data set i with seed + i, as `run_method` would be given): batched here, or on the
    workers of `executor`. A row's seconds are then its fit's share of its batch's wall
    time (`fit.timings["total"]`). A reported failure fails the call: the data sets then
    run one by one through `run_method`, which records it per row."""
    import calib

    free_compiled_if_many()
    kw = dict(infer=infer, known=known, method=method_object(method, nuts, pinn, point),
              seed=seed, progress=False)
    label = dict(method=method if point == "map" else f"{method} (from pinn)")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fits = calib.fit_many(list(datasets), executor=executor, **kw)
    except reported_errors():
        return [run_method(d, method, infer, known, nuts=nuts, pinn=pinn, seed=seed + i,
                           prob=prob, point=point) for i, d in enumerate(datasets)]
    return [(_row(dict(label), fit, method, infer, prob, float(fit.timings["total"]),
                  caught), fit) for fit in fits]


def _row(row, fit, method, infer, prob, seconds, caught):
    """The flat row of a finished fit (`run_method`)."""
    import numpy as np

    row["seconds"] = seconds
    row["compile_s"] = float(fit.timings.get("compile", math.nan))
    post = fit.posterior["posterior"].to_dataset()
    for name in infer:
        draws = np.asarray(post[name]).ravel()
        row[name] = float(fit.estimate[name])
        if method == "pinn":
            row[f"{name}_sd"] = row[f"{name}_lo"] = row[f"{name}_hi"] = math.nan
        else:
            lo, hi = fit.interval(name, prob)
            row.update({f"{name}_sd": float(np.std(draws)), f"{name}_lo": lo,
                        f"{name}_hi": hi})
    diag = fit.diagnostics
    row["rhat"] = max(diag["rhat"].values()) if method == "nuts" else math.nan
    row["divergences"] = diag["divergences"]
    ok = diag["ok"] and (method != "pinn" or fit.pinn is None or fit.pinn.converged)
    row["status"] = "ok" if ok else "flagged"
    notes = [diag["verdict"]] if diag["verdict"] != "all checks passed" else []
    notes += [_one_line(w.message) for w in caught
              if "NegligibleGradient" in type(w.message).__name__]
    row["message"] = "; ".join(notes)
    return row


def _one_line(err, limit=240):
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def fmt(v):
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        if v == 0 or 1e-3 <= abs(v) < 1e4:
            return f"{v:.4g}"
        return f"{v:.2e}"
    return str(v).replace("|", "/")


def write_table(out, name, rows, columns=None, title=None, notes=None):
    """Write rows (dicts) as out/name.csv and out/name.md; return the markdown text."""
    os.makedirs(out, exist_ok=True)
    if columns is None:
        columns = []
        for r in rows:
            columns += [k for k in r if k not in columns]
    with open(os.path.join(out, f"{name}.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c, "") for c in columns})
    lines = [f"## {title or name}", ""] if title else []
    lines += ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    if notes:
        lines += ["", notes]
    text = "\n".join(lines) + "\n"
    with open(os.path.join(out, f"{name}.md"), "w") as f:
        f.write(text)
    return text


def savefig(fig, out, name):
    import matplotlib.pyplot as plt

    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, f"{name}.png")
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def guarded(label, fn, *args, **kwargs):
    """Call fn; a reported failure returns (None, 'ErrorName: message')."""
    try:
        return fn(*args, **kwargs), "ok"
    except reported_errors() as err:
        say(f"{label}: {type(err).__name__}")
        return None, f"{type(err).__name__}: {_one_line(err)}"


def log_exception(label):
    say(f"{label}: unexpected failure\n" + traceback.format_exc())
