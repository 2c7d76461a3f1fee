"""PINN benchmark: speed and accuracy of the NGF PINN (calib._pinn.ngf) on this machine.

Measures:
  * iterations per second of both formulations (reduced: 1 input, 3 x 32 tanh;
    paper-faithful: (x, y) inputs, 6 x 60 tanh, third derivatives), Adam and L-BFGS,
    compilation excluded;
  * time to reach 0.5 % error in A for the reduced inverse problem on the paper's first
    shear case (A = 0.83), from a ladder of L-BFGS budgets (each a fresh run,
    compilation included);
  * the accuracy table: forward shear cases (A = 0.97, 1.05), the pressure-driven
    channel (seeded from the spectral solution at A = 0.3, not the truth 0.48) and the
    quasi-static shear start-up (against calib.simulate(..., model="quasistatic"))
    against calib.simulate; inverse A on the paper's five shear cases (MODEL.md Table 1)
    and on the channel (default warm start: the spectral state at the starting guess)
    from 30 clean velocity readings, at pinn_estimate's default budget;
  * the paper-faithful formulation's forward accuracy on the shear case A = 0.97 at a
    moderate budget (`--paper-forward` Adam steps; 0 skips it).

Run: `python benchmarks/pinn.py [--out DIR] [--quick]`. Writes pinn.md and pinn.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys

# This script is named like the `pinn` package: keep its folder off the import path.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import calib  # noqa: E402
from calib._pinn.ngf import Paper, PinnCollapseError, pinn_estimate, pinn_forward  # noqa: E402

SHEAR_CASES = [
    dict(A=0.83, mu_s=0.205, b=1.35), dict(A=0.84, mu_s=0.290, b=1.50),
    dict(A=0.85, mu_s=0.245, b=1.35), dict(A=1.03, mu_s=0.145, b=1.20),
    dict(A=1.05, mu_s=0.106, b=1.25)]
FORWARD = [dict(A=0.97, mu_s=0.145, b=1.20), dict(A=1.05, mu_s=0.106, b=1.25)]
CHANNEL = dict(A=0.48, mu_s=0.382, b=0.938)


def shear_data(params, n=30):
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), n + 2)[1:-1]
    return calib.Data(scene, y, np.asarray(calib.simulate(scene, params, jnp.asarray(y))))


def speed(args):
    """Each job twice: the second call reuses the first one's compiled steps, so its
    rates are those of training alone."""
    rows = []
    for _ in range(2):
        sol = pinn_forward(calib.Shear(), FORWARD[0], adam_steps=1000, lbfgs_steps=1000)
    rows.append(dict(formulation="reduced, steady shear (y; 3 x 32)",
                     **sol.info.steps_per_second))
    for T, label in ((None, "paper, steady (x, y; 6 x 60)"),
                     (0.05, "paper, transient (x, y, t; 6 x 60)")):
        # Adam: two or more chunks of 250, so its rate excludes the first (compiling)
        # one; the short L-BFGS run is one chunk, so its rate includes compilation.
        sol = pinn_forward(calib.Shear(), FORWARD[0], formulation=Paper(), t=T,
                           adam_steps=args.paper_steps, lbfgs_steps=args.paper_steps // 10)
        rows.append(dict(formulation=label, **sol.info.steps_per_second))
    return rows


def time_to_target(args):
    truth = SHEAR_CASES[0]
    rows = []
    for lbfgs in args.ladder:
        est = pinn_estimate([shear_data(truth)], ("A",),
                            dict(mu_s=truth["mu_s"], b=truth["b"]), adam_steps=2000,
                            lbfgs_steps=lbfgs)
        err = est.estimate["A"] / truth["A"] - 1
        rows.append(dict(adam=2000, lbfgs=lbfgs, A=est.estimate["A"], error=err,
                         wall_s=est.wall_time))
        if abs(err) <= 5e-3:
            break
    return rows


def accuracy(args):
    rows = []
    y = np.linspace(0.0, float(calib.Shear().H), 201)
    for params in FORWARD:
        scene = calib.Shear()
        sol = pinn_forward(scene, params, adam_steps=2000, lbfgs_steps=args.lbfgs)
        ref = np.asarray(calib.simulate(scene, params, jnp.asarray(y)))
        rows.append(dict(job="forward shear", A=params["A"], value=float(
            np.max(np.abs(sol.u(y) - ref)) / float(scene.U)), measure="max |du| / U",
            wall_s=sol.wall_time, iterations=sol.iterations))
    scene = calib.Channel()
    ref = np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(y)))
    seed = calib.solve(scene, {**CHANNEL, "A": 0.3}, jnp.linspace(0.0, scene.H, 64))
    try:
        sol = pinn_forward(scene, CHANNEL, adam_steps=2000, lbfgs_steps=args.lbfgs,
                           warm_start=seed)
        value, wall, its = (float(np.max(np.abs(sol.u(y) - ref)) / np.max(np.abs(ref))),
                            sol.wall_time, sol.iterations)
    except PinnCollapseError:
        value, wall, its = float("nan"), float("nan"), 0
    rows.append(dict(job="forward channel (seed: spectral at A = 0.3)", A=CHANNEL["A"],
                     value=value, measure="max |du| / max |u|", wall_s=wall, iterations=its))
    scene, params, T = calib.Shear(), FORWARD[0], 0.05
    ts = np.linspace(0.0, T, 11)
    ref = np.asarray(calib.simulate(scene, params, jnp.asarray(y), t=jnp.asarray(ts),
                                    model="quasistatic"))
    sol = pinn_forward(scene, params, t=T, adam_steps=2000, lbfgs_steps=args.lbfgs)
    rows.append(dict(job=f"forward shear start-up, quasi-static, t <= {T} s", A=params["A"],
                     value=float(np.max(np.abs(sol.u(y, ts) - ref)) / float(scene.U)),
                     measure="max |du| / U", wall_s=sol.wall_time,
                     iterations=sol.iterations))
    for truth in SHEAR_CASES:
        est = pinn_estimate([shear_data(truth)], ("A",),
                            dict(mu_s=truth["mu_s"], b=truth["b"]))
        rows.append(dict(job="inverse shear", A=truth["A"], value=est.estimate["A"],
                         measure=f"A (error {est.estimate['A'] / truth['A'] - 1:+.3%})",
                         wall_s=est.wall_time, iterations=est.iterations))
    scene = calib.Channel()
    yd = np.linspace(0.0, float(scene.H), 32)[1:-1]
    data = calib.Data(scene, yd, np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(yd))))
    est = pinn_estimate([data], ("A",), dict(mu_s=CHANNEL["mu_s"], b=CHANNEL["b"]))
    rows.append(dict(job="inverse channel (seed: spectral at the start A)", A=CHANNEL["A"],
                     value=est.estimate["A"],
                     measure=f"A (error {est.estimate['A'] / CHANNEL['A'] - 1:+.3%})",
                     wall_s=est.wall_time, iterations=est.iterations))
    return rows


def paper_forward(args):
    """The paper-faithful formulation on the forward shear case A = 0.97."""
    if args.paper_forward <= 0:
        return []
    scene, params = calib.Shear(), FORWARD[0]
    y = np.linspace(0.0, float(scene.H), 201)
    ref = np.asarray(calib.simulate(scene, params, jnp.asarray(y)))
    sol = pinn_forward(scene, params, formulation=Paper(), adam_steps=args.paper_forward,
                       lbfgs_steps=args.paper_forward // 16)
    return [dict(job="forward shear, paper formulation (x, y; 6 x 60)", A=params["A"],
                 value=float(np.max(np.abs(sol.u(y) - ref)) / float(scene.U)),
                 measure="max |du| / U", wall_s=sol.wall_time, iterations=sol.iterations)]


def markdown(result):
    lines = ["# PINN benchmark", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU "
             f"cores, JAX {jax.__version__}, float64. Wall times include compilation.", "",
             "## Iterations per second (compilation excluded)", "",
             "| formulation | Adam it/s | L-BFGS it/s |", "|---|---|---|"]
    for r in result["speed"]:
        lines.append(f"| {r['formulation']} | {r.get('adam', float('nan')):.0f} | "
                     f"{r.get('lbfgs', float('nan')):.0f} |")
    lines += ["", "## Time to 0.5 % error in A (reduced inverse, A = 0.83, mu_s = 0.205, "
              "b = 1.35)", "", "| Adam | L-BFGS | A | error | wall time [s] |",
              "|---|---|---|---|---|"]
    for r in result["target"]:
        lines.append(f"| {r['adam']} | {r['lbfgs']} | {r['A']:.5f} | {r['error']:+.3%} | "
                     f"{r['wall_s']:.1f} |")
    lines += ["", "## Accuracy (reduced formulation unless named)", "",
              "| job | A | result | measure | wall time [s] | iterations |",
              "|---|---|---|---|---|---|"]
    for r in result["accuracy"] + result["paper"]:
        lines.append(f"| {r['job']} | {r['A']} | {r['value']:.4g} | {r['measure']} | "
                     f"{r['wall_s']:.1f} | {r['iterations']} |")
    return "\n".join(lines) + "\n"


def main(args):
    result = {"speed": speed(args), "target": time_to_target(args),
              "accuracy": accuracy(args), "paper": paper_forward(args)}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "pinn.json"), "w") as f:
        json.dump(result, f, indent=1)
    text = markdown(result)
    with open(os.path.join(args.out, "pinn.md"), "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    parser.add_argument("--lbfgs", type=int, default=10000, help="L-BFGS budget of the table")
    parser.add_argument("--paper-steps", type=int, default=500,
                        help="Adam steps of the paper formulation's speed runs (two chunks"
                        " of 250, so the rate excludes compilation)")
    parser.add_argument("--paper-forward", type=int, default=8000,
                        help="Adam steps of the paper formulation's accuracy run")
    parser.add_argument("--ladder", type=int, nargs="+", default=[2000, 4000, 8000])
    parser.add_argument("--quick", action="store_true", help="tiny budgets (a smoke run)")
    a = parser.parse_args()
    if a.quick:
        a.lbfgs, a.paper_steps, a.ladder, a.paper_forward = 200, 20, [200], 0
    main(a)
