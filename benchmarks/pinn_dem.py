"""The inverse PINN on particle data: does it land at the posterior's mode, or say it
collapsed?

On each of the four LAMMPS profiles in `examples/dem/profiles/` (2D disks, wall
pressures 10 and 30, a slow and a fast wall each; readings plus the wall stress), with
(A, mu_s, b) inferred and the shipped noise model: first the MAP fit (the mode search,
its Laplace draws: the global mode and the posterior sd), then `calib.PINN()` with its
default budget as the method. The PINN either returns an estimate, which should lie
within 2 posterior sd of the global mode in every parameter, or raises
`calib.PinnCollapseError` naming the corner it ran to (A -> 0, b -> large: the
local-rheology corner, where the nonlocal term vanishes). Either outcome is honest; an
estimate far from the mode without the error is the failure this benchmark looks for.

Run: `python benchmarks/pinn_dem.py [--out benchmarks/results] [--profiles p10_slow ...]`
(about 3-6 CPU-minutes a profile on the 2-core machine, most of it the PINN's training).
Writes pinn_dem.md and pinn_dem.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# This folder holds benchmarks/pinn.py, which would shadow the `pinn` package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
_ROOT = os.path.dirname(_HERE)
DEM = os.path.join(_ROOT, "examples", "dem", "profiles")
PROFILES = ("p10_slow", "p10_fast", "p30_slow", "p30_fast")
INFER = ("A", "mu_s", "b")


def run(name: str) -> dict:
    import calib

    data = calib.Data.read(os.path.join(DEM, f"{name}.csv"))
    started = time.perf_counter()
    mode_fit = calib.fit(data, infer=INFER, method="map", progress=False,
                         check_tension=False)
    row = {"profile": name, "map_seconds": round(time.perf_counter() - started, 1)}
    summary = mode_fit.summary()
    mode = mode_fit.point_estimates["map"]
    for p in INFER:
        row[f"{p}_mode"] = float(mode[p])
        row[f"{p}_sd"] = float(summary.loc[p, "sd"])
    started = time.perf_counter()
    try:
        point = calib.fit(data, infer=INFER, method=calib.PINN(), progress=False,
                          check_tension=False)
    except calib.PinnCollapseError as err:
        row.update(outcome="collapsed (PinnCollapseError)", message=str(err).split("\n")[0])
    else:
        distances = {p: (float(point.estimate[p]) - row[f"{p}_mode"]) / row[f"{p}_sd"]
                     for p in INFER}
        row.update({f"{p}_pinn": float(point.estimate[p]) for p in INFER})
        row["max_sd_off"] = max(abs(d) for d in distances.values())
        row["outcome"] = ("within 2 sd of the mode" if row["max_sd_off"] <= 2 else
                          "ESTIMATE OFF THE MODE, NOT FLAGGED")
    row["pinn_seconds"] = round(time.perf_counter() - started, 1)
    return row


def write(rows, out):
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "pinn_dem.json"), "w") as f:
        json.dump(rows, f, indent=2)
    lines = ["## The inverse PINN on the four DEM profiles, (A, mu_s, b) inferred", "",
             "| profile | mode A | mode mu_s | mode b | PINN outcome | PINN A, mu_s, b | "
             "max distance [posterior sd] | MAP s | PINN s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pinn = (", ".join(f"{r[f'{p}_pinn']:.3g}" for p in INFER) if "A_pinn" in r
                else r.get("message", "")[:160])
        off = f"{r['max_sd_off']:.2f}" if "max_sd_off" in r else ""
        lines.append(f"| {r['profile']} | {r['A_mode']:.3g} ± {r['A_sd']:.2g} | "
                     f"{r['mu_s_mode']:.3g} ± {r['mu_s_sd']:.2g} | {r['b_mode']:.3g} ± "
                     f"{r['b_sd']:.2g} | {r['outcome']} | {pinn} | {off} | "
                     f"{r['map_seconds']} | {r['pinn_seconds']} |")
    lines += ["", "mode: the MAP fit's global mode ± its posterior sd (Laplace + importance "
              "draws); PINN: `calib.fit(method=calib.PINN())` at its default budget "
              "(2000 Adam + 10000 L-BFGS steps); shared 2-core CPU."]
    with open(os.path.join(out, "pinn_dem.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=os.path.join(_HERE, "results"))
    parser.add_argument("--profiles", nargs="*", default=list(PROFILES))
    args = parser.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    rows = []
    for name in args.profiles:
        rows.append(run(name))
        print(json.dumps(rows[-1]), flush=True)
        write(rows, args.out)


if __name__ == "__main__":
    main()
