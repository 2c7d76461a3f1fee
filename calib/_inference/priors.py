"""Default priors of the material parameters, with the physics behind each.

All are log-normal: the parameters are positive and known to within a factor of a few
before any experiment. Any NumPyro distribution may replace them
(`calib.fit(..., priors={"A": dist.Uniform(0.3, 2.0)})`).

* A, the nonlocal amplitude: DEM and experimental calibrations of glass beads and
  other grains give 0.4-1.1 (Henann & Kamrin, PNAS 2013; Kamrin & Koval 2012; the
  paper's Table 1: 0.83-1.05). Median 0.8, a factor e^0.5 = 1.65 at one sd.
* mu_s, the static friction coefficient: 0.1-0.5 for dry grains (glass beads 0.38,
  the paper's cases 0.11-0.29). Median 0.25, factor 1.65 at one sd.
* b, the rate sensitivity: of order one (glass beads 0.94, the paper's 1.2-1.5).
  Median 1.0, factor 1.65 at one sd.
* t0, the fluidity time scale: docs/model.md's 1e-3 s, within a decade at one sd.
* the noise level, when not given: half-normal with scale 10 % of the largest
  observed speed of the experiment (set per experiment in `calib.fit`).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpyro.distributions as dist


def default_priors() -> dict:
    """A fresh dict of the default priors, by parameter name."""
    return {
        "A": dist.LogNormal(math.log(0.8), 0.5),
        "mu_s": dist.LogNormal(math.log(0.25), 0.5),
        "b": dist.LogNormal(math.log(1.0), 0.5),
        "t0": dist.LogNormal(math.log(1e-3), 1.0),
    }


def noise_prior(u_max):
    """Half-normal prior of an unknown noise level, scale 10 % of the largest speed."""
    return dist.HalfNormal(0.1 * jnp.maximum(u_max, 1e-30))
