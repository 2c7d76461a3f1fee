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
    against calib.simulate; inverse A on the paper's five shear cases (docs/model.md Table 1)
    and on the channel (default warm start: the spectral state at the starting guess)
    from 30 clean velocity readings, at pinn_estimate's default budget;
  * the paper-faithful formulation's forward accuracy on the shear case A = 0.97 at a
    moderate budget (`--paper-forward` Adam steps; 0 skips it).

Run: `python benchmarks/pinn.py [--out DIR] [--quick]`. Writes pinn.md and pinn.json (into
benchmarks/results; `--quick` into a new temporary folder unless `--out` is given).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile

# This script is named like the `pinn` package: keep its folder off the import path.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import calib  # noqa: E402
from calib._pinn.ngf import Paper, PinnBranchError, PinnCollapseError, pinn_estimate, pinn_forward  # noqa: E402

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


# The start-ups of the paper's figures: the window, and the formulation's options.
STARTUP_WINDOW = {"shear": 0.1, "channel": 0.5}
# The options the ablation kept (see pinn.md, "Start-ups"), Paper()'s defaults: rest
# built into the output with the initial fluidity as the condition, log time. Spelled
# out so that a change of the defaults does not change this benchmark silently.
PAPER_STARTUP = dict(hard_ic=True, time_map="log")


def startup_grid(scene, T):
    """Heights and times the error is taken on: 41 heights; 40 times evenly over (0, T]
    (the paper's figure axes) and 10 log-spaced in the first 2 % (where the band forms
    and, with inertia, momentum diffuses)."""
    y = np.linspace(0.0, float(scene.H), 41)
    t_lin = np.linspace(0.0, T, 41)[1:]
    t = np.unique(np.concatenate([np.geomspace(1e-4, 0.02 * T, 10), t_lin]))
    return y, t, np.isin(t, t_lin)


def _first_below(history, key, target):
    """(iteration, seconds) of the first monitored chunk with history[key] <= target."""
    for it, seconds, values in history:
        if values[key] <= target:
            return it, seconds
    return None, None


def startup_forward(scene_name, params, formulation, model, adam, lbfgs, seed=0,
                    warm_start=None):
    """One forward start-up against the spectral solver (`model`: its transient model),
    with the error over the whole grid after every chunk."""
    scene = calib.Shear() if scene_name == "shear" else calib.Channel()
    T = STARTUP_WINDOW[scene_name]
    y, t, lin = startup_grid(scene, T)
    ref = np.asarray(calib.simulate(scene, params, jnp.asarray(y), jnp.asarray(t),
                                    model=model))
    peak = float(np.max(np.abs(ref)))

    def error(sol):
        e = np.max(np.abs(sol.u(y, t) - ref), axis=1) / peak
        return dict(err=float(e.max()), err_figure=float(e[lin].max()))

    status = "ok"
    try:
        sol = pinn_forward(scene, params, formulation=formulation, t=T, adam_steps=adam,
                           lbfgs_steps=lbfgs, seed=seed, monitor=error, check_branch=False,
                           warm_start=warm_start)
    except PinnCollapseError as exc:
        return dict(status=f"PinnCollapseError: {str(exc)[:120]}")
    u = sol.u(y, t)
    e = np.max(np.abs(u - ref), axis=1) / peak
    it, seconds = _first_below(sol.info.monitored, "err", 0.01)
    return dict(status=status, err=float(e.max()), err_figure=float(e[lin].max()),
                peak_ratio=float(np.max(np.abs(u)) / peak),
                t_worst=float(t[np.argmax(e)]), wall_s=sol.wall_time,
                iterations=sol.iterations, rates=sol.info.steps_per_second,
                to_target_iterations=it, to_target_s=seconds,
                loss=float(sol.history[-1]) if len(sol.history) else None,
                parts={k: float(v) for k, v in sol.info.parts.items()},
                history=[(i, round(sec, 2), v) for i, sec, v in sol.info.monitored])


def startup_inverse(truth, formulation, adam, lbfgs, learning_rate, seed=0,
                    warm_start="auto", init=None, scene_name="shear"):
    """A from clean start-up readings (10 heights x 10 times of the inertial start-up,
    mu_s and b known), with A after every chunk."""
    scene = calib.Shear() if scene_name == "shear" else calib.Channel()
    T = STARTUP_WINDOW[scene_name]
    yd = np.linspace(0.0, float(scene.H), 12)[1:-1]
    td = np.linspace(0.0, T, 11)[1:]
    u = np.asarray(calib.simulate(scene, truth, jnp.asarray(yd), jnp.asarray(td),
                                  model="inertial"))
    Y, Tt = np.meshgrid(yd, td)
    data = calib.Data(scene, Y.ravel(), u.ravel(), t=Tt.ravel())
    est = pinn_estimate([data], ("A",), dict(mu_s=truth["mu_s"], b=truth["b"]),
                        formulation=formulation, adam_steps=adam, lbfgs_steps=lbfgs,
                        learning_rate=learning_rate, seed=seed, warm_start=warm_start,
                        init=init)
    history = [(i, round(sec, 2), dict(error=v["A"] / truth["A"] - 1))
               for i, sec, v in est.info.monitored]
    it, seconds = _first_below([(i, s_, dict(e=abs(v["error"]))) for i, s_, v in history],
                               "e", 5e-3)
    # The loss terms at the end, the loss before and after, and |dL/d log A| against the
    # network's gradients at the start: what held A where it ended.
    return dict(A_true=truth["A"], A=est.estimate["A"],
                error=est.estimate["A"] / truth["A"] - 1, wall_s=est.wall_time,
                iterations=est.iterations, to_target_iterations=it, to_target_s=seconds,
                loss_start=float(est.history[0]), loss_end=float(est.history[-1]),
                terms={k: float(v) for k, v in est.info.parts.items()},
                gradient_ratio=float(est.gradient_ratios.get("A", float("nan"))),
                history=history)


def startups(args):
    """The paper's start-ups from rest (Zolfaghari & Jamali, arXiv 2602.16081, figures
    2-4): the paper formulation (inertial, its own (x, y, t) system) against
    calib.simulate(..., model="inertial"); the reduced one (quasi-static) against the
    quasi-static model; inverse A from start-up readings."""
    paper = Paper(**PAPER_STARTUP)
    rows = []
    cases = [("shear", FORWARD[0]), ("shear", FORWARD[1]), ("channel", CHANNEL)]
    for scene_name, params in cases:
        for label, form, model, adam, lbfgs in (
                ("paper", paper, "inertial", args.paper_adam, args.paper_lbfgs),
                ("paper, as published (no initial fluidity, linear time)",
                 Paper(hard_ic=False, time_map="linear"),
                 "inertial", args.paper_adam, args.paper_lbfgs),
                ("reduced", "reduced", "quasistatic", 2000, args.reduced_lbfgs)):
            if label.startswith("paper, as") and not args.paper_baseline:
                continue
            if label == "reduced" and scene_name == "channel":
                continue  # the reduced transient is quasi-static: the channel is inertial
            rows.append(dict(kind="forward", scene=scene_name, A=params["A"],
                             formulation=label, reference=model,
                             **startup_forward(scene_name, params, form, model, adam,
                                               lbfgs)))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "history"}),
                  flush=True)
    return rows + _inverse_rows(args, "paper", paper, args.paper_inverse_adam, 0, 1e-3)


def startups_warm(args):
    """The paper formulation seeded from the reduced PINN (`warm_start="reduced"`: the
    quasi-static reduced network trained at the same parameters, 2000 Adam + 8000
    L-BFGS, then the paper network fitted to its fields), then L-BFGS on the paper's own
    loss; the inverse seeds from the reduced forward solution at the starting guess
    A = 1, not at the truth. benchmarks/pinn_diagnosis.py shows why a seed is needed."""
    paper = Paper(**PAPER_STARTUP)
    rows = []
    # The last case adds the zero-flux wall condition the paper does not state.
    flux = Paper(**PAPER_STARTUP, wall_flux=True)
    cases = [("shear", FORWARD[0], paper, ""), ("shear", FORWARD[1], paper, ""),
             ("channel", CHANNEL, paper, ""), ("shear", FORWARD[0], flux, ", wall flux")]
    for scene_name, params, form, extra in cases:
        rows.append(dict(kind="forward", scene=scene_name, A=params["A"],
                         formulation="paper, seeded by the reduced PINN" + extra,
                         reference="inertial",
                         **startup_forward(scene_name, params, form, "inertial", 0,
                                           args.warm_lbfgs, warm_start="reduced")))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "history"}), flush=True)
    for A in args.paper_inverse:
        truth = next(c for c in SHEAR_CASES if c["A"] == A)
        # The paper's data weight (1), and the reduced formulation's for clean data (100).
        for w_data in (1.0, 100.0):
            form = Paper(**PAPER_STARTUP, w_data=w_data)
            rows.append(dict(kind="inverse", scene="shear",
                             formulation=f"paper, seeded by the reduced PINN, w_data {w_data:g}",
                             **startup_inverse(truth, form, 0, args.warm_lbfgs, 1e-3,
                                               warm_start="reduced")))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "history"}),
                  flush=True)
    return rows


def startups_inverse_guess(args):
    """The seeded paper inverse started nearer the answer: at the true A (does the paper
    loss keep it there?) and 7 % above it (does it move towards it?), each seeded by the
    reduced PINN at that guess; w_data 100, where the readings weigh most."""
    rows = []
    for A in args.paper_inverse:
        truth = next(c for c in SHEAR_CASES if c["A"] == A)
        for guess in (A, round(1.07 * A, 4)):
            form = Paper(**PAPER_STARTUP, w_data=100.0)
            rows.append(dict(kind="inverse", scene="shear",
                             formulation=f"paper, seeded by the reduced PINN, w_data 100, "
                             f"from A = {guess:g}",
                             **startup_inverse(truth, form, 0, args.warm_lbfgs, 1e-3,
                                               warm_start="reduced", init=dict(A=guess))))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "history"}),
                  flush=True)
    return rows


def _paper_stage_row(row, run, **extra):
    """`row` with the paper stage's result (`run()`, a `startup_inverse` dict, updated by
    `extra`: each a value, or a function of that result), or with the status of a stage
    that the fit's misfit check refused (`PinnBranchError`); printed, less its history."""
    try:
        result = run()
    except PinnBranchError as exc:
        row["status"] = f"PinnBranchError: {str(exc)[:160]}"
    else:
        row.update(result, **{k: v(result) if callable(v) else v for k, v in extra.items()})
    print(json.dumps({k: v for k, v in row.items() if k != "history"}), flush=True)
    return row


def _two_stage(args, truth, scene_name):
    """A in two stages: the reduced PINN's inverse (its defaults), then the paper
    network, seeded by the reduced forward PINN at that A, on its own loss with A free
    (1000 L-BFGS, w_data 100). Returns the reduced stage's result and the paper stage's
    row, whose wall time is both stages' training (the seed's not included) and whose
    'to 0.5 %' counts the second stage; a paper stage refused by the fit's misfit check
    (`PinnBranchError`) is a row with its status."""
    first = startup_inverse(truth, "reduced", 2000, 10000, 3e-3, scene_name=scene_name)
    label = (f"paper{' (channel)' if scene_name == 'channel' else ''}, from the reduced "
             f"inverse's A = {first['A']:.4f} ({first['error']:+.2%}), w_data 100")
    row = _paper_stage_row(
        dict(kind="inverse", scene=scene_name, formulation=label),
        lambda: startup_inverse(truth, Paper(**PAPER_STARTUP, w_data=100.0), 0,
                                args.warm_lbfgs, 1e-3, warm_start="reduced",
                                init=dict(A=first["A"]), scene_name=scene_name),
        wall_s=lambda second: second["wall_s"] + first["wall_s"])
    return first, row


def startups_two_stage(args):
    """The paper formulation's inverse in two stages (`_two_stage`) for the paper's three
    shear figure cases."""
    return [_two_stage(args, next(c for c in SHEAR_CASES if c["A"] == A), "shear")[1]
            for A in (0.84, 0.85, 1.03)]


def startups_channel_inverse(args):
    """The channel's A = 0.48 from its start-up readings (10 x 10 over 0.05-0.5 s) in two
    stages (`_two_stage`), with the reduced stage's own row."""
    first, row = _two_stage(args, CHANNEL, "channel")
    return [dict(kind="inverse", scene="channel", formulation="reduced (channel)", **first),
            row]


def channel_seed(A):
    """The inertial spectral channel start-up at A (81 heights x 200 times over the
    window): the paper network's seed for the channel."""
    scene, T = calib.Channel(), STARTUP_WINDOW["channel"]
    return calib.solve(scene, dict(CHANNEL, A=A), np.linspace(0.0, float(scene.H), 81),
                       np.linspace(0.0, T, 201)[1:], model="inertial")


def startups_channel_spectral(args):
    """The channel start-up is inertial, so its seed should be too: the paper network
    fitted to calib.solve(..., model="inertial") at the truth (a row for the fit alone),
    then L-BFGS on the paper loss, with the fluidity residual divided by g ("relative",
    the default) and by g_ref ("absolute"). benchmarks/pinn_reference_loss.py: at the
    spectral reference itself the relative residual's mean square is 0.21 (degree 128),
    nearly all of it within 10 % of H of the line where tau = 0 (y = 0.53 H), where g is
    smallest; the absolute one's is 4.5e-6."""
    seed = channel_seed(CHANNEL["A"])
    rows = []
    # The seed alone (no step on the paper loss; the fit to the seed does not involve
    # the fluidity residual, so it is the same for both), then each residual's run.
    for norm, steps in (("relative", 0), ("relative", args.warm_lbfgs),
                        ("absolute", args.warm_lbfgs)):
        form = Paper(**PAPER_STARTUP, fluidity_norm=norm)
        label = ("the seed alone" if steps == 0 else f"fluidity residual {norm}")
        rows.append(dict(kind="forward", scene="channel", A=CHANNEL["A"],
                         formulation=f"paper, seeded by the inertial spectral start-up, {label}",
                         reference="inertial",
                         **startup_forward("channel", CHANNEL, form, "inertial", 0, steps,
                                           warm_start=seed)))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "history"}), flush=True)
    return rows


def startups_channel_inverse_spectral(args):
    """The channel's A = 0.48 from its start-up readings (10 x 10 over 0.05-0.5 s) by the
    paper formulation in one stage: seeded by the inertial spectral start-up at the guess
    A = 0.3 (not the reduced PINN, whose quasi-static start-up is 13 % of the peak off
    the inertial one mid-window: studies/results/model_hierarchy), A free from there,
    w_data 100; the fluidity residual relative and absolute. First, the rows of
    `_channel_late_two_stage` (the reduced steady inverse on the last readings, then
    this paper stage from its A), one per data weight of `--channel-data-weights`.
    `--channel-two-stage-only` reruns those and keeps the one-stage rows and the
    two-stage rows of other settings (the 6 x 60 one-batch rows among them)."""
    rows = _channel_late_two_stage(args, args.channel_data_weights)
    if args.channel_two_stage_only:
        # By setting, not by label: the label holds the first stage's A, which a rerun
        # may change in its last digits.
        rerun = [r["setting"] for r in rows]
        return rows + [r for r in _previous(args, "startups_channel_inverse_spectral")
                       if r.get("setting") is None or r["setting"] not in rerun]
    guess = 0.3
    seed = channel_seed(guess)
    for norm in ("relative", "absolute"):
        rows.append(_paper_stage_row(
            dict(kind="inverse", scene="channel",
                 formulation=f"paper (channel), seeded by the inertial spectral start-up "
                 f"at A = {guess:g}, fluidity residual {norm}, w_data 100"),
            lambda norm=norm: startup_inverse(
                CHANNEL, Paper(**PAPER_STARTUP, w_data=100.0, fluidity_norm=norm), 0,
                args.warm_lbfgs, 1e-3, warm_start=seed, init=dict(A=guess),
                scene_name="channel")))
    return rows


# The channel inverse's paper network (`_channel_late_two_stage`).
CHANNEL_PAPER = dict(width=128, depth=8, rad_rounds=8, seed_fluidity_weight=0.1)


def _channel_late_two_stage(args, weights):
    """The channel's A in two stages, each formulation where it holds: the reduced PINN's
    steady inverse (its defaults) on the 10 readings of the last time, 0.5 s, where the
    start-up is 5.1e-5 of the peak off its steady state (`steady_gap`), then the
    paper network on all 100 readings, seeded by the inertial spectral start-up at that A
    (the first stage's estimate, not the truth), with the absolute fluidity residual (on
    the true fields its minimum in A is the truth; the relative one's lies below it:
    results/pinn_reference_loss.md), A free; one row per data weight in `weights` (the
    data term's weight, w_data: a heavier one pins the fields to the readings). Wall
    time: both stages' training.

    The paper network is `CHANNEL_PAPER` (8 x 128, L-BFGS in 8 rounds of RAD batches,
    the seed's fluidity weight 0.1) for `--channel-lbfgs` steps (4000; `--quick`: a
    2 x 16 network): on 6 x 60 with one fixed batch and the seed's default weight 0.3
    A drifts 5-7 % low by 2000 steps, and the 8 x 128 RAD network keeps the first
    stage's A (benchmarks/pinn_channel_seed.py, results/pinn_channel_seed.md). Each
    row's `setting` (w_data, the network, L-BFGS steps) is what a rerun replaces."""
    scene = calib.Channel()
    T = STARTUP_WINDOW["channel"]
    yd = np.linspace(0.0, float(scene.H), 12)[1:-1]
    u_last = np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(yd), jnp.asarray([T]),
                                       model="inertial"))[0]
    # How far the last readings are from the steady state the first stage assumes.
    u_steady = np.asarray(calib.simulate(scene, CHANNEL, jnp.asarray(yd), model="steady"))
    steady_gap = float(np.max(np.abs(u_last - u_steady)) / np.max(np.abs(u_steady)))
    est = pinn_estimate([calib.Data(scene, yd, u_last)], ("A",),
                        dict(mu_s=CHANNEL["mu_s"], b=CHANNEL["b"]))
    first = dict(A=est.estimate["A"], error=est.estimate["A"] / CHANNEL["A"] - 1,
                 wall_s=est.wall_time, steady_gap=steady_gap)
    print(json.dumps(first), flush=True)
    seed = channel_seed(first["A"])
    paper = dict(CHANNEL_PAPER, width=16, depth=2) if args.quick else CHANNEL_PAPER
    rows = []
    for w_data in weights:
        rows.append(_paper_stage_row(
            dict(kind="inverse", scene="channel",
                 setting=dict(w_data=w_data, lbfgs=args.channel_lbfgs, **paper),
                 formulation=f"paper (channel), from the reduced steady inverse on the "
                 f"readings at t = {T:g} s (A = {first['A']:.4f}, {first['error']:+.2%}), "
                 "seeded by the inertial spectral start-up there, fluidity residual "
                 f"absolute, w_data {w_data:g}, {paper['depth']} x {paper['width']}, "
                 f"RAD {paper['rad_rounds']} rounds, seed fluidity weight "
                 f"{paper['seed_fluidity_weight']:g}"),
            lambda w_data=w_data: startup_inverse(
                CHANNEL, Paper(**PAPER_STARTUP, **paper, w_data=w_data,
                               fluidity_norm="absolute"),
                0, args.channel_lbfgs, 1e-3, warm_start=seed, init=dict(A=first["A"]),
                scene_name="channel"),
            wall_s=lambda second: second["wall_s"] + first["wall_s"],
            first_stage_A=first["A"], steady_gap=steady_gap))
    return rows


# (key, label, Paper options, L-BFGS steps in units of --warm-lbfgs)
SIZE_ROWS = [("base", "6 x 60 (the paper's)", {}, 1),
             ("wide", "4 x 128", dict(width=128, depth=4), 1),
             ("deep", "8 x 60", dict(depth=8), 1),
             ("points", "1024 points a step", dict(n_collocation=1024), 1),
             ("lbfgs", "6 x 60, 3x the L-BFGS steps", {}, 3),
             ("ramp", "a quarter of the points in the 1 ms ramp (t <= 2 ms), half of "
              "them by the moving wall", dict(ramp_fraction=0.25), 1),
             ("rad", "RAD batches, L-BFGS in 4 rounds (Wu et al. 2023, k = c = 1)",
              dict(rad_rounds=4), 1),
             ("wide_deep", "8 x 128", dict(width=128, depth=8), 1),
             ("widest", "4 x 256", dict(width=256, depth=4), 1)]


def startups_size(args):
    """One factor at a time on the seeded paper start-up (shear, A = 0.97; seed: the
    reduced PINN, as `startups_warm`): the network's width x depth, the collocation
    points a step, L-BFGS run 3x longer, points gathered in the wall's ramp, and
    residual-based adaptive batches (RAD).
    benchmarks/pinn_reference_loss.py shows the formulation's minimum is the reference
    (its residuals there: 2.3e-9 at degree 64), so what is left is the network's:
    capacity, collocation or optimisation."""
    base = dict(PAPER_STARTUP)
    rows = [r for r in _previous(args, "startups_size")
            if args.size_rows and not r["formulation"].endswith(
                tuple(label for key, label, _, _ in SIZE_ROWS if key in args.size_rows))]
    for key, label, change, steps in SIZE_ROWS:
        if args.size_rows and key not in args.size_rows:
            continue
        steps *= args.warm_lbfgs
        rows.append(dict(kind="forward", scene="shear", A=FORWARD[0]["A"],
                         formulation=f"paper, seeded by the reduced PINN, {label}",
                         reference="inertial",
                         **startup_forward("shear", FORWARD[0], Paper(**base, **change),
                                           "inertial", 0, steps, warm_start="reduced")))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "history"}), flush=True)
    return rows


def startups_reduced(args):
    """The reduced (quasi-static) formulation's inverse on the same start-up readings
    (inertial, t >= 0.01 s, where inertia moves u by < 1e-4 U), at its default budget."""
    return _inverse_rows(args, "reduced", "reduced", 2000, 10000, 3e-3)


def _inverse_rows(args, label, formulation, adam, lbfgs, learning_rate):
    rows = []
    for A in args.paper_inverse:
        truth = next(c for c in SHEAR_CASES if c["A"] == A)
        rows.append(dict(kind="inverse", scene="shear", formulation=label,
                         **startup_inverse(truth, formulation, adam, lbfgs, learning_rate)))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "history"}), flush=True)
    return rows


def _previous(args, section):
    """The rows `section` holds in pinn.json already (kept when only some are rerun)."""
    path = os.path.join(args.out, "pinn.json")
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return json.load(f).get(section, [])


def startup_markdown(rows):
    lines = ["## Start-ups from rest (the paper's figures)", "",
             "Forward: max |u - u_ref| / max |u_ref| over 41 heights x 50 times (40 evenly "
             "over the window, the paper's axes, and 10 log-spaced in its first 2 %); "
             "'figure': over the 40 only. Windows: shear 0.1 s, channel 0.5 s. Target "
             "<= 1 %.", "",
             "| scene | A | formulation | reference | error | figure | worst at t [s] | "
             "iterations | wall [s] | Adam it/s | to 1 % |", "|---|---|---|---|---|---|---|"
             "---|---|---|---|"]
    for r in rows:
        if r["kind"] != "forward":
            continue
        if r["status"] != "ok":
            lines.append(f"| {r['scene']} | {r['A']} | {r['formulation']} | "
                         f"{r['reference']} | {r['status']} | | | | | | |")
            continue
        to = ("not reached" if r["to_target_s"] is None else
              f"{r['to_target_iterations']} it, {r['to_target_s']:.0f} s")
        lines.append(f"| {r['scene']} | {r['A']} | {r['formulation']} | {r['reference']} | "
                     f"{r['err']:.3g} | {r['err_figure']:.3g} | {r['t_worst']:.3g} | "
                     f"{r['iterations']} | {r['wall_s']:.0f} | "
                     f"{r['rates'].get('adam', float('nan')):.0f} | {to} |")
    inverse = [r for r in rows if r["kind"] == "inverse"]
    if inverse:
        lines += ["", "Inverse from 100 clean readings of the inertial start-up (10 heights x "
                  "10 times, 0.01-0.1 s), mu_s and b known; target 0.5 %. Paper formulation: "
                  "Adam only at 1e-3, as the paper; seeded by the reduced PINN (at the starting "
                  "guess A = 1 unless named): L-BFGS only; reduced: its defaults (2000 Adam at "
                  "3e-3 + 10 000 L-BFGS):", "",
                  "| formulation | A | estimate | error | iterations | wall [s] | to 0.5 % |",
                  "|---|---|---|---|---|---|---|"]
        for r in inverse:
            if r.get("status", "ok") != "ok":
                lines.append(f"| {r['formulation']} | | {r['status']} | | | | |")
                continue
            to = ("not reached" if r["to_target_s"] is None else
                  f"{r['to_target_iterations']} it, {r['to_target_s']:.0f} s")
            lines.append(f"| {r['formulation']} | {r['A_true']} | {r['A']:.4f} | "
                         f"{r['error']:+.2%} | {r['iterations']} | {r['wall_s']:.0f} | {to} |")
    lines += ["", "Error history (every 1000 iterations; forward: error, inverse: A's "
              "error):", ""]
    for r in rows:
        if r.get("status", "ok") != "ok":
            continue
        key = "err" if r["kind"] == "forward" else "error"
        pts = [f"{i}: {v[key]:.3g}" for i, _, v in r["history"] if i % 1000 == 0]
        name = (f"{r['kind']} {r['scene']} A = {r.get('A_true', r.get('A'))}, "
                f"{r['formulation']}")
        lines.append(f"- {name}: " + (", ".join(pts) if pts else r.get("note", "-")))
    return "\n".join(lines) + "\n"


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
    text = "\n".join(lines) + "\n"
    if result.get("startups"):
        text += "\n" + startup_markdown(result["startups"]
                                         + result.get("startups_warm", [])
                                         + result.get("startups_inverse_guess", [])
                                         + result.get("startups_two_stage", [])
                                         + result.get("startups_channel_inverse", [])
                                         + result.get("startups_channel_spectral", [])
                                         + result.get("startups_size", [])
                                         + result.get("startups_channel_inverse_spectral",
                                                      [])
                                         + result.get("startups_reduced", []))
    return text


SECTIONS = {"speed": speed, "target": time_to_target, "accuracy": accuracy,
            "paper": paper_forward, "startups": startups,
            "startups_warm": startups_warm, "startups_inverse_guess": startups_inverse_guess,
            "startups_two_stage": startups_two_stage,
            "startups_channel_inverse": startups_channel_inverse,
            "startups_reduced": startups_reduced,
            "startups_channel_spectral": startups_channel_spectral,
            "startups_size": startups_size,
            "startups_channel_inverse_spectral": startups_channel_inverse_spectral}


def main(args):
    result = {}
    path = os.path.join(args.out, "pinn.json")
    if os.path.exists(path):  # sections not rerun keep their earlier results
        with open(path) as f:
            result = json.load(f)
    os.makedirs(args.out, exist_ok=True)
    for name in args.sections:
        result[name] = SECTIONS[name](args)
        # After every section: a run stopped part-way keeps the sections it finished.
        with open(path, "w") as f:
            json.dump(result, f, indent=1)
        text = markdown(result)
        with open(os.path.join(args.out, "pinn.md"), "w") as f:
            f.write(text)
    print(text)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None,
                        help="folder for pinn.json / pinn.md (default benchmarks/results; "
                        "with --quick a new temporary folder holding a copy of its "
                        "pinn.json, so a smoke run never overwrites the measured results)")
    parser.add_argument("--lbfgs", type=int, default=10000, help="L-BFGS budget of the table")
    parser.add_argument("--paper-steps", type=int, default=500,
                        help="Adam steps of the paper formulation's speed runs (two chunks"
                        " of 250, so the rate excludes compilation)")
    parser.add_argument("--paper-forward", type=int, default=8000,
                        help="Adam steps of the paper formulation's accuracy run")
    parser.add_argument("--ladder", type=int, nargs="+", default=[2000, 4000, 8000])
    parser.add_argument("--sections", nargs="+", default=list(SECTIONS),
                        choices=list(SECTIONS), help="what to run (others keep their "
                        "results in pinn.json)")
    parser.add_argument("--paper-adam", type=int, default=10000,
                        help="Adam steps of the paper formulation's start-ups (the paper's)")
    parser.add_argument("--paper-lbfgs", type=int, default=200,
                        help="L-BFGS steps after them (~2 it/s here)")
    parser.add_argument("--paper-baseline", action="store_true",
                        help="also run the paper formulation as published on each start-up")
    parser.add_argument("--reduced-lbfgs", type=int, default=8000,
                        help="L-BFGS steps of the reduced start-ups (after 2000 Adam)")
    parser.add_argument("--paper-inverse", type=float, nargs="*", default=[0.84],
                        help="true A of the paper-formulation inverse start-ups")
    parser.add_argument("--paper-inverse-adam", type=int, default=10000)
    parser.add_argument("--warm-lbfgs", type=int, default=1000,
                        help="L-BFGS steps of the seeded paper start-ups (no Adam)")
    parser.add_argument("--size-rows", nargs="*", default=[],
                        choices=[r[0] for r in SIZE_ROWS],
                        help="startups_size: only these rows (default all)")
    parser.add_argument("--channel-data-weights", type=float, nargs="+",
                        default=[100.0, 1e4],
                        help="startups_channel_inverse_spectral: w_data of its two-stage rows")
    parser.add_argument("--channel-lbfgs", type=int, default=4000,
                        help="startups_channel_inverse_spectral: L-BFGS steps of the "
                        "two-stage rows' paper stage")
    parser.add_argument("--channel-two-stage-only", action="store_true",
                        help="startups_channel_inverse_spectral: rerun only the two-stage "
                        "rows, keep the others in pinn.json")
    parser.add_argument("--quick", action="store_true", help="tiny budgets (a smoke run)")
    a = parser.parse_args()
    if a.quick:
        a.lbfgs, a.paper_steps, a.ladder, a.paper_forward = 200, 20, [200], 0
        a.paper_adam, a.paper_lbfgs, a.reduced_lbfgs, a.paper_inverse_adam = 20, 0, 20, 20
        a.warm_lbfgs = a.channel_lbfgs = 20
    results = os.path.join(os.path.dirname(__file__), "results")
    if a.out is None and a.quick:
        # A smoke run writes beside a copy of the measured results (the sections it does
        # not run keep theirs, as the tables need), never over them.
        a.out = tempfile.mkdtemp(prefix="ngf-pinn-quick-")
        if os.path.exists(os.path.join(results, "pinn.json")):
            shutil.copy(os.path.join(results, "pinn.json"), a.out)
        print(f"writing to {a.out}", flush=True)
    a.out = a.out or results
    main(a)
