"""Every mode of a posterior, not only the one a search from the prior medians reaches.

A posterior of several material parameters can have more than one local maximum, and
which one a search reaches depends on where it starts. After the search from the
starting values, the prior's central region is screened: a Latin hypercube of `SCREEN`
points over the central 90 % of each inferred parameter's prior and of each noise
model's own parameter's (the other latent sites at their starting values), one batched
evaluation of the potential. From the best screened point that lies away from every
mode found so far, L-BFGS searches again (its first `FIRST_STEPS` steps, then on to
convergence unless it is already near a known mode); a search that ends at a known mode
stops the hunt (`MAX_SEARCHES` in all). The modes found are merged (`SAME_MODE` apart in
the unconstrained coordinates, log units for the default priors).

The density in the natural parameters (log prior + log likelihood, no Jacobian) is
searched too: the potential minus the log-Jacobian of the map to the unconstrained
coordinates is another density, whose maxima need not be the potential's (a
log-normal prior's density in b peaks at exp(mu - s^2), its density in log b at
exp(mu)), and a maximum of one is what a search in the other coordinates (a
Nelder-Mead on the log posterior in A, mu_s, b) reports. The same compiled search runs
with the Jacobian's weight as an argument (`Programs.find_mode(natural=True)`), from
the prior medians (first `FIRST_STEPS` steps; on only when it is not headed for a known
mode). A maximum it finds that is not the natural-coordinate counterpart of a known mode
(the same search from that mode reaches another point) is listed, marked
`natural_only`. On particle data (examples/dem/profiles/p30_slow, (A, mu_s, b) from the
velocity and the wall stress, KnownNoise) the potential has one mode, at b ~ 53 (8 prior
sd out), and the natural density a second maximum at b ~ 1.3 behind a 0.5-nat barrier,
with ~1e-31 of the mass.

When there are several modes they are weighed by their Laplace evidence, exp(-U)
(2 pi)^(d/2) det(H)^(-1/2) (Kass & Raftery, JASA 90, 773, 1995, section 4.1), U the
potential and H its Hessian at the mode. For a natural-coordinate maximum H is the
Hessian of minus the natural log density (in the unconstrained coordinates) and U still
the potential: that is the Laplace evidence in the natural parameters (the log-Jacobian
in U cancels the one det(H) gains in the change of coordinates), for any transform.
The screen and the natural search's start are fixed (one seed, the prior medians), so
a fit's list of modes does not depend on its `seed`. One fit at a time: the batched
searches of `calib.fit_many` do not hunt.
"""

from __future__ import annotations

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
from numpyro.distributions.transforms import biject_to

# Points of the screen, searches in all (the first, from the starting values, included),
# and the distance (unconstrained coordinates) within which two searches found one mode.
SCREEN = 64  # one batch of the potential (`calib._inference.programs.POTENTIAL_CHUNK`)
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
    """Every mode the screen and the natural-coordinate search lead to: a list of (x,
    potential, steps, largest gradient, natural_only), the potential's modes first (best
    first, merged), then the natural density's own maxima (by potential); and the
    potential evaluations the hunt cost (screen and extra searches). `first`:
    `Programs.find_mode`'s result from the starting values; `max_steps`: each search's
    L-BFGS budget (default: the programs')."""
    x0, steps0, u0, g0, _ = first
    modes = [(np.asarray(x0), float(u0), steps0, g0, False)]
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
        x, u, steps, g, evaluations = _search(programs, obs, start, modes, max_steps)
        cost += evaluations
        if x is None:
            break  # back at a known mode (or nowhere): the screen holds no other basin
        modes.append((x, u, steps, g, False))
    modes.sort(key=lambda m: m[1])
    medians = dict(start_values) | {p: float(_quantiles(priors[p], np.array([0.5]))[0])
                                    for p in infer}
    natural, evaluations = _natural_maxima(programs, obs, modes, medians, max_steps)
    return modes + natural, cost + evaluations


def _search(programs, obs, start, modes, max_steps, natural=False):
    """L-BFGS from `start`: a few steps first, stopped there when headed for a known mode
    (within `10 SAME_MODE` of one of `modes`: the unimodal case, where the full search
    would only find that mode again), else on to convergence. (x, potential, steps,
    largest gradient, evaluations); x None when it ends at a known mode (`SAME_MODE`),
    nowhere (not finite), or (natural) short of convergence."""
    first_steps = FIRST_STEPS if max_steps is None else min(FIRST_STEPS, max_steps)
    x, steps, u, g, cost = programs.find_mode(obs, start, first_steps, natural=natural)
    x = np.asarray(x)
    if not np.isfinite(u) or _near_known(x, modes, 10 * SAME_MODE):
        return None, u, steps, g, cost
    if steps >= first_steps:  # not converged yet: on to the end
        left = None if max_steps is None else max_steps - steps
        more = programs.find_mode(obs, {k: float(v) for k, v in programs.values(x).items()},
                                  left, natural=natural)
        cost += more[4]
        x, u, g = np.asarray(more[0]), more[2], more[3]
        steps += more[1]
        if natural and more[1] >= (programs.max_iter if left is None else left):
            return None, u, steps, g, cost  # its budget ran out: not a maximum yet
    if not np.isfinite(u) or _near_known(x, modes, SAME_MODE):
        return None, u, steps, g, cost
    return x, float(u), steps, g, cost


def _natural_maxima(programs, obs, modes, start, max_steps):
    """The maxima of the density in the natural parameters that are not a known mode's
    counterpart there, as `search_all`'s entries (the potential U at each, as for the
    others; natural_only True), and the evaluations spent. One search from `start` (the
    prior medians). Its maximum x is a known mode's counterpart when it lies within
    `10 SAME_MODE` of the mode, or else when the natural search from that mode ends
    within `10 SAME_MODE` of x (the two densities' maxima of one basin differ by H^-1
    times the log-Jacobian's gradient: up to a prior sd, for a parameter the data do
    not fix)."""
    x, u_natural, steps, g, cost = _search(programs, obs, start, modes, max_steps,
                                           natural=True)
    if x is None or _near_known(x, modes, 10 * SAME_MODE):
        return [], cost
    # The nearest mode first: the likeliest counterpart.
    for mode in sorted(modes, key=lambda m: np.max(np.abs(x - m[0]))):
        counterpart = programs.find_mode(
            obs, {k: float(v) for k, v in programs.values(mode[0]).items()}, max_steps,
            natural=True)
        cost += counterpart[4]
        if _near_known(x, [(np.asarray(counterpart[0]),)], 10 * SAME_MODE):
            return [], cost
    u = u_natural - float(programs.log_jacobian(jnp.asarray(x)))
    return [(x, u, steps, g, True)], cost


def _near_known(x, modes, distance) -> bool:
    return any(np.max(np.abs(x - m[0])) < distance for m in modes)


def weigh_modes(programs, obs, modes) -> tuple[list[float], list, int]:
    """Each mode's share of the approximate posterior mass (Laplace evidence; NaN for a
    mode whose Hessian is not positive definite), the Hessians (symmetrised; a
    natural-coordinate maximum's of minus the natural log density, see the module
    docstring), and the solves they took. `modes`: `search_all`'s entries (x, potential,
    steps, gradient, natural_only)."""
    log_evidence, hessians, solves = [], [], 0
    for x, u, _, _, natural in modes:
        hessian, n = programs.hessian(obs, x, natural=natural)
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
