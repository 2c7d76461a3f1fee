"""The inclined plane: the size effect H_stop / d against A, and which experiments
identify A, mu_s and b.

1. Size effect. NGF's H_stop(theta) = pi A d / (2 sqrt(tan(theta) - mu_s))
   (`calib.h_stop`, the linear stability of g = 0) against the thickness at which the
   steady solver's layer actually stops: bisection on H between NO_FLOW and SUCCESS of
   `calib.solve` (nonlinear, the free surface included), for several A and angles.
   Kamrin & Henann (Soft Matter 11, 179, 2015) showed that this is NGF's account of
   Pouliquen's (1999) H_stop curves, the size effect a local rheology cannot give
   (it has H_stop = 0).
2. Identifiability. Each design is fitted (MAP + Laplace, (A, mu_s, b) inferred, 1 %
   velocity noise, 3 % H_stop noise) and the fit's identifiability check and posterior
   sds are recorded: one profile (a ridge: its shape fixes A^2 / (tan(theta) - mu_s),
   its amplitude (tan(theta) - mu_s) / b), two angles, H_stop at five angles alone
   (A and mu_s; b does not enter), one profile + H_stop.

Writes incline_h_stop.md/.csv/.png and incline_identifiability.md/.csv to --out.

Run: `python studies/incline.py --budget small --out studies/results/incline`.
"""

from __future__ import annotations

import math

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

GLASS = dict(A=0.48, mu_s=0.382, b=0.938)
BUDGET = {
    "tiny": dict(amplitudes=[0.48], degrees=[25.0], bisections=4, designs=["h_stop"]),
    "small": dict(amplitudes=[0.3, 0.48, 0.8], degrees=[23.0, 25.0, 28.0, 32.0],
                  bisections=14, designs=["profile", "two_angles", "h_stop",
                                          "profile+h_stop"]),
    "full": dict(amplitudes=[0.2, 0.3, 0.48, 0.8, 1.2], degrees=[22.0, 23.0, 25.0, 28.0,
                                                               32.0, 36.0],
                 bisections=20, designs=["profile", "two_angles", "h_stop",
                                         "profile+h_stop"]),
}


def solver_threshold(params, theta, d, bisections):
    """The thickness where calib.solve switches from NO_FLOW to SUCCESS (bisection)."""
    import jax.numpy as jnp

    import calib

    guess = float(calib.h_stop(params, theta, d=d))
    lo, hi = 0.5 * guess, 2.0 * guess

    def flows(H):
        scene = calib.Incline(d=d, H=H, theta=theta)
        sol = calib.solve(scene, params, jnp.linspace(0.0, H, 3), model="steady",
                          throw=False)
        status = calib.Status(int(sol.status))
        if status not in (calib.Status.SUCCESS, calib.Status.NO_FLOW):
            raise calib.SolverError(f"incline at H = {H:g}: {status.name}", status)
        return status == calib.Status.SUCCESS

    assert flows(hi) and not flows(lo)
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if flows(mid) else (mid, hi)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def size_effect(cfg, out):
    import matplotlib.pyplot as plt
    import numpy as np

    import calib

    d = 0.8e-3
    rows = []
    fig, ax = plt.subplots(figsize=(5, 4))
    for k, A in enumerate(cfg["amplitudes"]):
        params = dict(GLASS, A=A)
        theta_fine = np.radians(np.linspace(min(cfg["degrees"]) - 1, max(cfg["degrees"]) + 2,
                                            100))
        ax.plot(np.degrees(theta_fine), np.asarray(calib.h_stop(params, theta_fine, d=d)) / d,
                color=f"C{k}", label=f"A = {A:g}: linear stability")
        for deg in cfg["degrees"]:
            theta = math.radians(deg)
            predicted = float(calib.h_stop(params, theta, d=d))
            found, half_width = solver_threshold(params, theta, d, cfg["bisections"])
            rows.append(dict(A=A, theta_deg=deg, h_stop_over_d=predicted / d,
                             solver_threshold_over_d=found / d,
                             relative_gap=(found - predicted) / predicted,
                             bracket_half_width_rel=half_width / predicted))
            ax.plot(deg, found / d, "o", color=f"C{k}", ms=4)
            C.say(f"A = {A}, theta = {deg} deg: H_stop/d {predicted / d:.4f}, solver "
                  f"{found / d:.4f}")
    ax.set(xlabel="theta [deg]", ylabel="H_stop / d", yscale="log",
           title=f"incline size effect (mu_s = {GLASS['mu_s']}); dots: solver threshold")
    ax.legend(fontsize=7)
    C.savefig(fig, out, "incline_h_stop")
    worst = max(abs(r["relative_gap"]) for r in rows)
    return C.write_table(
        out, "incline_h_stop", rows, title="H_stop: linear stability against the solver",
        notes=(f"Largest relative gap between pi A d / (2 sqrt(tan(theta) - mu_s)) and the "
               f"thickness where calib.solve switches from NO_FLOW to SUCCESS: {worst:.1e} "
               f"(bisection bracket {cfg['bisections']} halvings of [0.5, 2] H_stop). H_stop "
               "/ d grows in proportion to A and diverges as tan(theta) -> mu_s: the size "
               "effect. b does not enter."))


def _profile(theta, seed):
    import calib

    scene = calib.Incline(theta=theta)
    return C.synthetic(scene, GLASS, n=12, noise=0.01, seed=seed)


def _h_stop_data(seed):
    import numpy as np

    import calib

    theta = np.radians([22.0, 24.0, 26.0, 28.0, 30.0])
    hs = np.asarray(calib.h_stop(GLASS, theta, d=0.8e-3))
    rng = np.random.default_rng(seed)
    return calib.HStopData(theta, hs * (1 + 0.03 * rng.standard_normal(hs.size)), 0.03 * hs,
                           d=0.8e-3)


def identifiability(cfg, out, seed):
    import time

    import numpy as np

    import calib

    designs = {
        "profile": lambda: ([_profile(math.radians(25.0), seed)], ("A", "mu_s", "b"), {}),
        "two_angles": lambda: ([_profile(math.radians(25.0), seed),
                                _profile(math.radians(30.0), seed + 1)],
                               ("A", "mu_s", "b"), {}),
        "h_stop": lambda: ([_h_stop_data(seed)], ("A", "mu_s"), dict(b=1.0)),
        "profile+h_stop": lambda: ([_profile(math.radians(25.0), seed), _h_stop_data(seed)],
                                   ("A", "mu_s", "b"), {}),
    }
    rows = []
    for name in cfg["designs"]:
        data, infer, known = designs[name]()
        start = time.perf_counter()
        row = dict(design=name, inferred=" ".join(infer))
        try:
            fit = calib.fit(data, infer=infer, known=known, method="map", progress=False)
        except calib.NotIdentifiableError as err:
            row["identified"] = "no: " + str(err).split(" (docs/model.md")[0].split(": ", 1)[1]
            rows.append(row)
            continue
        row["identified"] = "yes"
        for p in ("A", "mu_s", "b"):
            if p in infer:
                draws = np.asarray(fit.posterior["posterior"][p]).ravel()
                row[f"{p}_mean"] = float(draws.mean())
                row[f"{p}_sd_rel"] = float(draws.std() / GLASS[p])
        row["seconds"] = time.perf_counter() - start
        rows.append(row)
        C.say(f"{name}: {row}")
    return C.write_table(
        out, "incline_identifiability", rows,
        title="Which incline experiments identify A, mu_s and b",
        notes=("Truth A = 0.48, mu_s = 0.382, b = 0.938 (glass beads); profiles at 12 "
               "heights of a 20 d layer, 1 % noise; H_stop at 22-30 deg, 3 % noise; MAP + "
               "Laplace. sd_rel: posterior sd / true value. One profile leaves the exact "
               "ridge (A^2, tan(theta) - mu_s, b) -> lambda (...); a second angle or H_stop "
               "data break it (H_stop sees A and mu_s only, so b comes from the profile)."))


def main(argv=None):
    args = C.parser(__doc__, "studies/results/incline").parse_args(argv)
    C.setup()
    cfg = BUDGET[args.budget]
    C.say(f"incline study, budget {args.budget}, {C.machine()}")
    text = size_effect(cfg, args.out) + "\n" + identifiability(cfg, args.out, args.seed)
    print(text)


if __name__ == "__main__":
    main()
