"""The DEM profiles under a Gaussian-process model discrepancy: does it reconcile the loads?

`studies/dem.py` found that the batch-means error bars alone do not describe the LAMMPS
profiles, that an inferred noise factor (`calib.ScaledNoise`) makes each run fit, and
that A then still differs between the wall pressures (0.50 at Pw = 10, 0.73 at Pw = 30 at
the slow speed: 8 combined sd). The residuals are not white, though: they form a band at
the moving wall (`dem_fits.md`'s worst readings, y = 18-20 d). A model discrepancy
(`calib.GPDiscrepancy`: u = NGF(y) + delta(y) + noise, delta a GP of amplitude eta and
length l; M. C. Kennedy & A. O'Hagan, JRSS B 63, 2001) says so in the model. This study
fits each run for (A, mu_s, b) from velocity and wall stress under it (NUTS) and under
ScaledNoise (MAP + Laplace), with the baseline's walls (zero flux) and no slip, and asks:

1. What does the discrepancy take up (eta / U, l / d; `dem_gp.png`: the residuals and the
   GP's posterior mean), and does the misfit check pass (chi^2 whitened with the full
   covariance)?
2. Does A agree between the loads at each speed, run by run (difference over the
   combined sd) and jointly (`diagnostics["tension"]`)?
3. Does the GP earn its place: PSIS-LOO against ScaledNoise (`calib.compare`)? A GP
   predicts a left-out reading from its neighbours, so it wins LOO wherever the
   residuals are smooth; what the physics parameters do is the question.

Writes dem_gp.md/.csv (per run), dem_gp_loads.md/.csv (loads compared),
dem_gp_lengths.md/.csv (the slow runs with the GP length fixed at 1.5, 3 and 8 d) and
dem_gp.png to --out (by default beside the DEM study's tables).

Reference: J. Brynjarsdottir & A. O'Hagan, "Learning about physical parameters: the
importance of model discrepancy", Inverse Problems 30, 114007 (2014): a discrepancy
confounds the physics parameters; its length prior (here log-normal, median 3 d) decides
how much.

Run: `python studies/dem_gp.py --budget small --out studies/results/dem`.
"""

from __future__ import annotations

import math

try:
    from . import _common as C
    from . import dem
except ImportError:  # run as a script
    import _common as C
    import dem

# The GP fit of each run: NUTS (about a minute and a half a run on 2 cores, compilation
# included) but at "tiny"; the scaled-noise and joint fits: MAP + Laplace.
# "lengths": GP lengths [d] fixed in turn for the slow pair (MAP + Laplace): how much A
# depends on the length prior.
BUDGET = {
    "tiny": dict(runs=("p10_slow",), scaled=False, joint=False, draws=200, nuts=None,
                 lengths=()),
    "small": dict(runs=None, scaled=True, joint=True, draws=1000, lengths=(1.5, 3.0, 8.0),
                  nuts=dict(num_warmup=500, num_samples=500, num_chains=4)),
    "full": dict(runs=None, scaled=True, joint=True, draws=2000, lengths=(1.5, 3.0, 8.0),
                 nuts=dict(num_warmup=1000, num_samples=1000, num_chains=4)),
}
# The load pairs: one speed, Pw = 10 and 30 (runs named p<load>_<speed>).
PAIRS = (("p10_slow", "p30_slow"), ("p10_fast", "p30_fast"))


def _choice(noise):
    import calib

    return noise, "none", (calib.ZeroFlux(), calib.ZeroFlux())


def _hdi(fit, name):
    lo, hi = fit.interval(name)
    return float(lo), float(hi)


def _misfit(fit):
    """The misfit check alone, 'flagged' or 'ok' (a fit's status also counts its notes)."""
    return "flagged" if any(m["flagged"] for m in fit.misfit) else "ok"


def _discrepancy(fit):
    """(y / d, residual / U, sigma / U, GP mean / U, GP sd / U) at the posterior means:
    delta_hat = K C^-1 r and its conditional sd, r the readings less the model."""
    import numpy as np

    from calib._observations.noise import gp_covariance

    data = fit.experiments[0].data
    d, U = float(data.scene.d), float(data.scene.U)
    x = data.y / d
    mean = np.asarray(fit.posterior["posterior_predictive"]["u_mean_0"]).reshape(
        -1, x.size).mean(axis=0)
    eta, length = fit.estimate["gp_amplitude"] * U, fit.estimate["gp_length"]
    var = data.sigma**2
    cov = gp_covariance(x, var, eta, length, xp=np)
    K = cov - np.diag(np.diag(cov) - eta**2)
    r = data.u - mean
    gain = np.linalg.solve(cov, K).T  # K C^-1 (C, K symmetric)
    post_var = np.maximum(np.diag(K - gain @ K), 0.0)
    return x, r / U, data.sigma / U, gain @ r / U, np.sqrt(post_var) / U


def main(argv=None):
    args = C.parser(__doc__, "studies/results/dem").parse_args(argv)
    C.setup()
    import matplotlib.pyplot as plt

    import calib

    budget = BUDGET[args.budget]
    runs = [r for r in dem.load_runs() if budget["runs"] is None or r[0] in budget["runs"]]
    if not runs:
        raise SystemExit("no DEM profiles: run examples/dem (README there)")
    models = {"gp": calib.GPDiscrepancy()}
    if budget["scaled"]:
        models["scaled"] = calib.ScaledNoise()
    C.say(f"DEM under a GP discrepancy: {len(runs)} runs x {list(models)} ({args.budget})")

    rows, fits = [], {}
    for run, data, meta in runs:
        for name, noise in models.items():
            d = dem.variant(data, meta, _choice(noise))
            nuts = budget["nuts"] if name == "gp" else None
            row, fit = dem.fit_row(f"{run} | {name}", [d], method="nuts" if nuts else "map",
                                   draws=budget["draws"], nuts=nuts, seed=args.seed)
            row.update(run=run, noise=name, Pw=float(data.scene.Pw), U=float(data.scene.U),
                       I_wall=meta.get("I_wall", math.nan))
            if fit is not None:
                row["misfit"] = _misfit(fit)
                post = fit.posterior["posterior"].to_dataset()
                row["A_lo"], row["A_hi"] = _hdi(fit, "A")
                if fit.method == "nuts":
                    row["r_hat_max"] = float(fit.summary()["r_hat"].max())
                for site, column in (("gp_amplitude", "eta_over_U"),
                                     ("gp_length", "l_over_d"),
                                     ("noise_scale", "noise_scale")):
                    if site in fit.estimate:
                        row[column] = fit.estimate[site]
                        row[f"{column}_sd"] = float(post[site].std())
            rows.append(row)
            fits[(run, name)] = fit
            C.say(f"{run} | {name}: A = {row.get('A', math.nan):.4g}, eta/U = "
                  f"{row.get('eta_over_U', math.nan):.3g}, l/d = "
                  f"{row.get('l_over_d', math.nan):.3g}, chi2/n = "
                  f"{row.get('chi2_per_reading', '-')}, {row['status']}")
        if budget["scaled"] and fits.get((run, "gp")) and fits.get((run, "scaled")):
            table = calib.compare({"gp": fits[(run, "gp")], "scaled": fits[(run, "scaled")]},
                                  round_to="none")
            row = next(r for r in rows if r.get("run") == run and r["noise"] == "gp")
            diff = float(table.loc["gp", "elpd"] - table.loc["scaled", "elpd"])
            row["d_elpd_vs_scaled"] = diff
            row["d_elpd_se"] = float(table.loc[table.index[1], "dse"])
    columns = ["run", "noise", "method", "Pw", "U", "I_wall", "A", "A_sd", "A_lo", "A_hi",
               "mu_s", "mu_s_sd", "b", "b_sd", "eta_over_U", "eta_over_U_sd", "l_over_d",
               "l_over_d_sd", "noise_scale", "chi2_per_reading", "p_value", "misfit", "elpd_loo",
               "d_elpd_vs_scaled", "d_elpd_se", "r_hat_max", "status", "seconds", "verdict"]
    C.write_table(args.out, "dem_gp", rows, columns,
                  title=f"DEM runs one by one, GP discrepancy (NUTS) vs scaled noise (MAP + "
                        f"Laplace) ({C.machine()})",
                  notes="misfit: the posterior-predictive check alone; status: the fit's "
                        "diagnostics (notes such as \"no information about b\" or an R-hat "
                        "also flag it). A_lo, A_hi: 94 % HDI of the draws. eta_over_U: the GP's "
                        "amplitude over the wall speed; l_over_d: its length in grain "
                        "diameters. chi2_per_reading: the posterior-predictive chi^2 over the "
                        "readings (GP: whitened with the full covariance). d_elpd_vs_scaled: "
                        "PSIS-LOO elpd of the GP fit less the scaled-noise fit's (calib.compare;"
                        " d_elpd_se its standard error).")

    # The loads at one speed: run by run (difference over the combined sd), and jointly.
    by = {(r["run"], r["noise"]): r for r in rows if "A" in r}
    load_rows = []
    for a, b in PAIRS:
        for name in models:
            if (a, name) not in by or (b, name) not in by:
                continue
            ra, rb = by[(a, name)], by[(b, name)]
            row = dict(pair=f"{a} vs {b}", noise=name, A_Pw10=ra["A"], A_Pw30=rb["A"],
                       ratio=rb["A"] / ra["A"],
                       diff_sd=abs(ra["A"] - rb["A"]) / math.hypot(ra["A_sd"], rb["A_sd"]),
                       mu_s_Pw10=ra["mu_s"], mu_s_Pw30=rb["mu_s"])
            if budget["joint"]:
                ds = [dem.variant(d, meta, _choice(models[name]))
                      for run, d, meta in runs if run in (a, b)]
                joint, fit = dem.fit_row(f"{a} + {b} | {name}", ds, method="map",
                                         draws=budget["draws"], nuts=None, seed=args.seed)
                row.update(A_joint=joint.get("A", math.nan),
                           A_joint_sd=joint.get("A_sd", math.nan),
                           chi2_joint=joint.get("chi2_per_reading", ""),
                           tension_sd=joint.get("tension_sd", math.nan),
                           tension=joint.get("tension", ""), status=joint["status"],
                           seconds=joint.get("seconds", math.nan))
                if fit is not None:
                    row["misfit"] = _misfit(fit)
                    entries = [e for e in fit.tension or [] if e.get("quantity") == "A"
                               and e.get("sd") is not None]
                    row["tension_A_sd"] = entries[0]["sd"] if entries else math.nan
            load_rows.append(row)
            C.say(f"{a} vs {b} | {name}: A {row['A_Pw10']:.3g} vs {row['A_Pw30']:.3g} "
                  f"({row['diff_sd']:.2g} sd), tension {row.get('tension_sd', math.nan):.3g} sd")
    C.write_table(args.out, "dem_gp_loads", load_rows,
                  ["pair", "noise", "A_Pw10", "A_Pw30", "ratio", "diff_sd", "mu_s_Pw10",
                   "mu_s_Pw30", "A_joint", "A_joint_sd", "chi2_joint", "misfit", "tension_A_sd",
                   "tension_sd", "tension", "status", "seconds"],
                  title="A at Pw = 10 and 30, one speed: each run alone (diff_sd: the "
                        "difference over the combined Laplace sd) and jointly (tension_A_sd: "
                        "calib's tension check on A; tension_sd: its largest entry)")

    # The length prior matters (Brynjarsdottir & O'Hagan 2014): A with l fixed in turn.
    length_rows = []
    for length in budget["lengths"]:
        for run, data, meta in runs:
            if run not in PAIRS[0]:
                continue
            d = dem.variant(data, meta, _choice(calib.GPDiscrepancy(length=length)))
            row, fit = dem.fit_row(f"{run} | gp, l = {length:g} d", [d], method="map",
                                   draws=budget["draws"], nuts=None, seed=args.seed)
            row.update(run=run, l_over_d=length)
            if fit is not None:
                row["misfit"] = _misfit(fit)
                row["eta_over_U"] = fit.estimate["gp_amplitude"]
                row["A_lo"], row["A_hi"] = _hdi(fit, "A")
            length_rows.append(row)
            C.say(f"{run} | l = {length:g} d: A = {row.get('A', math.nan):.4g}")
    if length_rows:
        C.write_table(args.out, "dem_gp_lengths", length_rows,
                      ["run", "l_over_d", "A", "A_sd", "A_lo", "A_hi", "mu_s", "mu_s_sd",
                       "eta_over_U", "chi2_per_reading", "p_value", "misfit", "elpd_loo",
                       "seconds"],
                      title="The slow runs with the GP's length fixed (MAP + Laplace)")

    gp_fits = [(run, fits[(run, "gp")]) for run, _, _ in runs if fits.get((run, "gp"))]
    if gp_fits:
        fig, axes = plt.subplots(1, len(gp_fits), figsize=(3.2 * len(gp_fits), 3.4),
                                 sharey=False, squeeze=False, constrained_layout=True)
        for ax, (run, fit) in zip(axes[0], gp_fits, strict=True):
            x, r, s, m, sd = _discrepancy(fit)
            ax.errorbar(x, r, 2 * s, fmt="o", ms=3, color="k", label="readings - NGF")
            ax.plot(x, m, color="C1", label="GP mean")
            ax.fill_between(x, m - 2 * sd, m + 2 * sd, color="C1", alpha=0.3)
            ax.axhline(0.0, color="0.6", lw=0.8)
            ax.set(xlabel="y / d", title=f"{run}: eta = {fit.estimate['gp_amplitude']:.2g} U, "
                                         f"l = {fit.estimate['gp_length']:.2g} d")
            ax.title.set_fontsize(8)
        axes[0][0].set_ylabel("(u - NGF) / U")
        axes[0][0].legend(fontsize=7)
        C.savefig(fig, args.out, "dem_gp")
    return rows, load_rows, length_rows


if __name__ == "__main__":
    main()
