"""Joint calibration of A, mu_s and b from two kinds of experiment, and why one steady
shear profile cannot do it.

Tutorial of the docs site (docs/how-to/joint.md). Run it as it is, `python
docs/tutorials/joint.py`; figures go to the folder it runs in. The identifiability
argument is docs/model.md's ("Identifiability"): steady shear velocity depends on (A,
mu_s, b) only through mu_s / A^2 and b / A^2; the channel, driven by a known stress,
breaks that ridge (Henann & Kamrin, PNAS 110, 6730, 2013, calibrate their glass beads on
several geometries for the same reason).
"""

# --8<-- [start:setup]
import jax
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:data]


truth = {"A": 0.83, "mu_s": 0.205, "b": 1.35}
rng = np.random.default_rng(7)


def readings(scene, n=20, noise=0.01):
    """n readings of the steady profile with Gaussian noise of `noise` x peak speed."""
    y = np.linspace(0.0, scene.H, n + 2)[1:-1]
    u = np.asarray(calib.simulate(scene, truth, y))
    sigma = noise * np.abs(u).max()
    return calib.Data(scene, y, u + sigma * rng.standard_normal(n), sigma=sigma)


shear = readings(calib.Shear())
channel = readings(calib.Channel())
print(f"shear: {len(shear)} readings, peak {shear.u.max():.2e} m/s; "
      f"channel: {len(channel)} readings, peak {channel.u.max():.2e} m/s")
# --8<-- [end:data]

# --8<-- [start:refused]
try:
    calib.fit(shear, infer=("A", "mu_s", "b"), method="map", progress=False)
except calib.NotIdentifiableError as err:
    print("NotIdentifiableError:", err)
# --8<-- [end:refused]

# --8<-- [start:joint]
fit = calib.fit([shear, channel], infer=("A", "mu_s", "b"), method=calib.NUTS(),
                progress=False)
print(fit.summary())
for line in fit.models:
    print(line)
print("verdict:", fit.diagnostics["verdict"])
# --8<-- [end:joint]

# --8<-- [start:tension]
# Each experiment alone (MAP + Laplace), compared on what both of them identify.
for entry in fit.diagnostics["tension"] or []:
    sd = "skipped" if entry["sd"] is None else f"{entry['sd']:.2f} sd"
    print(f"{entry['quantity']:>12}, experiments {entry['experiments']}: {sd}",
          entry.get("skipped", "(flagged)" if entry.get("flagged") else ""))
# --8<-- [end:tension]

# --8<-- [start:plots]
fit.plot(".")  # posterior.png: the pairs; posterior_predictive.png: both experiments
post = fit.posterior["posterior"]
print("correlation of log A and log mu_s:",
      round(float(np.corrcoef(np.log(post["A"].values.ravel()),
                              np.log(post["mu_s"].values.ravel()))[0, 1]), 2))
# --8<-- [end:plots]
