"""`calib.fit`: the posterior of the NGF material parameters from velocity data.

The probabilistic model: priors on the inferred parameters (`_priors`), the forward
solver of each experiment (`_experiments`), and a Gaussian likelihood of the observed
velocities (and of a measured wall stress, where given). Inference:

* "map": the posterior mode by L-BFGS (optax) in NumPyro's unconstrained space, and a
  Laplace approximation there (the inverse Hessian of the potential), sampled and
  mapped back to the constrained space.
* "nuts": the mode first, then NUTS (NumPyro) from it; chains run in parallel on the
  available devices (see the README for turning the CPU's cores into devices), else
  vectorised.

Before sampling, the Fisher information of the data at the starting point is checked:
a direction of parameter space that the data do not see (MODEL.md, "Identifiability":
steady shear velocity is invariant under (A, mu_s, b) -> (lam A, lam^2 mu_s, lam^2 b))
raises `NotIdentifiableError` naming it and what would identify it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
from numpyro.infer import MCMC, NUTS, init_to_median, init_to_value
from numpyro.infer.util import initialize_model

from ._data import Data
from ._experiments import Experiment
from ._params import DEFAULT_T0, Material
from ._priors import default_priors, noise_prior
from ._results import Fit
from ._solve import require_float64

PARAMETERS = ("A", "mu_s", "b", "t0")


class NotIdentifiableError(ValueError):
    """The data cannot separate the parameters asked for."""


def _experiments_of(data) -> list[Data]:
    if isinstance(data, Data):
        return [data]
    if isinstance(data, Sequence) and data and all(isinstance(d, Data) for d in data):
        return list(data)
    raise ValueError("calib.fit: `data` must be a calib.Data or a non-empty list of them")


def _check_request(infer, known, priors, experiments):
    infer = tuple(infer)
    if not infer:
        raise ValueError("calib.fit: `infer` names no parameter")
    bad = [p for p in infer if p not in PARAMETERS]
    if bad:
        raise ValueError(f"calib.fit: `infer` has unknown names {bad}; choose from {PARAMETERS}")
    if len(set(infer)) != len(infer):
        raise ValueError("calib.fit: `infer` names a parameter twice")
    if "t0" in infer and all(e.steady for e in experiments):
        raise ValueError("calib.fit: steady data carry no information on t0; infer it only "
                         "from transient data")
    known = dict(known or {})
    clash = sorted(set(known) & set(infer))
    if clash:
        raise ValueError(f"calib.fit: {clash} are both inferred and `known`")
    unknown = sorted(set(known) - set(PARAMETERS))
    if unknown:
        raise ValueError(f"calib.fit: `known` has unknown names {unknown}")
    if "t0" not in infer:
        known.setdefault("t0", DEFAULT_T0)
    missing = [p for p in PARAMETERS if p not in infer and p not in known]
    if missing:
        raise ValueError(f"calib.fit: give {missing} in `known` or name them in `infer`")
    for name, value in known.items():
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"calib.fit: `known[{name!r}]` must be finite and positive")
    merged = default_priors()
    for name, prior in dict(priors or {}).items():
        if name not in infer:
            raise ValueError(f"calib.fit: a prior is given for {name!r}, which is not inferred")
        if not isinstance(prior, dist.Distribution):
            raise ValueError(f"calib.fit: `priors[{name!r}]` must be a NumPyro distribution")
        merged[name] = prior
    return infer, known, {p: merged[p] for p in infer}


def _noise_name(k, n):
    return "sigma" if n == 1 else f"sigma_{k}"


def make_model(experiments: list[Experiment], infer, known, priors):
    """The NumPyro model: priors, forward solves, Gaussian likelihoods."""

    def model():
        values = {p: numpyro.sample(p, priors[p]) for p in infer}
        values.update({p: jnp.asarray(v, dtype=float) for p, v in known.items()})
        material = Material(**values)
        for k, exp in enumerate(experiments):
            u, tau_top, ok, status = exp.predict(material)
            numpyro.deterministic(f"status_{k}", status)
            # A failed solve rejects the proposal instead of crashing or poisoning the chain.
            numpyro.factor(f"solver_ok_{k}", jnp.where(ok, 0.0, -jnp.inf))
            u = jnp.where(ok, u, 0.0)
            numpyro.deterministic(f"u_mean_{k}", u)
            data = exp.data
            if data.sigma is None:
                sigma = numpyro.sample(_noise_name(k, len(experiments)),
                                       noise_prior(float(np.abs(data.u).max())))
            else:
                sigma = jnp.asarray(data.sigma)
            numpyro.sample(f"u_{k}", dist.Normal(u, sigma), obs=jnp.asarray(data.u))
            if data.wall_stress is not None:
                numpyro.sample(f"wall_stress_{k}",
                               dist.Normal(jnp.where(ok, tau_top, 0.0), data.wall_stress_sigma),
                               obs=jnp.asarray(data.wall_stress))

    return model


def _material(values, infer, known):
    merged = {p: values[p] for p in infer} | dict(known)
    return Material(**{p: jnp.asarray(merged[p], dtype=float) for p in PARAMETERS})


def _check_identifiability(experiments, infer, known, at: Mapping, *, tol=1e-7):
    """Raise `NotIdentifiableError` when the data's Fisher information in log-parameters
    has a direction that is (numerically) invisible.

    The information matrix F = J^T J of the whitened predictions (velocities over their
    noise, wall stress over its sd) in log A, log mu_s, ... is scaled to unit diagonal;
    an eigenvalue below `tol` is a ridge the data cannot resolve.
    """
    names = list(infer)
    if len(names) < 2:
        return
    log0 = jnp.log(jnp.array([float(at[p]) for p in names]))

    def whitened(logs):
        material = _material(dict(zip(names, jnp.exp(logs), strict=True)), infer, known)
        rows = []
        for exp in experiments:
            u, tau_top, _, _ = exp.predict(material)
            scale = exp.data.sigma if exp.data.sigma is not None else 0.01 * np.abs(
                exp.data.u).max()
            rows.append(u / jnp.asarray(scale))
            if exp.data.wall_stress is not None:
                rows.append(jnp.atleast_1d(tau_top / exp.data.wall_stress_sigma))
        return jnp.concatenate(rows)

    J = np.asarray(jax.jacfwd(whitened)(log0))
    F = J.T @ J
    d = np.sqrt(np.maximum(np.diag(F), 1e-300))
    eigval, eigvec = np.linalg.eigh(F / np.outer(d, d))
    if eigval[0] >= tol * eigval[-1]:
        return
    direction = eigvec[:, 0] / d
    direction = direction / direction[np.argmax(np.abs(direction))]
    moves = ", ".join(f"lambda^{c:.2f} {n}" for n, c in zip(names, direction, strict=True))
    kinds = {type(e.data.scene).__name__ for e in experiments}
    hint = []
    if "Channel" not in kinds:
        hint.append("a channel (stress-driven) experiment")
    if not any(e.data.wall_stress is not None for e in experiments):
        hint.append("a measured wall shear stress")
    if not any(e.transient for e in experiments):
        hint.append("transient data")
    hint.append("or fixing some of them in `known`")
    raise NotIdentifiableError(
        f"calib.fit: the data cannot separate {names}: the predictions do not change (to "
        f"{eigval[0]:.1e} of the best-determined direction) under ({', '.join(names)}) -> "
        f"({moves}). Add " + ", ".join(hint) + " (MODEL.md, 'Identifiability'). Pass "
        "check_identifiability=False to sample the ridge anyway.")


def _progress(enabled, msg):
    if enabled:
        print(f"[calib.fit] {msg}", flush=True)


def _map(model, rng_key, forward_mode, *, hessian, max_iter=100):
    """Posterior mode by L-BFGS in NumPyro's unconstrained space, and the Hessian there.

    One compiled program runs the whole optimisation (compilation, not the few
    iterations, is what costs). The line search evaluates values only, so that
    forward-mode models (transients) work too.
    """
    info, potential_fn, postprocess_fn, _ = initialize_model(
        rng_key, model, init_strategy=init_to_median,
        forward_mode_differentiation=forward_mode)
    flat0, unravel = jax.flatten_util.ravel_pytree(info.z)

    def potential(x):
        return potential_fn(unravel(x))

    grad = jax.jacfwd(potential) if forward_mode else jax.grad(potential)
    solver = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(
        max_backtracking_steps=30))

    @jax.jit
    def run(x0):
        def body(carry):
            x, state, it, _ = carry
            value, g = potential(x), grad(x)
            updates, state = solver.update(g, state, x, value=value, grad=g,
                                           value_fn=potential)
            return optax.apply_updates(x, updates), state, it + 1, jnp.max(jnp.abs(g))

        def cond(carry):
            x, _, it, g_max = carry
            # The potential is O(number of points); its gradient stalls at round-off.
            return (it < max_iter) & (g_max > 1e-8 * (1.0 + jnp.abs(potential(x))))

        init = (x0, solver.init(x0), 0, jnp.asarray(jnp.inf))
        x, _, it, _ = jax.lax.while_loop(cond, body, init)
        # Only the Laplace approximation needs the Hessian (a costly compile).
        return x, jax.jacfwd(grad)(x) if hessian else jnp.zeros((x.size, x.size)), it

    x, hess, it = run(flat0)
    return x, np.asarray(hess), unravel, postprocess_fn, postprocess_fn(unravel(x)), int(it)


def _predictions(experiments, infer, known, samples):
    """Model velocities (and top-wall stresses) of every draw: one compiled, vmapped pass."""
    names = list(infer)

    @jax.jit
    @jax.vmap
    def forward(values):
        material = _material(dict(zip(names, values, strict=True)), infer, known)
        return [exp.predict(material)[:3] for exp in experiments]

    values = jnp.stack([jnp.asarray(samples[p]) for p in names], axis=-1)
    return forward(values)


def _predictive_groups(experiments, samples, predictions, rng):
    """Posterior-predictive draws and pointwise log-likelihoods, from the model means."""
    predictive, loglik = {}, {}
    for k, (exp, (u, tau_top, ok)) in enumerate(zip(experiments, predictions, strict=True)):
        u = np.where(np.asarray(ok)[:, None], np.asarray(u), 0.0)
        data = exp.data
        name = _noise_name(k, len(experiments))
        sigma = samples[name][:, None] if data.sigma is None else data.sigma[None, :]
        predictive[f"u_mean_{k}"] = u
        predictive[f"u_{k}"] = u + sigma * rng.standard_normal(u.shape)
        loglik[f"u_{k}"] = (-0.5 * ((data.u[None, :] - u) / sigma) ** 2
                            - np.log(sigma * np.sqrt(2 * np.pi)))
        if data.wall_stress is not None:
            tau = np.asarray(tau_top)[:, None]
            s = data.wall_stress_sigma
            predictive[f"wall_stress_{k}"] = tau + s * rng.standard_normal(tau.shape)
            loglik[f"wall_stress_{k}"] = (-0.5 * ((data.wall_stress - tau) / s) ** 2
                                          - np.log(s * np.sqrt(2 * np.pi)))
    return predictive, loglik


def fit(data, *, infer=("A",), known=None, priors=None, method="nuts", seed=0,
        num_warmup=500, num_samples=1000, num_chains=4, target_accept=0.8,
        check_identifiability=True, max_predictive=1000, progress=True) -> Fit:
    """Calibrate NGF material parameters to velocity data.

    Args:
        data: a `calib.Data`, or a list of them (several experiments, one material,
            calibrated jointly).
        infer: the parameters to infer, among "A", "mu_s", "b", "t0" (t0 from transient
            data only).
        known: values of the parameters not inferred (A, mu_s, b as needed; t0 defaults
            to 1e-3 s).
        priors: NumPyro distributions replacing the defaults of `calib._priors`.
        method: "nuts" (mode, then NUTS) or "map" (mode and Laplace approximation).
        seed: the random seed.
        num_warmup, num_samples, num_chains: NUTS budgets (num_samples * num_chains
            draws; "map" draws as many from its Gaussian).
        target_accept: NUTS target acceptance probability.
        check_identifiability: refuse (NotIdentifiableError), before sampling, parameter
            sets the data cannot separate.
        max_predictive: at most this many draws (evenly thinned) get a posterior-predictive
            solve and a pointwise log-likelihood.
        progress: print the stages and NUTS's progress bar.

    Returns:
        `calib.Fit` with `.posterior` (ArviZ DataTree), `.estimate`, `.summary()`,
        `.diagnostics`, `.plot()`, `.timings`.
    """
    require_float64("calib.fit")
    if method not in ("nuts", "map"):
        raise ValueError(f"calib.fit: `method` must be 'nuts' or 'map', got {method!r}")
    for name, value in (("num_warmup", num_warmup), ("num_samples", num_samples),
                        ("num_chains", num_chains)):
        if int(value) != value or value < (0 if name == "num_warmup" else 1):
            raise ValueError(f"calib.fit: `{name}` must be a positive integer, got {value}")
    datasets = _experiments_of(data)
    infer, known, priors = _check_request(infer, known, priors, datasets)
    timings = {}
    start = time.perf_counter()

    # Prior medians: the point the forward model is chosen at and identifiability checked.
    medians = {p: float(np.median(priors[p].sample(jax.random.PRNGKey(0), (2001,))))
               for p in infer}
    guess = _material(medians, infer, known)
    experiments = [Experiment.build(d, guess) for d in datasets]
    forward_mode = any(e.transient for e in experiments)
    model = make_model(experiments, infer, known, priors)
    if check_identifiability:
        _check_identifiability(experiments, infer, known, medians)
    timings["setup"] = time.perf_counter() - start

    rng = jax.random.PRNGKey(seed)
    k_map, k_sample = jax.random.split(rng)
    _progress(progress, f"point estimate (MAP) of {list(infer)} from {len(datasets)} "
                        f"experiment(s), {sum(len(d) for d in datasets)} points")
    t = time.perf_counter()
    x, hess, unravel, postprocess, mode, map_iters = _map(model, k_map, forward_mode,
                                                          hessian=method == "map")
    timings["point_estimate"] = time.perf_counter() - t
    mode = {p: float(mode[p]) for p in mode if not p.startswith(("status", "u_mean"))}
    _progress(progress, "mode " + ", ".join(f"{p} = {v:.6g}" for p, v in mode.items())
              + f" ({map_iters} L-BFGS steps, {timings['point_estimate']:.1f} s)")

    t = time.perf_counter()
    sample_stats = {}
    if method == "map":
        cov = np.linalg.inv(hess)
        cov = 0.5 * (cov + cov.T)
        draws = np.random.default_rng(seed).multivariate_normal(
            np.asarray(x), cov, size=(num_chains, num_samples))
        flat = jnp.asarray(draws.reshape(-1, x.size))
        samples = jax.vmap(lambda f: postprocess(unravel(f)))(flat)
        samples = {k: np.asarray(v).reshape(num_chains, num_samples, *np.shape(v)[1:])
                   for k, v in samples.items()}
    else:
        chain_method = "parallel" if jax.local_device_count() >= num_chains else "vectorized"
        _progress(progress, f"NUTS: {num_chains} chains ({chain_method}), {num_warmup} warm-up "
                            f"+ {num_samples} draws each")
        # Several parameters are correlated (the identifiability ridge, even when broken):
        # adapt a dense mass matrix for them.
        kernel = NUTS(model, init_strategy=init_to_value(values=mode),
                      target_accept_prob=target_accept, dense_mass=len(infer) > 1,
                      forward_mode_differentiation=forward_mode)
        mcmc = MCMC(kernel, num_warmup=num_warmup, num_samples=num_samples,
                    num_chains=num_chains, chain_method=chain_method,
                    progress_bar=progress and chain_method != "vectorized")
        mcmc.run(k_sample)
        samples = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items()}
        extra = mcmc.get_extra_fields(group_by_chain=True)
        sample_stats = {"diverging": np.asarray(extra["diverging"])}
    timings["sampling"] = time.perf_counter() - t

    t = time.perf_counter()
    # The predictive needs a solve per draw: thin the draws of each chain to at most
    # `max_predictive` in all (ArviZ keeps the groups' draw axes apart).
    thin = max(1, -(-num_chains * num_samples // max_predictive))
    ppc_samples = {k: v[:, ::thin] for k, v in samples.items()}
    ppc_draws = ppc_samples[infer[0]].shape[1]
    flat_samples = {k: v.reshape(-1, *v.shape[2:]) for k, v in ppc_samples.items()}
    _progress(progress, f"posterior predictive of {flat_samples[infer[0]].shape[0]} draws")
    predictions = _predictions(experiments, infer, known, flat_samples)
    predictive, loglik = _predictive_groups(experiments, flat_samples, predictions,
                                            np.random.default_rng(seed + 1))
    timings["posterior_predictive"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - start
    return Fit.build(
        samples=samples, sample_stats=sample_stats, predictive=predictive, loglik=loglik,
        experiments=experiments, infer=infer, known=known, method=method, mode=mode,
        timings=timings, num_chains=num_chains, num_samples=num_samples, ppc_draws=ppc_draws)
