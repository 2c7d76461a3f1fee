"""Estimates at an end of their prior: what a collapsed search or PINN looks like.

A point estimate that runs beyond a far quantile of its prior is no estimate of a
material: the inverse PINN's local-rheology corner (A -> 0, b -> large; `collapsed`), a
noise model switched off by its own parameter (a GP amplitude or a noise floor at ~0;
`hyperparameter_notes`). Each is named with its value and the quantile it passed, so a
user can judge; the prior-data conflict of a fitted parameter is another check
(`calib._inference.fit`, a posterior several prior sd out).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax.numpy as jnp
import numpy as np

from .._observations.noise import site_name


def note(kind: str, message: str, parameter: str | None = None,
         severity: str | None = None, experiment: int | None = None) -> dict:
    """A note of a fit (`Fit.notes`): its kind (the verdict's headline names it), its
    words, the parameter and experiment it concerns, and its severity (default: a
    problem, or a caution for a prior-dominated parameter while others are answered)."""
    return {"kind": kind, "message": message, "parameter": parameter, "severity": severity,
            "experiment": experiment}


# The inverse PINN's estimate has collapsed when an inferred value lies beyond this prior
# quantile (either side): on every DEM profile with (A, mu_s, b) inferred it ran to the
# local-rheology corner, A -> 0.001-0.004 and b -> 74-76 (prior 99.9 % range of A:
# 0.17-3.8, of b: 0.21-4.7), where the MAP is A 0.49, b 2.5.
COLLAPSE_QUANTILE = 1e-3


# A noise model's own parameter (GP amplitude and length, noise scale or floor) has
# collapsed when its mode lies beyond this quantile of its prior: for a
# half-normal amplitude, 1 % of its scale (0.001 for the GP's default 0.1), where the
# search starts at 10 %.
HYPER_QUANTILE = 1e-2


def beyond(prior, value: float, q: float):
    """(side, bound) where `value` lies beyond the prior's q or 1 - q quantile, or None."""
    lo, hi = (float(prior.icdf(jnp.asarray(x))) for x in (q, 1 - q))
    if value < lo:
        return "below", lo
    if value > hi:
        return "above", hi
    return None


def noise_model_priors(experiments, obs) -> dict:
    """The priors of the noise models' own latent sites (GP amplitude and length, noise
    scale or floor), by site name, as the programs' model draws them."""
    n = len(experiments)
    return {site_name(base, k, n): exp.data.noise.prior(base, o)
            for k, (exp, o) in enumerate(zip(experiments, obs["data"], strict=True))
            for base in exp.data.noise.latent(exp.data)}


def hyperparameter_notes(job) -> None:  # job: a `calib._inference.fit._Job`
    """A note for every noise-model parameter whose mode collapsed to an end of its prior
    (`HYPER_QUANTILE`): a GP amplitude or a noise floor at ~0 turns that part of the
    noise model off, a noise scale at ~0 claims readings far better than their error
    bars; the search may also have stayed near its start there. Named with its value;
    a caution where that experiment's readings do not fit either (`Fit.diagnostics`),
    information otherwise. (An unknown noise level near 0 is precise data, not this.)"""
    n = len(job.experiments)
    for k, (exp, o) in enumerate(zip(job.experiments, job.obs["data"], strict=True)):
        sites = {base: exp.data.noise.prior(base, o) for base in exp.data.noise.latent(
            exp.data)}
        for base, prior in sites.items():
            name = site_name(base, k, n)
            value = float(job.mode.get(name, np.nan))
            where = beyond(prior, value, HYPER_QUANTILE) if np.isfinite(value) else None
            if where is None:
                continue
            side, bound = where
            job.notes.append(note(
                "hyperparameter collapse", parameter=name, experiment=k, message=
                f"the noise model's {name} went to {value:.3g} at the mode, {side} its "
                f"prior's {HYPER_QUANTILE if side == 'below' else 1 - HYPER_QUANTILE:.0%} "
                f"quantile {bound:.3g}"
                + (" (the noise model is switched off there: check the misfit, and the "
                   "fit with method='nuts')" if side == "below" else
                   " (check its prior and the fit with method='nuts')")))


def collapsed(estimate: Mapping, priors: Mapping) -> str | None:
    """Why an inverse PINN's estimate is no estimate (None: it is one): the inferred
    values beyond the prior's `COLLAPSE_QUANTILE` tails, and the corner they name (A -> 0
    with b large: the local rheology, where the nonlocal term vanishes)."""
    out = []
    for p, v in estimate.items():
        where = beyond(priors[p], v, COLLAPSE_QUANTILE) if p in priors else None
        if where is not None:
            side, bound = where
            level = COLLAPSE_QUANTILE if side == "below" else 1 - COLLAPSE_QUANTILE
            out.append(f"{p} = {v:.3g} ({side} the prior's {level:.1%} quantile {bound:.3g})")
    if not out:
        return None
    low_A = "A" in priors and estimate.get("A", 1.0) < float(
        priors["A"].icdf(jnp.asarray(COLLAPSE_QUANTILE)))
    corner = (": the local-rheology corner (A -> 0, the nonlocal term gone; b takes up the "
              "rate dependence)" if low_A else "")
    return "the inverse PINN collapsed to " + ", ".join(out) + corner
