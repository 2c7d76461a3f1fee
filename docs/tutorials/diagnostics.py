"""Read a fit's diagnostics, and see them fail: noise declared too small, a wrong known
mu_s, a comparison of models, simulation-based calibration.

Tutorial of the docs site (docs/how-to/diagnostics.md). Run it as it is, `python
docs/tutorials/diagnostics.py`; figures go to the folder it runs in. References:
posterior-predictive checks, Gelman, Meng & Stern, Statistica Sinica 6 (1996); PSIS-LOO,
Vehtari, Gelman & Gabry, Statistics and Computing 27 (2017); simulation-based
calibration, Talts et al., arXiv:1804.06788.
"""

# --8<-- [start:setup]
import jax
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:data]


scene = calib.Shear(U=8.8589e-05)  # own_data.py's scene and heights: one compiled design
truth = {"A": 0.83, "mu_s": 0.205, "b": 1.35}
y = np.linspace(0.0, scene.H, 22)[1:-1]  # 20 heights inside the layer
u_true = np.asarray(calib.simulate(scene, truth, y))
rng = np.random.default_rng(3)
noise = 0.01 * u_true.max()
known = {"mu_s": 0.205, "b": 1.35}
method = calib.MAP(num_draws=4000)

good = calib.Data(scene, y, u_true + noise * rng.standard_normal(y.size), sigma=noise)
fit = calib.fit(good, infer="A", known=known, method=method, progress=False)
diag = fit.diagnostics
print(sorted(diag))
print("ok:", diag["ok"])
print("verdict:", diag["verdict"])
m = diag["misfit"][0]
print(f"chi^2 = {m['chi2']:.1f} for {m['n']} readings, p = {m['p_value']:.2f}, "
      f"flagged: {m['flagged']}")
# --8<-- [end:data]

# --8<-- [start:misfit]
# Readings with 3 % noise, declared as 1 %: the model cannot make them.
noisy = calib.Data(scene, y, u_true + 3 * noise * rng.standard_normal(y.size), sigma=noise)
bad = calib.fit(noisy, infer="A", known=known, method=method, progress=False)
m = bad.diagnostics["misfit"][0]
print("ok:", bad.diagnostics["ok"])
print(f"chi^2 = {m['chi2']:.1f} for {m['n']} readings, p = {m['p_value']:.3f}, "
      f"flagged: {m['flagged']}")
print("worst readings:", [(round(w["y_over_d"], 1), round(w["residual"], 1))
                          for w in m["worst"]])
print("verdict:", bad.diagnostics["verdict"])
bad.plot("misfit")  # residuals.png: the standardized residuals against height
# --8<-- [end:misfit]

# --8<-- [start:wrong_known]
# A wrong "known" mu_s (0.25 instead of 0.205) biases A, and no check notices: the
# (A, mu_s) ridge of steady shear absorbs it (docs/model.md, "Four things", identifiability).
wrong = calib.fit(good, infer="A", known={"mu_s": 0.25, "b": 1.35}, method=method,
                  progress=False)
print(f"A = {wrong.estimate['A']:.4f} (truth 0.83), interval "
      f"{tuple(round(v, 4) for v in wrong.interval('A'))}")
print("ok:", wrong.diagnostics["ok"], "| chi^2:",
      round(wrong.diagnostics["misfit"][0]["chi2"], 1))
# --8<-- [end:wrong_known]

# --8<-- [start:compare]
# PSIS-LOO ranks fits of the same readings under different models; here the two
# "known" values of mu_s. Best first.
table = calib.compare({"mu_s = 0.205": fit, "mu_s = 0.25": wrong})
print(table[["rank", "elpd", "elpd_diff", "dse", "weight"]].round(2))
# --8<-- [end:compare]

# --8<-- [start:sbc]
# Are the intervals honest on this design? Truths from the prior, one fit each.
calibration = calib.sbc(scene, y, known=known, n_datasets=40,
                        method=method, progress=False)
print("90 % intervals holding the truth:", calibration.coverage)
print("range expected of a calibrated posterior (99.9 %):", calibration.coverage_range())
print("rank uniformity p-value:", calibration.rank_uniformity())
print("misfit false alarms:", calibration.false_alarm_rate)
# --8<-- [end:sbc]
