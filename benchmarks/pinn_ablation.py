"""Ablation of the paper formulation on the shear start-up from rest (`calib.Paper`).

The paper's 2D (x, y, t) PINN (Zolfaghari & Jamali, arXiv 2602.16081) on its first
forward case, A = 0.97 (mu_s = 0.145, b = 1.20), over 0 < t <= 0.1 s, against
`calib.simulate(..., model="inertial")` (its own equations: momentum with inertia, from
rest, the wall ramped over 1 ms). Each row changes one thing from the published setup and
trains at the same budget (3000 Adam steps at 1e-3, seed 0, 256 points a step; one row at
10 000, one at 1500 with 1024 points, one with a decaying rate), recording
max |u - u_ref| / U over 41 heights x 50 times after every 250 steps.

What each option is for (the issue's list, `calib.Paper` docstring):
  * hard_ic: the published system leaves g(y, 0) free (g = P gamma_dot / tau_eq is 0 / 0
    at rest); the option builds rest into the output and imposes g(y, 0+) = g_init;
  * time_map="log": t fed and sampled as log(1 + t / t0), for the first milliseconds;
  * hard_bc: no slip and P(H) = Pw built into the output;
  * causal: causal weighting of the residual in time (Wang, Sankaran & Perdikaris 2024);
  * time_features: Fourier features of the mapped time;
  * march (this script's): time-marching, the sampled window growing in stages.

Run: `python benchmarks/pinn_ablation.py [--only NAME ...] [--out DIR]` (about 3-4 min
a row on 2 cores; 11 min for the 10 000-step row). Appends each row to
pinn_ablation.jsonl and writes pinn_ablation.md from all rows there;
`--table-only` rewrites the table from the rows already recorded.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

# This script's folder holds benchmarks/pinn.py, which would shadow the `pinn` package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

PUBLISHED = dict(hard_ic=False, time_map="linear")
# (name, what it changes, Adam steps, Paper options)
ROWS = [
    ("published", "the paper's setup (soft rest u = v = 0, linear time)", 3000, PUBLISHED),
    ("log", "log time", 3000, dict(PUBLISHED, time_map="log")),
    ("hard_ic", "rest built in, g(y, 0+) = g_init imposed", 3000, dict(PUBLISHED, hard_ic=True)),
    ("hard_ic+log", "both (the defaults)", 3000, dict(hard_ic=True, time_map="log")),
    ("hard_ic+hard_bc", "rest and walls built in", 3000,
     dict(hard_ic=True, hard_bc=True, time_map="linear")),
    ("hard_ic+hard_bc+log", "rest and walls built in, log time", 3000,
     dict(hard_ic=True, hard_bc=True, time_map="log")),
    ("hard_ic+hard_bc+log+causal1", "... and causal weighting, eps = 1", 3000,
     dict(hard_ic=True, hard_bc=True, time_map="log", causal=1.0)),
    ("hard_ic+log+causal0.1", "the defaults and causal weighting, eps = 0.1", 3000,
     dict(hard_ic=True, time_map="log", causal=0.1)),
    ("hard_ic 10k", "rest built in, 10 000 Adam steps", 10000,
     dict(hard_ic=True, time_map="linear")),
    ("defaults, 1024 points", "the defaults with 4x the points a step (1500 steps)", 1500,
     dict(hard_ic=True, time_map="log", n_collocation=1024)),
    ("defaults, decaying rate", "the defaults, Adam's rate decaying 1e-3 -> 1e-5", 3000,
     dict(hard_ic=True, time_map="log")),
    ("defaults+causal1", "the defaults and causal weighting, eps = 1", 3000,
     dict(hard_ic=True, time_map="log", causal=1.0)),
    ("defaults+fourier8", "the defaults and 8 Fourier features of the mapped time", 3000,
     dict(hard_ic=True, time_map="log", time_features=8)),
    ("defaults, marching 4", "the defaults, time-marching over 4 growing windows", 3000,
     dict(hard_ic=True, time_map="log", march=4)),
]
# Adam's learning rate per row (default 1e-3, the paper's): a decay over the row's steps.
DECAY = {"defaults, decaying rate": 1e-2}


def run_row(name, adam, options, seed=0):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import calib

    scene, params, T = calib.Shear(), dict(A=0.97, mu_s=0.145, b=1.20), 0.1
    y = np.linspace(0, float(scene.H), 41)
    t = np.unique(np.concatenate([np.geomspace(1e-4, 0.02 * T, 10),
                                  np.linspace(0, T, 41)[1:]]))
    ref = np.asarray(calib.simulate(scene, params, jnp.asarray(y), jnp.asarray(t),
                                    model="inertial"))
    peak = float(np.max(np.abs(ref)))

    def error(sol):
        return dict(err=float(np.max(np.abs(sol.u(y, t) - ref)) / peak))

    rate = 1e-3
    if name in DECAY:
        import optax

        rate = optax.exponential_decay(1e-3, adam, DECAY[name])
    options = dict(options)
    stages = options.pop("march", 0)
    start = time.perf_counter()
    if stages:
        sol = marching(scene, params, calib.Paper(**options), T, adam, stages, seed, error)
    else:
        sol = calib.pinn_forward(scene, params, formulation=calib.Paper(**options), t=T,
                                 adam_steps=adam, lbfgs_steps=0, seed=seed, monitor=error,
                                 check_branch=False, learning_rate=rate)
    e = np.max(np.abs(sol.u(y, t) - ref), axis=1) / peak
    problem, part = sol.problem, sol.model.parts[0]
    batch = problem.sample(jax.random.key(7))
    r = np.asarray(jax.jit(lambda x: problem.residual(part, sol.model.material(), x))(
        batch["pde"]))
    names = ["continuity", "x-momentum", "y-momentum", "fluidity", "closure xx",
             "closure yy", "closure xy"]
    return dict(name=name, adam=adam, opts=dict(options, **({"march": stages} if stages else {})),
                seed=seed, err=float(e.max()),
                t_worst=float(t[np.argmax(e)]), loss=float(sol.info.loss),
                parts=sol.info.parts, wall=time.perf_counter() - start,
                rates=sol.info.steps_per_second,
                components=dict(zip(names, np.mean(r ** 2, axis=0).tolist(), strict=True)),
                monitored=[(i, s, d) for i, s, d in sol.info.monitored])


def marching(scene, params, form, T, adam, stages, seed, error):
    """Time-marching (a curriculum over the start-up; e.g. Wight & Zhao 2021, Krishnapriyan
    et al. 2021): `stages` windows [0, T_k] growing evenly in the mapped time to the whole
    window, adam / stages Adam steps each, every one starting from the last one's network.
    The network's input map stays that of the whole window; only where the residual and
    the walls are sampled grows. The pieces are `calib.pinn_forward`'s own."""
    import jax
    import jax.numpy as jnp

    import calib
    import pinn
    from calib._pinn import ngf

    material = calib.Material(**params, t0=1e-3)
    problem = ngf._problem(form, scene, ngf._scene_scales(scene, material, T))
    g_init = float(1e-2 * scene.g_scale())
    known = {k: jnp.asarray(float(getattr(material, k))) for k in ("A", "mu_s", "b", "t0")}
    keys = jax.random.split(jax.random.key(seed), stages + 1)
    model = ngf.NGFModel((problem.init(keys[0]),), {}, known)
    loss = ngf._loss((problem,), form, (g_init,), (None,))
    base = ngf._sampler((problem,), (None,))
    tmap = problem.time_map
    monitored, offset, seconds, info = [], 0, 0.0, None

    def solution(m):
        return ngf.PinnSolution(scene, params, form.name, m, problem, None)

    for k in range(1, stages + 1):
        fraction = k / stages

        def sample(key, fraction=fraction):
            batch = base(key)
            for name in ("pde0", "bc0"):
                x = batch[name]
                batch[name] = x.at[:, 2].set(tmap.t_of(tmap.tau(x[:, 2]) * fraction))
            return batch

        model, info = pinn.train(model, loss, sample, key=keys[k], adam_steps=adam // stages,
                                 lbfgs_steps=0, monitor=lambda m: error(solution(m)))
        monitored += [(i + offset, sec + seconds, d) for i, sec, d in info.monitored]
        offset, seconds = offset + info.iterations, seconds + info.wall_time
    info = dataclasses.replace(info, monitored=tuple(monitored))
    return ngf.PinnSolution(scene, params, form.name, model, problem, info)


def table(rows) -> str:
    what = {name: text for name, text, _, _ in ROWS}
    lines = ["# Paper formulation: ablation on the shear start-up (A = 0.97, t <= 0.1 s)", "",
             "Against calib.simulate(..., model='inertial'); error = max |u - u_ref| / U over "
             "41 heights x 50 times; 256 points a step, Adam at 1e-3, seed 0. Loss terms: "
             "mean squares (IC weighted 50, walls 20 in the total).", "",
             "| row | change | Adam | error | worst at t [s] | error at 1000 / 2000 / end | "
             "loss | pde | IC | walls | largest residual | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        at = {i: d["err"] for i, _, d in r["monitored"]}
        hist = " / ".join(f"{at[i]:.2f}" for i in (1000, 2000) if i in at)
        comp = max(r["components"], key=r["components"].get)
        lines.append(f"| {r['name']} | {what.get(r['name'], '')} | {r['adam']} | "
                     f"{r['err']:.3f} | {r['t_worst']:.3g} | {hist} / {r['err']:.2f} | "
                     f"{r['loss']:.3g} | {r['parts'].get('pde0', float('nan')):.3g} | "
                     f"{r['parts'].get('ic0', float('nan')):.3g} | "
                     f"{r['parts'].get('bc0', float('nan')):.3g} | "
                     f"{comp} {r['components'][comp]:.3g} | {r['wall']:.0f} |")
    lines += ["", NOTES]
    return "\n".join(lines) + "\n"


NOTES = """Notes. The first nine rows (session 12) were run by the scratch copy of `run_row`
this script was made from, the others by this script (the last three in session 13); one
after another on the 2-core CPU, some beside other jobs, so the wall times are not
comparable between rows (the iterations are). Where the largest
residual reads "(not recorded)", the component breakdown was added after that row ran.

- Every row settles within ~1000 steps at a loss of 0.07-0.3 and stays there: the error
  at 1000, 2000 and 3000 steps (and 10 000 for hard_ic) does not fall. The state it
  settles in has no localised band (fields of a hard_ic run after 1000 steps, printed
  once): at t = 0.1 s u is nearly linear, g nearly uniform (0.03-0.09 1/s against the
  reference's 0.002-0.12) and the wall stress 13 Pa against 17 Pa. The largest residual
  left is the fluidity equation's.
- hard_ic fixes what the published system lacks (g(y, 0) is free there: g = P gamma_dot /
  tau_eq is 0 / 0 at rest; after 1000 steps its g(y, 0+) is 2.14-2.23 1/s against
  g_init = 2.18) but not the plateau; with log time it is the default.
- hard_bc diverges (loss 280 at 3000 steps, 13 with log time): the exact wall speed forces
  u / phi towards a step at the moving wall as t -> 0, where the momentum layer is
  sqrt(nu t) thin.
- Neither more points a step (1024, 4x the cost) nor a decaying rate (1e-3 -> 1e-5 over
  the row) moves the plateau: 0.52 and 0.53.
- Causal weighting at eps = 1 (with hard walls) ends at an error of 5.4, worst at 12 ms
  (the weights themselves were not recorded); at eps = 0.1 with the defaults it changes
  nothing measurable at this budget, at eps = 1 with the defaults it ends at 0.44 (0.96
  at 2000 steps: it wanders, it does not converge).
- Eight Fourier features of the mapped time (`Paper(time_features=8)`): 0.52.
  Time-marching over four growing windows (750 Adam steps each, `marching`): 0.44, with
  the loss at 1.8 (the last window's residual not yet settled).
- Why nothing here helps: benchmarks/pinn_diagnosis.py (results/pinn_diagnosis.md)
  starts the same network at the answer. On one batch, the plateau (3000 Adam) has a PINN
  loss of 0.31 at 55 % of U off, the network fitted to the reference 0.11 at 3.3 %, and
  L-BFGS on the PINN loss from there reaches 0.0066 at 6.9 % (4.0 % from 2.5 ms on).
  So the plateau is a basin the optimiser falls into from a random start, far from the
  loss's minimum, which is itself a few per cent from the reference. A start in the
  right basin (`pinn_forward(..., warm_start="reduced")`) is what changes the result
  (results/pinn.md, "Start-ups").
"""


def main(args):
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "pinn_ablation.jsonl")
    if not args.table_only:
        for name, _, adam, options in ROWS:
            if args.only and name not in args.only:
                continue
            row = run_row(name, adam, options)
            print(json.dumps({k: v for k, v in row.items() if k != "monitored"}), flush=True)
            with open(path, "a") as f:
                f.write(json.dumps(row) + "\n")
    with open(path) as f:
        rows = {r["name"]: r for r in map(json.loads, f)}  # the latest run of each row
    order = [name for name, *_ in ROWS if name in rows]
    text = table([rows[n] for n in order])
    with open(os.path.join(args.out, "pinn_ablation.md"), "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(_HERE, "results"))
    parser.add_argument("--only", nargs="*", default=None, help="row names to run")
    parser.add_argument("--table-only", action="store_true",
                        help="rewrite the table from the recorded rows")
    main(parser.parse_args())
