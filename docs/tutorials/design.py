"""Experiment design: which experiment to run next, ranked by what it would teach.

Tutorial of the docs site (docs/how-to/design.md). Run it as it is, `python
docs/tutorials/design.py`; figures go to the folder it runs in. Start: one steady shear
profile, from which A, mu_s and b cannot all be learned (docs/model.md, "Four things",
identifiability); the question is which experiment to add.
"""

# --8<-- [start:setup]
import jax
import numpy as np

import calib

jax.config.update("jax_enable_x64", True)  # once, in your entry point: calib never does it

# --8<-- [end:setup]

# --8<-- [start:belief]
# What is known now: one steady shear profile (30 readings, 1 % noise), all three
# parameters inferred. It cannot separate them (the fit would refuse, naming the exact
# symmetry); here the ridge it leaves is the belief to design from, so the check is off.
# A MAP + Laplace fit is enough for a belief.
truth = {"A": 0.83, "mu_s": 0.205, "b": 1.35}
shear = calib.Shear()
y = np.linspace(0.0, shear.H, 32)[1:-1]
u = np.asarray(calib.simulate(shear, truth, y))
sigma = 0.01 * u.max()
data = calib.Data(shear, y, u + sigma * np.random.default_rng(0).standard_normal(y.size),
                  sigma=sigma)
fit = calib.fit(data, infer=("A", "mu_s", "b"), check_identifiability=False,
                method=calib.MAP(num_draws=1000), progress=False)
print(fit.summary())
# --8<-- [end:belief]

# --8<-- [start:candidates]
# Candidates: the same cell at other wall speeds (a higher inertial number shows b), with
# and without its wall stress recorded, and a pressure-driven channel at two forcings.
candidates = (calib.design_grid("shear", U=[1e-4, 3e-2], wall_stress=[False, True],
                                wall_stress_noise=0.002, noise=0.01)
              + calib.design_grid("channel", G=[8e4, 1.5e5], noise=0.01))
for c in candidates:
    print(c.label)
# --8<-- [end:candidates]

# --8<-- [start:rank]
table = calib.design(candidates, fit, method=calib.Fisher(draws=256))
print(table.to_markdown())
table.plot("design.png")
# --8<-- [end:rank]
