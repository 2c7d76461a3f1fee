"""The PINN route: a physics-informed network that solves NGF and learns A, as in the
paper, beside the spectral solver and the Bayesian fit.

Tutorial of the docs site (docs/how-to/pinn.md). Run it as it is, `python
docs/tutorials/pinn_route.py`; figures go to the folder it runs in. Reference:
Zolfaghari & Jamali, "Non-local physics-informed neural networks for forward and inverse
solutions of granular flows", arXiv 2602.16081.
"""

# --8<-- [start:setup]
import jax
import matplotlib.pyplot as plt
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:data]


scene = calib.Shear()
y = np.linspace(0.0, scene.H, 22)[1:-1]
u = np.asarray(calib.simulate(scene, {"A": 0.83, "mu_s": 0.205, "b": 1.35}, y))
sigma = 0.01 * u.max()
data = calib.Data(scene, y, u + sigma * np.random.default_rng(2).standard_normal(y.size),
                  sigma=sigma)
known = {"mu_s": 0.205, "b": 1.35}
# --8<-- [end:data]

# --8<-- [start:estimate]
est = calib.pinn_estimate(data, infer=("A",), known=known, adam_steps=2000,
                          lbfgs_steps=10000)
print("A =", round(est.estimate["A"], 4), "| converged:", est.converged)
print(f"{est.iterations} steps in {est.wall_time:.1f} s |", est.message)
# --8<-- [end:estimate]

# --8<-- [start:fit]
# As a method of calib.fit: the PINN's point alone (a Fit with one draw, no interval) ...
point = calib.fit(data, infer="A", known=known, progress=False,
                  method=calib.PINN())
print("PINN point:", point.estimate, "|", point.diagnostics["verdict"])
# ... or as the first stage: here the mode search and Laplace draws start at its A
# (calib.NUTS(start=calib.PINN(...)) starts the chains there instead).
staged = calib.fit(data, infer="A", known=known, progress=False,
                   method=calib.MAP(start=calib.PINN()))
print("stages:", staged.point_estimates)
print("posterior mean", round(staged.estimate["A"], 4), "interval",
      tuple(round(v, 4) for v in staged.interval("A")))
# --8<-- [end:fit]

# --8<-- [start:forward]
params = {"A": 0.97, "mu_s": 0.145, "b": 1.20}  # the paper's forward shear case
net = calib.pinn_forward(scene, params, adam_steps=2000, lbfgs_steps=3000)
yy = np.linspace(0.0, scene.H, 101)
reference = np.asarray(calib.simulate(scene, params, yy))
error = np.abs(net.u(yy) - reference).max() / scene.U
print(f"PINN vs spectral solver: max error {error:.1e} U after {net.iterations} steps "
      f"({net.wall_time:.1f} s)")
fig, ax = plt.subplots(1, 3, figsize=(11, 3.4), constrained_layout=True)
ax[0].plot(reference / scene.U, yy / scene.d, "k", lw=3, alpha=0.4, label="spectral")
ax[0].plot(net.u(yy) / scene.U, yy / scene.d, "C1--", label="PINN")
ax[0].set(xlabel="u / U", ylabel="y / d", title="velocity")
ax[0].legend(fontsize=7)
ax[1].plot((net.u(yy) - reference) / scene.U, yy / scene.d, "C1")
ax[1].set(xlabel="(PINN - spectral) / U", title="error")
ax[2].semilogy(net.history)
ax[2].set(xlabel="step (Adam, then L-BFGS)", ylabel="loss", title="training")
fig.savefig("pinn_forward.png", dpi=100)
# --8<-- [end:forward]
