"""Every mode of a posterior, not only the one a search from the prior medians reaches.

A posterior of several material parameters can have more than one local maximum (on
particle data, (A, mu_s, b) from a velocity profile and the wall stress: one near b ~ 1
and one at b ~ 50, which a start reaches depending on where it is). After the search
from the starting values, the prior's central region is screened: a Latin hypercube of
`SCREEN` points over the central 90 % of each inferred parameter's prior and of each
noise model's own parameter's (the other latent sites at their starting values), one
batched evaluation of the potential. From
the best screened point that lies away from every mode found so far, L-BFGS searches
again (its first `FIRST_STEPS` steps, then on to convergence unless it is already
near a known mode); a search that ends at a known mode stops the hunt (`MAX_SEARCHES` in
all). The
modes found are merged (`SAME_MODE` apart in the unconstrained coordinates, log units
for the default priors) and, when there are several, weighed by their Laplace evidence,
exp(-U) (2 pi)^(d/2) det(H)^(-1/2) (Kass & Raftery, JASA 90, 773, 1995, section 4.1),
U the potential and H its Hessian at the mode. The screen is fixed (one seed for every
fit), so a fit's list of modes does not depend on its `seed`. One fit at a time: the
batched searches of `calib.fit_many` do not hunt.
"""

from __future__ import annotations

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
from numpyro.distributions.transforms import biject_to

# Points of the screen, searches in all (the first, from the starting values, included),
# and the distance (unconstrained coordinates) within which two searches found one mode.
SCREEN = 64
MAX_SEARCHES = 3
SAME_MODE = 0.05
# L-BFGS steps of an extra search before it is checked for heading to a known mode.
FIRST_STEPS = 12
# A second mode with more of the approximate posterior mass than this is reported.
SECOND_MODE_MASS = 0.01
_SCREEN_SEED = 20261224
_CENTRAL = (0.05, 0.95)


def _quantiles(prior, q):
    """The prior's quantiles `q` (its inverse cdf where it has one, else 4000 draws')."""
    try:
        return np.asarray(prior.icdf(np.asarray(q)), dtype=float)
    except NotImplementedError:
        draws = np.asarray(prior.sample(jax.random.PRNGKey(_SCREEN_SEED), (4000,)))
        return np.quantile(draws, q)


def screen(programs, priors, infer, start_values, count=SCREEN) -> np.ndarray:
    """(count, dim) flat unconstrained points: a Latin hypercube over the central 90 % of
    the prior of each site in `infer` (`priors` by site name), the other sites at
    `start_values`."""
    rng = np.random.default_rng(_SCREEN_SEED)
    strata = np.stack([rng.permutation(count) for _ in infer], axis=1)
    u = (strata + rng.uniform(size=strata.shape)) / count
    q = _CENTRAL[0] + (_CENTRAL[1] - _CENTRAL[0]) * u
    # The other sites keep their starting values; the inferred ones get the design's
    # prior quantiles, in the unconstrained coordinates, flattened as the programs do.
    start = programs.unconstrain(dict(start_values))
    columns = {name: jnp.full(count, value) for name, value in start.items()}
    for j, p in enumerate(infer):
        columns[p] = biject_to(programs.supports[p]).inv(
            jnp.asarray(_quantiles(priors[p], q[:, j])))
    return np.asarray(jax.vmap(lambda z: jax.flatten_util.ravel_pytree(z)[0])(columns))


def search_all(programs, obs, first, priors, infer, start_values, max_steps=None):
    """Every mode the screen leads to: a list of (x, potential, steps, largest gradient,
    evaluations), best first, merged; and the potential evaluations the hunt cost
    (screen and extra searches). `first`: `Programs.find_mode`'s result from the
    starting values; `max_steps`: each search's L-BFGS budget (default: the programs')."""
    x0, steps0, u0, g0, _ = first
    modes = [(np.asarray(x0), float(u0), steps0, g0)]
    xs = screen(programs, priors, infer, start_values)
    potential, _ = programs.potentials(obs, xs)
    cost = len(xs)
    order = [i for i in np.argsort(potential) if np.isfinite(potential[i])]
    for _ in range(MAX_SEARCHES - 1):
        far = [i for i in order
               if min(np.max(np.abs(xs[i] - m[0])) for m in modes) > 10 * SAME_MODE]
        if not far:
            break
        start = {k: float(v) for k, v in programs.values(xs[far[0]]).items()}
        # A few steps first: a search headed for a known mode is stopped there (the
        # unimodal case, where the full search would only find that mode again).
        first_steps = FIRST_STEPS if max_steps is None else min(FIRST_STEPS, max_steps)
        x, steps, u, g, evaluations = programs.find_mode(obs, start, first_steps)
        cost += evaluations
        x = np.asarray(x)
        if not np.isfinite(u) or _near_known(x, modes, 10 * SAME_MODE):
            break
        if steps >= first_steps:  # not converged yet: on to the end
            more = programs.find_mode(obs, {k: float(v) for k, v in
                                            programs.values(x).items()},
                                      None if max_steps is None else max_steps - steps)
            cost += more[4]
            x, u, g = np.asarray(more[0]), more[2], more[3]
            steps += more[1]
        if not np.isfinite(u) or _near_known(x, modes, SAME_MODE):
            break  # back at a known mode (or nowhere): the screen holds no other basin
        modes.append((x, float(u), steps, g))
    modes.sort(key=lambda m: m[1])
    return modes, cost


def _near_known(x, modes, distance) -> bool:
    return any(np.max(np.abs(x - m[0])) < distance for m in modes)


def weigh_modes(programs, obs, modes) -> tuple[list[float], list, int]:
    """Each mode's share of the approximate posterior mass (Laplace evidence; NaN for a
    mode whose Hessian is not positive definite), the Hessians (symmetrised), and the
    solves they took."""
    log_evidence, hessians, solves = [], [], 0
    for x, u, _, _ in modes:
        hessian, n = programs.hessian(obs, x)
        hessian = 0.5 * (hessian + hessian.T)
        hessians.append(hessian)
        solves += n
        eigenvalues = np.linalg.eigvalsh(hessian)
        log_evidence.append(-u + 0.5 * len(x) * np.log(2 * np.pi)
                            - 0.5 * np.sum(np.log(eigenvalues))
                            if np.all(eigenvalues > 0) else np.nan)
    log_evidence = np.asarray(log_evidence)
    finite = np.isfinite(log_evidence)
    weights = np.full(len(modes), np.nan)
    if finite.any():
        w = np.exp(log_evidence[finite] - log_evidence[finite].max())
        weights[finite] = w / w.sum()
    return [float(w) for w in weights], hessians, solves
