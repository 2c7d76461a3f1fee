"""The annular Couette cell: solve it, and calibrate A and mu_s from velocity profiles and
a measured torque.

Tutorial of the docs site (docs/how-to/couette.md). Run it as it is, `python
docs/tutorials/couette.py`; figures go to the folder it runs in. The cell is Henann &
Kamrin's (PNAS 110, 6730, 2013): the inner wall r = R_in moves at V, the outer one is
fixed, tau = tau_in (R_in / r)^2.
"""

# --8<-- [start:setup]
import pathlib

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:solve]


cell = calib.Couette()  # R_in = 30 d, R_out = 55 d, Pw = 6.67 phi rho_s grav d, V = ...
glass = {"A": 0.48, "mu_s": 0.382, "b": 0.938}
r = jnp.linspace(cell.R_in, cell.R_out, 101)  # positions are radii in [R_in, R_out]
sol = calib.solve(cell, glass, r)
print(f"R_in = {cell.R_in * 1e3:.0f} mm, R_out = {cell.R_out * 1e3:.0f} mm, "
      f"V = {cell.V * 1e3:.3f} mm/s, domain {cell.domain_label}")
print(f"inner-wall stress tau_in = {sol.tau[0]:.3f} Pa "
      f"(torque per height = 2 pi R_in^2 tau_in = {2 * np.pi * cell.R_in**2 * sol.tau[0]:.3e}"
      " N)")
print("v / V at 5, 10, 20 d from the inner wall: "
      + ", ".join(f"{float(jnp.interp(cell.R_in + k * cell.d, r, sol.u)) / cell.V:.1e}"
                  for k in (5, 10, 20)))
fig, ax = plt.subplots(1, 2, figsize=(8, 3.4), constrained_layout=True)
rd = np.asarray((r - cell.R_in) / cell.d)
ax[0].semilogy(rd, sol.u / cell.V, "k")
ax[0].set(xlabel="(r - R_in) / d", ylabel="v / V", title="azimuthal velocity")
ax[1].plot(rd, sol.mu, "k", label="mu = tau / P")
ax[1].axhline(glass["mu_s"], color="r", ls=":", label="mu_s")
ax[1].set(xlabel="(r - R_in) / d", title="stress ratio")
ax[1].legend(fontsize=7)
fig.savefig("couette.png", dpi=100)
# --8<-- [end:solve]

# --8<-- [start:fit]
rng = np.random.default_rng(1)
radii = np.linspace(cell.R_in, cell.R_in + 12 * cell.d, 26)[1:]  # 25 readings in the band
noise = 0.01 * cell.V


def profile(torque_sd=None):
    """Readings of v(r) with 1 % noise; with a torque measured to `torque_sd` (relative),
    the inner wall's stress too."""
    s = calib.solve(cell, glass, jnp.asarray(radii))
    tau_in = float(s.tau[0]) * (radii[0] / cell.R_in) ** 2  # tau = tau_in (R_in / r)^2
    extra = {} if torque_sd is None else {
        "wall_stress": tau_in * (1 + torque_sd * rng.standard_normal()),
        "wall_stress_sigma": torque_sd * tau_in}
    return calib.Data(cell, radii, np.asarray(s.u) + noise * rng.standard_normal(radii.size),
                      sigma=noise, **extra)


plain, torqued = profile(), profile(torque_sd=0.002)
fit = calib.fit([plain, torqued], infer=("A", "mu_s"), known={"b": glass["b"]},
                method=calib.MAP(num_draws=4000), check_tension=False,
                progress=False)
print(fit.summary())
print("verdict:", fit.diagnostics["verdict"])
plain.to_csv("cell.csv", overwrite=True)
print(pathlib.Path("cell.toml").read_text())
# --8<-- [end:fit]
