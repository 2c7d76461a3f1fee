"""Where the methods fail: noise, sparsity, time windows, the channel's critical A, a wrong
"known" mu_s, and joint (A, mu_s, b) from one experiment against several.

Reference: docs/model.md, "Four things every solver must respect" (g = 0 always solves,
wrong branches, the bifurcation in A, identifiability) and the paper's inverse setting
(Zolfaghari & Jamali, arXiv 2602.16081: mu_s and b known). Base case: the paper's first
shear case (A = 0.83, mu_s = 0.205, b = 1.35); channel: A_c ~ 0.83 for mu_s = 0.382,
b = 0.938. Every failure is caught as the toolkit reports it and recorded as a row.

Sections (one table each, stability_<section>.md/.csv, and stability.png):
  noise      0 .. 10 % noise, 30 points (MAP + Laplace; NUTS at one level)
  points     5 .. 200 readings, 1 % noise (MAP)
  window     transient readings only early (t <= 10 ms) or only late (t >= 0.1 s) (MAP)
  critical   channel as A -> A_c: steady status, peak speed, Newton steps; the steady solve
             from poor guesses (flat g_init, plain Newton); the PINN from a flat start
             (collapse) and seeded; the posterior's width and skew (NUTS)
  wrong_mu   a wrong "known" mu_s: the bias of A, and whether R-hat, the verdict or the
             residuals (chi2 per reading at the posterior predictive mean) notice
  joint      (A, mu_s, b) from one steady shear profile (refused before sampling) and
             from a shear plus a channel profile (MAP)

Run: `python studies/stability.py --budget small --out studies/results/stability`.
"""

from __future__ import annotations

import math

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

BUDGET = {
    # tiny (the CI smoke test): no transient window, whose compile is most of its cost;
    # transient fits are tested in tests/test_calibration.py.
    "tiny": dict(noise=[0.1], points=[5], window=[], critical=[0.8],
                 wrong_mu=[0.18], joint=False, critical_nuts=False,
                 nuts=dict(num_warmup=20, num_samples=20, num_chains=2),
                 pinn=dict(adam_steps=10, lbfgs_steps=0)),
    "small": dict(noise=[0.0, 0.003, 0.01, 0.03, 0.1], points=[5, 15, 50, 200],
                  window=["early", "late"], critical=[0.6, 0.75, 0.8, 0.82, 0.85],
                  wrong_mu=[0.18, 0.195, 0.205, 0.215, 0.23], joint=True, critical_nuts=True,
                  nuts=dict(num_warmup=150, num_samples=150, num_chains=2),
                  pinn=dict(adam_steps=1000, lbfgs_steps=1000)),
    "full": dict(noise=[0.0, 0.001, 0.003, 0.01, 0.03, 0.05, 0.1],
                 points=[5, 10, 15, 30, 50, 100, 200], window=["early", "late"],
                 critical=[0.5, 0.6, 0.7, 0.75, 0.8, 0.81, 0.82, 0.825, 0.85],
                 wrong_mu=[0.17, 0.18, 0.19, 0.195, 0.205, 0.215, 0.22, 0.23, 0.24],
                 joint=True, critical_nuts=True,
                 nuts=dict(num_warmup=500, num_samples=1000, num_chains=4),
                 pinn=dict(adam_steps=5000, lbfgs_steps=5000)),
}
CASE = C.TABLE1[0][0]
KNOWN = C.known_of(CASE, ("A",))
COLS = ["section", "setting", "method", "A", "A_sd", "A_lo", "A_hi", "abs_err", "covered",
        "seconds", "status", "message"]


def _finish(row, truth):
    a = row.get("A", math.nan)
    row["abs_err"] = abs(a - truth) if math.isfinite(a) else math.nan
    lo, hi = row.get("A_lo", math.nan), row.get("A_hi", math.nan)
    row["covered"] = ("yes" if lo <= truth <= hi else "NO") if math.isfinite(lo) else ""
    row.setdefault("A", math.nan)
    return row


def noise(b, seed, shear):
    rows = []
    for level in b["noise"]:
        data = C.synthetic(shear, CASE, n=30, noise=level, seed=seed)
        methods = ["map"] + (["nuts"] if level == 0.01 else [])
        for m in methods:
            C.say(f"stability: noise {level:.1%} ({m})")
            row, _ = C.run_method(data, m, ("A",), KNOWN, nuts=b["nuts"], seed=seed)
            rows.append(_finish(dict(row, section="noise", setting=f"{level:.1%}"),
                                CASE["A"]))
    return rows


def points(b, seed, shear):
    rows = []
    for n in b["points"]:
        C.say(f"stability: {n} points")
        data = C.synthetic(shear, CASE, n=n, noise=0.01, seed=seed)
        row, _ = C.run_method(data, "map", ("A",), KNOWN, nuts=b["nuts"], seed=seed)
        rows.append(_finish(dict(row, section="points", setting=str(n)), CASE["A"]))
    return rows


def window(b, seed, shear):
    import numpy as np

    times = {"early": np.array([0.002, 0.004, 0.006, 0.008, 0.01]),
             "late": np.array([0.1, 0.125, 0.15, 0.175, 0.2])}
    rows = []
    for w in b["window"]:
        C.say(f"stability: {w} times only")
        data = C.synthetic(shear, CASE, n=6, noise=0.01, seed=seed, t=times[w])
        row, _ = C.run_method(data, "map", ("A",), KNOWN, nuts=b["nuts"], seed=seed)
        rows.append(_finish(dict(row, section="window",
                                 setting=f"{w}: t in [{times[w][0]}, {times[w][-1]}] s, "
                                         "6 heights"), CASE["A"]))
    return rows


STARTS = (("PTC from a flat g_init", "flat", None), ("Newton from a flat g_init", "flat", math.inf),
          ("Newton from the local rheology", "local", math.inf))


def _poor_starts(scene, p, y, reference, peak):
    """The steady solve from poor guesses (calib.Steady(start=, first_step=)): status,
    steps, and how far the state is from the default start's (PTC from the local
    rheology)."""
    import jax.numpy as jnp
    import numpy as np

    import calib

    rows = []
    for label, start, first_step in STARTS:
        model = calib.Steady(start=start, first_step=first_step)
        sol = calib.solve(scene, p, jnp.asarray(y), model=model, throw=False)
        status = calib.Status(int(sol.status)).name
        diff = float(np.max(np.abs(np.asarray(sol.u) - np.asarray(reference.u))))
        rows.append(dict(section="critical", setting=f"A = {p['A']}", method=label, A=p["A"],
                         status=status, message=f"{int(sol.iterations)} steps; max |u - u_default| "
                         f"{diff / max(peak, 1e-300):.1e} of the peak" if peak > 0 else
                         f"{int(sol.iterations)} steps; max |u| {diff:.1e} m/s"))
    return rows


def critical(b, seed):
    import jax.numpy as jnp
    import numpy as np

    import calib

    channel = calib.Channel()
    y = C.heights(channel, 30)
    rows = []
    for a in b["critical"]:
        p = dict(C.CHANNEL, A=a)
        C.say(f"stability: channel A = {a}")
        sol = calib.solve(channel, p, jnp.asarray(y), model="steady", throw=False)
        status = calib.Status(int(sol.status)).name
        peak = float(np.max(np.abs(np.asarray(sol.u))))
        rows.append(dict(section="critical", setting=f"A = {a}", method="spectral steady",
                         A=a, status=status, message=f"peak u {peak:.3g} m/s, "
                         f"{int(sol.iterations)} PTC/Newton steps"))
        rows += _poor_starts(channel, p, y, sol, peak)
        for label, warm in (("PINN forward, flat start", None),
                            ("PINN forward, seeded by spectral", sol)):
            if warm is not None and status != "SUCCESS":
                continue
            out, msg = C.guarded(label, calib.pinn_forward, channel, p, warm_start=warm,
                                 seed=seed, **b["pinn"])
            row = dict(section="critical", setting=f"A = {a}", method=label, A=a,
                       status="ok" if out is not None else msg.split(":")[0],
                       message=msg if out is None else "")
            if out is not None:
                err = float(np.max(np.abs(out.u(y) - np.asarray(sol.u))) / max(peak, 1e-300))
                row.update(seconds=out.wall_time, message=f"rel. max error {err:.2e}")
            rows.append(row)
        if b["critical_nuts"] and status == "SUCCESS":
            data = C.synthetic(channel, p, n=30, noise=0.01, seed=seed)
            fit_row, fit = C.run_method(data, "nuts", ("A",), C.known_of(p, ("A",)),
                                        nuts=b["nuts"], seed=seed)
            if fit is not None:
                draws = np.asarray(fit.posterior["posterior"]["A"]).ravel()
                skew = float(np.mean((draws - draws.mean()) ** 3) / np.std(draws) ** 3)
                fit_row["message"] = (f"skewness {skew:.2f}; rel. sd "
                                      f"{fit_row['A_sd'] / fit_row['A']:.1e}. "
                                      + fit_row["message"])
            rows.append(_finish(dict(fit_row, section="critical", setting=f"A = {a}",
                                     method="NUTS (30 pts, 1 %)"), a))
    return rows


def wrong_mu(b, seed, shear):
    import numpy as np

    rows = []
    data = C.synthetic(shear, CASE, n=30, noise=0.01, seed=seed)
    for mu in b["wrong_mu"]:
        C.say(f"stability: known mu_s = {mu} (true {CASE['mu_s']})")
        row, fit = C.run_method(data, "nuts", ("A",), dict(KNOWN, mu_s=mu), nuts=b["nuts"],
                                seed=seed)
        if fit is not None:
            ppc = np.asarray(fit.posterior["posterior_predictive"]["u_0"])
            mean = ppc.reshape(-1, ppc.shape[-1]).mean(0)
            chi2 = float(np.mean(((np.asarray(data.u) - mean) / np.asarray(data.sigma)) ** 2))
            row["message"] = (f"chi2/reading {chi2:.2f}; R-hat {row['rhat']:.3f}; "
                              f"verdict: {row['message'] or 'all checks passed'}")
        rows.append(_finish(dict(row, section="wrong_mu",
                                 setting=f"known mu_s = {mu} ({mu / CASE['mu_s'] - 1:+.0%})",
                                 method="nuts"), CASE["A"]))
    return rows


def joint(b, seed, shear):
    import calib

    rows = []
    data = C.synthetic(shear, CASE, n=30, noise=0.01, seed=seed)
    C.say("stability: joint (A, mu_s, b) from one shear profile")
    row, _ = C.run_method(data, "map", ("A", "mu_s", "b"), {}, nuts=b["nuts"], seed=seed)
    rows.append(_finish(dict(row, section="joint", setting="one steady shear profile"),
                        CASE["A"]))
    if b["joint"]:
        C.say("stability: joint (A, mu_s, b) from shear + channel")
        # one material in both scenes: the shear case's
        both = [data, C.synthetic(calib.Channel(), CASE, n=30, noise=0.01, seed=seed + 1)]
        row, _ = C.run_method(both, "map", ("A", "mu_s", "b"), {}, nuts=b["nuts"], seed=seed)
        msg = ", ".join(f"{k} = {row[k]:.4g} +- {row[k + '_sd']:.2g} (true {CASE[k]})"
                        for k in ("mu_s", "b") if k in row)
        row["message"] = msg + ("; " + row["message"] if row.get("message") else "")
        rows.append(_finish(dict(row, section="joint", setting="shear + channel profiles"),
                            CASE["A"]))
    return rows


def main(argv=None):
    import calib

    args = C.parser(__doc__, "studies/results/stability").parse_args(argv)
    C.setup()
    b = BUDGET[args.budget]
    shear = calib.Shear()
    tables = {}
    for name, fn in (("noise", lambda: noise(b, args.seed, shear)),
                     ("points", lambda: points(b, args.seed, shear)),
                     ("window", lambda: window(b, args.seed, shear)),
                     ("critical", lambda: critical(b, args.seed)),
                     ("wrong_mu", lambda: wrong_mu(b, args.seed, shear)),
                     ("joint", lambda: joint(b, args.seed, shear))):
        tables[name] = fn()
        C.write_table(args.out, f"stability_{name}", tables[name], COLS,
                      title=f"Stability: {name} (budget {args.budget}; {C.machine()})")
    plot(tables, args.out)
    return tables


def plot(tables, out):
    import matplotlib.pyplot as plt
    import numpy as np

    def num(r, k):
        v = r.get(k, math.nan)
        return float(v) if v not in ("", "-", None) else math.nan

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), layout="constrained")
    for ax, name, xlabel in ((axes[0], "noise", "noise [% of peak]"),
                             (axes[1], "points", "readings")):
        rows = [r for r in tables[name] if r["method"] == "map" and np.isfinite(num(r, "A"))]
        x = [float(str(r["setting"]).rstrip("%")) for r in rows]
        ax.errorbar(x, [num(r, "A") for r in rows],
                    [2 * np.nan_to_num(num(r, "A_sd")) for r in rows], fmt="o")
        ax.axhline(CASE["A"], color="k", lw=0.8)
        if name == "noise":
            ax.set_xscale("symlog", linthresh=0.1)
            ax.set_xlim(-0.02, 15)
        else:
            ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("A (MAP +- 2 sd)")
        ax.set_title(f"shear A = {CASE['A']}: {name}", fontsize=8)
    rows = [r for r in tables["wrong_mu"] if np.isfinite(num(r, "A"))]
    mus = [float(str(r["setting"]).split("=")[1].split()[0]) for r in rows]
    axes[2].errorbar(mus, [num(r, "A") for r in rows], [2 * num(r, "A_sd") for r in rows],
                     fmt="o")
    axes[2].axhline(CASE["A"], color="k", lw=0.8)
    axes[2].axvline(CASE["mu_s"], color="k", ls=":", lw=0.8)
    axes[2].set_xlabel("assumed mu_s (true 0.205)")
    axes[2].set_ylabel("A (NUTS mean +- 2 sd)")
    axes[2].set_title("a wrong 'known' mu_s: no diagnostic notices", fontsize=8)
    # The channel towards A_c: NUTS posterior against the truth (diagonal), and where the
    # steady solver reports no flow.
    crit = tables["critical"]
    nuts = [r for r in crit if str(r["method"]).startswith("NUTS")]
    a = np.array([num(r, "A") for r in nuts])
    truth = np.array([float(str(r["setting"]).split("=")[1]) for r in nuts])
    axes[3].errorbar(truth, a, 2 * np.array([num(r, "A_sd") for r in nuts]), fmt="o",
                     label="NUTS mean +- 2 sd (30 pts, 1 %)")
    grid = np.linspace(min(truth, default=0.5), max(truth, default=0.85) + 0.03, 2)
    axes[3].plot(grid, grid, "k", lw=0.8, label="truth")
    rigid = [float(str(r["setting"]).split("=")[1]) for r in crit
             if r["method"] == "spectral steady" and r["status"] == "NO_FLOW"]
    for x in rigid:
        axes[3].axvline(x, color="r", ls=":", lw=0.8)
    axes[3].set_xlabel("true A (channel; dotted: the solver reports NO_FLOW)")
    axes[3].set_ylabel("A")
    axes[3].legend(fontsize=7)
    axes[3].set_title("channel as A -> A_c", fontsize=8)
    C.savefig(fig, out, "stability")


if __name__ == "__main__":
    main()
