"""Model no more than the scene needs: steady vs quasi-static vs inertial vs the paper's
2D six-output PINN, per scene, in cost and in error against the most complete model.

Reference: docs/model.md, "Which model a scene needs" (steady after the transient;
quasi-static when momentum relaxes much faster than fluidity; inertial for fast flows)
and the paper's 2D (x, y, t) formulation with outputs (u, v, P, sigma_xx, sigma_yy,
sigma_xy) (Zolfaghari & Jamali, arXiv 2602.16081), which reduces exactly to the planar
models. The reference is the inertial model (calib.Inertial) started from rest; the
others are compared with it at early, middle and late save times, together with the
wall time of one solve (after compilation) and of the compilation itself.
`calib.choose_model`'s choice and reason are recorded for each scene.

Writes model_hierarchy.md/.csv and model_hierarchy.png to --out.

Run: `python studies/model_hierarchy.py --budget small --out studies/results/model_hierarchy`.
"""

from __future__ import annotations

import math
import time

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

BUDGET = {
    "tiny": dict(scenes=["shear"], nt=4, paper=dict(adam_steps=10, lbfgs_steps=0),
                 paper_steady=dict(adam_steps=10, lbfgs_steps=0),
                 paper_seeded=dict(adam_steps=0, lbfgs_steps=10)),
    "small": dict(scenes=["shear", "channel"], nt=8,
                  paper=dict(adam_steps=1000, lbfgs_steps=300),
                  paper_steady=dict(adam_steps=2000, lbfgs_steps=100),
                  paper_seeded=dict(adam_steps=0, lbfgs_steps=300)),
    # The paper's 10 000 Adam steps; L-BFGS is cut short (2 it/s for this formulation here).
    # Seeded by the reduced PINN, L-BFGS alone (benchmarks/results/pinn.md, "Start-ups").
    "full": dict(scenes=["shear", "channel"], nt=16,
                 paper=dict(adam_steps=5000, lbfgs_steps=100),
                 paper_steady=dict(adam_steps=10000, lbfgs_steps=300),
                 paper_seeded=dict(adam_steps=0, lbfgs_steps=1000)),
}
# Time windows: the shear start-up settles in ~0.2 s; the default channel (A = 0.48)
# accelerates over milliseconds and reaches steady state in ~1 s.
WINDOW = {"shear": (0.005, 0.3), "channel": (0.005, 1.0)}


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    first = time.perf_counter() - start
    start = time.perf_counter()
    fn()
    return out, time.perf_counter() - start, first


def main(argv=None):
    import jax.numpy as jnp
    import numpy as np

    import calib

    args = C.parser(__doc__, "studies/results/model_hierarchy").parse_args(argv)
    C.setup()
    b = BUDGET[args.budget]
    rows, curves = [], {}
    for kind in b["scenes"]:
        scene, params = ((calib.Shear(), C.TABLE1[0][0]) if kind == "shear"
                         else (calib.Channel(), C.CHANNEL))
        y = jnp.asarray(C.heights(scene, 30))
        t = np.geomspace(*WINDOW[kind], b["nt"])
        chosen, reason = calib.choose_model(scene, params, jnp.asarray(t))
        C.say(f"model_hierarchy: {kind}: inertial reference")
        ref, ref_s, ref_c = _timed(lambda: np.asarray(
            calib.simulate(scene, params, y, jnp.asarray(t), model="inertial")))
        peak = float(np.max(np.abs(ref)))
        rows.append(dict(scene=kind, model="inertial (reference)", solve_s=ref_s,
                         first_s=ref_c, err_early=0.0, err_mid=0.0, err_late=0.0,
                         status="ok", note=f"auto picks {type(chosen).__name__}: {reason}"))
        candidates = {
            "quasistatic": lambda: np.asarray(calib.simulate(
                scene, params, y, jnp.asarray(t), model="quasistatic")),
            "steady": lambda: np.broadcast_to(np.asarray(
                calib.simulate(scene, params, y, model="steady")), ref.shape),
        }
        for name, fn in candidates.items():
            C.say(f"model_hierarchy: {kind}: {name}")
            (u, s, c), status = C.guarded(name, _timed, fn)
            rows.append(_row(kind, name, u, ref, peak, s, c, status))
            curves[(kind, name)] = (t, _err_t(u, ref, peak))
        # The paper's formulation over (x, y, t) from rest, and without t (x, y): the
        # steady state, compared like the steady spectral model (exact late, not early).
        # Seeded: the reduced (quasi-static) PINN's start-up first, the paper network
        # fitted to it, then the paper's own loss (from a random start it stalls).
        for label, budget, window, seed in (
                ("paper 2D PINN", b["paper"], float(t[-1]), None),
                ("paper 2D PINN, seeded by the reduced PINN", b["paper_seeded"],
                 float(t[-1]), "reduced"),
                ("paper 2D PINN, steady", b["paper_steady"], None, None)):
            C.say(f"model_hierarchy: {kind}: {label}")
            sol, status = C.guarded(f"pinn_forward {label}", calib.pinn_forward, scene,
                                    params, formulation="paper", t=window, seed=args.seed,
                                    warm_start=seed, **budget)
            u = None
            if sol is not None:
                u = sol.u(np.asarray(y), t) if window else np.broadcast_to(
                    sol.u(np.asarray(y)), ref.shape)
            rows.append(_row(kind, f"{label} {budget['adam_steps']}+{budget['lbfgs_steps']}",
                             u, ref, peak, math.nan if sol is None else sol.wall_time,
                             math.nan, status if sol is None else "ok (training time)"))
            if u is not None:
                curves[(kind, label)] = (t, _err_t(u, ref, peak))
    C.write_table(args.out, "model_hierarchy", rows,
                  ["scene", "model", "solve_s", "first_s", "err_early", "err_mid",
                   "err_late", "status", "note"],
                  title=f"Model hierarchy (budget {args.budget}; {C.machine()})",
                  notes="err_*: max |u - u_inertial| / max |u_inertial| at the first, "
                        "middle and last save time (shear 5 ms .. 0.3 s, channel 5 ms .. "
                        "1 s, log-spaced); solve_s: one solve after compilation; "
                        "first_s: the first call (compilation included); PINN: training.")
    plot(curves, args.out)
    return rows


def _err_t(u, ref, peak):
    import numpy as np

    if u is None:
        return None
    return np.max(np.abs(np.asarray(u) - ref), axis=1) / peak


def _row(kind, name, u, ref, peak, s, c, status):
    e = _err_t(u, ref, peak)
    row = dict(scene=kind, model=name, solve_s=s, first_s=c, status=status, note="")
    if e is not None:
        row.update(err_early=float(e[0]), err_mid=float(e[len(e) // 2]),
                   err_late=float(e[-1]))
    return row


def plot(curves, out):
    import matplotlib.pyplot as plt
    import numpy as np

    scenes = sorted({k for k, _ in curves})
    fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 3.4), squeeze=False)
    for ax, kind in zip(axes[0], scenes, strict=True):
        for (k, name), (t, e) in curves.items():
            if k == kind and e is not None:
                ax.loglog(t, np.maximum(e, 1e-12), "o-", label=name)
        ax.set_title(f"{kind}: error against the inertial model", fontsize=8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("max |u - u_inertial| / max u")
        ax.legend(fontsize=7)
    C.savefig(fig, out, "model_hierarchy")


if __name__ == "__main__":
    main()
