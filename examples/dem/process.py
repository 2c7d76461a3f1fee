"""Turn the LAMMPS runs in examples/dem/runs/ into calib profiles and a summary table.

For every run folder with profile.txt and wall.txt (except `testdata`), reads the
outputs with `calib.dem.read_lammps` (first `--skip` diameters of wall travel
discarded) and writes examples/dem/profiles/<name>.csv + .toml (calib's format, with
the `[dem]` provenance table), then prints a Markdown table of the runs (also written
to profiles/summary.md).

    .venv/bin/python examples/dem/process.py [--skip 50]
"""

import argparse
import pathlib
import re

import jax

jax.config.update("jax_enable_x64", True)

from calib import dem  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent


def run_cost(folder):
    """(shear steps, wall seconds of the whole run, steps/s of the shear stage, grains)."""
    text = (folder / "run.txt").read_text() if (folder / "run.txt").exists() else ""
    wall = re.search(r"wall_seconds = (\d+)", text)
    steps = re.search(r"-var Nshear (\d+)", text)
    log = (folder / "log.lammps").read_text() if (folder / "log.lammps").exists() else ""
    perf = re.findall(r"Performance: \S+ tau/day, (\S+) timesteps/s", log)
    grains = re.search(r"^grains: (\d+)", log, re.M)
    return (int(steps.group(1)) if steps else None, int(wall.group(1)) if wall else None,
            float(perf[-1]) if perf else None, int(grains.group(1)) if grains else None)


def main(args):
    out = HERE / "profiles"
    out.mkdir(exist_ok=True)
    rows = []
    for folder in sorted((HERE / "runs").iterdir()):
        if folder.name == "testdata" or not (folder / "wall.txt").exists():
            continue
        if "end =" not in (folder / "run.txt").read_text():
            print(f"{folder.name}: still running (no end in run.txt), left out")
            continue
        run = dem.read_lammps(folder / "profile.txt", folder / "wall.txt", skip=args.skip)
        steps, wall, rate, grains = run_cost(folder)
        info = dict(run.info)
        info.update(name=folder.name, grains=grains or -1, shear_steps=steps or -1,
                    wall_seconds=wall or -1, steps_per_second=rate or float("nan"))
        info["profile_file"] = f"runs/{folder.name}/profile.txt"
        info["wall_file"] = f"runs/{folder.name}/wall.txt"
        run = dem.DemRun(data=run.data, info=info)
        run.to_csv(out / f"{folder.name}.csv", overwrite=True)
        rows.append(info)
    head = ("| run | Pw | U | steps | wall s | steps/s | travel kept [d] | H | phi | I_wall "
            "| slip | tau/Pw top | tau/Pw bottom | tau_b/sigma_b | tau top-bottom [sd] "
            "| height drift [d] | height halves z | profile halves chi2/n, max z | drift bins |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for i in rows:
        lines.append(
            f"| {i['name']} | {i['Pw']:.2f} | {i['U']:g} | {i['shear_steps']} | "
            f"{i['wall_seconds']} | {i['steps_per_second']:.0f} | {i['travel_kept']:.0f} | "
            f"{i['H']:.2f} | {i['phi']:.3f} | {i['I_wall']:.2e} | "
            f"{i['slip']:.3f} ± {i['slip_sigma']:.3f} | "
            f"{i['mu_top']:.4f} ± {i['tau_top_sigma'] / i['Pw']:.4f} | "
            f"{i['tau_bottom'] / i['Pw']:.4f} ± {i['tau_bottom_sigma'] / i['Pw']:.4f} | "
            f"{i['mu_bottom']:.4f} | {i['tau_diff_z']:+.2f} | {i['height_drift']:+.3f} | "
            f"{i['height_halves_z']:+.1f} | "
            f"{i['profile_halves_chi2'] / i['profile_bins']:.2f}, "
            f"{i['profile_halves_max_z']:.1f} | {i['drift_bins']}/{i['profile_bins']} |")
    table = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(table)
    print(table)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip", type=float, default=50.0,
                        help="wall travel [d] discarded as the initial transient")
    main(parser.parse_args())
