"""The annular Couette cell: which experiments identify A, mu_s and b, and how far the
nonlocal creep reaches into the gap.

1. Creep. Below yield (tau < mu_s Pw, beyond the radius where tau_in (R_in / r)^2 falls
   under mu_s Pw) the local rheology has no flow; NGF's velocity decays there roughly
   exponentially with a length set by A d (Henann & Kamrin, PNAS 110, 6730, 2013).
   For several A: the steady profile and its decay length fitted in the creeping part
   (tail of v(r) / V between 10 and 40 grains from the yield radius, log-linear fit).
2. Identifiability. Each design is fitted (MAP + Laplace, (A, mu_s, b) inferred, 1 %
   velocity noise, 0.5 % torque noise) and the fit's identifiability check and the
   posterior sds are recorded: one profile, one profile with the torque (the inner
   wall's stress), two wall speeds with the torque (b: the rate term grows with the
   inertial number).

Writes couette_creep.md/.csv/.png and couette_identifiability.md/.csv to --out.

Run: `python studies/couette.py --budget small --out studies/results/couette`.
"""

from __future__ import annotations

try:
    from . import _common as C
except ImportError:  # run as a script
    import _common as C

GLASS = dict(A=0.48, mu_s=0.382, b=0.938)
BUDGET = {
    "tiny": dict(amplitudes=[0.48], designs=["profile+torque"]),
    "small": dict(amplitudes=[0.3, 0.48, 0.8, 1.2],
                  designs=["profile", "profile+torque", "two_speeds+torque"]),
    "full": dict(amplitudes=[0.2, 0.3, 0.48, 0.8, 1.2, 2.0],
                 designs=["profile", "profile+torque", "two_speeds+torque"]),
}


def creep(cfg, out):
    import jax.numpy as jnp
    import matplotlib.pyplot as plt
    import numpy as np

    import calib

    cell = calib.Couette()
    d = float(cell.d)
    r = np.linspace(float(cell.R_in), float(cell.R_out), 400)
    rows = []
    fig, ax = plt.subplots(figsize=(5, 4))
    for k, A in enumerate(cfg["amplitudes"]):
        params = dict(GLASS, A=A)
        sol = calib.solve(cell, params, jnp.asarray(r), model="steady")
        v = np.asarray(sol.u) / float(cell.V)
        tau_in = float(sol.tau[0])
        # Where the stress falls below yield: tau_in (R_in / r)^2 = mu_s Pw.
        r_yield = float(cell.R_in) * np.sqrt(max(tau_in / (GLASS["mu_s"] * float(cell.Pw)),
                                                 1.0))
        window = (r > r_yield + 10 * d) & (r < r_yield + 40 * d) & (v > 0)
        if window.sum() > 5:
            slope = np.polyfit(r[window] / d, np.log(v[window]), 1)[0]
            length = -1.0 / slope
        else:
            length = float("nan")
        rows.append(dict(A=A, tau_in_over_Pw=tau_in / float(cell.Pw),
                         yield_radius_over_d=r_yield / d,
                         decay_length_over_d=length,
                         decay_length_over_A_d=length / A))
        ax.semilogy((r - float(cell.R_in)) / d, np.maximum(v, 1e-16), color=f"C{k}",
                    label=f"A = {A:g}: decay {length:.2f} d")
        C.say(f"A = {A}: yield at r = {r_yield / d:.1f} d, decay length {length:.2f} d")
    ax.set(xlabel="(r - R_in) / d", ylabel="v / V", ylim=(1e-12, 2),
           title="Couette cell: nonlocal creep beyond the yield radius")
    ax.legend(fontsize=7)
    C.savefig(fig, out, "couette_creep")
    return C.write_table(
        out, "couette_creep", rows, title="Creep in the annular Couette cell",
        notes=("Default cell (R_in = 30 d, R_out = 55 d, glass beads). The decay length of "
               "v(r) beyond the yield radius is fitted over 10-40 d past it where the gap "
               "allows; it grows with A (the cooperativity length is A d over the root of "
               "the distance to yield)."))


def _profile(cell, seed, torque):
    import jax.numpy as jnp
    import numpy as np

    import calib

    r = np.linspace(float(cell.R_in), float(cell.R_out), 14)[1:-1]
    sol = calib.solve(cell, GLASS, jnp.asarray(r), model="steady")
    u = np.asarray(sol.u)
    sd = 0.01 * float(cell.V)
    rng = np.random.default_rng(seed)
    kw = {}
    if torque:
        wall = calib.solve(cell, GLASS, jnp.asarray([float(cell.R_in)]), model="steady")
        tau_in = float(wall.tau[0])
        kw = dict(wall_stress=tau_in * (1 + 0.005 * rng.standard_normal()),
                  wall_stress_sigma=0.005 * tau_in)
    return calib.Data(cell, r, u + sd * rng.standard_normal(u.size), sigma=sd, **kw)


def identifiability(cfg, out, seed):
    import time

    import numpy as np

    import calib

    cell = calib.Couette()
    fast = calib.Couette(V=100 * float(cell.V))
    designs = {
        "profile": lambda: [_profile(cell, seed, False)],
        "profile+torque": lambda: [_profile(cell, seed, True)],
        "two_speeds+torque": lambda: [_profile(cell, seed, True),
                                      _profile(fast, seed + 1, True)],
    }
    rows = []
    for name in cfg["designs"]:
        data = designs[name]()
        start = time.perf_counter()
        row = dict(design=name)
        try:
            fit = calib.fit(data, infer=("A", "mu_s", "b"), method="map", progress=False)
        except calib.NotIdentifiableError as err:
            row["identified"] = "no: " + str(err).split(" (docs/model.md")[0].split(": ", 1)[1]
            rows.append(row)
            continue
        row["identified"] = "yes"
        for p in ("A", "mu_s", "b"):
            draws = np.asarray(fit.posterior["posterior"][p]).ravel()
            row[f"{p}_mean"] = float(draws.mean())
            row[f"{p}_sd_rel"] = float(draws.std() / GLASS[p])
        row["seconds"] = time.perf_counter() - start
        rows.append(row)
        C.say(f"{name}: {row}")
    return C.write_table(
        out, "couette_identifiability", rows,
        title="Which Couette experiments identify A, mu_s and b",
        notes=("Truth A = 0.48, mu_s = 0.382, b = 0.938; 12 radii, 1 % of V noise; torque "
               "(inner-wall stress) with 0.5 % noise; the fast cell turns 100x faster. "
               "MAP + Laplace; sd_rel: posterior sd / true value."))


def main(argv=None):
    args = C.parser(__doc__, "studies/results/couette").parse_args(argv)
    C.setup()
    cfg = BUDGET[args.budget]
    C.say(f"couette study, budget {args.budget}, {C.machine()}")
    text = creep(cfg, args.out) + "\n" + identifiability(cfg, args.out, args.seed)
    print(text)


if __name__ == "__main__":
    main()
