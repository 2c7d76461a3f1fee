"""Model choices a calibration makes besides the material: the noise model, wall slip,
and the fluidity condition at the walls; each planted in synthetic data and found.

Tutorial of the docs site (docs/how-to/noise-slip-walls.md). Run it as it is,
`python docs/tutorials/noise_slip_walls.py`. References: Student-t errors for outliers
(Lange, Little & Taylor, JASA 84, 1989); model discrepancy, Kennedy & O'Hagan, JRSS B
63 (2001); fluidity wall conditions, `calib._scenes.boundary`.
"""

# --8<-- [start:setup]
import dataclasses
import pathlib

import jax
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:helpers]
truth = {"A": 0.83, "mu_s": 0.205, "b": 1.35}
known = {"mu_s": 0.205, "b": 1.35}
method = calib.MAP(num_draws=4000)
rng = np.random.default_rng(11)


def readings(scene, noise=0.01, declared=None):
    """20 readings of the steady profile with `noise` x U; sigma declared as `declared`
    x U (default: the true noise)."""
    y = np.linspace(0.0, scene.H, 22)[1:-1]
    u = np.asarray(calib.simulate(scene, truth, y))
    sigma = (declared or noise) * scene.U
    return calib.Data(scene, y, u + noise * scene.U * rng.standard_normal(y.size),
                      sigma=sigma)


def A_of(data):
    fit = calib.fit(data, infer="A", known=known, method=method, progress=False)
    lo, hi = fit.interval("A")
    return fit, f"A = {fit.estimate['A']:.4f} [{lo:.4f}, {hi:.4f}]"
# --8<-- [end:helpers]

# --8<-- [start:scaled]
# Noise three times what the file says. ScaledNoise infers a factor on the given sigma.
understated = readings(calib.Shear(), noise=0.03, declared=0.01)
as_given, text = A_of(understated)
print("KnownNoise: ", text, "| ok:", as_given.diagnostics["ok"])
scaled, text = A_of(dataclasses.replace(understated, noise=calib.ScaledNoise()))
print("ScaledNoise:", text, f"| noise_scale = {scaled.estimate['noise_scale']:.2f}",
      "| ok:", scaled.diagnostics["ok"])
# --8<-- [end:scaled]

# --8<-- [start:outlier]
# One reading 30 sigma off. A Student-t likelihood (nu = 4) lets it go.
clean = readings(calib.Shear())
u = clean.u.copy()
u[12] += 30 * clean.sigma[12]
spoiled = dataclasses.replace(clean, u=u)
for noise in (calib.KnownNoise(), calib.StudentT(nu=4)):
    fit, text = A_of(dataclasses.replace(spoiled, noise=noise))
    print(f"{type(noise).__name__:>10}:", text, "| worst reading at y/d =",
          round(fit.diagnostics["misfit"][0]["worst"][0]["y_over_d"], 1))
# --8<-- [end:outlier]

# --8<-- [start:walls]
# Readings made with g = 0 at the moving wall, fitted under both conditions.
pinned = readings(calib.Shear(g_top=calib.ZeroFluidity()))
wrong_wall = dataclasses.replace(pinned, scene=calib.Shear())  # zero flux, the default
for label, data in (("fitted with zero flux", wrong_wall), ("fitted with g = 0", pinned)):
    fit, text = A_of(data)
    m = fit.diagnostics["misfit"][0]
    print(f"{label:>21}:", text, f"| chi^2 = {m['chi2']:.0f} for {m['n']}")
# --8<-- [end:walls]

# --8<-- [start:slip]
# The first layer moves at 85 % of the wall speed. InferSlip adds the fraction s.
slipping = readings(calib.Shear().with_wall_speed(0.85))
slipping = dataclasses.replace(slipping, scene=calib.Shear(), slip=calib.InferSlip())
fit, text = A_of(slipping)
print(text, f"| slip s = {fit.estimate['slip']:.3f} (planted 0.85)")
# --8<-- [end:slip]

# --8<-- [start:files]
# The choices travel with the data file: [noise], [slip], and g_top in [scene].
chosen = dataclasses.replace(pinned, noise=calib.StudentT(nu=4), slip=0.9)
chosen.to_csv("choices.csv", overwrite=True)  # a rerun replaces its own files
print(pathlib.Path("choices.toml").read_text())
back = calib.Data.read("choices.csv")
print(type(back.noise).__name__, back.slip, type(back.scene.g_top).__name__)
# --8<-- [end:files]
