"""Forward-solver benchmark: calib's spectral solvers against an independent SciPy baseline.

Measures, after compilation (compile time reported on its own):
  * steady solve of the default shear scene (the paper's first case);
  * steady value-and-gradient of a Gaussian log-likelihood with respect to A
    (30 velocity points), the inner loop of a gradient-based sampler;
  * a quasi-static transient over the start-up, t from 0 to 0.2 s (20 save times,
    30 heights), at <= 1e-6 relative accuracy;
and in the same process the same jobs with SciPy (`solve_bvp`; finite differences +
`solve_ivp` BDF; the gradient by central differences) at the same accuracy: the cheapest
setting tried that reaches 1e-6 relative error (SciPy's transient is given both as plain
second-order finite differences and Richardson-extrapolated to fourth order). Accuracy is
measured against calib at higher resolution and tighter tolerance, which the tests check
against SciPy to ~1e-9. The channel
scene is measured too (same jobs).

Run: `python benchmarks/forward.py [--repeats 20] [--out DIR]`. Medians are quoted;
ratios are SciPy time over calib time, from this one run on this one machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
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

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from scipy_reference import quasistatic_fd, steady_bvp  # noqa: E402

TARGET = 1e-6  # relative accuracy every method is asked for

CASES = {
    "shear": (calib.Shear(), dict(A=0.83, mu_s=0.205, b=1.35)),
    "channel": (calib.Channel(), dict(A=0.48, mu_s=0.382, b=0.938)),
}


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def _compiled(fn, *args):
    """jit fn and run it once; return (jitted fn, seconds of that first call).

    The first call traces and compiles; the jitted function then dispatches through
    JAX's fast path (an AOT `Compiled` object would add Python overhead to every call).
    """
    jitted = jax.jit(fn)
    start = time.perf_counter()
    jax.block_until_ready(jitted(*args))
    return jitted, time.perf_counter() - start


def bench_scene(name, repeats, fd_cells):
    scene, params = CASES[name]
    y = jnp.linspace(0.0, scene.H, 30)
    t = jnp.linspace(0.0, 0.2, 21)[1:]
    A = jnp.asarray(params["A"])
    rows = []

    # --- steady solve
    def steady(A):
        return calib.simulate(scene, dict(params, A=A), y, model="steady")

    ref_steady = np.asarray(calib.simulate(scene, params, y, model=calib.Steady(n=48)))
    scale = np.abs(ref_steady).max()
    fn, compile_s = _compiled(steady, A)
    err = np.abs(np.asarray(fn(A)) - ref_steady).max() / scale
    t_ours = _median_time(lambda: fn(A), repeats)

    def bvp_error(tol):
        return np.abs(steady_bvp(scene, params, np.asarray(y), tol=tol)[0]
                      - ref_steady).max() / scale

    # The loosest solve_bvp tolerance that is as accurate as the target.
    bvp_tol = next((tol for tol in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-8)
                    if bvp_error(tol) <= TARGET), 1e-8)
    t_scipy = _median_time(lambda: steady_bvp(scene, params, np.asarray(y), tol=bvp_tol)[0],
                           max(3, repeats // 4))
    rows.append(dict(scene=name, job="steady solve", calib_ms=1e3 * t_ours,
                     compile_s=compile_s, calib_error=err, scipy_ms=1e3 * t_scipy,
                     scipy_error=bvp_error(bvp_tol), scipy_setting=f"solve_bvp tol={bvp_tol:g}"))

    # --- steady value and gradient of a Gaussian log-likelihood in A
    sigma = 0.01 * scale
    data = jnp.asarray(ref_steady * 1.01)

    def loglik(A):
        return -0.5 * jnp.sum(((steady(A) - data) / sigma) ** 2)

    fn, compile_s = _compiled(jax.value_and_grad(loglik), A)
    value, grad = fn(A)
    t_ours = _median_time(lambda: fn(A), repeats)

    def scipy_value_and_grad(a, tol, h=1e-5):
        def ll(a):
            u = steady_bvp(scene, dict(params, A=a), np.asarray(y), tol=tol)[0]
            return -0.5 * np.sum(((u - np.asarray(data)) / sigma) ** 2)

        return ll(a), (ll(a + h) - ll(a - h)) / (2 * h)

    def grad_error(tol):
        return abs(scipy_value_and_grad(float(A), tol)[1] - float(grad)) / abs(float(grad))

    # The gradient is the quantity asked for: the loosest tolerance whose central
    # difference is as accurate as the target.
    grad_tol = next((tol for tol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
                     if grad_error(tol) <= TARGET), 1e-9)
    t_scipy = _median_time(lambda: scipy_value_and_grad(float(A), grad_tol),
                           max(3, repeats // 4))
    rows.append(dict(scene=name, job="steady value+grad (A)", calib_ms=1e3 * t_ours,
                     compile_s=compile_s, calib_error=float("nan"), scipy_ms=1e3 * t_scipy,
                     scipy_error=grad_error(grad_tol),
                     scipy_setting=f"3 x solve_bvp tol={grad_tol:g}, central difference"))

    # --- quasi-static transient over the start-up
    def transient(A):
        return calib.simulate(scene, dict(params, A=A), y, t, model="quasistatic")

    y_fd = np.linspace(0.0, scene.H, 11)  # FD grid nodes, for a like-for-like error
    ref_tr = np.asarray(calib.simulate(
        scene, params, jnp.asarray(y_fd), t,
        model=calib.QuasiStatic(n=40, rtol=1e-9, atol=1e-11)))
    scale_tr = np.abs(ref_tr).max()
    fn, compile_s = _compiled(transient, A)
    ours_fd_grid = calib.simulate(scene, params, jnp.asarray(y_fd), t, model="quasistatic")
    err = np.abs(np.asarray(ours_fd_grid) - ref_tr).max() / scale_tr
    t_ours = _median_time(lambda: fn(A), repeats)
    job = "quasi-static transient 0-0.2 s"
    for richardson, cells in ((False, fd_cells), (True, (20, 40, 100, 200))):
        # The coarsest grid that reaches the target (else the finest tried).
        for m in cells:
            start = time.perf_counter()
            u_fd = quasistatic_fd(scene, params, np.asarray(t), y_fd, m=m, rtol=1e-8,
                                  richardson=richardson)
            t_scipy = time.perf_counter() - start
            err_scipy = np.abs(u_fd - ref_tr).max() / scale_tr
            if err_scipy <= TARGET:
                break
        kind = "FD+Richardson (4th order)" if richardson else "FD (2nd order)"
        rows.append(dict(scene=name, job=job, calib_ms=1e3 * t_ours, compile_s=compile_s,
                         calib_error=err, scipy_ms=1e3 * t_scipy, scipy_error=err_scipy,
                         scipy_setting=f"{kind}, m={m}, BDF rtol=1e-8"))
    return rows


def table(rows):
    lines = ["| scene | job | calib median | compile | calib error | SciPy baseline | SciPy time "
             "| SciPy error | speed-up |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        err = "-" if np.isnan(r["calib_error"]) else f"{r['calib_error']:.1e}"
        lines.append(
            f"| {r['scene']} | {r['job']} | {r['calib_ms']:.3g} ms | {r['compile_s']:.2g} s | "
            f"{err} | {r['scipy_setting']} | {r['scipy_ms']:.4g} ms | "
            f"{r['scipy_error']:.1e} | {r['scipy_ms'] / r['calib_ms']:.0f}x |")
    return "\n".join(lines)


def main(args):
    rows = []
    for name in args.scenes:
        rows += bench_scene(name, args.repeats, args.fd_cells)
    md = table(rows)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__}")
    print(md)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "forward.json"), "w") as f:
            json.dump(rows, f, indent=2)
        with open(os.path.join(args.out, "forward.md"), "w") as f:
            f.write(md + "\n")
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--scenes", nargs="+", default=["shear", "channel"])
    parser.add_argument("--fd-cells", type=int, nargs="+", default=[400, 800, 1600],
                        help="grids tried for the plain finite-difference baseline")
    parser.add_argument("--out", default=None, help="folder for forward.json / forward.md")
    main(parser.parse_args())
