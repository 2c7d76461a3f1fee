"""`calib.fit`: the posterior of the NGF material parameters from velocity data.

The probabilistic model: priors on the inferred parameters (`_priors`), the forward
solver of each experiment (`_experiments`), and a Gaussian likelihood of the observed
velocities (and of a measured wall stress, where given). Inference:

* "map": the posterior mode by L-BFGS (optax) in NumPyro's unconstrained space, and a
  Laplace approximation there (the inverse Hessian of the potential), corrected to the
  exact posterior by Pareto-smoothed importance sampling (`calib._inference.importance`;
  NUTS where the correction cannot be trusted), mapped back to the constrained space.
* "nuts": the mode first, then NUTS (NumPyro) from it; chains run in parallel on the
  available devices (see the README for turning the CPU's cores into devices), and on
  each device batched (steady shear) or one after another (see `calib._inference.programs`).

Before sampling, the Fisher information of the data at the starting point is checked:
a direction of parameter space that the data do not see (docs/model.md, "Four
things", identifiability: steady shear velocity is invariant under (A, mu_s, b) ->
(lam A, lam^2 mu_s, lam^2 b)) raises `NotIdentifiableError` naming it and what would identify it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from .._forward.params import DEFAULT_T0, PARAMETERS
from .._forward.params import material as _material
from .._forward.status import Status
from .._observations.data import Data
from .._observations.experiments import Experiment
from .._observations.hstop import HStopData
from .._observations.noise import predictive_noise
from .._pinn.ngf import PinnCollapseError, pinn_estimate
from .._solve import require_float64
from .bounds import collapsed, hyperparameter_notes, noise_model_priors
from .bounds import note as _note
from .checks import one_sided, tension
from .importance import corrected, weigh
from .methods import MAP, PINN, as_method
from .modes import SECOND_MODE_MASS, search_all, weigh_modes
from .priors import default_priors
from .programs import Programs, noise_site, observations, programs_for
from .results import Fit
from .structure import Structure, as_structure


class NotIdentifiableError(ValueError):
    """The data cannot separate the parameters asked for."""


def _is_data(d) -> bool:
    return isinstance(d, Data | HStopData)


def experiments_of(data) -> list:
    if _is_data(data):
        return [data]
    if isinstance(data, Sequence) and data and all(_is_data(d) for d in data):
        return list(data)
    raise ValueError("calib.fit: `data` must be a calib.Data (or calib.HStopData) or a "
                     "non-empty list of them")


def check_request(infer, known, priors, experiments):
    if isinstance(infer, str):  # one name: infer="mu_s" means ("mu_s",), not its letters
        infer = (infer,)
    if not isinstance(infer, Sequence) or not all(isinstance(p, str) for p in infer):
        raise ValueError("calib.fit: `infer` must be a parameter name or a sequence of them "
                         f"(e.g. ('A', 'mu_s')), got {infer!r}")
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
    if known is not None and not isinstance(known, Mapping):
        raise ValueError("calib.fit: `known` must be a mapping of parameter names to values "
                         f"(e.g. {{'mu_s': 0.205, 'b': 1.35}}), got {type(known).__name__}")
    if priors is not None and not isinstance(priors, Mapping):
        raise ValueError("calib.fit: `priors` must be a mapping of parameter names to NumPyro "
                         "distributions (e.g. {'A': dist.Uniform(0.3, 2.0)}), got "
                         f"{type(priors).__name__}")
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
        if isinstance(value, str | bytes) or np.ndim(value) != 0:
            raise ValueError(f"calib.fit: `known[{name!r}]` must be a number, got {value!r}")
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"calib.fit: `known[{name!r}]` must be a number, got "
                             f"{value!r}") from None
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"calib.fit: `known[{name!r}]` must be finite and positive, got "
                             f"{value}")
        known[name] = value
    merged = default_priors()
    for name, prior in dict(priors or {}).items():
        if name not in infer:
            raise ValueError(f"calib.fit: a prior is given for {name!r}, which is not inferred")
        if not isinstance(prior, dist.Distribution):
            raise ValueError(f"calib.fit: `priors[{name!r}]` must be a NumPyro distribution")
        shape = tuple(prior.batch_shape) + tuple(prior.event_shape)
        if shape:
            raise ValueError(f"calib.fit: `priors[{name!r}]` must be a scalar distribution "
                             f"(one value per draw), got one of shape {shape}")
        # Every parameter is positive, and the sampler moves in the prior's unconstrained
        # space: a support reaching below zero would propose unphysical values.
        lower = getattr(prior.support, "lower_bound", None)
        if lower is None or not float(np.min(np.asarray(lower))) >= 0.0:
            raise ValueError(f"calib.fit: `priors[{name!r}]` must have a positive support "
                             "(e.g. LogNormal, Gamma, Uniform(0.3, 2.0), TruncatedNormal("
                             f"..., low=0.0)), got {type(prior).__name__} on {prior.support}")
        merged[name] = prior
    return infer, known, {p: merged[p] for p in infer}


def _symmetric(matrix):
    matrix = np.asarray(matrix)
    return 0.5 * (matrix + matrix.T)


def _whitening(obs, at: dict | None = None) -> list[dict]:
    """Per experiment, the scales that whiten its predictions: the readings' sigma (an
    unknown noise level: its value in `at`, or 1 % of the largest speed, where only
    ratios count) and the wall stress's sd."""
    scales = []
    for k, o in enumerate(obs["data"]):
        site = noise_site(k, len(obs["data"]))
        if "sigma" in o:
            scale = {"u": o["sigma"]}
        elif at is not None and site in at:
            scale = {"u": jnp.asarray(at[site])}
        else:
            scale = {"u": 0.01 * o["u_max"]}
        if "wall_stress" in o:
            scale["wall_stress"] = o["wall_stress_sigma"]
        scales.append(scale)
    return scales


def _resolved_by_each(programs, obs, at: dict) -> dict:
    """Per inferred parameter p, the sd of log p that each experiment alone resolves at
    `at` (the inverse square root of its Fisher information in log p, the structure's
    sites held): one Jacobian of every experiment's whitened predictions, whose rows are
    the experiments' padded readings and wall stress in turn (`fisher_jacobian`)."""
    J = programs.fisher_jacobian(obs, _whitening(obs, at), jnp.log(jnp.array(
        [float(at[q]) for q in programs.infer])), at)
    rows = [len(o["mask"]) + ("wall_stress" in o) for o in obs["data"]]
    info = np.stack([np.sum(part ** 2, axis=0)
                     for part in np.split(J, np.cumsum(rows)[:-1])])  # (experiments, params)
    sd = 1.0 / np.sqrt(np.maximum(info, 1e-300))
    return {p: sd[:, i] for i, p in enumerate(programs.infer)}


def _check_identifiability(programs, obs, at: dict, *, tol=1e-7):
    """Raise `NotIdentifiableError` when the data's Fisher information in log-parameters
    has a direction that is (numerically) invisible.

    The information matrix F = J^T J of the whitened predictions (velocities over their
    noise, wall stress over its sd) in log A, log mu_s, ... is scaled to unit diagonal;
    an eigenvalue below `tol` is a ridge the data cannot resolve.
    """
    names = list(programs.infer)
    if len(names) < 2:
        return None
    scales = _whitening(obs)
    J = programs.fisher_jacobian(obs, scales, jnp.log(jnp.array([float(at[p]) for p in names])),
                                 at)
    if not np.all(np.isfinite(J)):
        return ("identifiability not checked: the sensitivities at the point estimate are "
                "not finite (a failed solve there)")
    F = J.T @ J
    d = np.sqrt(np.maximum(np.diag(F), 1e-300))
    eigval, eigvec = np.linalg.eigh(F / np.outer(d, d))
    if eigval[0] >= tol * eigval[-1]:
        return None
    direction = eigvec[:, 0] / d
    direction = direction / direction[np.argmax(np.abs(direction))]
    moves = ", ".join(f"lambda^{c:.2f} {n}" for n, c in zip(names, direction, strict=True))
    experiments = programs.experiments
    # What would break the symmetry: each scene names what breaks its own (the planar
    # and annular scenes: a stress-driven scene, the wall stress, a transient; the
    # incline: a second angle, H_stop data), less what the data already have.
    have = {key: True for e in experiments for key in type(e.data.scene).supplies}
    have |= {"wall_stress": any(e.data.wall_stress is not None for e in experiments),
             "transient": any(e.transient for e in experiments)}
    hint = []
    for e in experiments:
        for key, text in type(e.data.scene).identifiability_hints:
            if not have.get(key, False) and text not in hint:
                hint.append(text)
    hint.append("or fixing some of them in `known`")
    raise NotIdentifiableError(
        f"calib.fit: the data cannot separate {names}: the predictions do not change (to "
        f"{eigval[0]:.1e} of the best-determined direction) under ({', '.join(names)}) -> "
        f"({moves}). Add " + ", ".join(hint) + " (docs/model.md, 'Identifiability'). Pass "
        "check_identifiability=False to sample the ridge anyway.")


def _progress(enabled, msg):
    if enabled:
        print(f"[calib.fit] {msg}", flush=True)


def _predictive_groups(experiments, samples, predictions, rng):
    """Posterior-predictive draws and pointwise log-likelihoods, from the model means."""
    predictive, loglik = {}, {}
    for k, (exp, (u, tau_top, ok, _)) in enumerate(zip(experiments, predictions,
                                                       strict=True)):
        ok = np.asarray(ok)
        data = exp.data
        # The programs' predictions are padded (`calib._observations.padding`): the readings'
        # come first.
        u = np.where(ok[:, None], np.asarray(u)[:, :len(data)], 0.0)
        # The replicated readings, the likelihood's scale per draw and point (Gaussian
        # sd; Student-t scale) and the log-likelihoods of the experiment's noise model.
        sigma, own = predictive_noise(data, k, len(experiments), samples)
        groups = data.noise.predictive(data, u, sigma, own, rng)
        predictive[f"u_mean_{k}"] = u
        predictive[f"u_{k}"] = groups["u"]
        # The misfit check (calib._inference.checks) reads each draw's noise scale per reading, and
        # a correlated model's whitened residuals.
        predictive[f"u_sd_{k}"] = np.broadcast_to(groups["sd"], u.shape).copy()
        if "white" in groups:
            predictive[f"u_white_{k}"] = groups["white"]
            predictive[f"u_white_rep_{k}"] = groups["white_rep"]
        loglik[f"u_{k}"] = groups["loglik"]
        if data.wall_stress is not None:
            tau = np.where(ok, np.asarray(tau_top), 0.0)[:, None]  # as in the model
            s = data.wall_stress_sigma
            predictive[f"wall_stress_mean_{k}"] = tau
            predictive[f"wall_stress_{k}"] = tau + s * rng.standard_normal(tau.shape)
            loglik[f"wall_stress_{k}"] = (-0.5 * ((data.wall_stress - tau) / s) ** 2
                                          - np.log(s * np.sqrt(2 * np.pi)))
    return predictive, loglik


_MOVED = {
    "num_warmup": "calib.NUTS(num_warmup=...)",
    "num_samples": "calib.NUTS(num_samples=...) or calib.MAP(num_draws=...)",
    "num_chains": "calib.NUTS(num_chains=...)",
    "target_accept": "calib.NUTS(target_accept=...)",
    "point": "calib.NUTS(start=calib.PINN(...)) or calib.MAP(start=calib.PINN(...))",
    "pinn_options": "calib.PINN(formulation, adam_steps=..., lbfgs_steps=...)",
}


def _refuse_moved_options(moved: dict) -> None:
    """Name the method object an old keyword moved to (or the unknown keyword)."""
    for name in moved:
        if name in _MOVED:
            raise TypeError(f"calib.fit: `{name}` is an option of the method object now: "
                            f"pass method={_MOVED[name]}")
        raise TypeError(f"calib.fit() got an unexpected keyword argument {name!r}")


def fit(data, *, infer=("A",), known=None, priors=None, method="nuts", seed=0,
        per_experiment=(), trend=None, check_identifiability=True, max_predictive=1000,
        check_tension=True, progress=True, **moved) -> Fit:
    """Calibrate NGF material parameters to velocity data.

    Args:
        data: a `calib.Data`, or a list of them (several experiments, one material,
            calibrated jointly).
        infer: the parameters to infer, among "A", "mu_s", "b", "t0" (t0 from transient
            data only).
        known: values of the parameters not inferred (A, mu_s, b as needed; t0 defaults
            to 1e-3 s).
        priors: NumPyro distributions replacing the defaults, by name. The defaults are
            log-normal: A median 0.8, mu_s 0.25, b 1.0 (log-sd 0.5 each), t0 1e-3 s
            (log-sd 1); the noise models' own parameters have theirs (see each).
        method: the inference method and its options:
            `calib.NUTS(num_warmup=500, num_samples=1000, num_chains=4, target_accept=0.8,
            start=calib.MAP())` (a point estimate, then NUTS from it),
            `calib.MAP(num_draws=700, importance=True, fallback="nuts", start=None)` (the
            mode and its Laplace approximation, corrected by importance sampling; NUTS where
            that cannot be trusted) or `calib.PINN(calib.Reduced(...), adam_steps=...,
            lbfgs_steps=...)` (the inverse PINN's point estimate only, no uncertainty). The
            strings "nuts", "map" and "pinn" name their defaults. A PINN as the `start` of
            NUTS or MAP makes it the first stage.
        seed: the random seed.
        per_experiment: inferred parameters that take one value per experiment, drawn
            from a log-normal population (median: the parameter's site, e.g. "A"; spread
            "A_spread"; values "A[0]", "A[1]", ...). The
            others stay shared, and the tension check compares only those.
        trend: {parameter: condition}: an inferred parameter that follows a power law in
            a condition of each experiment's scene, p_k = p (c_k / c_ref)^alpha ("Pw",
            "U", "G", any scene value, or "I", the nominal inertial number; c_ref the
            geometric mean), the exponent inferred as "A_exponent". Both need two or more
            experiments; `calib.compare` ranks the structures by PSIS-LOO.
        check_identifiability: refuse (NotIdentifiableError), before sampling, parameter
            sets the data cannot separate.
        max_predictive: at most this many draws (evenly thinned) get a posterior-predictive
            solve and a pointwise log-likelihood.
        check_tension: with several experiments, fit each alone too (a MAP and Laplace
            approximation each) and flag shared parameters on which two of them disagree
            by more than 3 sd (`diagnostics["tension"]`).
            Nothing is done, or compiled, for one experiment.
        progress: print the stages and NUTS's progress.

    Returns:
        `calib.Fit` with `.posterior` (ArviZ DataTree), `.estimate`, `.summary()`,
        `.diagnostics`, `.plot()`, `.timings`.
    """
    require_float64("calib.fit")
    _refuse_moved_options(moved)
    plan = plan_for(method, max_predictive=max_predictive,
                    check_identifiability=check_identifiability, check_tension=check_tension,
                    progress=progress)
    job = make_job(data, infer, known, priors, plan, seed, per_experiment=per_experiment,
                   trend=trend)
    return run_jobs([job], plan)[0]


@dataclasses.dataclass
class _Plan:
    """What every fit of a `calib.fit` or `calib.fit_many` call does (its method and
    budgets), apart from the data."""

    options: Any  # the method object (`calib._inference.methods`), which runs its stages
    num_samples: int  # MAP: its draws (the chains' shape comes from what ran)
    search_steps: int  # the L-BFGS budget of each mode search (`MAP(max_steps=...)`)
    budget: dict
    max_predictive: int
    check_identifiability: bool
    check_tension: bool
    progress: bool


@dataclasses.dataclass
class _Job:
    """One fit: its data, prepared experiments and observations, and what its stages
    found so far."""

    datasets: list
    infer: tuple[str, ...]
    known: dict
    priors: dict
    seed: int
    experiments: list
    programs: Programs
    obs: dict
    start_values: dict
    timings: dict
    notes: list = dataclasses.field(default_factory=list)
    points: dict = dataclasses.field(default_factory=dict)
    pinn_result: object = None
    mode: dict = dataclasses.field(default_factory=dict)
    x: Any = None  # the flat unconstrained mode
    hess: Any = None
    # Potential evaluations per stage (`Fit.solves`), the MAP's importance correction
    # (`Fit.importance`), and the method object the fit ends as (a MAP that fell back: its NUTS).
    solves: dict = dataclasses.field(default_factory=dict)
    importance: dict | None = None
    method: Any = None  # the method object the fit ends as (a MAP that fell back: NUTS)
    # The forward solves of the fit's draws, when the draws were weighed (MAP: the
    # corrected or the checked plain draws): per experiment `Programs.predict`'s outputs,
    # one per draw.
    forward: list | None = None
    # Every mode the search found (`calib._inference.modes`), best first: values, log
    # posterior, weight; one entry when one parameter is inferred or one mode was found.
    modes: list = dataclasses.field(default_factory=list)
    # Per-experiment and trend parameters (`calib._inference.structure`); empty: one material.
    structure: Structure = dataclasses.field(default_factory=Structure)
    # Why a PINN first stage's estimate was not used (`collapsed`), or None.
    pinn_collapsed: str | None = None


def plan_for(method, *, max_predictive=1000, check_identifiability=True,
             check_tension=True, progress=True) -> _Plan:
    """The `_Plan` of a method (object or shorthand), as `fit` makes it."""
    options = as_method(method)
    # A MAP or PINN fit compiles no sampler: it takes the default NUTS budgets into the
    # programs' key, so that it shares their programs with default NUTS fits (a MAP that
    # may fall back to NUTS: that sampler's budgets).
    sampler = options.sampler()
    budget = dict(num_warmup=sampler.num_warmup, num_samples=sampler.num_samples,
                  num_chains=sampler.num_chains, target_accept=float(sampler.target_accept))
    if int(max_predictive) != max_predictive or max_predictive < 1:
        raise ValueError(f"calib.fit: `max_predictive` must be a positive integer, got "
                         f"{max_predictive}")
    return _Plan(options=options, num_samples=options.posterior_draws(), budget=budget,
                 search_steps=options.search_steps(),
                 max_predictive=int(max_predictive),
                 check_identifiability=check_identifiability, check_tension=check_tension,
                 progress=progress)


def make_job(data, infer, known, priors, plan: _Plan, seed: int, *, per_experiment=(),
             trend=None) -> _Job:
    """Check a fit's request and prepare its experiments, programs and observations."""
    start = time.perf_counter()
    datasets = experiments_of(data)
    if isinstance(plan.options, PINN) and any(d.slip is not None for d in datasets):
        raise ValueError("calib.fit: method='pinn' takes no wall slip (`calib.Data(..., "
                         "slip=...)`: its problems have no-slip walls); use method='map' or "
                         "'nuts'")
    if plan.options.first_stage() is not None:
        for k, d in enumerate(datasets):
            d.scene.check_pinn(f"calib.fit (`method`, experiment {k})")
    infer, known, priors = check_request(infer, known, priors, datasets)
    structure = as_structure(per_experiment, trend, infer, len(datasets))
    if structure and plan.options.first_stage() is not None:
        raise ValueError("calib.fit: a PINN stage fits one material; `per_experiment` and "
                         "`trend` take method='map' or 'nuts' (with start=calib.MAP())")
    for k, d in enumerate(datasets):
        d.check_known(known, f"calib.fit (experiment {k})")
    # Prior medians: the point the forward model is chosen at, the identifiability
    # checked at, and the mode searched from.
    medians = {p: float(np.median(priors[p].sample(jax.random.PRNGKey(0), (2001,))))
               for p in infer}
    experiments = [d.build_experiment(_material(medians, known)) if isinstance(d, HStopData)
                   else Experiment.build(d, _material(medians, known)) for d in datasets]
    programs = programs_for(experiments, infer, known, priors, structure=structure,
                            **plan.budget)
    # A trend's condition ratios are observations: checked here (a condition every
    # experiment has, and that differs between them).
    obs = observations(experiments, known, structure)
    # Noise levels, noise models' own parameters and slips: see Programs.start_values.
    start_values = (dict(medians) | structure.start(len(datasets))
                    | programs.start_values(obs))
    return _Job(datasets=datasets, infer=infer, known=known, priors=priors, seed=int(seed),
                experiments=experiments, programs=programs, obs=obs,
                start_values=start_values, structure=structure,
                timings={"setup": time.perf_counter() - start})


def _stack(trees):
    """Per-fit pytrees of one structure -> one pytree with a leading batch axis."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def _share(jobs, name, seconds):
    """Charge each fit of a batch an equal share of a batched stage's wall time."""
    for job in jobs:
        job.timings[name] = job.timings.get(name, 0.0) + seconds / len(jobs)


def run_jobs(jobs: list[_Job], plan: _Plan) -> list[Fit]:
    """Run the fits `jobs` (one design: they share `jobs[0].programs`) stage by stage:
    the first stage (a PINN, where the method has one), the point estimate and the draws
    (each as the method object says: `calib._inference.methods`), the posterior
    predictive, and the `Fit`s.

    One fit runs each program on its own data; several run each program once on all of
    them (`Programs.find_modes`, ...: the same computation with a leading data-set axis),
    except the PINN and the per-fit checks, which run one fit after another.
    """
    stages = Stages(jobs, plan)
    method = plan.options
    first = method.first_stage()
    if first is not None:
        stages.pinn_points(first)
    method.point_estimate(stages)
    stages.check_points()
    t = time.perf_counter()
    for job in jobs:
        job.method = method
    samples, stats = method.infer(stages)
    for job in jobs:
        job.solves["inference"] = sum(job.solves.values())
    _share(jobs, "sampling", time.perf_counter() - t)
    return stages.finish(samples, stats)


class Stages:
    """The stages of the fits of one `calib.fit` or `calib.fit_many` call, on their
    shared compiled programs; the method objects call them (`calib._inference.methods`)."""

    def __init__(self, jobs: list[_Job], plan: _Plan):
        self.jobs, self.plan = jobs, plan
        self.programs = programs = jobs[0].programs
        self.batched = len(jobs) > 1
        self.progress = plan.progress and not self.batched
        self.compiled_before = programs.compile_seconds
        self.log_before = dict(programs.compile_log)
        self.start = time.perf_counter()
        self.obs_batch = _stack([j.obs for j in jobs]) if self.batched else None
        self.infer = jobs[0].infer

    def _say(self, msg):
        _progress(self.progress, msg)

    # -- point estimates -----------------------------------------------------------------

    def pinn_points(self, pinn):
        """Each fit's inverse-PINN estimate, which the later stages start from."""
        for job in self.jobs:
            self._say(f"point estimate (inverse PINN) of {list(self.infer)}")
            t = time.perf_counter()
            job.pinn_result = pinn_estimate(job.datasets, self.infer, job.known,
                                            seed=job.seed, progress=self.progress,
                                            **pinn.options())
            job.timings["pinn"] = time.perf_counter() - t
            job.points["pinn"] = dict(job.pinn_result.estimate)
            self._say("PINN " + ", ".join(f"{p} = {v:.6g}" for p, v in
                                          job.points["pinn"].items())
                      + f" ({job.pinn_result.iterations} steps, {job.timings['pinn']:.1f} s)")
            why = collapsed(job.points["pinn"], job.priors)
            if why is None:
                job.start_values.update(job.points["pinn"])
                continue
            if self.plan.options.single_point:  # the PINN is the method: nothing to return
                raise PinnCollapseError(f"calib.fit: {why}; no estimate. Use method='map' "
                                        "or 'nuts' (the mode search), or fix mu_s and b in "
                                        "`known` (the PINN then lands within a few per "
                                        "cent of the mode)")
            # A first stage: the later stages search from the prior medians instead.
            job.pinn_collapsed = why
            job.notes.append(_note("pinn collapse", f"{why}; the mode search started from "
                                   "the prior medians instead", severity="caution"))
            self._say(f"{why}: searching from the prior medians instead")

    def noise_at_points(self):
        """The PINN's estimates as the fits' points, the noise levels from one solve."""
        for job in self.jobs:
            job.mode = _with_noise(self.programs, job.obs, job.points["pinn"])
            if len(self.programs.supports) > len(job.infer):
                job.solves["noise_levels"] = 1

    def starts(self):
        """The starting values (a first stage's estimate) as the fits' points; where the
        first stage collapsed, the mode search's (from the prior medians)."""
        if any(job.pinn_collapsed for job in self.jobs):
            self.search(hessians=False)
            return
        for job in self.jobs:
            job.mode = dict(job.start_values)

    def search(self, *, hessians: bool):
        """The posterior modes by L-BFGS from the starting values (batched), and, with
        `hessians`, the Hessians there in one batched call (a Laplace approximation
        needs each)."""
        programs, jobs, first = self.programs, self.jobs, self.jobs[0]
        self._say(f"point estimate (MAP) of {list(self.infer)} from "
                  f"{len(first.datasets)} experiment(s), "
                  f"{sum(len(d) for d in first.datasets)} points")
        t = time.perf_counter()
        if self.batched:
            xs, steps, _, g_maxes, evaluations = programs.find_modes(
                self.obs_batch, [j.start_values for j in jobs], self.plan.search_steps)
            values = programs.values(xs)
            found = [(xs[i], int(steps[i]), float(g_maxes[i]),
                      {k: float(v[i]) for k, v in values.items()}) for i in range(len(jobs))]
            for job, n in zip(jobs, evaluations, strict=True):
                job.solves["mode"] = int(n)
        else:
            result = programs.find_mode(first.obs, first.start_values,
                                        self.plan.search_steps)
            first.solves["mode"] = result[4]
            if len(self.infer) > 1:  # one parameter's posterior has one mode in practice
                result = self._every_mode(first, result)
            x, steps, _, g_max, _ = result
            found = [(x, steps, g_max, {k: float(v) for k, v in programs.values(x).items()})]
        _share(jobs, "point_estimate", time.perf_counter() - t)
        if self.batched and hessians:
            t = time.perf_counter()
            hess, solves = programs.hessians(self.obs_batch, np.stack([f[0] for f in found]))
            _share(jobs, "sampling", time.perf_counter() - t)
            for job, h in zip(jobs, hess, strict=True):
                job.hess = _symmetric(h)
                job.solves["hessian"] = solves
        for job, (x, map_iters, g_max, mode) in zip(jobs, found, strict=True):
            job.x, job.mode = x, mode
            job.points["map"] = dict(mode)
            self._say("mode " + ", ".join(f"{p} = {v:.6g}" for p, v in mode.items())
                      + f" ({map_iters} L-BFGS steps, {job.timings['point_estimate']:.1f} s)")
            _check_convergence(programs, job, map_iters, g_max, laplace=hessians,
                               budget=self.plan.search_steps)
            hyperparameter_notes(job)

    def _every_mode(self, job, first):
        """Screen the prior's central region for other modes, and search the density in
        the natural parameters (`calib._inference.modes`); keep them all in `job.modes`,
        best first, and return the best one's search (a mode of the potential: a
        natural-coordinate maximum is listed after them, never reported)."""
        programs = self.programs
        t = time.perf_counter()
        # The noise models' own parameters are screened too: a GP amplitude or a noise
        # scale has its own basins (a discrepancy that absorbs the misfit, or none).
        screened = dict(job.priors) | noise_model_priors(job.experiments, job.obs)
        found, cost = search_all(programs, job.obs, first, screened, tuple(screened),
                                 job.start_values, self.plan.search_steps)
        job.solves["mode"] += cost
        weights = [1.0]
        if len(found) > 1:
            weights, hessians, solves = weigh_modes(programs, job.obs, found)
            job.solves["modes_hessian"] = solves
            job.hess = hessians[0]  # the best mode's: the later stages need no other
        job.modes = []
        for (x, u, steps, _, natural), w in zip(found, weights, strict=True):
            values = {p: float(v) for p, v in programs.values(x).items() if p in self.infer}
            job.modes.append({
                "values": values, "log_posterior": -u,
                "log_density_natural": -u - float(programs.log_jacobian(jnp.asarray(x))),
                "weight": w, "steps": int(steps), "natural_only": natural,
                "prior_sd": {p: prior_sd_out(job.priors[p], v) for p, v in values.items()}})
        if len(found) > 1:
            self._say(f"{len(found)} modes: " + "; ".join(
                ", ".join(f"{p} = {v:.4g}" for p, v in m["values"].items())
                + f" (log posterior {m['log_posterior']:.1f}, weight {m['weight']:.2g}"
                + (", natural-coordinate density only)" if m["natural_only"] else ")")
                for m in job.modes) + f" ({time.perf_counter() - t:.1f} s)")
        x, u, steps, g_max, _ = found[0]
        return x, steps, u, g_max, job.solves["mode"]

    def check_points(self):
        """Refuse a non-finite point; check identifiability there (not at the prior
        medians, where a scene may be rigid and blind to parameters the data fix)."""
        for job in self.jobs:
            if not all(np.isfinite(v) for v in job.mode.values()):
                raise RuntimeError("calib.fit: the point estimate is not finite: every solve "
                                   "near the prior medians failed; give priors closer to the "
                                   "data")
            if self.plan.check_identifiability:
                if len(job.infer) > 1:  # one forward-mode Jacobian of the predictions
                    job.solves["identifiability"] = 1
                note = _check_identifiability(self.programs, job.obs, job.mode)
                if note:
                    job.notes.append(_note("identifiability", note))

    # -- draws ---------------------------------------------------------------------------

    def single_points(self):
        """Each fit's point as its only draw (one chain, one draw)."""
        return ([{k: np.full((1, 1), v) for k, v in job.mode.items()} for job in self.jobs],
                [{} for _ in self.jobs])

    def laplace(self, options):
        """`_laplace`: per fit its draws, or None where it falls back to a sampler."""
        samples = _laplace(self.programs, self.jobs, self.obs_batch, options,
                           self.plan.num_samples, self.progress)
        return samples, [{} for _ in self.jobs]

    def nuts(self, which=None):
        """NUTS from each fit's point (`which`: those fits only), batched where the
        design allows it (`_batches_nuts`)."""
        programs, jobs = self.programs, self.jobs
        order = list(range(len(jobs))) if which is None else list(which)
        samples: list = [None] * len(jobs)
        stats: list = [{} for _ in jobs]
        keys = {i: jax.random.fold_in(jax.random.PRNGKey(jobs[i].seed), 1) for i in order}
        layout = ("batched" if programs.batch_chains else "in turn") + (
            f", split over {programs.devices} devices" if programs.devices > 1 else "")
        self._say(f"NUTS: {programs.num_chains} chains ({layout}), {programs.num_warmup} "
                  f"warm-up + {programs.num_samples} draws each")

        def report(done, total, seconds):
            phase = "warm-up" if done <= programs.num_warmup else "sampling"
            self._say(f"  NUTS {done}/{total} transitions ({phase}), {seconds:.1f} s")

        if len(order) == 1 and jobs[order[0]].structure.per_experiment:
            job = jobs[order[0]]
            runs = [self._hierarchical_nuts(job, keys[order[0]], report)]
        elif _batches_nuts(programs, len(order)):
            draws, out, steps = programs.nuts_batch(_stack([jobs[i].obs for i in order]),
                                                    [jobs[i].mode for i in order],
                                                    [keys[i] for i in order])
            runs = [({k: v[n] for k, v in draws.items()}, {k: v[n] for k, v in out.items()},
                     tuple(int(c) for c in steps[n])) for n in range(len(order))]
        else:
            runs = [programs.nuts(jobs[i].obs, _chain_starts(jobs[i]), keys[i], report=report)
                    for i in order]
        for i, (draws, out, (warm, sampled)) in zip(order, runs, strict=True):
            samples[i], stats[i] = draws, out
            jobs[i].solves["nuts_warmup"], jobs[i].solves["nuts"] = warm, sampled
        return samples, stats

    def _hierarchical_nuts(self, job, key, report):
        """NUTS of a fit with per-experiment parameters, partially non-centred with the
        weight its mode calls for (`calib._inference.structure`), its draws reported at
        weight 0."""
        structure, n = job.structure, len(job.experiments)
        # The pooling factor s^2 / (s^2 + sigma^2) by moments: the experiments' values at
        # the mode vary by var = s^2 + sigma^2, sigma what each resolves alone (rms).
        pooling = {}
        values = structure.derived(job.mode, _ratios(job))
        resolved = _resolved_by_each(self.programs, job.obs, job.mode)
        for p in structure.per_experiment:
            logs = np.log([float(values[f"{p}[{k}]"]) for k in range(n)])
            sigma2 = float(np.mean(resolved[p] ** 2))
            var = float(np.var(logs, ddof=1))
            pooling[p] = max(0.0, 1.0 - sigma2 / var) if var > 0 else 0.0
        job.solves["pooling"] = 1
        self._say("per-experiment " + ", ".join(structure.per_experiment) + ": NUTS with "
                  "weight " + ", ".join(f"{v:.2f}" for v in pooling.values())
                  + " (0: non-centred, 1: centred)")
        zero = dict.fromkeys(pooling, 0.0)
        obs = {**job.obs, "data": [{**o, "pooling": {p: jnp.asarray(w) for p, w in
                                                     pooling.items()}}
                                   for o in job.obs["data"]]}
        starts = _chain_starts(job)
        starts = [structure.reweight(s, n, zero, pooling) for s in
                  (starts if isinstance(starts, list) else [starts])]
        draws, out, steps = self.programs.nuts(obs, starts if len(starts) > 1 else starts[0],
                                               key, report=report)
        return structure.reweight(draws, n, pooling, zero), out, steps

    # -- the predictive and the fits -------------------------------------------------------

    def predictive(self, samples):
        """Per fit: its draws thinned to at most `max_predictive`, flattened (by site),
        the thinning, and the forward solves of those draws."""
        programs, jobs, infer = self.programs, self.jobs, self.infer
        t = time.perf_counter()
        # The predictive needs a solve per draw: thin the draws of each chain to at most
        # `max_predictive` in all (ArviZ keeps the groups' draw axes apart).
        shapes = [np.shape(s_[infer[0]]) for s_ in samples]
        thins = [max(1, -(-c * n // self.plan.max_predictive)) for c, n in shapes]
        ppc = [{k: v[:, ::thin] for k, v in s_.items()}
               for s_, thin in zip(samples, thins, strict=True)]
        flat = [{k: v.reshape(-1, *v.shape[2:]) for k, v in p.items()} for p in ppc]
        self._say(f"posterior predictive of {flat[0][infer[0]].shape[0]} draws")
        # Weighed draws (MAP + importance) come with their solves; the others need theirs.
        predictions: list = [None if job.forward is None else
                             jax.tree.map(lambda a, t=thin: a[::t], job.forward)
                             for job, thin in zip(jobs, thins, strict=True)]
        unsolved = [i for i, p in enumerate(predictions) if p is None]
        if self.batched and len(unsolved) == len(jobs) and len(set(shapes)) == 1:
            out = programs.predict_batch(self.obs_batch, {k: np.stack([f[k] for f in flat])
                                                          for k in flat[0]})
            predictions = [jax.tree.map(lambda a, i=i: np.asarray(a)[i], out)
                           for i in range(len(jobs))]
        else:  # one fit, or fits whose draws differ in number (a MAP that fell back)
            for i in unsolved:
                predictions[i] = programs.predict_draws(jobs[i].obs, flat[i])
        for i, (job, f) in enumerate(zip(jobs, flat, strict=True)):
            job.solves["posterior_predictive"] = len(f[infer[0]]) if i in unsolved else 0
        _share(jobs, "posterior_predictive", time.perf_counter() - t)
        return flat, thins, predictions

    def finish(self, samples, stats) -> list[Fit]:
        """The posterior predictive, the per-fit checks, and the `Fit`s."""
        programs, jobs, infer, plan = self.programs, self.jobs, self.infer, self.plan
        flat, thins, predictions = self.predictive(samples)
        compiled = programs.compile_seconds - self.compiled_before
        # Where the programs compiled for these fits came from (a stored program loaded, or
        # traced): what tells a fresh process or a worker that its cache served it.
        origins = {name: programs.origins[name] for name, seconds in
                   programs.compile_log.items() if seconds > self.log_before.get(name, 0.0)}
        fits = []
        for job, s, st, f, pred, thin in zip(jobs, samples, stats, flat, predictions, thins,
                                             strict=True):
            t = time.perf_counter()
            predictive, loglik = _predictive_groups(job.experiments, f, pred,
                                                    np.random.default_rng(job.seed + 1))
            failures = int(sum(np.sum(~np.asarray(ok)) for _, _, ok, _ in pred))
            rigid = [float(np.mean(np.asarray(status) == Status.NO_FLOW))
                     for _, _, _, status in pred]
            solved = np.all([np.asarray(ok) for _, _, ok, _ in pred], axis=0)
            flat_sides = one_sided(f, loglik, infer, solved)
            _posterior_notes(job, s, rigid)
            job.timings["posterior_predictive"] = (
                job.timings.get("posterior_predictive", 0.0) + time.perf_counter() - t)
            job.timings["compile"] = compiled / len(jobs)
            job.timings["total"] = (job.timings["setup"] + (time.perf_counter() - self.start)
                                    / len(jobs))
            if self.batched:
                job.timings["batch"] = len(jobs)
            tension_entries = None
            if plan.check_tension and len(job.experiments) > 1:
                self._say("tension: each experiment alone (MAP + Laplace)")
                t = time.perf_counter()
                # What varies by experiment is not compared: only what stays shared.
                tension_entries = tension(job.experiments, infer, job.known, job.priors,
                                          job.mode, plan.budget,
                                          compared=[p for p in infer
                                                    if p not in job.structure.varying])
                job.timings["tension"] = time.perf_counter() - t
                job.timings["total"] += job.timings["tension"]
            if job.structure:  # each experiment's own values, "A[0]", ..., per draw
                ratios = _ratios(job)
                s = s | job.structure.derived(s, ratios)
                job.mode = job.mode | {name: float(v) for name, v in
                                       job.structure.derived(job.mode, ratios).items()}
            num_chains, num_samples = np.shape(s[infer[0]])
            fits.append(Fit.build(
                samples=s, sample_stats=st, predictive=predictive, loglik=loglik,
                experiments=job.experiments, infer=infer, known=job.known,
                method=job.method, mode=job.mode, timings=job.timings,
                num_chains=num_chains, num_samples=num_samples,
                ppc_draws=np.shape(f[infer[0]])[0] // num_chains, ppc_thin=thin,
                predictive_failures=failures, point_estimates=job.points,
                pinn=job.pinn_result, rigid_shares=rigid, one_sided=flat_sides,
                modes=job.modes,
                notes=job.notes,
                tension=tension_entries, solves=job.solves, importance=job.importance,
                programs=origins))
        return fits


def _ratios(job: _Job) -> list[dict]:
    """Per experiment, its trends' condition ratios c_k / c_ref (`observations`)."""
    return [{p: float(r) for p, r in o.get("condition_ratio", {}).items()}
            for o in job.obs["data"]]


def _chain_starts(job: _Job):
    """Where a fit's chains start: its mode, or every mode that carries more than
    `SECOND_MODE_MASS` of the approximate mass (the chains take them in turn), so that
    R-hat sees chains that do not cross between them."""
    weighty = [m for m in job.modes if not m["weight"] <= SECOND_MODE_MASS]
    if len(weighty) < 2:
        return job.mode
    return [dict(job.mode) | m["values"] for m in weighty]


def _batches_nuts(programs, fits: int) -> bool:
    """Whether `fits` NUTS fits of one design run batched (`Programs.nuts_batch`): on an
    accelerator, for designs whose chains batch on one device. On a CPU they go one after
    another: batched, every transition costs the deepest tree among all the batch's
    chains, so a batch runs at the pace of its slowest fit (docs/benchmarks.md, "Many
    fits")."""
    return (fits > 1 and programs.batch_chains and programs.devices == 1
            and jax.default_backend() != "cpu")


def _check_convergence(programs, job: _Job, map_iters, g_max, *, laplace: bool, budget: int):
    """A note when the mode search stopped short of the mode by a material distance."""
    # A gradient g (per unit of log-parameter) shifts the potential by g w across a
    # posterior of width w <= ~0.5 (the priors' log-sd): below 0.01 it is immaterial.
    # A larger one may still be: the distance to the mode, in posterior sd, is the
    # Newton step sqrt(g^T H^-1 g) <= sqrt(n) g_max / sqrt(lambda_min(H)); a sharp
    # posterior (clean data) makes a gradient of 10 a step of 1e-3 sd.
    if g_max <= 1e-2:
        return
    if job.hess is None:
        hess, job.solves["hessian"] = programs.hessian(job.obs, job.x)
        job.hess = _symmetric(hess)
    hess = job.hess
    lowest = float(np.linalg.eigvalsh(hess)[0]) if np.all(np.isfinite(hess)) else -1.0
    step = math.sqrt(job.x.size) * g_max / math.sqrt(lowest) if lowest > 0 else math.inf
    if not step <= 1e-2:
        spent = (f"ran out of its budget of {budget} L-BFGS steps (calib.MAP(max_steps=...))"
                 if map_iters >= budget else f"stopped after {map_iters} L-BFGS steps")
        job.notes.append(_note(
            "inexact mode", f"the MAP search {spent} with gradient "
            f"{g_max:.1e}" + (f" (up to {step:.1e} posterior sd from the mode)"
                              if math.isfinite(step) else "")
            + ": the mode may be inexact"
            + (" (the Laplace approximation with it)" if laplace else "")))


def _laplace(programs, jobs, obs_batch, options, num_draws, progress):
    """Each fit's draws from its Laplace approximation (chains x draws by site, one
    chain): importance-corrected (`calib._inference.importance`), or plain and checked
    (`MAP(importance=False)`). A fit whose correction cannot be trusted is marked to run
    NUTS instead (`job.method`), or keeps its plain draws with a note."""
    chols = []
    for job in jobs:
        if job.hess is None:
            hess, job.solves["hessian"] = programs.hessian(job.obs, job.x)
            job.hess = _symmetric(hess)
        try:
            chols.append(np.linalg.cholesky(job.hess))
        except np.linalg.LinAlgError:
            raise RuntimeError(
                "calib.fit: the Laplace approximation needs a positive-definite Hessian at "
                "the mode, and this one is not (a saddle, a ridge, or an inexact mode); "
                "use method='nuts'") from None

    def potentials(points):
        """Per fit, (draws, dim) each -> (log posterior densities, the forward solves)."""
        if obs_batch is not None:
            values, forward = programs.potentials_batch(obs_batch, np.stack(points))
            forward = jax.tree.map(np.asarray, forward)
            return [(-values[i], jax.tree.map(lambda a, i=i: a[i], forward))
                    for i in range(len(jobs))]
        value, forward = programs.potentials(jobs[0].obs, points[0])
        return [(-value, jax.tree.map(np.asarray, forward))]

    # Draws x + L^-T z have covariance H^-1.
    normals = [np.random.default_rng(job.seed).standard_normal((num_draws, job.x.size))
               for job in jobs]
    plain = [np.asarray(job.x) + np.linalg.solve(chol.T, z.T).T
             for job, chol, z in zip(jobs, chols, normals, strict=True)]
    if options.importance:
        _progress(progress, f"importance sampling: {num_draws} proposals about the mode "
                            "weighed against the exact posterior (PSIS)")
        draws, records, forwards = corrected(jobs, chols, potentials, num_draws)
        for job, forward in zip(jobs, forwards, strict=True):
            job.forward = forward
    else:
        # Every draw is weighed for the check: its solves are the posterior predictive's
        # (checking a subset would solve those draws twice).
        weighed = potentials(plain)
        records = [weigh(lp, -0.5 * np.sum(z ** 2, axis=1))
                   for (lp, _), z in zip(weighed, normals, strict=True)]
        for job, (_, forward) in zip(jobs, weighed, strict=True):
            job.forward = forward
        draws = [None] * len(jobs)
    fallback = options.fallback_sampler()
    for i, (job, record) in enumerate(zip(jobs, records, strict=True)):
        job.solves["importance"] = record["proposals"]
        if options.importance:
            job.importance = {k: v for k, v in record.items() if k != "weights"}
        if record["trusted"]:
            continue
        if options.importance and fallback is not None:
            job.importance["fallback"] = "nuts"
            job.method, job.forward = fallback, None
            _progress(progress, f"the Laplace approximation cannot be trusted here "
                                f"({record['reason']}): NUTS from the mode instead")
            continue
        if options.importance:
            job.importance["fallback"] = "warn"
            job.forward = None  # its solves are the corrected draws', not the plain ones'
        job.notes.append(_note("Laplace approximation", _laplace_note(record)))
        draws[i] = None  # the plain draws, with the note
    stacked = [plain[i] if d is None else d for i, d in enumerate(draws)]
    values = programs.values(np.concatenate(stacked))
    return [None if job.method is fallback else
            {k: v[i * num_draws:(i + 1) * num_draws].reshape(1, num_draws)
             for k, v in values.items()} for i, job in enumerate(jobs)]


def _posterior_notes(job: _Job, samples, rigid):
    """Notes on a fit's posterior: a Laplace approximation across the flow threshold,
    prior-driven posteriors, all-zero readings without a noise scale."""
    # Whatever the importance weights say: proposals drawn about a mode on the edge of a
    # flat region see little of it, and a trusted Pareto k there was the budget's luck
    # (k 0.68 at 200 draws, an interval 1000x too narrow).
    if isinstance(job.method, MAP):
        edge = [k for k, share in enumerate(rigid) if _RIGID_EDGE < share < 1 - _RIGID_EDGE]
        if edge:
            job.notes.append(_note(
                "flow threshold",
                f"the Laplace approximation straddles the flow/no-flow threshold: in "
                f"experiment(s) {edge} {', '.join(f'{rigid[k]:.0%}' for k in edge)} of its "
                "draws are rigid (no flow) and the rest flow, so the mode sits on the edge of a "
                "region where the likelihood is flat and neither a Gaussian there nor draws "
                "weighed about it describe the posterior; use method='nuts'"))
    job.notes.extend(_prior_notes(samples, job.priors, job.infer))
    for k, d in enumerate(job.datasets):
        if d.sigma is None and not np.any(d.u):
            job.notes.append(_note(
                "no noise scale",
                f"experiment {k}: every reading is 0 and no `sigma` is given, so the data "
                "carry no noise scale: the unknown noise level's prior is set by the scene's "
                f"speed scale ({float(d.scene.speed_scale()):.3g} m/s); give `sigma` if known"))


# A posterior centre this many prior sd (in log) from the prior's is a prior-data conflict:
# a 1-in-15000 draw of the prior, or data (and units) that are not what the prior expects.
_CONFLICT_SD = 4.0

# A share of no-flow predictions strictly between these bounds means the draws straddle the
# threshold A_c (MAP: the mode is at the kink where the flow starts).
_RIGID_EDGE = 0.01
def _laplace_note(record) -> str:
    """The note on a Laplace approximation whose importance weights cannot be trusted."""
    if record["pareto_k"] != record["pareto_k"]:  # NaN: nothing could be weighed
        return (f"the Laplace approximation could not be checked: {record['reason']}; use "
                "method='nuts'")
    return (f"the Laplace approximation does not describe this posterior: "
            f"{record['reason']} (the posterior is skewed, bounded or flat on one side of "
            "the mode); use method='nuts' or calib.MAP(fallback='nuts')")


_NO_INFORMATION = 0.95  # posterior sd / prior sd (of log values) above this: nothing learned
_AT_BOUND = 0.02  # share of draws within a quarter sd of a prior bound: piled against it


def _log_prior_moments(prior) -> tuple[float, float, float]:
    """The mean and sd of the log of 4000 draws of `prior` (fixed key), and their median."""
    draws = np.asarray(prior.sample(jax.random.PRNGKey(12345), (4000,)))
    return (float(np.mean(np.log(draws))), float(np.std(np.log(draws))),
            float(np.median(draws)))


def prior_sd_out(prior, value) -> float:
    """How many prior sd (of the log, signed: + above) `value` lies from the prior's
    centre, as the prior-data conflict check measures it (`_prior_notes`)."""
    mean, sd, _ = _log_prior_moments(prior)
    return float((np.log(value) - mean) / sd) if sd > 0 and value > 0 else float("nan")


def _prior_notes(samples, priors, infer):
    """Notes on posteriors that the data did not move from the prior, or that the
    prior's support cuts off (both are prior-driven answers that look like results)."""
    notes = []
    for name in infer:
        draws = np.asarray(samples[name]).ravel()
        prior_mean, sd_prior, prior_median = _log_prior_moments(priors[name])
        sd_post = np.std(np.log(draws))
        shift = abs(np.mean(np.log(draws)) - prior_mean)
        if sd_post > _NO_INFORMATION * sd_prior and shift < 0.1 * sd_prior:
            notes.append(_note(
                "prior-dominated parameter", parameter=name, message=
                f"the data carry no information about {name}: its posterior is its prior "
                f"(sd {sd_post / sd_prior:.2f} of the prior's, same centre; the Fisher "
                "information is ~0, e.g. readings only where a boundary condition fixes "
                "the velocity)"))
            continue
        if shift > _CONFLICT_SD * sd_prior:
            notes.append(_note(
                "prior-data conflict", parameter=name, message=
                f"the posterior of {name} sits {shift / sd_prior:.0f} prior sd from the prior's "
                f"centre (median {np.median(draws):.3g} against {prior_median:.3g}): the "
                "data and the prior disagree (a prior-data conflict; M. Evans & H. Moshonov, "
                "Bayesian Analysis 1, 893, 2006); check the units of the readings and of the "
                "scene, or widen the prior if such values are physical"))
        support = priors[name].support
        sd = np.std(draws)
        for side in ("lower_bound", "upper_bound"):
            bound = getattr(support, side, None)
            if bound is None or not np.isfinite(float(np.asarray(bound))) or sd == 0:
                continue
            bound = float(np.asarray(bound))
            share = float(np.mean(np.abs(draws - bound) < 0.25 * sd))
            if share > _AT_BOUND:
                notes.append(_note(
                    "prior bound", parameter=name, message=
                    f"the posterior of {name} is piled against the prior's "
                    f"{side.split('_')[0]} bound {bound:g} ({share:.0%} of the draws within "
                    "a quarter sd of it): the prior, not the data, ends it there; widen the "
                    "prior if values beyond the bound are physical"))
    return notes


def _with_noise(programs, obs, values):
    """A point estimate with the unknown noise levels set to the residuals' rms (a noise
    model's own parameters at their starting values)."""
    values = programs.start_values(obs) | dict(values)
    names = [n for n in programs.supports if n not in programs.infer]
    if names:
        predictions = programs.predict(obs, {p: np.array([v]) for p, v in values.items()})
        for k, (o, (u, _, _, _)) in enumerate(zip(obs["data"], predictions, strict=True)):
            if "u_max" in o:
                keep = np.asarray(o["mask"])
                values[noise_site(k, len(obs["data"]))] = float(
                    np.sqrt(np.mean((np.asarray(u)[0] - np.asarray(o["u"]))[keep] ** 2)))
    return values
