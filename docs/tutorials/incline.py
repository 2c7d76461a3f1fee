"""The inclined plane: solve a flowing layer, find where it stops (H_stop), and calibrate
A and mu_s from H_stop measured at several angles.

Tutorial of the docs site (docs/how-to/incline.md). Run it as it is, `python
docs/tutorials/incline.py`; figures go to the folder it runs in. The scene is Kamrin &
Henann's (Soft Matter 11, 179, 2015): a layer on a rough base at angle theta, free
surface on top, mu = tan(theta) everywhere.
"""

# --8<-- [start:setup]
import math

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:solve]
glass = {"A": 0.48, "mu_s": 0.382, "b": 0.938}
layer = calib.Incline(theta=math.radians(25.0))  # H = 20 d, g = 0 at the base
z = jnp.linspace(0.0, layer.H, 81)  # heights from the base (z = 0) to the surface (z = H)
sol = calib.solve(layer, glass, z)
print(f"H = {layer.H / layer.d:.0f} d, tan(theta) = {float(layer.mu):.3f}, "
      f"base pressure {layer.Pw:.0f} Pa, status {calib.Status(int(sol.status)).name}")
print(f"surface speed {float(sol.u[-1]):.3f} m/s; mu = {float(sol.mu[-1]):.3f} at the surface")
hs = float(calib.h_stop(glass, layer.theta, d=layer.d))
print(f"H_stop = {hs / layer.d:.3f} d at 25 deg")
thin = calib.Incline(theta=layer.theta, H=0.9 * hs)
stopped = calib.solve(thin, glass, jnp.linspace(0.0, thin.H, 5), throw=False)
print(f"a layer of 0.9 H_stop: {calib.Status(int(stopped.status)).name}, "
      f"max u = {float(jnp.max(stopped.u)):.1f} m/s")

fig, ax = plt.subplots(1, 2, figsize=(8, 3.4), constrained_layout=True)
ax[0].plot(sol.u, z / layer.d, "k")
ax[0].set(xlabel="u [m/s]", ylabel="z / d", title="flowing layer, 25 deg")
theta = np.radians(np.linspace(22.0, 35.0, 100))
for A in (0.3, 0.48, 0.8):
    ax[1].plot(np.degrees(theta), calib.h_stop({**glass, "A": A}, theta, d=layer.d) / layer.d,
               label=f"A = {A}")
ax[1].set(xlabel="theta [deg]", ylabel="H_stop / d", yscale="log", title="size effect")
ax[1].legend(fontsize=7)
fig.savefig("incline.png", dpi=100)
# --8<-- [end:solve]

# --8<-- [start:fit]
rng = np.random.default_rng(3)
angles = np.radians([22.0, 24.0, 26.0, 28.0, 30.0])
true = np.asarray(calib.h_stop(glass, angles, d=layer.d))
measured = calib.HStopData(angles, true * (1 + 0.03 * rng.standard_normal(angles.size)),
                           sigma=0.03 * true, d=layer.d)
# H_stop does not depend on b: infer A and mu_s, and give b any value.
fit = calib.fit(measured, infer=("A", "mu_s"), known={"b": 1.0},
                method=calib.MAP(num_draws=4000), progress=False)
print(fit.summary())
print("verdict:", fit.diagnostics["verdict"])
# --8<-- [end:fit]
