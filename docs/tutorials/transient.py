"""Calibrate from transient data: readings taken while the shear flow starts up.

Tutorial of the docs site (docs/how-to/transient.md). Run it as it is, `python
docs/tutorials/transient.py`; figures go to the folder it runs in. The start-up is
docs/model.md's: g(y, 0) = g_init, the wall moving from t = 0; the quasi-static model
suffices in shear (momentum relaxes in about 2 % of the fluidity time,
`calib.choose_model`).
"""

# --8<-- [start:setup]
import pathlib

import jax
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:data]


scene = calib.Shear()
truth = {"A": 0.83, "mu_s": 0.205, "b": 1.35}
times = np.array([0.01, 0.02, 0.05, 0.1, 0.2])  # [s] after the wall starts
heights = np.linspace(0.0, scene.H, 8)[1:-1]  # 6 heights
grid = np.asarray(calib.simulate(scene, truth, heights, times))  # shape (5, 6)

# One reading per (time, height): the columns t, y, u of a transient CSV.
t, y = (a.ravel() for a in np.meshgrid(times, heights, indexing="ij"))
u = grid.ravel()
sigma = 0.01 * np.abs(u).max()
u = u + sigma * np.random.default_rng(5).standard_normal(u.size)
data = calib.Data(scene, y, u, t=t, sigma=sigma)
print(len(data), "readings at times", sorted(set(data.t.tolist())))
data.to_csv("startup.csv", overwrite=True)  # columns y, u, t, sigma; startup.toml beside it
print(pathlib.Path("startup.csv").read_text().splitlines()[0])
# --8<-- [end:data]

# --8<-- [start:fit]
fit = calib.fit(data, infer="A", known={"mu_s": 0.205, "b": 1.35},
                method=calib.MAP(num_draws=4000), progress=False)
print(fit.summary())
print(fit.models[0])
print("verdict:", fit.diagnostics["verdict"])
fit.plot(".")  # one band per time
# --8<-- [end:fit]
