"""Real particle data: LAMMPS output into calib.Data, and what a fit of it says.

Tutorial of the docs site (docs/how-to/particle-data.md). Run it as it is, from the
repository root, `python docs/tutorials/particle_data.py`; figures go to the folder it
runs in. The runs are those of examples/dem/ (2D planar shear with gravity, LAMMPS
GRANULAR package, grain units); error bars are batch means (Flyvbjerg & Petersen, J.
Chem. Phys. 91, 461, 1989).
"""

# --8<-- [start:setup]
import dataclasses

import jax

import calib
from calib import dem

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:read_lammps]


# The two files LAMMPS writes in examples/dem/shear.in: the fix ave/chunk velocity
# profile and the fix ave/time wall forces (here a short run kept for the tests).
run = dem.read_lammps("tests/data/lammps/profile.txt", "tests/data/lammps/wall.txt",
                      skip=0.0)
print(run.data.scene)
print(len(run.data), "bins in the gap; wall stress", round(run.data.wall_stress, 4), "+-",
      round(run.data.wall_stress_sigma, 4))
print("slip of the first layer:", round(run.info["slip"], 3), "| I at the wall:",
      f"{run.info['I_wall']:.1e}")
# calib's CSV + TOML, with a [dem] provenance table (a rerun replaces its own files)
run.to_csv("short_run.csv", overwrite=True)
# --8<-- [end:read_lammps]

# --8<-- [start:fit]
# A processed full run, shipped in examples/dem/profiles/ (Pw = 10, slow wall).
data = calib.Data.read("examples/dem/profiles/p10_slow.csv")
method = calib.MAP(num_draws=4000)
fit = calib.fit(data, infer=("A", "mu_s", "b"), method=method, progress=False)
print(fit.summary())
print("verdict:", fit.diagnostics["verdict"])
fit.plot("as_given")
# --8<-- [end:fit]

# --8<-- [start:scaled]
# The batch-means errors may be too small: let a factor on them be inferred.
scaled = calib.fit(dataclasses.replace(data, noise=calib.ScaledNoise()),
                   infer=("A", "mu_s", "b"), method=method, progress=False)
m = scaled.diagnostics["misfit"][0]
print(f"noise factor {scaled.estimate['noise_scale']:.2f}; chi^2 = {m['chi2']:.1f} for "
      f"{m['n']} readings")
print({k: round(v, 3) for k, v in scaled.estimate.items()})
print("verdict:", scaled.diagnostics["verdict"])
print(calib.compare({"as given": fit, "scaled noise": scaled})[
    ["rank", "elpd", "elpd_diff", "dse", "weight"]].round(1))
scaled.plot("scaled")
# --8<-- [end:scaled]
