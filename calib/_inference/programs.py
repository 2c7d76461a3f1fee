"""The compiled programs behind `calib.fit`, built once per *kind* of experiment.

Compilation, not sampling, is what a steady fit spends its time on, so `calib.fit`
compiles few programs and reuses them. Every value of the data is an *argument* of the
programs, never a constant baked into them: the readings, their sigmas, the wall stress,
the known parameter values, a given slip, and the experiment's design values (the
scene's H, Pw, U, G, phi, d, rho_s, radii or angle, the reading positions and times,
`Experiment.arrays`). The readings are padded to a few sizes (`calib._observations.padding`)
and a mask drops the padding from the likelihood. What a program bakes in is its
structure only (`design_key`): the scene's type and wall conditions, the model, what is
inferred and known, the noise model and kind of slip, the priors, the method's budgets
and the padded sizes. So a new data set of a kind already fitted — other positions,
another scene, a few readings more or fewer — runs the programs already compiled in this
process, and a fresh process finds them in JAX's persistent compilation cache and the
store of traced programs (`calib._forward.aot`). Simulation-based calibration,
`calib.fit_many` campaigns and `calib.design` depend on this.

The programs (each compiled ahead of time, so that compile time is measured apart from
run time):

* `map`: L-BFGS (optax) on NumPyro's potential in the unconstrained space (or, the
  log-Jacobian's weight an argument, on minus the log density in the natural parameters).
* `hessian`: the Hessian there, for the Laplace approximation: central differences of
  the `map` program's exact gradients (that program with 0 steps), no program of its own.
* `nuts_init` / `nuts_chunk`: NumPyro's functional NUTS (`numpyro.infer.hmc.hmc`),
  chains split over the devices when there are several, advanced a chunk of
  transitions per call so that long runs report progress. Warm-up and sampling are the
  same chunk program: the kernel adapts while its step counter is below `num_warmup`.
* `predict`: the forward model of every experiment for a batch of parameter draws.
* `fisher_jacobian`: the Jacobian of the whitened predictions in log-parameters, for
  the identifiability check.

Reference: M. D. Hoffman & A. Gelman, "The No-U-Turn Sampler", JMLR 15 (2014);
D. Phan, N. Pradhan & M. Jankowiak, "Composable effects for flexible and accelerated
probabilistic programming in NumPyro" (2019).
"""

from __future__ import annotations

import hashlib
import math
import time
import weakref

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import optax
from jax.sharding import NamedSharding, PartitionSpec
from numpyro.distributions.transforms import biject_to
from numpyro.infer.hmc import hmc
from numpyro.infer.util import log_density, potential_energy

from .._forward.aot import compile_program
from .._forward.caches import register_cache
from .._forward.params import material
from .._forward.slip import InferSlip, slip_observe, slip_prior, slip_start, slip_support
from .._observations.noise import KnownNoise, site_name
from .._observations.padding import pad
from .priors import noise_prior
from .structure import Structure

# The outputs of `Experiment.predict`, recorded in the model's trace per experiment.
_FORWARD_PARTS = ("u", "tau_top", "ok", "status")


def noise_site(k: int, n: int) -> str:
    """Name of experiment k's unknown noise level ("sigma" when there is one experiment)."""
    return "sigma" if n == 1 else f"sigma_{k}"


def slip_site(k: int, n: int) -> str:
    """Name of experiment k's inferred wall slip ("slip" when there is one experiment)."""
    return site_name("slip", k, n)


def infers_slip(exp) -> bool:
    return isinstance(exp.data.slip, InferSlip)


def observations(experiments, known: dict, structure: Structure | None = None) -> dict:
    """The traced part of a fit: the data of every experiment and the known parameter
    values (and a trend's condition ratios, `calib._inference.structure`), as a pytree
    whose structure depends on the design only."""
    obs = []
    ratios = (structure.ratios([e.data.scene for e in experiments])
              if structure is not None and structure.trend else None)
    for k, exp in enumerate(experiments):
        data = exp.data
        n, size = len(data), exp.sizes()[0]
        # The experiment's values (scene, positions, times) are arguments too, padded to
        # its bucket, with the mask that drops the padding from the likelihood. The
        # weight of this experiment's likelihood (1): the tension check sets the
        # others' to 0 to see what one experiment alone says, with these programs.
        entry = {"design": exp.arrays(), "mask": jnp.asarray(np.arange(size) < n),
                 "u": jnp.asarray(pad(np.asarray(data.u, dtype=float), size, 0.0)),
                 "weight": jnp.asarray(1.0)}
        if ratios is not None:
            entry["condition_ratio"] = {p: jnp.asarray(r) for p, r in ratios[k].items()}
        if structure is not None and structure.per_experiment:
            # The per-experiment sites' weight w (0: non-centred, where the mode is
            # searched; NUTS sets its own, `calib._inference.structure`).
            entry["pooling"] = {p: jnp.asarray(0.0) for p in structure.per_experiment}
        if data.sigma is None:
            # The unknown noise level's prior scale: the data's largest speed, but never
            # below the scene's speed scale (all-zero readings would make it vanish).
            entry["u_max"] = jnp.asarray(max(float(np.abs(data.u).max()),
                                             float(data.scene.speed_scale())))
        else:
            entry["sigma"] = jnp.asarray(pad(np.asarray(data.sigma, dtype=float), size, 1.0))
        if data.wall_stress is not None:
            entry["wall_stress"] = jnp.asarray(data.wall_stress, dtype=float)
            entry["wall_stress_sigma"] = jnp.asarray(data.wall_stress_sigma, dtype=float)
        # A noise model's and a slip's own data (none for the defaults); entries with one
        # value per reading are padded (by repeating the last: the mask drops them).
        extra = data.noise.observe(data, data.scene) | slip_observe(data)
        entry |= {name: jnp.asarray(pad(np.asarray(v), size))
                  if np.ndim(v) >= 1 and np.shape(v)[0] == n else v
                  for name, v in extra.items()}
        obs.append(entry)
    return {"data": obs, "known": {p: jnp.asarray(v, dtype=float) for p, v in known.items()}}


def _describe(obj, depth=0):
    """A process-independent description of a distribution (or transform, constraint):
    its type and every attribute by name, recursively (NumPyro's flattening order can
    vary between processes, and `arg_constraints` omits some parameters)."""
    if depth > 8:
        raise ValueError("calib.fit: a prior nests too deeply to key its compiled programs")
    if obj is None or isinstance(obj, (str, bool, int, float)):
        return repr(obj)
    if isinstance(obj, (np.ndarray, jax.Array, np.generic)):
        arr = np.asarray(obj)
        return (str(arr.dtype), arr.shape, arr.tobytes())
    if isinstance(obj, (list, tuple)):
        return tuple(_describe(v, depth + 1) for v in obj)
    if isinstance(obj, dict):
        return tuple((k, _describe(v, depth + 1)) for k, v in sorted(obj.items()))
    if hasattr(obj, "__dict__"):
        # Weak references are caches, not parameters: NumPyro's transforms keep their
        # inverse as `_inv` once it is used, and a prior whose transform has been inverted
        # (by the fit itself) must still key the same programs.
        fields = {k: v for k, v in vars(obj).items() if not isinstance(v, weakref.ref)}
        return (type(obj).__module__, type(obj).__qualname__, _describe(fields, depth + 1))
    return (type(obj).__module__, type(obj).__qualname__)


def _prior_key(prior):
    return _describe(prior)


def design_key(experiments, infer, known, priors, settings, structure=None) -> tuple:
    """Everything a compiled program bakes in: equal keys share programs.

    Only structure: per experiment its `Experiment.key` (scene type, wall conditions,
    model, padded sizes), whether the noise level and a wall stress are given, the noise
    model and the kind of slip; the names inferred and known, the priors, the method's
    budgets. The values of the data (scene, positions, times, readings, sigmas, wall
    stress, known values, a given slip) are arguments (`observations`), so a new data
    set of the same structure compiles nothing.
    """
    parts = []
    for exp in experiments:
        parts.append(exp.key() + (exp.data.sigma is None, exp.data.wall_stress is None)
                     + _options_key(exp.data))
    # Known values are arguments of the programs: only their names belong to the design.
    key = (tuple(parts), tuple(infer), tuple(sorted(known)),
           tuple((p, _prior_key(priors[p])) for p in infer), tuple(sorted(settings.items())))
    # One material (the empty structure) keys as before, so its stored programs stay valid.
    return key + (("structure", structure.key()),) if structure else key


def _options_key(data) -> tuple:
    """The noise model and the kind of slip (none, given, inferred) of an experiment; empty
    for the defaults, so that their designs (and stored programs) are those of before."""
    key = ()
    if not isinstance(data.noise, KnownNoise):
        key += (repr(data.noise),)
    if data.slip is not None:
        key += ("slip", "infer" if isinstance(data.slip, InferSlip) else "given")
    return key


def _chunk_length(num_warmup: int, num_samples: int) -> int:
    """The transitions per NUTS call: about a tenth of the run (the last call may run
    past the end; those transitions are dropped)."""
    return max(1, -(-(num_warmup + num_samples) // 10))


# The MAP search stops once a step lowers the potential (minus the log posterior) by less
# than this many nats (`Programs._map`). Above the potential's own noise: a steady solve
# converged to 1e-13 moves a 30-reading potential by ~3e-10 nats, and with 1e-10 the
# search ran on through noise. Measured (1 % noise, 30 readings): potential evaluations
# 214 -> 112 (shear, A only) and 214 -> 171 (shear + channel, A, mu_s, b), the mode moved
# by 1e-6 in A.
_STALL_NATS = 1e-8


class Programs:
    """The compiled programs of one design (see the module docstring)."""

    def __init__(self, experiments, infer, priors, *, num_warmup, num_samples,
                 num_chains, target_accept, max_iter=1000, key=(), structure=None):
        self.experiments = list(experiments)
        # Known values are arguments of every program (`observations`), not state.
        self.infer, self.priors = tuple(infer), dict(priors)
        # Per-experiment and trend parameters (`calib._inference.structure`): their sites'
        # supports, after the inferred parameters'.
        self.structure = structure or Structure()
        self.structure_sites = self.structure.supports(len(experiments))
        self.forward_mode = any(e.transient for e in experiments)
        self.num_warmup, self.num_samples = num_warmup, num_samples
        self.num_chains, self.target_accept, self.max_iter = num_chains, target_accept, max_iter
        self.chunk = _chunk_length(num_warmup, num_samples)
        n = len(experiments)
        # The latent sites, in order, with the support of each prior.
        self.supports = {p: priors[p].support for p in infer}
        self.supports |= self.structure_sites
        for k, exp in enumerate(experiments):
            if exp.data.sigma is None:
                self.supports[noise_site(k, n)] = dist.constraints.positive
            for base, support in exp.data.noise.latent(exp.data).items():
                self.supports[site_name(base, k, n)] = support
            if infers_slip(exp):
                self.supports[slip_site(k, n)] = slip_support(exp.data.scene)
        zeros = {name: jnp.zeros(()) for name in self.supports}
        _, self._unravel = jax.flatten_util.ravel_pytree(zeros)
        self._init_kernel, self._sample_kernel = hmc(potential_fn_gen=self._potential_fn,
                                                     algo="NUTS")
        self._compiled = {}
        self.compile_seconds = 0.0
        self.compile_log: dict[str, float] = {}  # seconds per program
        self.origins: dict[str, str] = {}  # per program: loaded, traced (and stored)
        self._prepare_chunk = self._prepare_chunk_batch = None
        self.devices = self._chain_devices()
        self._mesh = None if self.devices == 1 else jax.make_mesh(
            (self.devices,), ("chain",), axis_types=(jax.sharding.AxisType.Auto,),
            devices=jax.local_devices()[:self.devices])
        self.digest = hashlib.sha256(repr(key).encode()).hexdigest()
        # Chains on one device run batched (vmap) only for steady solves of scenes that allow it
        # (`scene.batches_chains`: shear). Batching turns the
        # channel's `lax.cond`-guarded eigenvalue callback into one run at every step, and
        # diffrax's implicit steps (lineax LU under a batched JVP) fail to trace batched:
        # those run their chains one after another (lax.map).
        self.batch_chains = all(e.data.scene.batches_chains and not e.transient
                                for e in experiments)

    # -- the probabilistic model -------------------------------------------------------

    def model(self, obs):
        """Priors, forward solves, the likelihoods of each experiment's noise model
        (`calib._observations.noise`; Gaussian by default) and of its wall stress (NumPyro)."""
        values = {p: numpyro.sample(p, self.priors[p]) for p in self.infer}
        values |= self.structure.sample(values, obs["data"])
        mats = self._materials(values, obs["known"], obs["data"])
        n = len(self.experiments)
        latent = {slip_site(k, n): numpyro.sample(slip_site(k, n),
                                                  slip_prior(exp.data.scene, o))
                  for k, (exp, o) in enumerate(zip(self.experiments, obs["data"],
                                                   strict=True)) if infers_slip(exp)}
        slips = self._slips(obs, latent)
        for k, (exp, o) in enumerate(zip(self.experiments, obs["data"], strict=True)):
            u, tau_top, ok, status = exp.predict(mats[k], slips[k], o["design"])
            # Recorded for `potentials`, whose draws' predictive reuses these solves (unused
            # outputs of the other programs, which XLA drops).
            for part, value in zip(_FORWARD_PARTS, (u, tau_top, ok, status), strict=True):
                numpyro.deterministic(f"_forward_{part}_{k}", value)
            # A failed solve rejects the proposal instead of crashing or poisoning the chain.
            numpyro.factor(f"solver_ok_{k}", jnp.where(ok, 0.0, -jnp.inf))
            u = jnp.where(ok, u, 0.0)
            if "sigma" in o:
                sigma = o["sigma"]
            else:
                sigma = numpyro.sample(noise_site(k, n), noise_prior(o["u_max"]))
            noise = exp.data.noise
            own = {base: numpyro.sample(site_name(base, k, n), noise.prior(base, o))
                   for base in noise.latent(exp.data)}
            # Scaled by the experiment's weight (a traced observation, so weighing one
            # experiment alone reuses the joint programs; `calib._inference.checks.tension`).
            likelihood = noise.likelihood(u, sigma, own, o)
            with numpyro.handlers.scale(scale=o["weight"]):
                if likelihood.event_shape:
                    # Correlated readings (GPDiscrepancy): the noise model decouples the
                    # padding into standard normals at 0; their constant is taken back.
                    numpyro.sample(f"u_{k}", likelihood, obs=o["u"])
                    numpyro.factor(f"u_padding_{k}",
                                   0.5 * math.log(2 * math.pi) * jnp.sum(~o["mask"]))
                else:
                    with numpyro.handlers.mask(mask=o["mask"]):
                        numpyro.sample(f"u_{k}", likelihood, obs=o["u"])
                if "wall_stress" in o:
                    numpyro.sample(f"wall_stress_{k}",
                                   dist.Normal(jnp.where(ok, tau_top, 0.0),
                                               o["wall_stress_sigma"]),
                                   obs=o["wall_stress"])

    def _materials(self, values, known, data) -> list:
        """Per experiment, its `Material`: the shared values, or its own where the
        structure gives a parameter one value per experiment."""
        if not self.structure:
            return [material(values, known)] * len(data)
        return [material({p: v for p, v in self.structure.values_for(values, o, k).items()
                          if p in self.infer}, known)
                for k, o in enumerate(data)]

    def _slips(self, obs, latent):
        """Per experiment: its given slip (an observation), its inferred one (from
        `latent`, by site name), or None (no slip)."""
        n = len(self.experiments)
        return [o["slip"] if "slip" in o else latent[slip_site(k, n)] if infers_slip(exp)
                else None
                for k, (exp, o) in enumerate(zip(self.experiments, obs["data"], strict=True))]

    def _slip_draws(self, draws: dict) -> dict:
        n = len(self.experiments)
        return {slip_site(k, n): jnp.asarray(draws[slip_site(k, n)])
                for k, exp in enumerate(self.experiments) if infers_slip(exp)}

    def start_values(self, obs) -> dict:
        """Starting values of the latent sites other than the material parameters: an
        unknown noise level at its prior's median, a noise model's and a slip's own."""
        n = len(self.experiments)
        start = {}
        for k, (exp, o) in enumerate(zip(self.experiments, obs["data"], strict=True)):
            if "u_max" in o:  # the median of its prior
                start[noise_site(k, n)] = float(noise_prior(o["u_max"]).icdf(0.5))
            for base in exp.data.noise.latent(exp.data):
                start[site_name(base, k, n)] = exp.data.noise.start(base, o)
            if infers_slip(exp):
                start[slip_site(k, n)] = slip_start(exp.data.scene, o)
        return start

    def _potential_fn(self, obs):
        return lambda z: potential_energy(self.model, (obs,), {}, z)

    def constrain(self, z: dict) -> dict:
        """Unconstrained positions -> parameter values (any batch shape)."""
        return {name: biject_to(self.supports[name])(z[name]) for name in self.supports}

    def unconstrain(self, values: dict) -> dict:
        return {name: biject_to(self.supports[name]).inv(jnp.asarray(values[name], float))
                for name in self.supports}

    # -- ahead-of-time compilation, timed ----------------------------------------------

    def _run(self, name, fn, *args, split=False):
        """Run program `name`, compiling it on first use (timed). `split`: its arguments
        after the first carry a leading chain axis, divided over the devices."""
        shapes = tuple((np.shape(a), str(getattr(a, "dtype", type(a).__name__)))
                       for a in jax.tree.leaves(args))
        key = (name, shapes)
        if key not in self._compiled:
            start = time.perf_counter()
            kw = {}
            if split and self.devices > 1:
                fn = self._split(fn)
                chains = NamedSharding(self._mesh, PartitionSpec("chain"))
                kw = dict(mesh=self._mesh, out_shardings=chains,
                          in_shardings=(NamedSharding(self._mesh, PartitionSpec()),)
                          + (chains,) * (len(args) - 1))
            prepare = {"nuts_chunk": self._prepare_chunk,
                       "nuts_chunk_batch": self._prepare_chunk_batch}.get(name)
            self._compiled[key], self.origins[name] = compile_program(
                fn, args, tag=f"{self.digest}/{name}/{shapes}/{self.devices}",
                before_tracing=prepare, **kw)
            seconds = time.perf_counter() - start
            self.compile_seconds += seconds
            self.compile_log[name] = self.compile_log.get(name, 0.0) + seconds
        return self._compiled[key](*args)

    # -- point estimate ----------------------------------------------------------------

    def _map(self, obs, x0, max_iter, natural):
        """L-BFGS from x0 for at most `max_iter` steps: (x, steps, potential, gradient,
        potential evaluations). `max_iter` is an argument, so that 0 makes the same
        compiled program a value-and-gradient evaluation (`hessian`).
        `natural` (an argument too, so the same program serves both): the weight of the
        log-Jacobian taken back out of the potential (`_flat_potential`), 0 for NumPyro's
        potential, 1 for minus the log density in the natural parameters."""
        raw = self._flat_potential(obs, natural)
        if self.forward_mode:
            def raw_value_and_grad(x):
                # One forward-mode pass gives both: the value is the pass's primal (as
                # `raw(x), jacfwd(raw)(x)`, the solve was traced, compiled and run twice).
                g, value = jax.jacfwd(lambda x: (raw(x),) * 2, has_aux=True)(x)
                return value, g
        else:
            raw_value_and_grad = jax.value_and_grad(raw)

        if self.forward_mode:
            # The zoom line search differentiates in reverse mode, which forward-mode
            # (transient) models cannot; backtracking needs values only.
            linesearch = optax.scale_by_backtracking_linesearch(max_backtracking_steps=60)
        else:
            # Strong Wolfe conditions keep L-BFGS's curvature pairs positive: with
            # backtracking alone, a bad pair on a sharp posterior sent steps so far that
            # every trial solve failed and the search stalled.
            linesearch = optax.scale_by_zoom_linesearch(max_linesearch_steps=30)
        solver = optax.lbfgs(linesearch=linesearch)

        # Each inlined solve costs compile time (a cold transient fit spent a third of its
        # time compiling this program), so the loop holds two: the value and gradient at
        # the current point, and the line search's values. Each pass evaluates the point
        # it was handed, tests for convergence there, and if not converged takes the step
        # (so the start is evaluated by the loop, not by a third copy before it).
        def body(carry_done):
            x, state, it, _, _, evaluations, previous, scale = carry_done[0]
            value, g = raw_value_and_grad(x)
            # L-BFGS's first step is the bare gradient: with precise data (potential ~ N /
            # sigma^2, gradients ~1e10) it would leap far past any line search's reach.
            # Scaled, the first step is at most one unit of the log-parameters; the
            # curvature pairs then carry the true scale.
            scale = jnp.where(it == 0, 1.0 / jnp.maximum(1.0, jnp.max(jnp.abs(g))), scale)
            value, g = scale * value, scale * g
            # Stop where the last step lowered the potential by less than _STALL_NATS and
            # the gradient is immaterial (<= 1e-2 per log-unit, the threshold of the
            # convergence note in `calib._inference.fit`): the gradient test alone sits at
            # round-off, and every fit ran the full max_iter. Near the mode L-BFGS
            # converges superlinearly, so the mode is then within about
            # sqrt(2 _STALL_NATS) = 1.4e-4 posterior sd. Without the gradient condition
            # the search stopped on a kink (the no-flow channel's edge, gradient 0.14,
            # 0.07 sd short of the mode) where the line search gains little per step.
            g_max = jnp.max(jnp.abs(g))
            stalled = ((previous - value) <= _STALL_NATS * scale) & (g_max <= 1e-2 * scale)
            steep = g_max > 1e-8 * (scale + jnp.abs(value))
            done = (it >= max_iter) | stalled | ~steep

            def step(state):
                # Under vmap (`find_modes`, a batch's `hessians`) the cond below is a select
                # that runs this branch for finished members too: a zero gradient makes
                # their step zero, which the line search accepts at its first trial (with
                # the gradient, a finished member's search could run to its trial limit;
                # the trials wasted either way are not measured).
                g_step = jnp.where(done, 0.0, g)
                updates, state = solver.update(g_step, state, x, value=value, grad=g_step,
                                               value_fn=lambda x: scale * raw(x))
                # The line search's trial points (each a value, or a value and gradient).
                trials = optax.tree_utils.tree_get(state, "num_linesearch_steps")
                return optax.apply_updates(x, updates), state, jnp.asarray(trials, int)

            x_next, state, trials = jax.lax.cond(
                done, lambda state: (x, state, jnp.asarray(0, int)), step, state)
            return (x_next, state, it + 1, value / scale, g / scale,
                    evaluations + 1 + trials, value, scale), done

        # `it` counts evaluations; the steps taken are one fewer.
        init = (x0, solver.init(x0), jnp.asarray(0, int), jnp.asarray(jnp.inf),
                jnp.zeros_like(x0), jnp.asarray(0, int), jnp.asarray(jnp.inf),
                jnp.asarray(1.0))
        carry, _ = jax.lax.while_loop(lambda c: ~c[1], body, (init, jnp.asarray(False)))
        x, _, it, value, g, evaluations, _, _ = carry
        return x, it - 1, value, g, evaluations

    def _flat_potential(self, obs, natural=0.0):
        """Flat unconstrained point -> NumPyro's potential U (minus the log posterior
        density in the unconstrained coordinates, the log-Jacobian of the map to the
        parameters included), plus `natural` times that log-Jacobian: at 1, minus the log
        density in the natural parameters (log prior + log likelihood), whose maxima
        need not be U's (a log-normal prior's density in b peaks at exp(mu - s^2), its
        density in log b at exp(mu); `calib._inference.modes`)."""
        energy = self._potential_fn(obs)

        def potential(x):
            # Selected, not multiplied: 0 times an infinite log-Jacobian (a point where the
            # map to a bounded support saturates) would turn U's inf into NaN.
            return energy(self._unravel(x)) + jnp.where(
                natural != 0, natural * self.log_jacobian(x), 0.0)

        return potential

    def log_jacobian(self, x):
        """sum log|d theta / d z| of the maps from the unconstrained coordinates z (flat x)
        to the parameters theta (traceable)."""
        z = self._unravel(x)
        total = jnp.zeros(())
        for name, support in self.supports.items():
            transform = biject_to(support)
            total = total + jnp.sum(transform.log_abs_det_jacobian(z[name],
                                                                   transform(z[name])))
        return total

    def find_mode(self, obs, start: dict, max_iter: int | None = None, natural=False):
        """(flat unconstrained mode, L-BFGS steps, potential there, largest gradient,
        potential evaluations: the start's, the line searches' trial points and each
        step's; with or without a gradient, each is one solve of every experiment).
        `max_iter` (default: the budget's) is an argument of the compiled program, and so
        is `natural`: True searches the density in the natural parameters instead (a
        maximum of it, `_flat_potential`; the potential returned is then minus that
        log density)."""
        x0, _ = jax.flatten_util.ravel_pytree(self.unconstrain(start))
        steps = self.max_iter if max_iter is None else max_iter
        x, it, value, g, evaluations = self._run("map", self._map, obs, x0,
                                                 jnp.asarray(steps),
                                                 jnp.asarray(float(natural)))
        return x, int(it), float(value), float(jnp.max(jnp.abs(g))), int(evaluations)

    def hessian(self, obs, x, natural=False):
        """The potential's Hessian at x, and the solves it took (4 dim): by central
        differences of the mode search's exact gradients (`_hessian_by_differences`),
        steady and transient designs alike. The mode search's program is compiled
        already (with 0 steps it is a value-and-gradient evaluation), where a
        forward-over-forward program through the solver is one more compilation per
        kind of experiment: 1.7 of a cold steady MAP fit's 4.6 s of compilation, 5.4 of a
        joint (A, mu_s, b) one's 17.4 s (benchmarks/cold_fit.py; docs/benchmarks.md, "A
        first fit, cold"), and a large share of a transient one's. The
        differences are within 1e-3 of forward over forward mode (tests/test_fit.py).
        `natural`: the Hessian of minus the log density in the natural parameters (as a
        function of x; an argument of the same program)."""
        weight = jnp.asarray(float(natural))

        def gradients(points):
            return np.stack([np.asarray(self._run(
                "map", self._map, obs, jnp.asarray(p), jnp.asarray(0), weight)[3])
                for p in points])

        return _hessian_by_differences(gradients, np.asarray(x))

    def _potential_and_forward(self, obs):
        """Flat unconstrained point -> (potential, the forward solves behind it: per
        experiment the (u, tau_top, ok, status) of `predict`). The potential is NumPyro's
        (`potential_energy`: minus the log joint density of the constrained values, minus
        the log-Jacobian of the map to them), computed from the model's trace so that the
        solves it made come out with it."""
        def fn(x):
            z = self._unravel(x)
            values, log_jacobian = {}, jnp.zeros(())
            for name, support in self.supports.items():
                transform = biject_to(support)
                values[name] = transform(z[name])
                log_jacobian = log_jacobian + jnp.sum(
                    transform.log_abs_det_jacobian(z[name], values[name]))
            log_joint, trace = log_density(self.model, (obs,), {}, values)
            forward = [tuple(trace[f"_forward_{part}_{k}"]["value"] for part in _FORWARD_PARTS)
                       for k in range(len(self.experiments))]
            return -(log_joint + log_jacobian), forward

        return fn

    def potentials(self, obs, xs):
        """The potential (minus the log posterior density in the unconstrained space) at
        each of a batch of flat unconstrained points `xs`, shape (draws, dim), and the
        forward solves behind them (per experiment, `predict`'s outputs for these draws):
        a predictive at these points needs no solve of its own."""
        def many(obs, xs):
            return jax.vmap(self._potential_and_forward(obs))(xs)

        return _in_chunks(lambda chunk: self._run("potentials", many, obs, chunk), xs, 0)

    def values(self, x) -> dict:
        """A flat unconstrained point (or a batch of them) -> parameter values."""
        def one(x):
            return self.constrain(self._unravel(x))

        batched = jnp.ndim(x) == 2
        out = self._run("values", jax.vmap(one) if batched else one, jnp.asarray(x))
        return {k: np.asarray(v) for k, v in out.items()}

    # -- many data sets of this design at once (`calib.fit_many`) ---------------------
    #
    # The same programs with a leading data-set axis on the observations and on every
    # per-fit argument (`jax.vmap`): a batch of B fits is one call of each program,
    # compiled once per batch size. Under vmap a while loop (L-BFGS) runs until its last
    # member stops; the others' states are frozen by the loop's predicate, so each fit's
    # result equals its own run's.

    def find_modes(self, obs_batch, starts: list[dict], max_iter: int | None = None,
                   natural=False):
        """`find_mode` of a batch: (modes (B, dim), steps, potentials, largest gradients,
        potential evaluations), each an array over the batch. `natural`: one flag for
        the batch, or one per member (`find_mode`)."""
        x0 = jnp.stack([jax.flatten_util.ravel_pytree(self.unconstrain(s))[0]
                        for s in starts])
        iters = jnp.full(len(starts), self.max_iter if max_iter is None else max_iter)
        weights = jnp.broadcast_to(jnp.asarray(natural, dtype=float), (len(starts),))
        x, it, value, g, evaluations = self._run("map_batch", jax.vmap(self._map), obs_batch,
                                                 x0, iters, weights)
        return (np.asarray(x), np.asarray(it), np.asarray(value),
                np.max(np.abs(np.asarray(g)), axis=-1), np.asarray(evaluations))

    def hessians(self, obs_batch, x):
        """`hessian` at each of a batch of modes x (B, dim): (B, dim, dim), and the
        solves each took."""
        x = np.asarray(x)
        batch = x.shape[0]

        def gradients(points):  # (m, B, dim) -> (m, B, dim): one batched call each
            return np.stack([np.asarray(self._run(
                "map_batch", jax.vmap(self._map), obs_batch, jnp.asarray(p),
                jnp.zeros(batch, int), jnp.zeros(batch))[3]) for p in points])

        hessian, solves = _hessian_by_differences(gradients, x)
        # Batched, each gradient also runs the step's line search, zero-length: one
        # trial value (see `_map`'s step; counted, not measured).
        return hessian, 2 * solves

    def potentials_batch(self, obs_batch, xs):
        """`potentials` of a batch: xs (B, draws, dim) -> (B, draws), and the forward
        solves with a leading batch axis."""
        def many(obs, xs):
            return jax.vmap(self._potential_and_forward(obs))(xs)

        return _in_chunks(lambda chunk: self._run("potentials_batch", jax.vmap(many),
                                                  obs_batch, chunk), xs, 1)

    def predict_batch(self, obs_batch, draws: dict):
        """`predict` of a batch: `draws` by site, each (B, draws); every output gains the
        leading batch axis."""
        values = {p: jnp.asarray(draws[p]) for p in (*self.infer, *self.structure_sites)}
        per_fit = jax.vmap(self._predict, in_axes=(None, None, 0, 0))
        return self._run("predict_batch", jax.vmap(per_fit), obs_batch["known"],
                         _solve_inputs(obs_batch["data"]), values, self._slip_draws(draws))

    def nuts_batch(self, obs_batch, starts: list[dict], rng_keys, report=None):
        """`nuts` of a batch: B fits' chains advanced together, one call per chunk; the
        draws and stats gain a leading batch axis, the leapfrog steps are (B, 2) (warm-up,
        sampling). Only for designs whose chains run
        batched on one device (`batch_chains`, one device)."""
        if not self.batch_chains or self.devices != 1:
            raise ValueError("nuts_batch: this design runs its chains in turn or over "
                             "several devices; fit its data sets one after another")
        z0s, keys = [], []
        for start, key in zip(starts, rng_keys, strict=True):
            k_start, k_chains = jax.random.split(key)
            keys.append(jax.random.split(k_chains, self.num_chains))
            z0s.append({name: v + 0.05 * jax.random.normal(jax.random.fold_in(k_start, i),
                                                           (self.num_chains,))
                        for i, (name, v) in enumerate(self.unconstrain(start).items())})
        z0, keys = jax.tree.map(lambda *xs: jnp.stack(xs), *z0s), jnp.stack(keys)
        state = self._run("nuts_init_batch", jax.vmap(self._nuts_init), obs_batch, z0, keys)
        one = jax.tree.map(lambda a: a[0], (obs_batch, z0, keys))
        self._prepare_chunk_batch = lambda: jax.eval_shape(self._nuts_init, *one)
        total = self.num_warmup + self.num_samples
        kept, done, start_time = [], 0, time.perf_counter()
        while done < total:
            state, out = self._run("nuts_chunk_batch", jax.vmap(self._nuts_chunk),
                                   obs_batch, state)
            jax.block_until_ready(state)
            kept.append(jax.tree.map(np.asarray, out))
            done += self.chunk
            if report is not None:
                report(min(done, total), total, time.perf_counter() - start_time)
        out = jax.tree.map(lambda *parts: np.concatenate(parts, axis=2)[:, :, :total], *kept)
        n_steps = np.asarray(out["n_steps"], dtype=np.int64)
        steps = np.stack([n_steps[:, :, :self.num_warmup].sum(axis=(1, 2)),
                          n_steps[:, :, self.num_warmup:].sum(axis=(1, 2))], axis=1)
        out = jax.tree.map(lambda v: v[:, :, self.num_warmup:], out)
        draws = {k: np.asarray(v) for k, v in self.constrain(out.pop("z")).items()}
        return draws, out, steps

    # -- NUTS --------------------------------------------------------------------------

    def _chain_devices(self) -> int:
        """Devices the chains are split over: all local ones that divide the chains.

        Transients stay on one device: diffrax's implicit steps (lineax's LU) fail to
        trace under `pmap` with forward-mode gradients ("pytree does not match
        out_structure", jax 0.12 / diffrax 0.7 / lineax).
        """
        if self.forward_mode:
            return 1
        count = jax.local_device_count()
        while count > 1 and self.num_chains % count:
            count -= 1
        return count

    def _split(self, fn):
        """`fn` over all chains -> the same with the chains divided over the devices, each
        device running its own share with no communication (shard_map)."""
        spec = PartitionSpec("chain")

        def split(obs, *trees):
            return jax.shard_map(fn, mesh=self._mesh,
                                 in_specs=(PartitionSpec(),) + (spec,) * len(trees),
                                 out_specs=spec, check_vma=False)(obs, *trees)

        return split

    def _nuts_init(self, obs, z0, keys):
        def one(args):
            z, key = args
            return self._init_kernel(
                z, self.num_warmup, dense_mass=len(z0) > 1,
                target_accept_prob=self.target_accept,
                forward_mode_differentiation=self.forward_mode, model_args=(obs,),
                rng_key=key)

        return self._over_chains(one, (z0, keys))

    def _over_chains(self, fn, tree):
        return jax.vmap(fn)(tree) if self.batch_chains else jax.lax.map(fn, tree)

    def _nuts_chunk(self, obs, state):
        def step(s, _):
            s = self._sample_kernel(s, model_args=(obs,))
            return s, {"z": s.z, "diverging": s.diverging, "acceptance_rate": s.accept_prob,
                       "n_steps": s.num_steps, "energy": s.energy,
                       "step_size": s.adapt_state.step_size}

        return self._over_chains(lambda s: jax.lax.scan(step, s, None, length=self.chunk),
                                 state)

    def nuts(self, obs, start: dict | list, rng_key, report=None):
        """Run the chains from `start` (a point, or a list of points the chains take in
        turn: the posterior's modes); return (draws by site, sample stats, each shaped
        (chains, draws); leapfrog steps of all chains, warm-up included: (warm-up,
        sampling)). `report(done, total, seconds)` is called after every chunk."""
        k_start, k_chains = jax.random.split(rng_key)
        keys = jax.random.split(k_chains, self.num_chains)
        # The starts are arguments (not constants), so the program serves every fit. Each
        # chain starts a little apart (5 % in the unconstrained coordinates) so that R-hat
        # can tell chains that never met.
        points = [self.unconstrain(s) for s in (start if isinstance(start, list) else [start])]
        z0 = {name: jnp.stack([jnp.asarray(points[c % len(points)][name])
                               for c in range(self.num_chains)])
              + 0.05 * jax.random.normal(jax.random.fold_in(k_start, i), (self.num_chains,))
              for i, name in enumerate(points[0])}
        state = self._run("nuts_init", self._nuts_init, obs, z0, keys, split=True)
        # NumPyro's sample kernel reads settings that only tracing its init kernel sets: a
        # chunk program that must be traced needs that trace even when init was loaded.
        self._prepare_chunk = lambda: jax.eval_shape(self._nuts_init, obs, z0, keys)
        total = self.num_warmup + self.num_samples
        kept, done, start_time = [], 0, time.perf_counter()
        while done < total:
            state, out = self._run("nuts_chunk", self._nuts_chunk, obs, state, split=True)
            jax.block_until_ready(state)  # dispatch is asynchronous: report real progress
            kept.append(jax.tree.map(np.asarray, out))
            done += self.chunk
            if report is not None:
                report(min(done, total), total, time.perf_counter() - start_time)
        out = jax.tree.map(lambda *parts: np.concatenate(parts, axis=1)[:, :total], *kept)
        # Each leapfrog step is one value and gradient of the potential; the warm-up's,
        # dropped from the draws, count too.
        n_steps = np.asarray(out["n_steps"], dtype=np.int64)
        steps = (int(n_steps[:, :self.num_warmup].sum()),
                 int(n_steps[:, self.num_warmup:].sum()))
        out = jax.tree.map(lambda v: v[:, self.num_warmup:], out)
        draws = {k: np.asarray(v) for k, v in self.constrain(out.pop("z")).items()}
        return draws, out, steps

    # -- predictions -------------------------------------------------------------------

    def _predict(self, known, data, values, latent):
        mats = self._materials(values, known, data)
        slips = self._slips({"data": data}, latent)
        return [exp.predict(mat, slip, o["design"])
                for exp, mat, slip, o in zip(self.experiments, mats, slips, data, strict=True)]

    def predict(self, obs, draws: dict):
        """Velocities, top-wall stresses, ok flags and status codes of every experiment,
        per draw (`draws` holds the inferred slips and the structure's sites too, where
        there are)."""
        values = {p: jnp.asarray(draws[p]) for p in (*self.infer, *self.structure_sites)}
        return self._run("predict", jax.vmap(self._predict, in_axes=(None, None, 0, 0)),
                         obs["known"], _solve_inputs(obs["data"]), values,
                         self._slip_draws(draws))

    def predict_draws(self, obs, draws: dict):
        """`predict` of a sampler's draws, which hold every latent site: by the
        `potentials` program (the forward solves its trace carries), so that a design
        whose mode hunt compiled that program compiles no `predict` of its own (2.6 s of
        a cold joint NUTS fit's compilation, benchmarks/cold_fit.py). Draws of a design
        with a structure's sites (their draws are reweighted apart from the model's) go
        through `predict`."""
        if self.structure_sites or any(name not in draws for name in self.supports):
            return self.predict(obs, draws)
        z = self.unconstrain({name: draws[name] for name in self.supports})
        xs = jax.vmap(lambda z: jax.flatten_util.ravel_pytree(z)[0])(z)
        return self.potentials(obs, np.asarray(xs))[1]

    def fisher_jacobian(self, obs, scales, log_values, at):
        """d(whitened predictions)/d(log parameters): velocities over their noise, wall
        stresses over their sd, stacked over experiments; inferred slips held at their
        values in `at` (the point estimate)."""
        given = _solve_inputs(obs["data"], mask=True)
        n = len(self.experiments)
        latent = {slip_site(k, n): jnp.asarray(float(at[slip_site(k, n)]))
                  for k, exp in enumerate(self.experiments) if infers_slip(exp)}
        # The structure's sites held at `at` too (at w = 0 a per-experiment value moves
        # with the median: p_k = p exp(s z_k)).
        latent |= {name: jnp.asarray(float(at[name])) for name in self.structure_sites}

        def whitened(known, scales, logs, given, latent):
            values = dict(zip(self.infer, jnp.exp(logs), strict=True))
            values |= {name: v for name, v in latent.items() if name in self.structure_sites}
            mats = self._materials(values, known, given)
            rows = []
            slips = self._slips({"data": given}, latent)
            for exp, scale, mat, slip, o in zip(self.experiments, scales, mats, slips, given,
                                                strict=True):
                u, tau_top, _, _ = exp.predict(mat, slip, o["design"])
                # The padding's rows are zero: it adds no information.
                rows.append(jnp.where(o["mask"], u / scale["u"], 0.0))
                if "wall_stress" in scale:
                    rows.append(jnp.atleast_1d(tau_top / scale["wall_stress"]))
            return jnp.concatenate(rows)

        def jac(known, scales, logs, given, latent):
            return jax.jacfwd(whitened, argnums=2)(known, scales, logs, given, latent)

        return np.asarray(self._run("fisher", jac, obs["known"], scales, log_values, given,
                                    latent))


def _solve_inputs(data: list, mask=False) -> list:
    """What the forward solves of each experiment read of its observations: its design
    values, a given slip, a trend's condition ratios and a per-experiment parameter's
    weight (and, with `mask`, the padding's mask)."""
    names = ("design", "slip", "condition_ratio", "pooling") + (("mask",) if mask else ())
    return [{k: o[k] for k in names if k in o} for o in data]


_CACHE: dict = {}
register_cache(_CACHE.clear)
_CACHE_SIZE = 8  # each design holds ~6 executables; processes have a memory-map limit


# The potential is evaluated in batches of this many points: one compiled program for
# every batch (the mode hunt's screen, `calib._inference.modes.SCREEN` points, and the
# importance rounds' proposals), where each size of batch compiled one of its own (a cold
# joint MAP fit's `potentials` compiled in 5.3 s before, 2.7 s now: benchmarks/cold_fit.py).
POTENTIAL_CHUNK = 64


def _in_chunks(run, xs, axis):
    """`run` (a compiled program of a POTENTIAL_CHUNK-long batch of points along `axis`)
    over every point of `xs`: xs padded with copies of its last point (a point the
    other chunks' solves handle already) to a whole number of chunks; the outputs (a
    pytree of arrays with the points along `axis`) joined, the padding dropped."""
    xs = np.asarray(xs)
    n = xs.shape[axis]
    if n == 0:
        raise ValueError("potentials: no points to evaluate")
    padding = np.repeat(np.take(xs, [n - 1], axis=axis), -n % POTENTIAL_CHUNK, axis=axis)
    padded = np.concatenate([xs, padding], axis=axis)
    pieces = [run(jnp.asarray(chunk)) for chunk in
              np.split(padded, padded.shape[axis] // POTENTIAL_CHUNK, axis=axis)]
    return jax.tree.map(lambda *parts: np.take(
        np.concatenate([np.asarray(a) for a in parts], axis=axis), np.arange(n), axis=axis),
        *pieces)


def _hessian_by_differences(gradients, x):
    """The Hessian at x (dim,) or at each of a batch (B, dim), by central differences of
    exact gradients: `gradients(points)` maps m points shaped like x to their gradients
    (m, *x.shape). Returns (Hessian, solves per point: 4 dim).

    Two passes of 2 dim gradients: a first with steps of 1e-3 (in the unconstrained
    log-parameters) estimates each diagonal curvature c_i, a second steps by
    `_DIFFERENCE_SD` / sqrt(c_i): a quarter of the posterior's width along each axis, so
    that the difference neither drowns in the solver's tolerance-sized noise (a step
    too small against a wide posterior) nor averages the curvature over a region where
    the potential is no longer quadratic (a step too large against a sharp one). For a
    quadratic potential the differences are exact; the error is the fourth derivative
    times h^2 / 6, below 1 % of the curvature for a potential that is quadratic to 20 %
    across one sd.
    """
    dim = x.shape[-1]
    eye = np.eye(dim)

    def columns(steps):  # steps: shaped like x
        points = [x + sign * steps[..., i, None] * eye[i] for i in range(dim)
                  for sign in (1.0, -1.0)]
        g = gradients(points).reshape((dim, 2) + x.shape)
        # Column i: (g(x + h_i e_i) - g(x - h_i e_i)) / (2 h_i).
        return np.stack([(g[i, 0] - g[i, 1]) / (2.0 * steps[..., i, None])
                         for i in range(dim)], axis=-1)

    first = columns(np.full(x.shape, 1e-3))
    curvature = np.diagonal(first, axis1=-2, axis2=-1)
    steps = np.where(curvature > 0, _DIFFERENCE_SD / np.sqrt(np.abs(curvature)), 1e-3)
    return columns(np.clip(steps, 1e-7, 0.2)), 4 * dim


# Finite-difference steps of the Hessian, in posterior sd (see above).
_DIFFERENCE_SD = 0.25


def programs_for(experiments, infer, known, priors, structure=None, **settings) -> Programs:
    """The programs of this design, from this process's cache when it has them."""
    key = design_key(experiments, infer, known, priors, settings, structure)
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = Programs(experiments, infer, priors, key=key, structure=structure,
                               **settings)
    # Same design, new data: the programs read the experiments only through their design.
    return _CACHE[key]
