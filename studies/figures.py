"""The paper's figure types: reference field, PINN prediction, point-wise absolute error.

Reference: Zolfaghari & Jamali, arXiv 2602.16081 (forward shear-driven cases A = 0.97 and
1.05; inverse cases A = 0.84, 0.85, 1.03; pressure-driven direct and inverse cases,
A = 0.48). The reference is calib's spectral solution (verified against SciPy to 1e-11,
README "Verification"). Forward shear cases are start-up transients u(y, t) over
0 < t <= T (quasi-static model), shown as (t, y) maps like the paper's; so are the
inverse shear cases, whose PINN learns A from clean start-up readings (10 heights x 10
times). The channel cases are steady profiles (inverse: 30 clean steady readings).
The paper has no posterior plots: for the inverse cases we add the NUTS posterior of A
from 30 steady readings with 1 % noise, with the truth and the PINN's point estimate.

Writes forward_A*.png, inverse_A*.png, channel_direct.png, channel_inverse.png,
posterior_A.png and figures.md / figures.csv (errors per panel) to --out.

Run: `python studies/figures.py --budget small --out studies/results/figures`.
"""

from __future__ import annotations

import math

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

BUDGET = {
    "tiny": dict(forward=[0], inverse=[0], channel_inverse=False, T=0.1, nt=11,
                 fwd=dict(adam_steps=10, lbfgs_steps=0),
                 inv=dict(adam_steps=10, lbfgs_steps=0, learning_rate=3e-3),
                 nuts=dict(num_warmup=20, num_samples=20, num_chains=2)),
    "small": dict(forward=[0, 1], inverse=[1, 2, 3], channel_inverse=True, T=0.1, nt=21,
                  fwd=dict(adam_steps=1000, lbfgs_steps=2000),
                  inv=dict(adam_steps=500, lbfgs_steps=1500, learning_rate=3e-3),
                  nuts=dict(num_warmup=150, num_samples=150, num_chains=2)),
    "full": dict(forward=[0, 1], inverse=[1, 2, 3], channel_inverse=True, T=0.1, nt=41,
                 fwd=dict(adam_steps=10000, lbfgs_steps=10000),
                 inv=dict(adam_steps=2000, lbfgs_steps=8000, learning_rate=3e-3),
                 nuts=dict(num_warmup=500, num_samples=1000, num_chains=4)),
}


def triptych(out, name, title, y, t, ref, pred):
    """Reference, prediction and |error| side by side: maps over (t, y) or profiles."""
    import matplotlib.pyplot as plt
    import numpy as np

    err = np.abs(pred - ref)
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    if t is not None:
        vmax = float(np.max(ref))
        for ax, field, lab in ((axes[0], ref, "reference u"), (axes[1], pred, "PINN u")):
            m = ax.pcolormesh(t, y * 1e3, field.T, shading="auto", vmin=0, vmax=vmax)
            ax.set_title(lab)
            fig.colorbar(m, ax=ax)
        m = axes[2].pcolormesh(t, y * 1e3, err.T, shading="auto", cmap="magma")
        fig.colorbar(m, ax=axes[2])
        for ax in axes:
            ax.set_xlabel("t [s]")
        axes[0].set_ylabel("y [mm]")
    else:
        axes[0].plot(ref, y * 1e3)
        axes[0].set_title("reference u")
        axes[1].plot(pred, y * 1e3, "C1")
        axes[1].set_title("PINN u")
        axes[2].semilogx(np.maximum(err, 1e-16), y * 1e3, "C3")
        for ax in axes:
            ax.set_xlabel("u [m/s]")
        axes[0].set_ylabel("y [mm]")
    axes[2].set_title("|PINN - reference|")
    fig.suptitle(title, fontsize=9)
    C.savefig(fig, out, name)
    return float(np.max(err) / max(float(np.max(np.abs(ref))), 1e-300))


def failed_panel(out, name, title, message):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 2))
    ax.axis("off")
    ax.text(0.0, 0.5, f"{title}\n\nfailed (reported by the toolkit):\n{message[:300]}",
            fontsize=7, wrap=True, va="center")
    C.savefig(fig, out, name)


def main(argv=None):
    import jax.numpy as jnp
    import numpy as np

    import calib

    args = C.parser(__doc__, "studies/results/figures").parse_args(argv)
    C.setup()
    b = BUDGET[args.budget]
    rows, posteriors = [], []
    shear = calib.Shear()
    y = np.linspace(0.0, float(shear.H), 41)
    t = np.linspace(0.0, b["T"], b["nt"])[1:]

    for i in b["forward"]:
        p = C.FORWARD[i]
        C.say(f"figures: forward shear A = {p['A']} (transient to {b['T']} s)")
        ref = np.asarray(calib.simulate(shear, p, jnp.asarray(y), jnp.asarray(t)))
        sol, status = C.guarded("pinn_forward", calib.pinn_forward, shear, p, t=b["T"],
                                seed=args.seed, **b["fwd"])
        name = f"forward_A{p['A']}"
        row = dict(case=name, A_true=p["A"], status=status)
        if sol is None:
            failed_panel(args.out, name, name, status)
        else:
            row.update(rel_max_err=triptych(args.out, name, f"forward shear, A = {p['A']}, "
                                            f"mu_s = {p['mu_s']}, b = {p['b']}", y, t, ref,
                                            sol.u(y, t)),
                       seconds=sol.wall_time, iterations=sol.iterations)
        rows.append(row)

    for i in b["inverse"]:
        p, _ = C.TABLE1[i]
        known = C.known_of(p, ("A",))
        name = f"inverse_A{p['A']}"
        C.say(f"figures: inverse shear A = {p['A']}")
        # The paper's inverse panels are flow evolutions: clean readings of the start-up
        # at 10 heights x 10 times (quasi-static, as the forward cases).
        data = C.synthetic(shear, p, y=C.heights(shear, 10), t=t[:: max(len(t) // 10, 1)])
        est, status = C.guarded("pinn_estimate", calib.pinn_estimate, data, ("A",), known,
                                seed=args.seed, **b["inv"])
        row = dict(case=name, A_true=p["A"], status=status)
        if est is None:
            failed_panel(args.out, name, name, status)
        else:
            ref = np.asarray(calib.simulate(shear, p, jnp.asarray(y), jnp.asarray(t)))
            row.update(A_pinn=est.estimate["A"], seconds=est.wall_time,
                       iterations=est.iterations,
                       rel_max_err=triptych(args.out, name, f"inverse shear (start-up data), "
                                            f"true A = {p['A']}, PINN A = "
                                            f"{est.estimate['A']:.4f}",
                                            y, t, ref, est.solutions[0].u(y, t)))
        noisy = C.synthetic(shear, p, n=30, noise=0.01, seed=args.seed)
        fit_row, fit = C.run_method(noisy, "nuts", ("A",), known, nuts=b["nuts"],
                                    seed=args.seed)
        if fit is not None:
            draws = np.asarray(fit.posterior["posterior"]["A"]).ravel()
            posteriors.append((p["A"], draws, row.get("A_pinn", math.nan)))
            row.update(A_nuts=fit_row["A"], A_nuts_sd=fit_row["A_sd"])
        rows.append(row)

    channel = calib.Channel()
    yc = np.linspace(0.0, float(channel.H), 41)
    p = C.CHANNEL
    C.say("figures: pressure-driven direct (PINN seeded by the spectral solution)")
    ref_sol = calib.solve(channel, p, jnp.asarray(yc))
    ref = np.asarray(ref_sol.u)
    sol, status = C.guarded("pinn_forward", calib.pinn_forward, channel, p,
                            warm_start=ref_sol, seed=args.seed, **b["fwd"])
    row = dict(case="channel_direct", A_true=p["A"], status=status)
    if sol is None:
        failed_panel(args.out, "channel_direct", "channel direct", status)
    else:
        row.update(rel_max_err=triptych(args.out, "channel_direct", "pressure-driven "
                                        "direct, A = 0.48", yc, None, ref, sol.u(yc)),
                   seconds=sol.wall_time, iterations=sol.iterations)
    rows.append(row)
    if b["channel_inverse"]:
        C.say("figures: pressure-driven inverse")
        data = C.synthetic(channel, p, n=30)
        est, status = C.guarded("pinn_estimate", calib.pinn_estimate, data, ("A",),
                                C.known_of(p, ("A",)), seed=args.seed, **b["inv"])
        row = dict(case="channel_inverse", A_true=p["A"], status=status)
        if est is None:
            failed_panel(args.out, "channel_inverse", "channel inverse", status)
        else:
            row.update(A_pinn=est.estimate["A"], seconds=est.wall_time,
                       iterations=est.iterations,
                       rel_max_err=triptych(args.out, "channel_inverse", "pressure-driven "
                                            f"inverse, PINN A = {est.estimate['A']:.4f} "
                                            "(true 0.48, paper 0.476)", yc, None, ref,
                                            est.solutions[0].u(yc)))
        rows.append(row)

    if posteriors:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(posteriors), figsize=(3.3 * len(posteriors), 2.8),
                                 squeeze=False)
        for ax, (a, draws, a_pinn) in zip(axes[0], posteriors, strict=True):
            ax.hist(draws, bins=30, density=True, color="C0", alpha=0.7)
            ax.axvline(a, color="k", label="truth")
            if np.isfinite(a_pinn):
                ax.axvline(a_pinn, color="C1", ls="--", label="PINN (clean data)")
            ax.set_title(f"A = {a}: NUTS, 30 pts, 1 % noise", fontsize=8)
            ax.set_xlabel("A")
        axes[0][0].legend(fontsize=7)
        C.savefig(fig, args.out, "posterior_A")
    cols = ["case", "A_true", "A_pinn", "A_nuts", "A_nuts_sd", "rel_max_err", "iterations",
            "seconds", "status"]
    C.write_table(args.out, "figures", rows, cols,
                  title=f"Figures: errors per panel (budget {args.budget})",
                  notes="rel_max_err: max |PINN - reference| / max |reference| on the "
                        "plotted grid; seconds: PINN training (compilation included).")
    return rows


if __name__ == "__main__":
    main()
