"""Calibrate A from your own velocity profile: a CSV of readings and a TOML of the scene.

Tutorial of the docs site (docs/how-to/own-data.md, docs/getting-started.md). Run it
as it is, `python docs/tutorials/own_data.py`; its files and figures go to the folder
it runs in. The readings are synthetic (the paper's first shear case, Zolfaghari &
Jamali, arXiv 2602.16081, Table 1, with 1 % noise), written the way a lab file would
be; examples/shear/experiment.csv holds the same readings.
"""

# --8<-- [start:setup]
import pathlib

import jax
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:readings]
# Readings standing in for a measured profile: the paper's first shear case at 20
# heights with 1 % noise, written the way a lab file would be.
scene = calib.Shear(U=8.8589e-05)  # the scene of experiment.toml below
y = np.linspace(0.0, scene.H, 22)[1:-1]
u = np.asarray(calib.simulate(scene, {"A": 0.83, "mu_s": 0.205, "b": 1.35}, y))
sigma = 0.01 * u.max()
u = u + sigma * np.random.default_rng(1).standard_normal(u.size)
with open("experiment.csv", "w") as f:
    f.write("y,u,sigma\n")
    f.writelines(f"{a:.9e},{b:.6e},{sigma:.3e}\n" for a, b in zip(y, u, strict=True))
# --8<-- [end:readings]

# --8<-- [start:files]
# experiment.csv: one reading per row, SI units. Columns y (height above the fixed
# wall [m]) and u (velocity [m/s]); optional: sigma (noise sd [m/s]) and t (time [s]).
print(*pathlib.Path("experiment.csv").read_text().splitlines()[:4], "...", sep="\n")

# experiment.toml, beside it: the scene. Any field of calib.Shear (or calib.Channel,
# calib.Couette) may be given; the rest take their defaults.
pathlib.Path("experiment.toml").write_text("""\
[scene]
kind = "shear"
d = 0.0008        # grain diameter [m]
H = 0.016         # layer height [m]
U = 8.8589e-05    # speed of the moving top wall [m/s]
""")
# --8<-- [end:files]

# --8<-- [start:read]
data = calib.Data.read("experiment.csv")  # finds experiment.toml beside it
print(len(data), "readings;", data.scene)
# --8<-- [end:read]

# --8<-- [start:fit]
fit = calib.fit(data, infer="A", known={"mu_s": 0.205, "b": 1.35})
print(fit.summary())
# --8<-- [end:fit]

# --8<-- [start:results]
print("posterior mean:", fit.estimate)
print("94 % interval of A:", fit.interval("A"))
print("model used:", fit.models[0])
print("timings [s]:", {k: round(v, 2) for k, v in fit.timings.items()})
print("ok:", fit.diagnostics["ok"], "| verdict:", fit.diagnostics["verdict"])
# --8<-- [end:results]

# --8<-- [start:save]
paths = fit.plot("fit")  # the figures below, in the folder fit/
files = fit.save("fit")  # posterior.nc (ArviZ DataTree) and summary.json
print(sorted(pathlib.Path(p).name for p in [*paths, *files]))
# --8<-- [end:save]

# --8<-- [start:posterior]
tree = fit.posterior  # an ArviZ DataTree
print(list(tree.children))
draws = tree["posterior"]["A"].values  # shape (chains, draws)
print("draws of A:", draws.shape, "sd", round(float(draws.std()), 5))
# --8<-- [end:posterior]
