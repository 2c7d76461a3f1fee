"""Solve the NGF model forward: the scenes, their fields, the models, failures, JAX.

Tutorial of the docs site (docs/how-to/forward.md; its figures illustrate
docs/model.md). Run it as it is, `python docs/tutorials/forward.py`; figures go to the
folder it runs in. Physics: Henann & Kamrin, PNAS 110, 6730 (2013); the scenes are those
of Zolfaghari & Jamali, arXiv 2602.16081.
"""

# --8<-- [start:setup]
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:steady]
scene = calib.Shear()  # the defaults: d = 0.8 mm, H = 20 d, Pw = 6.67 phi rho_s grav d, ...
params = {"A": 0.83, "mu_s": 0.205, "b": 1.35}  # optional "t0" (default 1e-3 s)
y = jnp.linspace(0.0, scene.H, 81)  # heights [m], 0 at the fixed wall

u = calib.simulate(scene, params, y)  # the steady velocity [m/s], shape (81,)
sol = calib.solve(scene, params, y)  # every field and the outcome
print(f"H = {scene.H * 1e3:.1f} mm, U = {scene.U * 1e3:.4f} mm/s")
print(f"u / U at the bottom, middle, top: {u[0] / scene.U:.2e}, "
      f"{u[40] / scene.U:.2e}, {u[-1] / scene.U:.4f}")
print(f"wall shear stress tau = {sol.tau[-1]:.3f} Pa, mu = |tau| / P at the top "
      f"{sol.mu[-1]:.4f} (mu_s = {params['mu_s']})")
print("status:", sol.status, "| model:", sol.model, "|", sol.reason)
# --8<-- [end:steady]

# --8<-- [start:transient]
t = jnp.array([0.002, 0.005, 0.01, 0.02, 0.05, 0.2])  # [s], increasing, after t = 0
start_up = calib.solve(scene, params, y, t)  # from g = g_init at t = 0
print("velocity shape (times, heights):", start_up.u.shape)
print("model:", start_up.model, "|", start_up.reason)
model, reason = calib.choose_model(scene, params, t)  # the same choice on its own
print("max |u(t = 0.2 s) - steady| / U =",
      f"{jnp.max(jnp.abs(start_up.u[-1] - sol.u)) / scene.U:.1e}")
# --8<-- [end:transient]

# --8<-- [start:models]
# Which model a start-up needs: momentum relaxation time against the fluidity time.
for name, sc, mat in (("shear", scene, params), ("channel", calib.Channel(),
                                                 {"A": 0.48, "mu_s": 0.382, "b": 0.938})):
    model, reason = calib.choose_model(sc, mat, t)
    print(f"{name}: {model.name} | {reason}")

# The shear start-up under both transient models: they part only while the wall ramps.
inertial = calib.solve(scene, params, y, t, model="inertial")
for k in range(len(t)):
    gap = jnp.max(jnp.abs(inertial.u[k] - start_up.u[k])) / scene.U
    print(f"t = {t[k] * 1e3:5.0f} ms: |inertial - quasi-static| <= {gap:.1e} U")

# Configured models: the resolution and tolerances are options of the model objects.
fine = calib.solve(scene, params, y, model=calib.Steady(n=48))
print(f"steady n = 48 vs the default 32: {jnp.max(jnp.abs(fine.u - sol.u)) / scene.U:.1e} U")
# --8<-- [end:models]

# --8<-- [start:shear_figure]
yd = np.asarray(y / scene.d)
fig, ax = plt.subplots(1, 3, figsize=(11, 3.6), constrained_layout=True)
for k, c in enumerate(plt.cm.viridis(np.linspace(0, 0.9, len(t)))):
    ax[0].plot(start_up.u[k] / scene.U, yd, color=c, lw=1, label=f"t = {t[k] * 1e3:g} ms")
ax[0].plot(sol.u / scene.U, yd, "k--", lw=1.5, label="steady")
ax[0].set(xlabel="u / U", ylabel="y / d", title="velocity (start-up)")
ax[0].legend(fontsize=7)
ax[1].semilogx(sol.u[1:] / scene.U, yd[1:], "k")  # u(0) = 0 has no logarithm
ax[1].set(xlabel="u / U (log)", title="creep below the band")
ax[2].semilogx(sol.g, yd, "k", label="g")
ax[2].set(xlabel="g [1/s]", title="fluidity")
fig.suptitle("shear: A = 0.83, mu_s = 0.205, b = 1.35", fontsize=10)
fig.savefig("shear.png", dpi=100)
# --8<-- [end:shear_figure]

# --8<-- [start:channel]
channel = calib.Channel()  # pressure-driven, G = 8e4 Pa/m, both walls fixed
glass = {"A": 0.48, "mu_s": 0.382, "b": 0.938}  # Henann & Kamrin's glass beads
flow = calib.solve(channel, glass, y)
print(f"channel peak speed {jnp.max(flow.u):.4f} m/s at A = 0.48")

# Towards the critical A the flow slows down; above it only rest is a steady state.
A_values = np.linspace(0.3, 0.9, 25)
peaks, codes = [], []
for A in A_values:
    s = calib.solve(channel, glass | {"A": float(A)}, y, throw=False)
    peaks.append(float(jnp.max(s.u)))
    codes.append(calib.Status(int(s.status)).name)
for A, peak, code in list(zip(A_values, peaks, codes, strict=True))[::3]:
    print(f"A = {A:.3f}: peak {peak:.2e} m/s, {code}")
# --8<-- [end:channel]

# --8<-- [start:channel_figure]
fig, ax = plt.subplots(1, 3, figsize=(11, 3.6), constrained_layout=True)
ax[0].plot(flow.u, yd, "k")
ax[0].set(xlabel="u [m/s]", ylabel="y / d", title="channel velocity, A = 0.48")
ax[1].plot(flow.mu, yd, "k", label="mu = |tau| / P")
ax[1].axvline(glass["mu_s"], color="r", ls=":", label="mu_s")
ax[1].set(xlabel="mu", title="stress ratio: a kink at tau = 0")
ax[1].legend(fontsize=7)
flowing = np.array([c == "SUCCESS" for c in codes])
ax[2].semilogy(A_values[flowing], np.array(peaks)[flowing], "ko-", ms=3, label="flowing")
for A in A_values[~flowing]:  # u = 0 exactly: no point on a log axis
    ax[2].axvline(A, color="r", lw=4, alpha=0.3)
ax[2].axvline(np.nan, color="r", lw=4, alpha=0.3, label="NO_FLOW (u = 0)")
ax[2].set(xlabel="A", ylabel="peak speed [m/s]", title="towards the critical A")
ax[2].legend(fontsize=7)
fig.savefig("channel.png", dpi=100)
# --8<-- [end:channel_figure]

# --8<-- [start:failure]
try:
    calib.solve(channel, glass | {"A": 0.9}, y)  # throw=True: a failure raises
except calib.SolverError as err:
    print(type(err).__name__, err.status.name)
    print(str(err)[:300], "...")
rest = calib.solve(channel, glass | {"A": 0.9}, y, throw=False)
print("with throw=False:", calib.Status(int(rest.status)).name, "| max u =",
      float(jnp.max(jnp.abs(rest.u))), "|", rest.message[:60], "...")
# --8<-- [end:failure]

# --8<-- [start:jax]
# One call solves one parameter set; batch with jax.vmap, and name the model inside
# jit/vmap ("auto" needs concrete values to choose).
def profile(A):
    return calib.simulate(scene, {"A": A, "mu_s": 0.205, "b": 1.35}, y, model="steady")


batch = jax.vmap(profile)(jnp.array([0.8, 0.83, 0.86]))
print("vmapped over 3 values of A:", batch.shape)

# Gradients of steady fields come from the implicit function theorem.
def speed_at_mid_height(A):
    return profile(A)[40] / scene.U


value, slope = jax.value_and_grad(speed_at_mid_height)(0.83)
eps = 1e-5
central = (speed_at_mid_height(0.83 + eps) - speed_at_mid_height(0.83 - eps)) / (2 * eps)
print(f"u(H / 2) / U = {value:.5f}, d/dA = {slope:.5f} (central difference {central:.5f})")
# --8<-- [end:jax]

# --8<-- [start:walls]
conditions = {
    "zero flux (default)": calib.ZeroFlux(),
    "g = 0 at the top": calib.ZeroFluidity(),
    "g = g_loc at the top": calib.LocalFluidity(),
}
fig, ax = plt.subplots(1, 2, figsize=(8, 3.6), constrained_layout=True)
for label, condition in conditions.items():
    s = calib.solve(calib.Shear(g_top=condition), params, y)
    ax[0].plot(s.u / scene.U, yd, label=label)
    ax[1].semilogx(s.g, yd, label=label)
    print(f"{label:>22}: g at the top {s.g[-1]:.3g} 1/s, u / U at mid-height "
          f"{s.u[40] / scene.U:.2e}")
ax[0].set(xlabel="u / U", ylabel="y / d", title="velocity")
ax[1].set(xlabel="g [1/s]", title="fluidity (g = 0 at the wall: off the axis)",
          xlim=(1e-4, None))
ax[0].legend(fontsize=7)
fig.savefig("walls.png", dpi=100)
# --8<-- [end:walls]

# --8<-- [start:ridge]
# docs/model.md, "Four things", identifiability: steady shear velocity depends on (A, mu_s, b) only
# through mu_s / A^2 and b / A^2.
fig, ax = plt.subplots(figsize=(4.5, 3.6), constrained_layout=True)
for lam in (0.8, 1.0, 1.25):
    moved = {"A": lam * 0.83, "mu_s": lam**2 * 0.205, "b": lam**2 * 1.35}
    s = calib.simulate(scene, moved, y)
    ax.semilogx(s[1:] / scene.U, yd[1:], lw=4 - 1.2 * (lam != 1.0) - 1.2 * (lam > 1),
                label=f"lambda = {lam}")
    print(f"lambda = {lam}: max |u - u(lambda = 1)| / U = "
          f"{jnp.max(jnp.abs(s - sol.u)) / scene.U:.1e}")
ax.set(xlabel="u / U (log)", ylabel="y / d", title="(lambda A, lambda^2 mu_s, lambda^2 b)")
ax.legend(fontsize=7)
fig.savefig("ridge.png", dpi=100)
# --8<-- [end:ridge]
