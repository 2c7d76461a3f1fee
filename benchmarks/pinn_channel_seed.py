"""How closely the paper network holds the channel it is seeded with, and what that does
to the channel inverse.

benchmarks/pinn.py seeds the paper network (`Paper()`, six outputs) with the inertial
spectral channel start-up, and the network fitted to it ("the seed alone") is 27 % of
the peak off the start-up it was fitted to (worst at 37.5 ms: results/pinn.md). The
fit (`PaperProblem.seed_residual`) matches the six outputs in their scales and the log
of the closure's fluidity g = P gamma_dot / tau_eq, weighted `Paper(seed_fluidity_weight=
...)` (0.3), with 2000 Adam steps and `Paper(seed_lbfgs=...)` (500) L-BFGS steps. g holds
u's derivatives, so the two parts can pull apart.

1. steady: the steady channel (A = 0.48, 81 heights), the network fitted to
   calib.solve's solution and nothing else (no step on the paper loss), for several
   weights, L-BFGS budgets and sizes: u's error against the solution (max over 161
   heights, of the peak) and the paper loss's terms at the fitted network (its PDE
   residual with the absolute fluidity residual). A projection that holds u but not the
   equations (or the reverse) shows there.
2. inverse: the late two-stage channel inverse of benchmarks/pinn.py
   (`_channel_late_two_stage`: the reduced steady inverse on the readings at 0.5 s gives
   A = 0.4815, +0.32 %; the paper network seeded by the inertial spectral start-up at
   that A, absolute fluidity residual, w_data 1e4, 2000 L-BFGS, A free) with the seed's
   fluidity weight of `--weights`: A's error every 250 steps. Also started (A and the
   seed) 5 % above the first stage's A (`--starts`): whether the paper stage itself
   pulls A to the readings' value or only keeps it where it started. `--collocation`
   sets the residual points of the one batch L-BFGS trains on (`Paper(n_collocation=
   ...)`, 256), `--size` the network's width and depth (60 x 6) and `--rad-rounds`
   L-BFGS's rounds on batches drawn by residual-based adaptive sampling (0: one batch,
   `Paper(rad_rounds=...)`); each row also
   measures the PDE term at the trained network on 4096 points it never saw
   (`fresh_residual`), so a network fitted to its collocation points rather than to
   the equations shows. `--save PATH` writes a row's trained network and A (PATH,
   PATH.json); `--go-on PATH` trains on from them for `--lbfgs` more steps, with no seed
   and no fit to it (pinn_estimate's `warm_start` = a paper `PinnSolution`; L-BFGS's
   memory starts afresh): an hour-long row need not be run again from the start. On a
   4 x 24 network with 32 points, 50 + 50 steps gave A +0.41 %, PDE term 0.62, where 100
   steps at once gave +0.42 %, 0.59.
   `--w-data` sets the data term's weight (1e4). Each row also holds the network as
   L-BFGS left it and sets A to 0.48 x (1 + d), d from -5 % to +5 %
   (`residual_in_a`): the PDE term on the fresh points against its value at the
   trained A, i.e. how sharply the equations alone tell A's values apart there.
3. symmetry: whether a network built symmetric about the centre line could hold the
   channel: the pressure at the two walls and the steady profile's distance from its
   mirror image.
4. sensitivity: what the readings tell of A: the inertial start-up at the inverse's
   100 readings with A = 0.48 x (1 + d) against A = 0.48, of the peak (12 s). A 0.5 %
   change of A moves the readings by 0.52 % of the peak (rms): a network that is to
   hold A within 0.5 % must tell fields that far apart.

Run: `python benchmarks/pinn_channel_seed.py [--parts steady symmetry inverse] [--weights
0.03]`;
the results hold that, then `--parts inverse --starts 1.05 --lbfgs 4000 [--collocation
256 1024]`, `--starts 1.0 --lbfgs 6000`, `--weights 0.1 --starts 1.05 --lbfgs 4000`,
`--weights 0.1 --starts 1.0 --lbfgs 4000`, `--weights 0.2 --starts 1.0 --lbfgs 4000`,
`--starts 1.0 --lbfgs 4000 --collocation 1024` and `--weights 0.1 --starts 1.0 --lbfgs 4000
--size 128 8` (also with `--starts 1.05`, and `--starts 1.05 --lbfgs 6000`), and both
starts with `--collocation 1024` at that size, and from the first stage with `--lbfgs
8000` there; `--weights 0.03 0.1 --lbfgs 4000 --rad-rounds 8` (both starts), the same
from the first stage with `--weights 0.1 --size 128 8` (also with `--starts 1.05`, gone
on to 8000 steps with `--go-on`), and
`--parts sensitivity` (inverse rows of other weights, starts, budgets, densities and
sizes are kept, also those another run of the script writes meanwhile). Not yet run:
`--weights 0.1 --starts 1.0 --lbfgs 4000 --w-data W` for W = 100 and 1e6
(steady: the six fits 157 s here; an inverse row's `row_s`: the seed's fit, its
training and the compilations). Writes pinn_channel_seed.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import calib  # noqa: E402
import pinn  # noqa: E402
from calib._forward.params import DEFAULT_T0, as_material  # noqa: E402
from calib._pinn.ngf import (  # noqa: E402
    NGFModel,
    Paper,
    PinnSolution,
    _problem,
    pinn_estimate,
    pinn_forward,
)
from calib._pinn.problems import scene_scales  # noqa: E402

CHANNEL = dict(A=0.48, mu_s=0.382, b=0.938)
T = 0.5
# The reduced PINN's steady inverse on the readings at t = T (benchmarks/pinn.py,
# `_channel_late_two_stage`; reproduced exactly run to run).
FIRST_STAGE_A = 0.4815284529900396

# (weight, L-BFGS steps, width, depth)
STEADY_ROWS = [(0.3, 500, 60, 6), (0.03, 500, 60, 6), (0.0, 500, 60, 6),
               (0.3, 5000, 60, 6), (0.3, 500, 128, 8), (0.3, 5000, 128, 8)]


def steady(args):
    scene = calib.Channel()
    seed = calib.solve(scene, CHANNEL, np.linspace(0.0, float(scene.H), 81))
    y = np.linspace(0.0, float(scene.H), 161)
    ref = np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(y)))
    peak = float(np.max(np.abs(ref)))
    rows = []
    for weight, lbfgs, width, depth in STEADY_ROWS:
        form = Paper(fluidity_norm="absolute", seed_fluidity_weight=weight,
                     seed_lbfgs=lbfgs, width=width, depth=depth)
        start = time.perf_counter()
        sol = pinn_forward(scene, CHANNEL, formulation=form, adam_steps=0, lbfgs_steps=0,
                           warm_start=seed, check_branch=False)
        seconds = time.perf_counter() - start  # the fit (and its compilation) alone
        e = np.abs(sol.u(y) - ref) / peak
        rows.append(dict(weight=weight, seed_lbfgs=lbfgs, size=f"{depth} x {width}",
                         err=float(e.max()), y_worst=float(y[np.argmax(e)] / scene.H),
                         fit_s=seconds,
                         terms={k: float(v) for k, v in sol.info.parts.items()}))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def symmetry(args):
    """Whether a network built symmetric about the centre line could hold the channel:
    the lithostatic pressure at the two walls and how far the steady profile (A = 0.48,
    161 heights) is from its mirror image u(H - y), of its peak."""
    scene = calib.Channel()
    y = np.linspace(0.0, float(scene.H), 161)
    u = np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(y)))
    row = dict(P_bottom=float(scene.pressure(0.0)), P_top=float(scene.pressure(scene.H)),
               mirror_off=float(np.max(np.abs(u - u[::-1])) / np.max(u)),
               y_peak=float(y[np.argmax(u)] / scene.H))
    print(json.dumps(row), flush=True)
    return row


def _readings(scene):
    """The inverse's readings: the inertial start-up (A = 0.48) at 10 heights and 10
    times up to T, noise-free."""
    yd = np.linspace(0.0, float(scene.H), 12)[1:-1]
    td = np.linspace(0.0, T, 11)[1:]
    u = np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(yd), jnp.asarray(td),
                                  model="inertial"))
    Y, Tt = np.meshgrid(yd, td)
    return calib.Data(scene, Y.ravel(), u.ravel(), t=Tt.ravel())


def inverse(args):
    scene = calib.Channel()
    data = _readings(scene)
    rows = []
    width, depth = args.size
    combos = [(w, f, n) for w in args.weights for f in args.starts for n in args.collocation]
    if (args.save or args.go_on) and len(combos) != 1:
        raise SystemExit("--save and --go-on take one row: one weight, start and density")
    for weight, factor, n_col in combos:
        began = time.perf_counter()
        start = FIRST_STAGE_A * factor
        form = Paper(hard_ic=True, time_map="log", w_data=args.w_data, fluidity_norm="absolute",
                     seed_fluidity_weight=weight, n_collocation=n_col, width=width,
                     depth=depth, rad_rounds=args.rad_rounds)
        row = dict(weight=weight, A_start=start, lbfgs=args.lbfgs, collocation=n_col,
                   size=f"{depth} x {width}", rad_rounds=args.rad_rounds,
                   w_data=args.w_data)
        before = dict(lbfgs=0, history=[], wall_s=0.0, row_s=0.0)
        if args.go_on:
            warm, before = _saved_solution(args.go_on, data, form, start, row)
            init = None  # the saved A
        else:
            warm = calib.solve(scene, dict(CHANNEL, A=start),
                               np.linspace(0.0, float(scene.H), 81),
                               np.linspace(0.0, T, 201)[1:], model="inertial")
            init = dict(A=start)
        est = pinn_estimate([data], ("A",), dict(mu_s=CHANNEL["mu_s"], b=CHANNEL["b"]),
                            formulation=form, adam_steps=0, lbfgs_steps=args.lbfgs,
                            learning_rate=1e-3, warm_start=warm, init=init)
        done = before["lbfgs"]
        row.update(lbfgs=done + args.lbfgs, A=est.estimate["A"],
                   error=est.estimate["A"] / CHANNEL["A"] - 1,
                   wall_s=before["wall_s"] + est.wall_time,
                   history=before["history"] + [(done + i, v["A"] / CHANNEL["A"] - 1)
                                                for i, _, v in est.info.monitored],
                   terms={k: float(v) for k, v in est.info.parts.items()},
                   fresh=fresh_residual(est.solutions[0]),
                   a_profile=residual_in_a(est.solutions[0]),
                   row_s=before["row_s"] + time.perf_counter() - began)
        if done:
            row["went_on_at"] = done
        if args.save:
            _save(args.save, est.solutions[0], row, data)
        rows.append(row)
        print(json.dumps(rows[-1]), flush=True)
    return rows


# What a saved row must share with the run that goes on from it.
_SAME = ("weight", "A_start", "collocation", "size", "rad_rounds", "w_data")
_W_DATA = 1e4
# What rows from before an option ran with (`--rad-rounds`: none; `--w-data`: 1e4).
_OLDER = dict(rad_rounds=0, went_on_at=0, w_data=_W_DATA)


def _save(path, solution, row, data):
    """The trained model (network and A) to `path` (equinox's leaves), and beside it,
    in `path`.json, the row so far and the velocities at the readings: what `--go-on`
    needs to go on from it, and to check that it got the same network back."""
    eqx.tree_serialise_leaves(path, solution.model)
    with open(path + ".json", "w") as f:
        json.dump(dict(row, u_readings=_at_readings(solution, data).tolist()), f)


def _saved_solution(path, data, form, start, row):
    """The solution `--save` wrote to `path`, as a paper `PinnSolution` that
    pinn_estimate's `warm_start` goes on training (its A included), and the row so far.
    The model is read into one built as pinn_estimate builds it from the same readings,
    formulation and starting A (so with the same scales), and checked: its velocities
    at the readings must be the saved ones."""
    with open(path + ".json") as f:
        saved = json.load(f)
    differ = [k for k in _SAME if saved.get(k, _OLDER.get(k)) != row[k]]
    if differ:
        raise SystemExit(f"--go-on {path}: its row has other {differ}: "
                         f"{ {k: saved.get(k) for k in differ} }")
    known = dict(mu_s=CHANNEL["mu_s"], b=CHANNEL["b"], t0=DEFAULT_T0)
    scales = scene_scales(data.scene, as_material(dict(known, A=start)), float(np.max(data.t)),
                          u_data=data.u)
    problem = _problem(form, data.scene, scales)
    like = NGFModel((problem.init(jax.random.key(0)),), {"A": pinn.Positive(start)},
                    {k: jnp.asarray(v, float) for k, v in known.items()})
    model = eqx.tree_deserialise_leaves(path, like)
    A = float(pinn.values(model.scalars)["A"])
    solution = PinnSolution(data.scene, dict(known, A=A), "paper", model, problem, None)
    if not np.allclose(_at_readings(solution, data), saved["u_readings"], rtol=1e-12,
                       atol=0.0):
        raise SystemExit(f"--go-on {path}: the network read back does not give the "
                         "velocities saved with it")
    return solution, saved


def _at_readings(solution, data):
    return np.array([solution.u(np.array([y]), np.array([t]))[0, 0]
                     for y, t in zip(data.y, data.t, strict=True)])


def fresh_residual(solution, n_batches=16):
    """The PDE term (mean square over every column, as the loss takes it) at the trained
    network on points L-BFGS never saw: `n_batches` fresh draws of the problem's own
    sampler (seeds apart from the training's), and each equation's share. L-BFGS trains
    on one fixed batch (`pinn.train`): a term far lower on that batch than here is a
    network fitted to its collocation points, not to the equations."""
    problem, part = solution.problem, solution.model.parts[0]
    material = solution.model.material()
    x = _fresh_points(problem, n_batches)
    r = np.asarray(problem.residual(part, material, x))
    return dict(total=float(np.mean(r**2)), points=int(len(x)),
                **{name: float(np.mean(r[:, j] ** 2))
                   for j, name in enumerate(problem.equations)})


def _fresh_points(problem, n_batches):
    """`n_batches` draws of the problem's own residual sampler, with seeds apart from
    the training's."""
    return jnp.concatenate([problem.sample(jax.random.key(10_000 + k))["pde"]
                            for k in range(n_batches)])


# A's offsets from the truth at which `residual_in_a` holds the trained network.
PROFILE = (-0.05, -0.02, -0.01, -0.005, 0.0, 0.005, 0.01, 0.02, 0.05)


def residual_in_a(solution, n_batches=16):
    """The PDE term on `fresh_residual`'s points at the trained network held as it is,
    with A set to the truth times 1 + each of `PROFILE` and to the trained A: how much
    the equations alone, at the network L-BFGS ended on, tell A's values apart. A term
    that rises by a small fraction of itself from the trained A to the truth is a loss
    that cannot hold A there (the data term does not see A)."""
    problem, part = solution.problem, solution.model.parts[0]
    material = solution.model.material()
    x = _fresh_points(problem, n_batches)
    term = eqx.filter_jit(lambda A: jnp.mean(jnp.square(problem.residual(
        part, eqx.tree_at(lambda m: m.A, material, A), x))))
    trained = float(material.A)
    return dict(trained=float(term(jnp.asarray(trained))),
                at=[(d, float(term(jnp.asarray(CHANNEL["A"] * (1 + d))))) for d in PROFILE])


def sensitivity(args):
    """How much the readings themselves tell A's values apart: the inertial start-up at
    the 100 readings (`inverse`'s) with A = 0.48 times 1 + d, against A = 0.48, of the
    peak (max and root mean square over the readings)."""
    scene = calib.Channel()
    data = _readings(scene)
    y, t = jnp.asarray(np.unique(data.y)), jnp.asarray(np.unique(data.t))
    at = lambda A: np.asarray(calib.simulate(scene, dict(CHANNEL, A=A), y, t,  # noqa: E731
                                             model="inertial"))
    u = at(CHANNEL["A"])
    peak = float(np.max(np.abs(u)))
    rows = []
    for d in (-0.05, -0.01, -0.005, 0.005, 0.01, 0.05):
        du = np.abs(at(CHANNEL["A"] * (1 + d)) - u) / peak
        rows.append(dict(d=d, max=float(du.max()), rms=float(np.sqrt(np.mean(du**2)))))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def _key(row):
    return (row["weight"], row["A_start"], row["lbfgs"], row["collocation"], row["size"],
            *(row.get(k, v) for k, v in _OLDER.items()))


def _table(header, rows):
    """A markdown table's lines: the header, its rule and one line per row of cells."""
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(row) + " |" for row in rows])


def markdown(result):
    lines = ["# The paper network's fit to the channel it is seeded with", "",
             "benchmarks/pinn_channel_seed.py. u's error of the peak; terms of the paper "
             "loss (absolute fluidity residual) at the fitted network.", ""]
    if result.get("steady"):
        lines += ["## The steady channel (A = 0.48), the fit alone", "",
                  "| fluidity weight | L-BFGS | size | u error | worst at y/H | PDE term | "
                  "wall term | fit (s) |", "|---|---|---|---|---|---|---|---|"]
        for r in result["steady"]:
            lines.append(f"| {r['weight']:g} | {r['seed_lbfgs']} | {r['size']} | "
                         f"{r['err']:.4f} | {r['y_worst']:.3f} | {r['terms']['pde0']:.3g} | "
                         f"{r['terms']['bc0']:.2g} | "
                         f"{format(r['fit_s'], '.0f') if 'fit_s' in r else '—'} |")
        lines.append("")
    if result.get("symmetry"):
        r = result["symmetry"]
        lines += ["## Is the channel symmetric? (steady, A = 0.48)", "",
                  f"Lithostatic pressure {r['P_bottom']:.0f} Pa at the bottom, "
                  f"{r['P_top']:.0f} Pa at the top ({1 - r['P_top'] / r['P_bottom']:.1%} "
                  f"less); u is {r['mirror_off']:.2%} of its peak off its mirror image "
                  f"u(H - y), its peak at y/H = {r['y_peak']:.3f}.", ""]
    if result.get("inverse"):
        lines += ["## The late two-stage channel inverse (w_data 1e4; the first stage "
                  "gave A = 0.4815; rows of another w_data say so)", "",
                  "PDE term on fresh points: the term at the trained network on 16 new "
                  "draws of the sampler (—: not measured in that run), its largest "
                  "equation in brackets.", "",
                  "| fluidity weight | from A = | size | collocation | L-BFGS | "
                  "A's error every 250 steps | A | data term | PDE term | "
                  "PDE term on fresh points | training (s) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in result["inverse"]:
            hist = ", ".join(f"{e:+.2%}" for _, e in r["history"])
            fresh = "—"
            if "fresh" in r:
                worst = max((k for k in r["fresh"] if k not in ("total", "points")),
                            key=lambda k: r["fresh"][k])
                fresh = f"{r['fresh']['total']:.2g} ({worst} {r['fresh'][worst]:.2g})"
            rounds = r.get("rad_rounds", _OLDER["rad_rounds"])
            rad = f", RAD {rounds} rounds" if rounds else ""
            went_on = f" (went on at {r['went_on_at']})" if r.get("went_on_at") else ""
            w_data = r.get("w_data", _OLDER["w_data"])
            weight = f"{r['weight']:g}" + (f" (w_data {w_data:g})" if w_data != _W_DATA
                                          else "")
            lines.append(f"| {weight} | {r['A_start']:.4f} "
                         f"({r['A_start'] / CHANNEL['A'] - 1:+.2%}) | {r['size']} | "
                         f"{r['collocation']}{rad} | {r['lbfgs']}{went_on} | {hist} | "
                         f"{r['A']:.4f} ({r['error']:+.2%}) | "
                         f"{r['terms']['data0']:.2g} | {r['terms']['pde0']:.2g} | {fresh} | "
                         f"{r['wall_s']:.0f} |")
        profiled = [r for r in result["inverse"] if "a_profile" in r]
        if profiled:
            lines += ["", "### The PDE term at the trained network, A moved", "",
                      "The term on the fresh points with the network held as L-BFGS left "
                      "it and A set to 0.48 times 1 + each offset (`residual_in_a`), as a "
                      "ratio to the term at the trained A.", ""]
            lines += _table(
                ["row (weight, from, size, points, L-BFGS)", "trained A's error"]
                + [f"{d:+.1%}" for d in PROFILE],
                [[f"{r['weight']:g}, {r['A_start']:.4f}, {r['size']}, {r['collocation']}, "
                  f"{r['lbfgs']}", f"{r['error']:+.2%}"]
                 + [f"{v / r['a_profile']['trained']:.3f}" for _, v in r["a_profile"]["at"]]
                 for r in profiled])
        lines.append("")
    if result.get("sensitivity"):
        lines += ["## What the readings tell of A", "",
                  "The inertial start-up at the inverse's 100 readings with A = 0.48 "
                  "times 1 + d, against A = 0.48, of the peak (`sensitivity`).", ""]
        lines += _table(["d", "max", "rms"],
                        [[f"{r['d']:+.1%}", f"{r['max']:.2e}", f"{r['rms']:.2e}"]
                         for r in result["sensitivity"]])
        lines.append("")
    return "\n".join(lines) + "\n"


def main(args):
    path = os.path.join(args.out, "pinn_channel_seed.json")
    result = {}
    for part in args.parts:
        rows = {"steady": steady, "symmetry": symmetry, "inverse": inverse,
                "sensitivity": sensitivity}[part](args)
        # Read only now, so that rows another run wrote meanwhile are kept: parts not
        # rerun keep their results, and so do inverse rows of other starts, budgets or
        # densities.
        if os.path.exists(path):
            with open(path) as f:
                result = json.load(f)
        if part == "inverse":
            done = {_key(r) for r in rows}
            rows = [r for r in result.get("inverse", []) if _key(r) not in done] + rows
        result[part] = rows
        with open(path, "w") as f:
            json.dump(result, f, indent=1)
        with open(os.path.join(args.out, "pinn_channel_seed.md"), "w") as f:
            f.write(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(_HERE, "results"))
    parser.add_argument("--parts", nargs="+", default=["steady", "symmetry", "inverse"],
                        choices=["steady", "symmetry", "inverse", "sensitivity"])
    parser.add_argument("--weights", type=float, nargs="+", default=[0.03])
    parser.add_argument("--starts", type=float, nargs="+", default=[1.0, 1.05],
                        help="inverse: A's starting values (and the seed's A), as factors "
                        "of the first stage's A")
    parser.add_argument("--lbfgs", type=int, default=2000)
    parser.add_argument("--collocation", type=int, nargs="+", default=[256],
                        help="inverse: the paper's residual points per batch "
                        "(`Paper(n_collocation=...)`)")
    parser.add_argument("--size", type=int, nargs=2, default=[60, 6],
                        metavar=("WIDTH", "DEPTH"),
                        help="inverse: the paper network's width and depth (`Paper(width=..., "
                        "depth=...)`)")
    parser.add_argument("--rad-rounds", type=int, default=0,
                        help="inverse: L-BFGS in this many rounds, each on a batch drawn by "
                        "residual-based adaptive sampling (`Paper(rad_rounds=...)`; 0: one "
                        "fixed batch)")
    parser.add_argument("--w-data", type=float, default=_W_DATA,
                        help="inverse: the data term's weight (`Paper(w_data=...)`)")
    parser.add_argument("--save", metavar="PATH",
                        help="inverse: write the trained network and A to PATH (and the row "
                        "so far to PATH.json), for a later --go-on")
    parser.add_argument("--go-on", metavar="PATH",
                        help="inverse: go on training, `--lbfgs` more steps, from the network "
                        "and A that --save wrote to PATH (no seed, no fit to it); the row "
                        "counts the steps before")
    main(parser.parse_args())
