"""Transient-solve profile: velocity error and cost against the step tolerance and degree.

The readings of `benchmarks/transient_fit.py` (30 heights, each at one of t = 0.01-0.2 s,
the paper's first shear case, quasi-static model, forward-mode derivative in A as a fit
takes it). For each Chebyshev degree n and relative tolerance rtol (atol = 1e-2 rtol, the
rule of `calib._observations.experiments`): the largest velocity error at the readings
against n = 32, rtol 1e-9, in units of the 1 % noise sigma; the median time of one value
and of one value-and-derivative solve (15 repeats, jitted, after a warm-up call); the
accepted steps. Backs the noise-following tolerance (`noise_tolerance`).

Run: `python benchmarks/transient_tolerance.py [--out benchmarks/results]`.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]  # not ./pinn.py


def main(args):
    import diffrax
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import calib

    truth = dict(A=0.83, mu_s=0.205, b=1.35)
    scene, n_pts = calib.Shear(), 30
    times = np.array([0.01, 0.02, 0.05, 0.1, 0.2])
    y = np.linspace(0.0, float(scene.H), n_pts + 2)[1:-1]
    pick = (np.arange(n_pts) % len(times), np.arange(n_pts))

    def predict(model, A):
        u = calib.simulate(scene, dict(truth, A=A), jnp.asarray(y), jnp.asarray(times),
                           model=model)
        return u[pick]

    ref = np.asarray(predict(calib.QuasiStatic(n=32, rtol=1e-9, atol=1e-11,
                                               max_steps=100000), 0.83))
    sigma = 0.01 * np.abs(ref).max()
    rows = []
    for n, rtol in itertools.product((24, 16, 12), (1e-6, 1e-4, 1e-3, 1e-2)):
        model = calib.QuasiStatic(n=n, rtol=rtol, atol=1e-2 * rtol,
                                  adjoint=diffrax.ForwardMode())
        value = jax.jit(lambda A, model=model: predict(model, A))
        both = jax.jit(lambda A, model=model: jax.jvp(lambda a: predict(model, a), (A,),
                                                      (jnp.ones_like(A),)))
        A = jnp.asarray(0.83)
        u = np.asarray(value(A))
        jax.block_until_ready(both(A))
        tv, tb = [], []
        for k in range(15):
            start = time.perf_counter()
            jax.block_until_ready(value(A + 1e-3 * k))
            tv.append(time.perf_counter() - start)
            start = time.perf_counter()
            jax.block_until_ready(both(A + 1e-3 * k))
            tb.append(time.perf_counter() - start)
        sol = calib.solve(scene, truth, jnp.asarray(y), jnp.asarray(times), model=model)
        rows.append(dict(n=n, rtol=rtol, error_sigma=float(np.abs(u - ref).max() / sigma),
                         value_ms=1e3 * float(np.median(tv)),
                         value_and_derivative_ms=1e3 * float(np.median(tb)),
                         steps=int(sol.iterations)))
        print(rows[-1], flush=True)
    lines = ["# Transient solve: error and cost against the step tolerance", "",
             f"Machine: {os.cpu_count()} cores (`benchmarks/transient_tolerance.py`). Error: "
             "largest |u - u_ref| at the 30 readings, in sigma = 1 % of the peak.", "",
             "| n | rtol | error [sigma] | value [ms] | value + derivative [ms] | steps |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['n']} | {r['rtol']:.0e} | {r['error_sigma']:.2e} | {r['value_ms']:.1f} | "
              f"{r['value_and_derivative_ms']:.1f} | {r['steps']} |" for r in rows]
    md = "\n".join(lines) + "\n"
    print(md)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "transient_tolerance.json"), "w") as f:
            json.dump(rows, f, indent=2)
        with open(os.path.join(args.out, "transient_tolerance.md"), "w") as f:
            f.write(md)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--out", default=None)
    main(parser.parse_args())
