"""Does time-marching take the paper formulation out of its basin from a random start?

From a random start every variant of the paper's 2D (x, y, t) PINN on the shear
start-up settles at 44-65 % of U (benchmarks/pinn_ablation.py); started at the answer
the same loss descends to a far lower minimum a few per cent off the reference
(benchmarks/pinn_diagnosis.py), and seeded by the reduced PINN it reaches 2.3 % of U on
the figure times, 12.9 % inside the 1 ms ramp (A = 1.05: 4.2 %, 13.8 %;
docs/benchmarks.md). Issue 31 asks to tell two readings apart: the optimiser cannot
reach the minimum from a random start (a basin), or the minimum is in the wrong place.
If a random start can be led to the answer's minimum along some path, the plateau is
no property of the loss alone. Sequence-to-sequence time-marching (Krishnapriyan
et al., "Characterizing possible failure modes in physics-informed neural networks",
NeurIPS 2021) is such a path: a short window is easy (near t = 0 the state is rest and
the ramping wall), and each longer window starts from the last one's network, so the
optimiser follows the start-up in time instead of fitting the whole window at once.

Method. The paper network (`calib.Paper()` defaults: 6 x 60 tanh, outputs u, v, P,
sigma_xx, sigma_yy, sigma_xy, rest built in, log time), random initialisation (seed 0,
no seeding by the reduced PINN or the spectral solver), the shear start-up of
pinn_diagnosis.py (A = 0.97, mu_s = 0.145, b = 1.20, t <= 0.1 s, the wall ramped over
1 ms). Windows [0, t_k], t_1 = `--t1` (0.2 ms, inside the ramp), t_{k+1} = `--growth`
t_k (geometric) until T: one network throughout (its input map stays the whole
window's), each window `--adam` Adam steps at 1e-3 then `--lbfgs` L-BFGS steps, the
residual and wall points resampled inside the window (stratified in the mapped time
over [0, t_k], as the full problem samples [0, T]), warm-started from the previous
window's network. The window's end enters the loss as a traced number (so one
compilation serves every window). The variant with the previous window's end state as
the initial condition of [t_k, t_{k+1}] is not run: the paper network builds rest at
t = 0 into its output (`Paper(hard_ic=True)`), so an initial condition at t_k would be
a soft six-output term beside it, and the growing window keeps [0, t_k] in the loss
anyway. Two arms: plain, and with causal weights (Wang, Sankaran & Perdikaris,
"Respecting causality is all you need for training physics-informed neural networks",
CMAME 421, 116813 (2024)): the window's mapped time cut into `--bins` slices, slice i's
residual weighted by w_i = exp(-eps sum_{k<i} L_k) (L_k its mean square, w held fixed
by a stop-gradient), the same rule as `Paper(causal=eps)` but over the window rather
than over [0, T].

Reported per arm and after each window: max |u - u_ref| / U over 41 heights x the
figure times (t >= 2.5 ms, AFTER_RAMP), inside the ramp (t < 2.5 ms) and over the
grid times inside the window so far; the full-window PINN loss and its terms on
pinn_diagnosis.py's fixed batch (so the numbers compare with its plateau, 0.315, and
its descent from the answer, 0.0066); wall time.

Run: `python benchmarks/pinn_marching.py [--arms plain causal] [--adam N] [--lbfgs N]
[--t1 S] [--growth G] [--eps E] [--label TEXT] [--keep] [--out DIR]`. The defaults
(growth 3, 2000 Adam + 600 L-BFGS a window) give the rows "plain" and "causal", 12-13
min an arm on 2 cores shared with other jobs; the other rows were run with `--keep` and
`--adam 400 --lbfgs 150 --growth 4 --label " (short)"` (3-4 min an arm) and `--arms plain
--adam 800 --lbfgs 300 --growth 2 --label " (growth 2)"`. Writes pinn_marching.json and
.md after each window (`--table-only` rewrites the .md from the .json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import equinox as eqx  # noqa: E402
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import calib  # noqa: E402
import pinn  # noqa: E402
from calib._pinn import ngf  # noqa: E402
from calib._pinn.problems import Paper  # noqa: E402

PARAMS, T = dict(A=0.97, mu_s=0.145, b=1.20), 0.1
AFTER_RAMP = 0.025 * T  # the figures' times (pinn_diagnosis.py)
COMPONENTS = ["continuity", "x-momentum", "y-momentum", "fluidity", "closure xx",
              "closure yy", "closure xy"]
# For comparison (results/pinn_ablation.md, pinn_diagnosis.md, pinn.md).
PLATEAU = "44-65 % (the 14 ablation rows; 55 % on this batch, loss 0.315)"
SEEDED = ("2.3 % of U on the figure times, 12.9 % in the ramp (reduced PINN seed, A = 0.97; "
          "4.2 %, 13.8 % for A = 1.05)")


def grid():
    scene = calib.Shear()
    y = np.linspace(0, float(scene.H), 41)
    t = np.unique(np.concatenate([np.geomspace(1e-4, 0.02 * T, 10),
                                  np.linspace(0, T, 41)[1:]]))
    return scene, y, t


class Windowed(eqx.Module):
    """A loss term on the window [0, t_k]: the batch's times, stratified over the whole
    mapped window [0, 1], are mapped onto [0, tau(t_k)] (tau the network's time map) before
    the term sees them. The window's fraction tau(t_k) is `model.known["window"]`, a
    traced number behind a stop-gradient (not trained), so a new window does not
    recompile the training steps."""

    term: object = eqx.field(static=True)
    tmap: object = eqx.field(static=True)

    def __call__(self, model, x):
        frac = jax.lax.stop_gradient(model.known["window"])
        return self.term(model, self.shrink(x, frac))

    def shrink(self, x, frac):
        return x.at[:, 2].set(self.tmap.t_of(self.tmap.tau(x[:, 2]) * frac))


class CausalResidual(eqx.Module):
    """The PDE residual on the window with causal weights (Wang, Sankaran & Perdikaris
    2024): slice i of `bins` equal slices of the window's mapped time counts with
    w_i = exp(-eps sum_{k<i} L_k), L_k the slice's mean square residual, held fixed."""

    problem: object = eqx.field(static=True)
    eps: float = eqx.field(static=True)
    bins: int = eqx.field(static=True)

    def residual_and_weights(self, model, x):
        p, tmap = self.problem, self.problem.time_map
        frac = jax.lax.stop_gradient(model.known["window"])
        slot = jnp.clip(jnp.floor(tmap.tau(x[:, 2]) * self.bins).astype(int), 0,
                        self.bins - 1)  # the slice, from the unshrunk (whole-window) times
        xw = x.at[:, 2].set(tmap.t_of(tmap.tau(x[:, 2]) * frac))
        part, material = model.parts[0], model.material()
        r = jax.vmap(lambda z: p._pde(part, material, z))(xw)
        per_point = jnp.mean(jnp.square(r), axis=1)
        counts = jnp.maximum(jax.ops.segment_sum(jnp.ones_like(per_point), slot,
                                                 self.bins), 1)
        L = jax.ops.segment_sum(per_point, slot, self.bins) / counts
        w = jax.lax.stop_gradient(jnp.exp(-self.eps * (jnp.cumsum(L) - L)))
        return r, slot, w, L

    def __call__(self, model, x):
        r, slot, w, _ = self.residual_and_weights(model, x)
        return r * jnp.sqrt(w[slot])[:, None]


def windows(t1, growth):
    ends = [t1]
    while ends[-1] * growth < T * (1 - 1e-9):
        ends.append(ends[-1] * growth)
    return ends + [T]


def main(args):
    os.makedirs(args.out, exist_ok=True)
    if args.table_only:
        with open(os.path.join(args.out, "pinn_marching.json")) as f:
            result = json.load(f)
        save(args.out, result)
        print(markdown(result))
        return
    scene, y, t = grid()
    sol = calib.solve(scene, PARAMS, jnp.asarray(y), jnp.asarray(t), model="inertial")
    u_ref = np.asarray(sol.u)
    U = float(np.max(np.abs(u_ref)))
    material = calib.Material(**PARAMS, t0=1e-3)
    form = Paper()
    problem = ngf._problem(form, scene, ngf._scene_scales(scene, material, T))
    tmap = problem.time_map
    g_init = float(1e-2 * scene.g_scale())
    known = {k: jnp.asarray(float(getattr(material, k))) for k in ("A", "mu_s", "b", "t0")}
    full_loss = ngf._loss((problem,), form, (g_init,), (None,))
    sample = ngf._sampler((problem,), (None,))
    eval_batch = sample(jax.random.key(7))  # pinn_diagnosis.py's batch
    residual = jax.jit(lambda m, x: problem.residual(m.parts[0], m.material(), x))
    ends = windows(args.t1, args.growth)
    result = dict(params=PARAMS, T=T, t1=args.t1, growth=args.growth, windows=ends,
                  adam=args.adam, lbfgs=args.lbfgs, eps=args.eps, bins=args.bins,
                  seed=args.seed, arms={})
    path = os.path.join(args.out, "pinn_marching.json")
    if args.keep and os.path.exists(path):
        with open(path) as f:
            result["arms"] = json.load(f).get("arms", {})

    def state(m, t_end):
        s = ngf.PinnSolution(scene, PARAMS, "paper", m, problem, None)
        err = np.max(np.abs(s.u(y, t) - u_ref), axis=1) / U
        total, parts = full_loss(m, eval_batch)
        r = np.asarray(residual(m, eval_batch["pde0"]))
        inside = t <= t_end * (1 + 1e-9)
        return dict(t_end=t_end, err=float(err.max()),
                    err_after_ramp=float(err[t >= AFTER_RAMP].max()),
                    err_ramp=float(err[t < AFTER_RAMP].max()),
                    err_window=float(err[inside].max()) if inside.any() else float("nan"),
                    t_worst=float(t[np.argmax(err)]),
                    err_by_t=[(float(a), float(b)) for a, b in zip(t, err, strict=True)],
                    loss=float(total), parts={k: float(v) for k, v in parts.items()},
                    components=dict(zip(COMPONENTS, np.mean(r ** 2, 0).tolist(),
                                        strict=True)))

    for arm in args.arms:
        causal = arm == "causal"
        pde = CausalResidual(problem, args.eps, args.bins) if causal else \
            Windowed(full_loss.terms["pde0"].residual, tmap)
        terms = dict(full_loss.terms)
        terms["pde0"] = pinn.Term(pde)
        terms["bc0"] = pinn.Term(Windowed(terms["bc0"].residual, tmap), form.w_bc, "bc")
        loss = pinn.Loss(terms)  # ic0: at t = 0, the same in every window
        key = jax.random.key(args.seed)
        model = ngf.NGFModel((problem.init(key),), {}, dict(known, window=jnp.asarray(1.0)))
        rows, wall = [], 0.0
        for k, t_end in enumerate(ends):
            model = eqx.tree_at(lambda m: m.known["window"], model,
                                jnp.asarray(float(tmap.tau(t_end))))
            start = time.perf_counter()
            model, info = pinn.train(model, loss, sample, key=jax.random.fold_in(key, k + 1),
                                     adam_steps=args.adam, lbfgs_steps=args.lbfgs,
                                     learning_rate=1e-3, chunk=args.chunk)
            wall += time.perf_counter() - start
            row = dict(state(model, t_end), window_loss=info.loss, window_parts=info.parts,
                       stopped=info.stopped, wall_s=wall, rates=info.steps_per_second)
            if causal:
                w = jax.jit(lambda m, x: pde.residual_and_weights(m, x)[2])(
                    model, eval_batch["pde0"])
                row["causal_weights"] = np.asarray(w).tolist()
            rows.append(row)
            print(arm, k, json.dumps({n: v for n, v in row.items() if n != "err_by_t"}),
                  flush=True)
            result["arms"][arm + args.label] = dict(
                rows=rows, wall_s=wall, done=k + 1 == len(ends), windows=ends,
                adam=args.adam, lbfgs=args.lbfgs, growth=args.growth, t1=args.t1,
                eps=args.eps if causal else None, bins=args.bins if causal else None)
            save(args.out, result)
        if args.polish:
            # Where does the marched state go under pure descent on the whole window's
            # loss? pinn_diagnosis.py's "then L-BFGS" arm, from the answer, reached 0.0066.
            start = time.perf_counter()
            model, info = pinn.train(model, full_loss, sample, key=jax.random.key(2),
                                     adam_steps=0, lbfgs_steps=args.polish, chunk=args.chunk)
            wall += time.perf_counter() - start
            rows.append(dict(state(model, T), polish=args.polish, window_loss=info.loss,
                             window_parts=info.parts, stopped=info.stopped, wall_s=wall,
                             rates=info.steps_per_second))
            print(arm, "polish", json.dumps({n: v for n, v in rows[-1].items()
                                             if n != "err_by_t"}), flush=True)
            result["arms"][arm + args.label].update(rows=rows, wall_s=wall,
                                                    polish=args.polish)
            save(args.out, result)
    print(markdown(result))


def save(out, result):
    for name, text in (("pinn_marching.json", json.dumps(result, indent=1)),
                       ("pinn_marching.md", markdown(result))):
        with open(os.path.join(out, name), "w") as f:
            f.write(text)


NOTES = """Reading (session of issue 31; the runs one after another on the 2-core CPU beside
other jobs, so the wall times are not comparable between arms; the iterations are).

- Time-marching from a random start does not escape the basin. At the end of the start-up
  the best arm (causal, growth 3, 2000 Adam + 600 L-BFGS a window) is 42 % of U off on
  the figure times, the plain arm 47 %, the finer (growth 2) and shorter arms 54-56 %,
  against 44-65 % for the ablation's plateau and 2.3 % seeded. Inside the ramp they are
  15-24 % off (seeded: 12.9 %).
- The marching does follow the early start-up: up to the 16 ms window the error on the
  figure times inside the window is 10-13 % (plain and causal, growth 3), and the ramp's
  error from the 1.8 ms window on (15-19 %) is near the seeded run's. It is lost in the
  windows that reach 50 ms (37-45 % inside the window): where the reference localises.
  Its departure from a linear profile grows from 0.19 U at 16 ms to 0.46 U at 50 ms and
  0.52 U at 0.1 s (`calib.solve`, the same grid), and the marched error grows with it
  (0.10 -> 0.45 -> 0.47 in the plain arm), as if the network did not form the band (its
  profiles were not inspected here; the ablation's plateau has none).
- The state marching ends in is not the answer's basin: its whole-window loss (0.029
  plain, 0.038 causal) is below the plateau's 0.315 on this batch but, polished by 400
  L-BFGS steps on the whole window, it goes to 0.023 while the error stays at 49 %;
  pinn_diagnosis.py's same 400 L-BFGS from the network fitted to the reference reach
  0.0066 at 6.9 % (4.0 % on the figure times). A lower minimum exists near the answer and
  this path does not reach it: the optimiser-failure (basin) reading, not the capacity
  one, for the late start-up.
- Causal weights (eps = 1 over 16 slices of each window) add a segment sum per step
  (800 s against the plain arm's 733 s run beside the same load; its rerun, with the
  polish and the same numbers on a quieter machine, took 510 s + 32 s) and gain 5 points
  at 0.1 s (42 % against 47 %); their weights at the end are 0.61-1 across the last
  window, so they did not hold the late slices back.
- Not tried here: the window [t_k, t_{k+1}] with the previous window's end state as its
  initial condition (the network builds rest at t = 0 into its output; see the docstring),
  annealed eps, and longer windows through 16-70 ms, where it is lost.
"""


def markdown(r) -> str:
    lines = ["# Paper formulation, time-marching from a random start (shear start-up, "
             f"A = 0.97, t <= {r['T']} s)", "",
             "Windows [0, t_k], t_{k+1} = growth t_k, one network warm-started window to "
             f"window, Adam (1e-3) then L-BFGS in each, seed {r['seed']}; causal arms: "
             "weights over slices of the window. error = max |u - u_ref| / U over 41 heights "
             "x 50 times "
             "(calib.solve(..., model='inertial')); 'figure times': t >= "
             f"{AFTER_RAMP:g} s; 'ramp': t < {AFTER_RAMP:g} s; 'in window': the grid times "
             "<= t_k; wall: cumulative seconds (2 shared cores). loss and terms (mean "
             "squares) of the whole window [0, T] on pinn_diagnosis.py's fixed batch (IC "
             "weighted 50, walls 20).", "",
             f"For comparison: the plateau from a random start, {PLATEAU}; seeded, {SEEDED}.",
             ""]
    for arm, a in r["arms"].items():
        ends = ", ".join(f"{e * 1e3:.3g}" for e in a["windows"])
        causal = f", eps = {a['eps']}, {a['bins']} slices" if a.get("eps") else ""
        lines.append(f"- {arm}: t_k = {ends} ms (growth {a['growth']}), {a['adam']} Adam + "
                     f"{a['lbfgs']} L-BFGS a window{causal}; {a['wall_s']:.0f} s in all")
    lines += ["", "| arm | window end [ms] | in window | figure times in window | figure times | "
             "ramp | all | "
             "loss [0, T] | pde | IC | walls | fluidity residual | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for arm, a in r["arms"].items():
        for row in a["rows"]:
            p, c = row["parts"], row["components"]
            late = [e for t, e in row["err_by_t"] if AFTER_RAMP <= t <= row["t_end"] * (1 + 1e-9)]
            late = f"{max(late):.3g}" if late else "-"
            end = f"{row['t_end'] * 1e3:.3g}"
            if row.get("polish"):
                end = f"then {row['polish']} L-BFGS on [0, T]"
            lines.append(f"| {arm} | {end} | {row['err_window']:.3g} | {late} | "
                         f"{row['err_after_ramp']:.3g} | {row['err_ramp']:.3g} | "
                         f"{row['err']:.3g} | {row['loss']:.3g} | {p['pde0']:.3g} | "
                         f"{p['ic0']:.3g} | {p['bc0']:.3g} | {c['fluidity']:.3g} | "
                         f"{row['wall_s']:.0f} |")
        if not a["done"]:
            lines.append(f"| {arm} | (cut off here) | | | | | | | | | | | |")
    for arm, a in r["arms"].items():
        w = a["rows"][-1].get("causal_weights")
        if w:
            lines += ["", f"{arm}: causal weights of the last window's slices at its end: "
                      + ", ".join(f"{v:.2g}" for v in w)]
    return "\n".join(lines + ["", NOTES])


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(_HERE, "results"))
    parser.add_argument("--arms", nargs="*", default=["plain", "causal"],
                        choices=["plain", "causal"])
    parser.add_argument("--adam", type=int, default=2000, help="Adam steps a window")
    parser.add_argument("--lbfgs", type=int, default=600, help="L-BFGS steps a window")
    parser.add_argument("--t1", type=float, default=2e-4, help="the first window's end [s]")
    parser.add_argument("--growth", type=float, default=3.0)
    parser.add_argument("--eps", type=float, default=1.0, help="causal eps")
    parser.add_argument("--bins", type=int, default=16, help="causal slices a window")
    parser.add_argument("--chunk", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--polish", type=int, default=0,
                        help="L-BFGS steps on the whole window's loss after the last window")
    parser.add_argument("--table-only", action="store_true",
                        help="rewrite pinn_marching.md from pinn_marching.json")
    parser.add_argument("--label", default="", help="appended to the arms' names")
    parser.add_argument("--keep", action="store_true",
                        help="keep the arms already in pinn_marching.json")
    main(parser.parse_args())
