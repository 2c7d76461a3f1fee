"""Sequential experiment design: from one shear profile, which experiments to run next.

A user has one steady shear profile (the default scene, inertial number ~2e-3 at the
moving wall; 30 readings, 1 % noise). It fixes mu_s / A^2 and b / A^2 only (docs/model.md,
"Four things", identifiability), and at that slow wall speed hardly b / A^2 either. The study runs
the loop

    fit (A, mu_s, b) -> calib.design over a pool of candidates -> run the best one
    (simulated at the truth, with noise) -> refit with every experiment so far

for a few truths, against two strategies that do not look at the posterior: a grid
(candidates evenly spaced over the pool, in its order) and random picks (several
seeds), each with as many experiments. After every step it records the posterior
volume (1/2 log det of the covariance of the log parameters: the log-volume of the
1-sd ellipsoid, nats) and the sd of each parameter, and what the design predicted
(its expected gain) against what the refit realised (the drop in log-volume).

The pool (`pool`): shear at wall speeds U0 x {1, 10, 100} (U0 = 1e-3 sqrt(g d); the
inertial number at the wall rises with U) and wall pressures Pw0 x {1, 4}, with and
without the wall shear stress; the pressure-driven channel at G = {5, 8, 12, 20} x 1e4
Pa/m; the annular Couette cell at V0 x {1, 10, 100}, with and without the torque. Every
reading set is 30 positions at 1 % noise, a wall stress at 1 %.

Fits: MAP + Laplace (`calib.MAP`, 1000 draws) with the default priors, the
identifiability check off (one shear profile is not identifiable: the priors close the
ridge) and no tension check. Designs: `calib.Fisher()` (256 draws).

Writes design_steps.md/.csv (every step of every run), design_picks.md/.csv (what the
designed loop picked, with the expected gain and the realised one), design_volume.png
(log-volume against the number of experiments, per truth) and design_sd.png (the sd of
each parameter). `--budget small` (2 truths, 3 experiments after the first, 2 random
seeds) takes about half an hour on a shared 2-core machine, `full` (3 truths, 4
experiments, 3 seeds) about an hour.

Reference: K. Chaloner & I. Verdinelli, "Bayesian experimental design: a review",
Statist. Sci. 10, 273 (1995); T. Rainforth et al., "Modern Bayesian experimental
design", Statist. Sci. 39, 100 (2024) (the sequential loop).

Run: `python studies/design.py --budget small --out studies/results/design`.
"""

from __future__ import annotations

import math

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

TRUTHS = [dict(A=0.83, mu_s=0.205, b=1.35),   # the paper's first shear case
          dict(A=0.48, mu_s=0.382, b=0.938),  # glass beads (Henann & Kamrin 2013)
          dict(A=1.03, mu_s=0.145, b=1.20)]   # the paper's fourth case
NAMES = ("A", "mu_s", "b")
BUDGET = {
    "tiny": dict(truths=1, steps=1, seeds=1, draws=200, design_draws=32, small_pool=True),
    "small": dict(truths=2, steps=3, seeds=2, draws=1000, design_draws=256, small_pool=False),
    "full": dict(truths=3, steps=4, seeds=3, draws=1000, design_draws=256, small_pool=False),
}
NOISE = 0.01


def pool(small=False):
    """The candidate experiments (see the module docstring)."""
    import calib

    shear, cell = calib.Shear(), calib.Couette()
    U0, Pw0, V0 = float(shear.U), float(shear.Pw), float(cell.V)
    if small:
        return (calib.design_grid("shear", U=[U0, 100 * U0], wall_stress=[False, True],
                                  noise=NOISE, wall_stress_noise=NOISE)
                + calib.design_grid("channel", G=[8e4], noise=NOISE))
    return (calib.design_grid("shear", U=[U0, 10 * U0, 100 * U0], Pw=[Pw0, 4 * Pw0],
                              wall_stress=[False, True], noise=NOISE,
                              wall_stress_noise=NOISE)
            + calib.design_grid("channel", G=[5e4, 8e4, 1.2e5, 2e5], noise=NOISE)
            + calib.design_grid("couette", V=[V0, 10 * V0, 100 * V0],
                                wall_stress=[False, True], noise=NOISE,
                                wall_stress_noise=NOISE))


def run_experiment(candidate, truth, rng):
    """The candidate's readings at the truth, with 1 % noise (of the peak speed, or of the
    scene's speed scale where the truth does not flow), and its wall stress."""
    import jax.numpy as jnp
    import numpy as np

    import calib

    scene = candidate.scene
    y = np.append(candidate.y, float(scene.stress_wall))
    sol = calib.solve(scene, truth, jnp.asarray(y), model=calib.Steady(n=scene.fit_degree),
                      throw=False)
    u, tau = np.asarray(sol.u[:-1]), float(sol.tau[-1])
    peak = float(np.max(np.abs(u)))
    sigma = NOISE * (peak if peak > 0 else float(scene.speed_scale()))
    readings = u + sigma * rng.standard_normal(u.size)
    if not candidate.wall_stress:
        return candidate.data(readings, sigma=sigma)
    tau_sd = NOISE * abs(tau)
    return candidate.data(readings, tau + tau_sd * rng.standard_normal(),
                          sigma=sigma, wall_stress_sigma=tau_sd)


def fit(datasets, draws, seed):
    import calib

    C.free_compiled_if_many()
    return calib.fit(datasets, infer=NAMES, method=calib.MAP(num_draws=draws), seed=seed,
                     check_identifiability=False, check_tension=False, progress=False)


def summary(fit_result, truth):
    """Posterior log-volume and per-parameter sds (absolute, and of log theta), and how
    far the posterior mean is from the truth (in posterior sds)."""
    import numpy as np

    post = fit_result.posterior["posterior"].to_dataset()
    logs = np.stack([np.log(np.asarray(post[p]).ravel()) for p in NAMES], axis=1)
    cov = np.cov(logs, rowvar=False)
    row = {"log_volume": 0.5 * float(np.linalg.slogdet(cov)[1])}
    for i, p in enumerate(NAMES):
        draws = np.exp(logs[:, i])
        row[f"{p}"] = float(np.mean(draws))
        row[f"sd_{p}"] = float(np.std(draws))
        row[f"rel_sd_{p}"] = float(np.sqrt(cov[i, i]))
        row[f"z_{p}"] = float((np.mean(draws) - truth[p]) / np.std(draws))
    return row


def loop(strategy, truth, candidates, budget, start, seed):
    """One run from `start` (the first shear profile and its fit, shared by every
    strategy), then `steps` experiments chosen by `strategy` ("designed", "grid" or
    "random", whose picks follow `seed`); returns the rows of every step and the picks."""
    import numpy as np

    import calib

    rng = np.random.default_rng(1000 * seed + 7)
    datasets, current = [start[0]], start[1]
    rows = [dict(step=0, experiment="shear profile (start)", **summary(current, truth))]
    picks = []
    order = {"grid": np.linspace(0, len(candidates) - 1, budget["steps"]).round().astype(int),
             "random": rng.permutation(len(candidates))[:budget["steps"]]}.get(strategy)
    for step in range(1, budget["steps"] + 1):
        if strategy == "designed":
            table = calib.design(candidates, current,
                                 method=calib.Fisher(draws=budget["design_draws"]))
            choice, expected = table.rows[0]["index"], table.rows[0]["gain"]
            pick = {k: table.rows[0][k] for k in ("label", "gain", "gain_se", "status")}
            pick |= {f"expected_rel_sd_{p}": table.rows[0][f"rel_sd_{p}"] for p in NAMES}
            pick["runner_up"] = table.rows[1]["label"]
            pick["runner_up_gain"] = table.rows[1]["gain"]
            pick["design_seconds"] = table.timings["total"]
        else:
            choice, expected, pick = int(order[step - 1]), math.nan, None
        before = rows[-1]["log_volume"]
        datasets.append(run_experiment(candidates[choice], truth, rng))
        try:
            current = fit(datasets, budget["draws"], step)
        except C.reported_errors() as err:
            C.say(f"{strategy}: refit failed at step {step}: {type(err).__name__}")
            break
        row = dict(step=step, experiment=candidates[choice].label, **summary(current, truth))
        row["expected_gain"] = expected
        row["realised_gain"] = before - row["log_volume"]
        rows.append(row)
        if pick is not None:
            picks.append(dict(step=step, **pick, realised_gain=row["realised_gain"],
                              **{f"rel_sd_{p}": row[f"rel_sd_{p}"] for p in NAMES}))
        C.say(f"  {strategy} step {step}: {candidates[choice].label} -> log-volume "
              f"{row['log_volume']:.2f}")
    return rows, picks


def plot(rows, out, truths):
    import matplotlib.pyplot as plt
    import numpy as np

    colours = {"designed": "C3", "grid": "C0", "random": "C2"}
    fig, axes = plt.subplots(1, len(truths), figsize=(4.3 * len(truths), 3.8),
                             squeeze=False, constrained_layout=True)
    for j, truth in enumerate(truths):
        ax = axes[0, j]
        for r_key in sorted({(r["strategy"], r["seed"]) for r in rows if r["truth"] == j}):
            sel = [r for r in rows if r["truth"] == j and (r["strategy"], r["seed"]) == r_key]
            ax.plot([1 + r["step"] for r in sel], [r["log_volume"] for r in sel], "o-",
                    color=colours[r_key[0]], alpha=1.0 if r_key[0] != "random" else 0.5,
                    ms=4, label=r_key[0] if r_key[1] == 0 else None)
        ax.set(xlabel="experiments", ylabel="1/2 log det cov(log theta) [nats]",
               title=", ".join(f"{k} = {v:g}" for k, v in truth.items()))
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.title.set_fontsize(9)
        ax.legend(fontsize=7)
    C.savefig(fig, out, "design_volume")

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), constrained_layout=True)
    for i, p in enumerate(NAMES):
        ax = axes[i]
        for strategy, colour in colours.items():
            steps = sorted({r["step"] for r in rows if r["strategy"] == strategy})
            per_step = [[r[f"rel_sd_{p}"] for r in rows if r["strategy"] == strategy
                         and r["step"] == s] for s in steps]
            med = [float(np.exp(np.mean(np.log(v)))) for v in per_step]
            lo, hi = [min(v) for v in per_step], [max(v) for v in per_step]
            x = np.array(steps) + 1
            ax.fill_between(x, lo, hi, color=colour, alpha=0.15)
            ax.plot(x, med, "o-", color=colour, ms=4, label=f"{strategy} (geometric mean, "
                    "range)")
        ax.set_yscale("log")
        ax.set(xlabel="experiments", ylabel=f"posterior sd of log {p}", title=p)
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.legend(fontsize=7)
    C.savefig(fig, out, "design_sd")


def main(argv=None):
    args = C.parser(__doc__, "studies/results/design").parse_args(argv)
    C.setup()
    budget = BUDGET[args.budget]
    candidates = pool(budget["small_pool"])
    truths = TRUTHS[:budget["truths"]]
    C.say(f"design: {len(candidates)} candidates, {len(truths)} truths, "
          f"{budget['steps']} steps ({C.machine()})")
    rows, picks = [], []
    import calib

    for j, truth in enumerate(truths):
        first = C.synthetic(calib.Shear(), truth, n=30, noise=NOISE, seed=args.seed + j)
        start = (first, fit([first], budget["draws"], 0))
        runs = [("designed", 0), ("grid", 0)] + [("random", s) for s in range(budget["seeds"])]
        for strategy, seed in runs:
            C.say(f"truth {j} ({truth}), {strategy}, seed {seed}")
            got, chosen = loop(strategy, truth, candidates, budget, start, args.seed + seed)
            rows += [dict(truth=j, strategy=strategy, seed=seed, **r) for r in got]
            picks += [dict(truth=j, **r) for r in chosen]
    step_cols = ["truth", "strategy", "seed", "step", "experiment", "log_volume",
                 "expected_gain", "realised_gain"] + [
                     f"{k}{p}" for p in NAMES for k in ("", "rel_sd_", "z_")]
    C.write_table(args.out, "design_steps", rows, columns=step_cols,
                  title="Every step: posterior log-volume, relative sd and error (z, in "
                        "posterior sd) of each parameter")
    C.write_table(args.out, "design_picks", picks, title="What the designed loop picked")
    final = []
    for j in range(len(truths)):
        for strategy in ("designed", "grid", "random"):
            last = [r for r in rows if r["truth"] == j and r["strategy"] == strategy
                    and r["step"] == max(x["step"] for x in rows if x["truth"] == j
                                         and x["strategy"] == strategy and x["seed"] ==
                                         r["seed"])]
            if last:
                final.append(dict(truth=j, strategy=strategy, runs=len(last),
                                  log_volume=sum(r["log_volume"] for r in last) / len(last),
                                  **{f"rel_sd_{p}": math.exp(sum(math.log(r[f"rel_sd_{p}"])
                                                                 for r in last) / len(last))
                                     for p in NAMES}))
    C.write_table(args.out, "design_final", final,
                  title=f"After {budget['steps']} experiments beyond the first profile "
                        "(random: means over seeds; sds geometric means)")
    plot(rows, args.out, truths)
    C.say(f"design: wrote {args.out}")


if __name__ == "__main__":
    main()
