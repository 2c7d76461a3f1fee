"""PINN forward solutions and point estimates of A (and mu_s, b) for the NGF model.

The paper's method (Zolfaghari & Jamali, "Non-local physics-informed neural networks
for forward and inverse solutions of granular flows", arXiv 2602.16081): a network
learns the fields from the equations; in its inverse form A is a trainable scalar
learned from velocity data alone. Built on the general `pinn` engine; the equations
and their scaling live in `calib._pinn.problems`.

Entry points: `pinn_forward(scene, params, ...) -> PinnSolution` and
`pinn_estimate(datasets, infer, known, ...) -> PinnEstimate`.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from typing import TypeGuard

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import pinn

from .._forward.params import DEFAULT_T0, Material, as_material
from .._forward.solution import Solution
from .._observations.data import Data
from .._scenes.boundary import LocalFluidity, conditions_key
from .._scenes.planar import Scene, check_scene
from .._solve import require_float64, solve
from .problems import Paper, PaperProblem, Reduced, ReducedProblem, as_formulation
from .problems import scene_scales as _scene_scales

_INFERABLE = ("A", "mu_s", "b")
_DEFAULT_INIT = dict(A=1.0, mu_s=0.3, b=1.0)


class PinnCollapseError(RuntimeError):
    """The PINN converged onto the trivial solution g = 0 (no flow), or the flow it
    found is orders of magnitude below the expected scale, or (raised by `calib.fit`)
    its inverse estimate ran to a corner the prior rules out."""


class PinnBranchError(PinnCollapseError):
    """The PINN settled on a flowing state that is not the physical one: a slow false
    branch of the stress-driven channel (its flow rate is far from the spectral
    solver's), or fields that do not fit the velocity data they were trained on. A
    subclass of `PinnCollapseError`, so one handler catches both failures."""


# ------------------------------------------------------------------------------ model

class NGFModel(eqx.Module):
    """What is trained: one set of fields per experiment, the trained material scalars
    (`pinn.Positive`) and the known ones (held fixed by a stop-gradient)."""

    parts: tuple
    scalars: dict
    known: dict

    def material(self) -> Material:
        known = {k: jax.lax.stop_gradient(v) for k, v in self.known.items()}
        values = {**known, **pinn.values(self.scalars)}
        return Material(A=values["A"], mu_s=values["mu_s"], b=values["b"], t0=values["t0"])


class _NGFTerm(eqx.Module):
    """One loss term of experiment `i`, as a module (a pytree the training steps take as
    an argument). The data are baked into each call's sampler, so every
    `pinn_estimate` call compiles its own training steps."""

    problem: ReducedProblem | PaperProblem
    i: int
    kind: str
    g_init: float = 0.0

    def __call__(self, model, x):
        p, part = self.problem, model.parts[self.i]
        if self.kind == "pde":
            return p.residual(part, model.material(), x)
        if self.kind == "bc":
            if isinstance(p, ReducedProblem):
                return p.wall_flux(part, x, model.material())
            return p.walls(part, x)
        if self.kind == "ic":
            return p.initial(part, self.g_init, x, model.material())
        if self.kind == "data":
            points, u, weight = x
            return weight * (p.velocity(part, points) - u) / p.scales.U
        if self.kind == "seed":
            return p.seed_residual(part, x, model.material())
        if self.kind == "wall_stress":
            # In noise units like the velocities' (their sigma over U): one reading of
            # each counts alike. Transients: the stress at the end of the window, as
            # `calib.fit` predicts it.
            value, sigma, factor = x
            t = p.scales.T if p.transient else None
            wall = p.scene.stress_wall
            return factor * (p.stress(part, model.material(), wall, t) - value) / sigma
        raise AssertionError(self.kind)


def _problem(formulation, scene, scales):
    cls = ReducedProblem if isinstance(formulation, Reduced) else PaperProblem
    if cls is PaperProblem and conditions_key(scene):
        raise ValueError(
            "calib.pinn: the paper formulation imposes no fluidity condition at the walls "
            "(its g follows from the stresses); a scene with `g_bottom` / `g_top` other than "
            "calib.ZeroFlux() needs formulation='reduced'")
    if scales.T is not None and any(isinstance(c, LocalFluidity)
                                    for c in (scene.g_bottom, scene.g_top)):
        raise NotImplementedError(
            "calib.pinn: a transient (`t`) with a calib.LocalFluidity() wall (`g_bottom` / "
            "`g_top`) is not supported: on the shear start-up (A = 0.97, t <= 50 t0, 2000 "
            "Adam + 8000 L-BFGS) the wall stress crosses yield late in the window, and with "
            "a trainable stress tau0(t) the training diverged (residual 6e11); with the "
            "wall's stress parametrised along the local rheology it missed the profiles by "
            "6-60 % of U depending on the start and the time sampling (zero flux: 0.17 %). "
            "Steady problems take it; for transients use calib.simulate(..., "
            "model='quasistatic').")
    return cls(scene, scales, formulation)


def _data_weight(formulation, problem, d):
    """The data term's weight: the formulation's, or (None) 1e-4 / (sigma / U)^2 clipped
    to [1, 100] (see `Reduced`)."""
    if formulation.w_data is not None:
        return float(formulation.w_data)
    if d.sigma is None:
        return 100.0
    relative = float(np.mean(d.sigma)) / problem.scales.U
    return float(np.clip(1e-4 / max(relative, 1e-300) ** 2, 1.0, 100.0))


def _loss(problems, formulation, g_inits, data):
    """Terms of every experiment: residual, walls, start (transients), data."""
    terms = {}
    for i, p in enumerate(problems):
        terms[f"pde{i}"] = pinn.Term(_NGFTerm(p, i, "pde"))
        terms[f"bc{i}"] = pinn.Term(_NGFTerm(p, i, "bc"), formulation.w_bc, "bc")
        if p.transient:
            terms[f"ic{i}"] = pinn.Term(_NGFTerm(p, i, "ic", g_inits[i]), formulation.w_ic,
                                        "ic")
        if data[i] is not None:
            w_data = _data_weight(formulation, p, data[i])
            terms[f"data{i}"] = pinn.Term(_NGFTerm(p, i, "data"), w_data, "data")
            if data[i].wall_stress is not None and isinstance(p, ReducedProblem):
                terms[f"stress{i}"] = pinn.Term(_NGFTerm(p, i, "wall_stress"), w_data,
                                                "data")
    return pinn.Loss(terms)


def _sampler(problems, data):
    fixed = {}
    for i, d in enumerate(data):
        if d is None:
            continue
        points = d.y[:, None] if d.t is None else np.stack([d.y, d.t], 1)
        weight = np.ones_like(d.u) if d.sigma is None else np.mean(d.sigma) / d.sigma
        fixed[f"data{i}"] = tuple(jnp.asarray(a) for a in (points, d.u, weight))
        if d.wall_stress is not None:
            U = problems[i].scales.U
            factor = 0.01 if d.sigma is None else float(np.mean(d.sigma)) / U
            fixed[f"stress{i}"] = (jnp.asarray(d.wall_stress), jnp.asarray(d.wall_stress_sigma),
                                   jnp.asarray(factor))

    def sample(key):
        keys = jax.random.split(key, len(problems))
        batch = dict(fixed)
        for i, (p, k) in enumerate(zip(problems, keys, strict=True)):
            batch.update({f"{name}{i}": v for name, v in p.sample(k).items()})
        return batch

    return sample


# --------------------------------------------------------------------------- results

@dataclasses.dataclass(frozen=True, eq=False)
class PinnSolution:
    """A trained forward PINN.

    Call `u(y)` / `u(y, t)` (and `g`, `tau`) for the fields [SI units] at heights y and
    times t (arrays of shape (len(y),) steady, (len(t), len(y)) transient). `info` is the
    engine's `pinn.TrainInfo` (loss history, steps, steps per second, why it stopped,
    what a `monitor` recorded); None in the solution a `monitor` sees while training.
    """

    scene: Scene
    params: dict
    formulation: str
    model: NGFModel
    problem: ReducedProblem | PaperProblem
    info: pinn.TrainInfo | None

    # `info` is None only in the solution a `monitor` sees during training.
    @property
    def wall_time(self) -> float:
        return math.nan if self.info is None else self.info.wall_time

    @property
    def iterations(self) -> int:
        return 0 if self.info is None else self.info.iterations

    @property
    def history(self) -> np.ndarray:
        return np.zeros(0) if self.info is None else self.info.history

    def _points(self, y, t):
        y = np.atleast_1d(np.asarray(y, float))
        if t is None:
            if self.problem.transient:
                raise ValueError("PinnSolution: this solution is transient; pass `t`")
            return y[:, None], (y.size,)
        t = np.atleast_1d(np.asarray(t, float))
        if not self.problem.transient:
            raise ValueError("PinnSolution: this solution is steady; pass t=None")
        T, Y = np.meshgrid(t, y, indexing="ij")
        return np.stack([Y.ravel(), T.ravel()], 1), (t.size, y.size)

    def u(self, y, t=None) -> np.ndarray:
        points, shape = self._points(y, t)
        part = self.model.parts[0]
        return np.asarray(_velocity(self.problem, part, jnp.asarray(points))).reshape(shape)

    def g(self, y, t=None) -> np.ndarray:
        points, shape = self._points(y, t)
        return np.asarray(_fluidity(self.problem, self.model.parts[0], jnp.asarray(points),
                                    self.model.material())).reshape(shape)

    def tau(self, y, t=None) -> np.ndarray:
        """Shear stress [Pa] (tau = -sigma_xy in the paper's variables)."""
        points, shape = self._points(y, t)
        return np.asarray(_stress(self.problem, self.model.parts[0], jnp.asarray(points),
                                  self.model.material())).reshape(shape)


@eqx.filter_jit
def _velocity(problem, part, points):
    return problem.velocity(part, points)


@eqx.filter_jit
def _fluidity(problem, part, points, material):
    if isinstance(problem, ReducedProblem):
        return jax.vmap(problem.fields(part, material))(points)[:, 1]
    x = jnp.concatenate([jnp.full_like(points[:, :1], problem.scales.H / 2), points], 1)
    return jax.vmap(lambda z: problem._fluidity(part[0], z))(x)


@eqx.filter_jit
def _stress(problem, part, points, material):
    if isinstance(problem, ReducedProblem):
        t = points[:, 1] if problem.transient else None
        return jax.vmap(lambda y, tt: problem.stress(part, material, y, tt))(
            points[:, 0], t if t is not None else jnp.zeros_like(points[:, 0]))
    x = jnp.concatenate([jnp.full_like(points[:, :1], problem.scales.H / 2), points], 1)
    return -jax.vmap(part[0])(x)[:, 5]


@dataclasses.dataclass(frozen=True, eq=False)
class PinnEstimate:
    """A PINN point estimate of material parameters.

    Attributes:
        estimate: the trained scalars, e.g. {"A": 0.8307}.
        wall_time: seconds of training (compilation included).
        iterations: optimiser steps (Adam + L-BFGS).
        history: total loss at every step (NumPy array).
        formulation: "reduced" or "paper".
        converged: True when training ended with finite, small residuals (every term
            below `1e-4`, i.e. ~1 % of its scale in root-mean-square), and none of them,
            on points no stage trained on (`info.parts_unseen`), above 1e-4 and 10x its
            value on the batch (a network fitted to its collocation points).
        message: why training stopped, and what the final loss was (and which terms
            are far larger on unseen points).
        gradient_ratios: {name: |dL/d log theta| / rms(network gradients)} at the start;
            a ratio below 1e-5 means the loss barely constrains that parameter.
        info: the engine's `pinn.TrainInfo`.
        solutions: one `PinnSolution` per dataset (the fields learned with the estimate).
    """

    estimate: dict
    wall_time: float
    iterations: int
    history: np.ndarray
    formulation: str
    converged: bool
    message: str
    gradient_ratios: dict
    info: pinn.TrainInfo
    solutions: tuple


# --------------------------------------------------------------------------- checks

def _check_budget(where, name, value):
    if isinstance(value, bool) or int(value) != value or value < 0:
        raise ValueError(f"{where}: `{name}` must be a non-negative integer, got {value!r}")
    return int(value)


def _collapsed(problem, part, material, where, hint):
    """Raise PinnCollapseError when the learned g (and u) is ~0 where flow is expected."""
    s = problem.scales
    y = np.linspace(0.0, s.H, 101)
    if problem.transient:
        t = np.linspace(0.0, s.T, 11)
        T, Y = np.meshgrid(t[-1:], y, indexing="ij")
        points = jnp.asarray(np.stack([Y.ravel(), T.ravel()], 1))
    else:
        points = jnp.asarray(y[:, None])
    u = np.asarray(_velocity(problem, part, points))
    g = np.asarray(_fluidity(problem, part, points, material))
    # The scene's own flow scale: its moving wall's speed (built into u, so a scene a wall
    # drives never fails this) or the expected speed of a body-force driven flow.
    flow = float(np.max(np.abs(u))) / s.U
    gmax = float(np.nanmax(g)) / s.g if np.isfinite(g).any() else 0.0
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(g))):
        raise PinnCollapseError(f"{where}: the PINN produced NaN/inf fields. {hint}")
    if gmax < 1e-3 or flow < 1e-3:
        raise PinnCollapseError(
            f"{where}: the PINN converged to the trivial solution g ~ 0 (no flow): max g "
            f"is {gmax:.1e} of its scale {s.g:.3g} 1/s and max |u| {flow:.1e} of "
            f"{s.U:.3g} m/s. g = 0 solves the NGF equations for every A, so this is no "
            f"answer. Either the scene has no flowing state for these parameters (check "
            f"with calib.solve, which reports NO_FLOW), or training fell onto the rigid "
            f"branch. {hint}")


def _spectral_seed(scene, material, shrink=0.8, tries=12):
    """A steady spectral solution (calib.solve) at `material`, or, where that state is
    rigid (A above the channel's critical A_c), at A lowered by `shrink` until it flows:
    nonlocal diffusion only stiffens a layer, so a smaller A always flows where any A
    does. Returns (solution, the A it was solved at)."""

    A = float(material.A)
    y = jnp.linspace(0.0, float(scene.H), 96)
    for _ in range(tries):
        params = dict(A=A, mu_s=float(material.mu_s), b=float(material.b),
                      t0=float(material.t0))
        sol = solve(scene, params, y, throw=False)
        if sol.ok and float(jnp.max(jnp.abs(sol.u))) > 0:
            return sol, A
        A *= shrink
    return None, A


def _flow_rate(problem, part):
    y = np.linspace(0.0, problem.scales.H, 401)
    u = np.asarray(_velocity(problem, part, jnp.asarray(y[:, None])))
    return float(np.sum((u[1:] + u[:-1]) / 2 * np.diff(y)))


def _check_branch(problem, part, material, where):
    """Raise PinnBranchError when a steady PINN of a scene no wall drives (a channel)
    has a flow rate that is not the spectral solver's. A stress-driven scene has,
    besides g = 0, slow states of small g where the fluidity equation is nearly linear
    and its relative residual barely depends on the amplitude of g: training from a
    poor guess can stall on one at a few per cent of the true speed with a residual
    that looks merely unconverged. A moving wall's speed fixes that amplitude."""
    if problem.scene.moving_wall or problem.transient:
        return
    ref, A = _spectral_seed(problem.scene, material, tries=1)
    if ref is None:
        return  # the spectral solver finds no flow; `_collapsed` judges the PINN
    y = np.asarray(ref.y)
    u = np.asarray(ref.u)
    q_ref = float(np.sum((u[1:] + u[:-1]) / 2 * np.diff(y)))
    q = _flow_rate(problem, part)
    if not abs(q / q_ref - 1) <= 0.1:
        raise PinnBranchError(
            f"{where}: the PINN settled on a false branch: its flow rate {q:.3e} m^2/s is "
            f"{q / q_ref:.1%} of the spectral solver's {q_ref:.3e} m^2/s (calib.solve). In "
            "the stress-driven channel slow states of small g nearly solve the fluidity "
            "equation. Seed the network from a spectral solution (`warm_start='spectral'`"
            ", or `warm_start=calib.solve(scene, params_guess, y)` at a guess of A), or "
            "raise `adam_steps`.")


def _check_data(problem, part, d, where):
    """The data misfit as a message when the learned velocity misses the data it was
    trained on by far more than their noise (else ""); raise PinnBranchError for a
    scene no wall drives (a channel), whose slow false branches make that misfit a wrong
    state, not merely an unconverged one, and the estimate meaningless."""
    points = d.y[:, None] if d.t is None else np.stack([d.y, d.t], 1)
    u = np.asarray(_velocity(problem, part, jnp.asarray(points)))
    scale = float(np.max(np.abs(d.u)))
    rms = float(np.sqrt(np.mean((u - d.u) ** 2)))
    noise = 0.0 if d.sigma is None else float(np.sqrt(np.mean(np.square(d.sigma))))
    if not rms > max(0.05 * scale, 3 * noise):
        return ""
    if not problem.scene.moving_wall:
        raise PinnBranchError(
            f"{where}: the learned velocity misses the data by {rms:.3e} m/s rms "
            f"({rms / scale:.1%} of their peak {scale:.3e} m/s): the fields settled on "
            "another branch (in a channel, a slow state of small g) or did not converge. "
            "Seed from a spectral solution (`warm_start='spectral'`), start A closer to "
            "the truth (`init`), or raise the budgets.")
    return f"; the velocity misses the data by {rms / scale:.1%} of their peak"


_HINT = ("Try: seed the network from the spectral solution, `warm_start=calib.solve(scene, "
         "params, y)` (pinn_forward), start A closer to the flowing regime (`init`, "
         "pinn_estimate), raise `adam_steps`, or change `seed`.")


def _pretrain(model, problems, targets, key, steps, progress):
    """Fit the fields to starting guesses (log g, u) before the physics: g = 0 solves
    the equations too, and a stress-driven flow started from a flat g falls onto it."""
    terms, batch = {}, {}
    for i, (p, target) in enumerate(zip(problems, targets, strict=True)):
        if target is None:
            continue
        terms[f"seed{i}"] = pinn.Term(_NGFTerm(p, i, "seed"), 1.0, "data")
        batch[f"seed{i}"] = tuple(jnp.asarray(a) for a in target)
    if not terms:
        return model
    paper = [p for p in problems if isinstance(p, PaperProblem)]
    if paper:
        # The paper network's g holds derivatives of its u: a fit to the guess needs
        # Adam at the paper's rate and a polish (benchmarks/pinn_diagnosis.py).
        adam, lbfgs, rate = 2000, paper[0].options.seed_lbfgs, 1e-3
    else:
        adam, lbfgs, rate = steps, 0, 1e-2
    model, _ = pinn.train(model, pinn.Loss(terms), lambda k: batch, key=key,
                          adam_steps=adam, lbfgs_steps=lbfgs, learning_rate=rate,
                          progress=progress)
    return model


def _train(where, problems, formulation, g_inits, data, known, infer, init, adam_steps,
           lbfgs_steps, seed, progress, learning_rate, tol, targets=None, stresses=None,
           monitor=None):
    key = jax.random.key(seed)
    keys = jax.random.split(key, len(problems) + 1)
    scalars = {k: pinn.Positive(init[k]) for k in infer}
    model = NGFModel(tuple(p.init(k) for p, k in zip(problems, keys[1:], strict=True)),
                     scalars, {k: jnp.asarray(v, float) for k, v in known.items()})
    for i, (p, tau0) in enumerate(zip(problems, stresses or [None] * len(problems),
                                      strict=True)):
        # A seed's wall stress starts the steady stress scalar tau0 of the reduced model.
        if tau0 is not None and isinstance(p, ReducedProblem) and not p.transient:
            model = eqx.tree_at(lambda m, i=i: m.parts[i][1], model,
                                pinn.Real(tau0, scale=p.scales.tau))
    targets = tuple(targets or [None] * len(problems))
    for i, target in enumerate(targets):
        if isinstance(target, _TrainedPart):
            model = eqx.tree_at(lambda m, i=i: m.parts[i], model,
                                _go_on_from(where, model.parts[i], target.part))
    targets = tuple(None if isinstance(t, _TrainedPart) else t for t in targets)
    if any(t is not None for t in targets):
        model = _pretrain(model, problems, targets, keys[0], 500, progress)
    loss = _loss(problems, formulation, g_inits, data)
    sample = _sampler(problems, data)
    ratios = {}
    if infer:
        ratios = pinn.gradient_ratios(model, loss, sample(keys[0]))
        ratios = {k: ratios[k] for k in infer}
        weak = {k: v for k, v in ratios.items() if v < 1e-5}
        if weak:
            listing = ", ".join(f"{k} ({v:.1e})" for k, v in weak.items())
            warnings.warn(
                f"{where}: the loss gradient with respect to {listing} is negligible next "
                "to the network's (ratio < 1e-5): the equation that carries it is tiny "
                "next to the other loss terms, so its estimate will not be "
                "trustworthy. Rescale (e.g. the default Reduced() scales g by the "
                "flow's own shear rate).", pinn.NegligibleGradientWarning, stacklevel=3)
    report = lambda m: pinn.values(m.scalars)  # noqa: E731
    rounds = formulation.rad_rounds if isinstance(formulation, Paper) else 0
    if rounds and lbfgs_steps:
        model, info = _train_rad(model, problems, loss, sample, keys[0], adam_steps,
                                 lbfgs_steps, rounds, learning_rate, tol, report, progress,
                                 monitor)
        return model, info, ratios
    model, info = pinn.train(model, loss, sample, key=keys[0], adam_steps=adam_steps,
                             lbfgs_steps=lbfgs_steps, learning_rate=learning_rate, tol=tol,
                             report=report, progress=progress, monitor=monitor)
    return model, info, ratios


# Candidates per residual point of a RAD batch (`Paper(rad_rounds=...)`).
_RAD_POOL = 8


def _rad_batch(model, problems, sample, key):
    """A fixed batch whose residual points ("pde{i}") are drawn by RAD from _RAD_POOL x
    as many candidates, at the current network; the other terms' points as `sample`'s."""
    keys = jax.random.split(key, _RAD_POOL + 1)
    batch = sample(keys[0])
    material = model.material()
    for i, p in enumerate(problems):
        name = f"pde{i}"
        pool = jnp.concatenate([sample(k)[name] for k in keys[1:]])
        r = _residual_sizes(p, model.parts[i], material, pool)
        batch[name] = pinn.residual_adaptive(jax.random.fold_in(key, i), pool, r,
                                             batch[name].shape[0])
    return batch


@eqx.filter_jit
def _residual_sizes(problem, part, material, x):
    return jnp.sqrt(jnp.mean(jnp.square(problem.residual(part, material, x)), axis=1))


def _train_rad(model, problems, loss, sample, key, adam_steps, lbfgs_steps, rounds,
               learning_rate, tol, report, progress, monitor):
    """Adam as usual, then L-BFGS in `rounds` rounds, each on a RAD batch drawn at the
    network it starts from; one `pinn.TrainInfo` for the whole run."""
    keys = jax.random.split(key, rounds + 1)
    infos = []
    if adam_steps:
        model, info = pinn.train(model, loss, sample, key=keys[0], adam_steps=adam_steps,
                                 lbfgs_steps=0, learning_rate=learning_rate, tol=tol,
                                 report=report, progress=progress, monitor=monitor)
        infos.append(info)
    per_round = [lbfgs_steps // rounds + (j < lbfgs_steps % rounds) for j in range(rounds)]
    for j, steps in enumerate(per_round):
        if not steps:
            continue
        batch = _rad_batch(model, problems, sample, keys[j + 1])
        model, info = pinn.train(model, loss, sample, key=keys[j + 1], adam_steps=0,
                                 lbfgs_steps=steps, tol=tol, report=report,
                                 progress=progress, lbfgs_batch=batch, monitor=monitor)
        infos.append(info)
    return model, _merged(infos)


def _merged(infos):
    """One TrainInfo of consecutive `pinn.train` runs: histories and monitored values
    joined (iterations counted over the whole run), the last run's terms and scalars."""
    monitored, done, seconds = [], 0, 0.0
    for info in infos:
        monitored += [(done + i, seconds + s, v) for i, s, v in info.monitored]
        done += info.iterations
        # Monitored seconds leave the monitor's own time out: continue from the last.
        seconds += info.monitored[-1][1] if info.monitored else info.wall_time
    last = infos[-1]
    rates = {}
    for info in infos:
        rates.update(info.steps_per_second)
    return dataclasses.replace(
        last, history=np.concatenate([info.history for info in infos]),
        adam_steps=sum(info.adam_steps for info in infos),
        lbfgs_steps=sum(info.lbfgs_steps for info in infos),
        steps_per_second=rates, monitored=tuple(monitored),
        wall_time=sum(info.wall_time for info in infos))


_WARM = "'auto', 'spectral', 'local', 'none', None or a steady calib.Solution"
_WARM_PAPER = ("'auto', 'none', None, 'reduced', a reduced-formulation PinnSolution, a "
               "calib.Solution or a paper-formulation PinnSolution to train on from")


@dataclasses.dataclass(frozen=True)
class _TrainedPart:
    """A trained paper network to go on training from (`warm_start` = a paper
    `PinnSolution`): taken as it is, with its own output scales and constraints, in place
    of a fresh network and its fit to a guess, and trained under the scales it was
    trained under (`_with_own_scales`)."""

    part: tuple
    scales: object


# The options that shape a paper network's inputs and outputs (its width and depth are
# checked through its arrays' shapes).
_NETWORK_FORM = ("periodic_x", "time_features", "time_map", "hard_ic", "hard_bc")


def _is_paper_solution(warm_start) -> TypeGuard[PinnSolution]:
    return isinstance(warm_start, PinnSolution) and warm_start.formulation == "paper"


def _with_own_scales(form, problems, targets):
    """Each problem whose network goes on training (`_TrainedPart`) rebuilt with the
    scales that network was trained under: a new guess of mu_s, say, would otherwise
    reweight its loss."""
    return tuple(_problem(form, p.scene, t.scales) if isinstance(t, _TrainedPart) else p
                 for p, t in zip(problems, targets, strict=True))


def _go_on_from(where, fresh, trained):
    """`trained` in place of the freshly initialised `fresh`, once their arrays agree in
    number and shape (the same width and depth; the inputs are `_NETWORK_FORM`'s)."""
    shapes = lambda part: [x.shape for x in jax.tree.leaves(eqx.filter(part, eqx.is_array))]  # noqa: E731
    if shapes(fresh) != shapes(trained):
        raise ValueError(f"{where}: a paper `warm_start` PinnSolution goes on training its "
                         "own network, so the formulation's network must have the same "
                         "width and depth (`Paper(width=..., depth=...)`) as the one it "
                         "was trained with")
    return trained


def _describe(warm_start):
    return repr(warm_start) if isinstance(warm_start, str) else type(warm_start).__name__


def _paper_target(where, warm_start, problem, material):
    """The (points, outputs, g) a paper network is pre-trained on (`PaperProblem.
    seed_target`), from a planar guess of the fields: "reduced" (the reduced PINN trained
    at `material`, a guess of the parameters in an inverse problem: scene knowledge and
    the equations only), a reduced `PinnSolution` of the same window, or a
    `calib.Solution` (steady for a steady problem; a transient one covering the window,
    whose times are used as they are)."""
    T = problem.scales.T
    if warm_start == "reduced":
        params = {k: float(getattr(material, k)) for k in ("A", "mu_s", "b", "t0")}
        # The reduced transient's budget of benchmarks/pinn.py (0.3 % of U on the shear
        # start-up); its steady state converges in far fewer L-BFGS steps.
        warm_start = pinn_forward(problem.scene, params, formulation="reduced", t=T,
                                  adam_steps=2000, lbfgs_steps=8000 if T else 3000,
                                  warm_start="auto", check_branch=False)
    key = jax.random.key(1)
    if _is_paper_solution(warm_start):
        # Going on from a trained paper network (e.g. a fit stopped at its budget). Its
        # output carries its scene (walls, pressure, scales) and its constraints.
        if warm_start.problem.scales.T != T or eqx.tree_equal(warm_start.scene,
                                                              problem.scene) is not True:
            raise ValueError(f"{where}: a paper-formulation PinnSolution goes on training "
                             f"only in the same scene and window (t = {T}), got one of a "
                             f"{type(warm_start.scene).__name__} at t = "
                             f"{warm_start.problem.scales.T}, or of other scene values")
        differ = [k for k in _NETWORK_FORM if getattr(warm_start.problem.options, k)
                  != getattr(problem.options, k)]
        if differ:
            raise ValueError(f"{where}: a paper-formulation PinnSolution goes on training "
                             "its own network, so the formulation's "
                             + ", ".join(f"`{k}`" for k in differ) + " must be its own: "
                             + ", ".join(f"{k}={getattr(warm_start.problem.options, k)!r}"
                                         for k in differ))
        return _TrainedPart(warm_start.model.parts[0], warm_start.problem.scales)
    if isinstance(warm_start, PinnSolution):
        if warm_start.formulation != "reduced" or warm_start.problem.scales.T != T:
            raise ValueError(f"{where}: a PinnSolution seeds the paper formulation only "
                             "when it is the reduced formulation's of the same window "
                             f"(t = {T}), got the {warm_start.formulation} formulation's "
                             f"at t = {warm_start.problem.scales.T}")
        y, t = problem.seed_grid()
        # The reduced transient is quasi-static: at full speed from t = 0.
        return problem.seed_target(y, t, warm_start.u(y, t), warm_start.g(y, t),
                                   warm_start.tau(y, t), key, start_up=True)
    if isinstance(warm_start, Solution):
        if (warm_start.t is None) != (T is None):
            kind = "steady" if T is None else "transient"
            raise ValueError(f"{where}: `warm_start` must be a {kind} calib.Solution for "
                             f"this {kind} problem")
        y, u, g, tau = (np.asarray(a) for a in (warm_start.y, warm_start.u, warm_start.g,
                                                 warm_start.tau))
        t = None
        if T is not None:
            t = np.asarray(warm_start.t)
            keep = (t > 0) & (t <= T * (1 + 1e-12))
            if not keep.any() or t.max() < T * (1 - 1e-9):
                raise ValueError(f"{where}: a transient `warm_start` must reach the end of "
                                 f"the window, t = {T}, got times up to {t.max()}")
            t, u, g, tau = t[keep], u[keep], g[keep], tau[keep]
        return problem.seed_target(y, t, u, g, tau, key,
                                   start_up=warm_start.model != "inertial")
    raise ValueError(f"{where}: `warm_start` for the paper formulation must be "
                     f"{_WARM_PAPER}, got {_describe(warm_start)}")


def _warm_target(where, warm_start, problem, material):
    """(target, tau0): the (points, log g / g_ref, u) a reduced network is pre-trained
    on and the wall stress tau(0) its stress starts from; (None, None) for no seed.

    "auto" is "spectral" for a steady channel (stress-driven: from a flat start its
    PINN falls onto g = 0) and no seed otherwise; "spectral" solves the steady state
    with calib.solve at `material` (a guess of the parameters in an inverse problem,
    with A lowered until it flows)."""
    if warm_start is None:
        warm_start = "none"
    if isinstance(warm_start, str) and warm_start not in ("auto", "spectral", "local",
                                                          "none", "reduced"):
        raise ValueError(f"{where}: `warm_start` must be {_WARM} (or, for the paper "
                         f"formulation, {_WARM_PAPER}), got {warm_start!r}")
    if warm_start == "auto":
        # A steady stress-driven flow (no wall drives it) falls onto g = 0 from a flat start.
        stress_driven = not problem.scene.moving_wall and not problem.transient
        warm_start = "spectral" if stress_driven and isinstance(problem, ReducedProblem) \
            else "none"
    if warm_start == "none":
        return None, None
    if isinstance(problem, PaperProblem):
        return _paper_target(where, warm_start, problem, material), None
    if warm_start == "reduced" or isinstance(warm_start, PinnSolution):
        raise ValueError(f"{where}: `warm_start` {_describe(warm_start)} seeds the paper "
                         "formulation; the reduced one takes " + _WARM)
    if warm_start == "local":
        return problem.local_guess(material), None
    if warm_start == "spectral":
        warm_start, _ = _spectral_seed(problem.scene, material)
        if warm_start is None:
            return None, None
    if isinstance(warm_start, Solution) and warm_start.t is None:
        y = np.asarray(warm_start.y)
        g = np.maximum(np.asarray(warm_start.g), 1e-12 * float(np.max(warm_start.g)))
        points = y[:, None] if not problem.transient else np.stack([y, 0 * y], 1)
        tau0 = float(problem.scene.stress_scalar(np.asarray(warm_start.tau)[0], y[0]))
        return (points, np.log(g / problem.scales.g), np.asarray(warm_start.u)), tau0
    raise ValueError(f"{where}: `warm_start` must be {_WARM}, got "
                     f"{type(warm_start).__name__}")


def _as_params(where, params):
    material = as_material(params, where="params")
    return {k: float(getattr(material, k)) for k in ("A", "mu_s", "b", "t0")}


# ------------------------------------------------------------------------ forward

def pinn_forward(scene, params, *, formulation="reduced", t=None, adam_steps: int = 2000,
                 lbfgs_steps: int = 3000, seed: int = 0, progress: bool = False,
                 learning_rate: float = 1e-3, tol: float = 0.0,
                 warm_start=None, check_branch: bool = True,
                 monitor=None) -> PinnSolution:
    """Solve the NGF model in a planar scene with a PINN (no data).

    Args:
        scene: a scene the PINN takes (`scene.pinn`: `calib.Shear`, `calib.Channel`).
        params: mapping with A, mu_s, b (and t0), or a `calib.Material`.
        formulation: "reduced" (default; outputs u, g), "paper" (the paper's 2D system)
            or a configured `Reduced(...)` / `Paper(...)`.
        t: None for the steady state; else the end of the time window [s] (a number, or
            times whose maximum is used) of a transient from g = g_init (quasi-static
            reduced model, whose initial fluidity is built into the output; the paper's
            formulation starts from rest). A start-up needs more L-BFGS steps than the
            default to meet `calib.simulate(..., model="quasistatic")` closely (budgets
            and errors: benchmarks/results/pinn.md).
        adam_steps, lbfgs_steps: the two training budgets (the paper: 10 000 Adam then
            L-BFGS).
        seed: PRNG seed of the initialisation and the collocation points.
        progress: print the loss terms and iterations per second as it trains.
        learning_rate: Adam's step (the paper: 1e-3).
        tol: stop early once the loss is below it.
        warm_start: fit the reduced network to a guess before the physics: a steady
            `calib.Solution` (a spectral solution, e.g. at a guess of A: from A = 0.3
            the channel's PINN still converges to the A = 0.48 state), "spectral"
            (calib.solve at `params`), "local" (the local rheology, A = 0: scene
            knowledge only), "auto" ("spectral" for a steady channel) or "none"/None
            (default). The stress-driven channel needs one: from a flat start its PINN
            falls onto g = 0 (raised as a collapse), and from "local" it settles on a
            slow false branch (raised as a `PinnBranchError`). The paper formulation
            takes "reduced" (the reduced PINN trained at `params` first, 2000 Adam +
            8000 L-BFGS for a start-up, then the paper network fitted to its u, the
            lithostatic P, sigma_xy = -tau and log g over 2000 Adam + 500 L-BFGS
            steps), a reduced `PinnSolution` of the same window or a `calib.Solution`
            (steady, or a transient that covers the window); "auto" is no seed there.
            A paper-formulation `PinnSolution` of the same scene and window is trained
            on from its network as it is, under its own scales (no fit to a guess; the
            formulation's width, depth, inputs and hard constraints must be its own): a
            run stopped at its budget goes on, with Adam's moments and L-BFGS's memory
            afresh.
            From a random start the paper's start-up settles far from the reference;
            the reduced seed puts it in the basin of the true start-up
            (benchmarks/pinn_diagnosis.py, benchmarks/results/pinn.md).
        check_branch: for a steady channel, compare the learned flow rate with the
            spectral solver's and raise `PinnBranchError` beyond 10 % (a false branch).
        monitor: `monitor(solution) -> {name: float}`, called with the `PinnSolution`
            so far (its `info` is None) after every chunk of 250 steps, e.g. the error
            against a reference; the values are in `solution.info.monitored`.

    Returns:
        `PinnSolution`.

    Raises:
        ValueError: bad arguments (the message names which).
        PinnCollapseError: training ended on g ~ 0 (no flow).
        PinnBranchError: (a `PinnCollapseError`) a steady channel's flow rate is more
            than 10 % off the spectral solver's: a false branch.
        NotImplementedError: a transient with a `calib.LocalFluidity()` wall (steady
            problems take it, as a hard constraint of the output).
    """
    where = "calib.pinn_forward"
    require_float64(where)
    check_scene(where, scene)
    scene.check_pinn(where)
    values = _as_params(where, params)
    form = as_formulation(formulation)
    adam_steps = _check_budget(where, "adam_steps", adam_steps)
    lbfgs_steps = _check_budget(where, "lbfgs_steps", lbfgs_steps)
    T = None
    if t is not None:
        T = float(np.max(np.asarray(t, float)))
        if not (math.isfinite(T) and T > 0):
            raise ValueError(f"{where}: `t` must end after 0, got {t!r}")
    material = as_material(values)
    scales = _scene_scales(scene, material, T, g_scale=getattr(form, "g_scale", None))
    problem = _problem(form, scene, scales)
    g_init = float(1e-2 * scene.g_scale())
    target, tau0 = _warm_target(where, warm_start, problem, material)
    (problem,) = _with_own_scales(form, (problem,), (target,))
    if monitor is not None and not callable(monitor):
        raise ValueError(f"{where}: `monitor` must be a function of a PinnSolution, got "
                         f"{type(monitor).__name__}")
    watch = None if monitor is None else (
        lambda m: monitor(PinnSolution(scene, values, form.name, m, problem, None)))
    model, info, _ = _train(where, (problem,), form, (g_init,), (None,), values, (), {},
                            adam_steps, lbfgs_steps, seed, progress, learning_rate, tol,
                            targets=(target,), stresses=(tau0,), monitor=watch)
    _collapsed(problem, model.parts[0], model.material(), where, _HINT)
    if check_branch:
        _check_branch(problem, model.parts[0], material, where)
    return PinnSolution(scene, values, form.name, model, problem, info)


# ------------------------------------------------------------------------ inverse

def pinn_estimate(datasets, infer=("A",), known: Mapping | None = None, *,
                  formulation="reduced", adam_steps: int = 2000, lbfgs_steps: int = 10000,
                  seed: int = 0, progress: bool = False, init: Mapping | None = None,
                  learning_rate: float = 3e-3, tol: float = 0.0,
                  warm_start="auto") -> PinnEstimate:
    """Point estimate of A (and optionally mu_s, b) by an inverse PINN.

    The parameters in `infer` become trainable positive scalars (log-parameterised)
    shared by one network per dataset; the loss adds each dataset's velocity misfit (and
    its wall stress, when measured) to the residuals of the equations. Identifiability
    is the model's (docs/model.md, "Four things", identifiability): one steady shear
    profile fixes A only given mu_s and b. Before training the gradient of the loss
    with respect to each trained scalar is compared with the network's; a negligible
    one is warned about
    (`pinn.NegligibleGradientWarning`) and recorded in `gradient_ratios`.

    Args:
        datasets: a `calib.Data` or a list of them (steady or transient, any scenes).
        infer: names among "A", "mu_s", "b" to learn.
        known: values of the others (A, mu_s, b not inferred; t0 defaults to 1e-3 s).
        formulation: "reduced", "paper", or a `Reduced(...)` / `Paper(...)`.
        adam_steps, lbfgs_steps: training budgets.
        seed: PRNG seed.
        progress: print loss terms, the current scalars and iterations per second.
        init: starting values of the inferred scalars (default A=1, mu_s=0.3, b=1).
        learning_rate, tol: Adam's step; stop early below this loss.
        warm_start: seed each reduced network before training: "auto" (default: a
            steady channel from the spectral solution at the starting guess — `init`
            and `known`, with A lowered until that state flows — and nothing else),
            "spectral" (every steady dataset so), "local", "none"/None, or a list of
            steady `calib.Solution`s, one per dataset. The guess is not the truth:
            the data pull the fields to their own branch, and a fit that still misses
            the data raises `PinnBranchError`. The paper formulation takes "reduced"
            (the reduced forward PINN at the starting guess, see `pinn_forward`) or
            one seed per dataset as there; "auto" is no seed. A paper-formulation
            `PinnSolution` (e.g. an earlier estimate's `solutions[i]`, stopped at its
            budget; in a list, one per dataset, for several) goes on training from its
            network, under the scales it was trained under, and from its scalars
            unless `init` gives them (Adam's moments and L-BFGS's memory start afresh;
            its scene, window and network form must be this problem's).

    Returns:
        `PinnEstimate`.

    Raises:
        ValueError: bad arguments (the message names which).
        PinnCollapseError: the learned flow collapsed onto g ~ 0.
        PinnBranchError: (a `PinnCollapseError`) a channel's learned velocity misses the
            data by more than 5 % of their peak (or three times their noise): a false
            branch. Elsewhere such a misfit only marks the estimate not converged.
        NotImplementedError: a transient dataset in a scene with a
            `calib.LocalFluidity()` wall.
    """
    where = "calib.pinn_estimate"
    require_float64(where)
    data = [datasets] if isinstance(datasets, Data) else list(datasets)
    if not data or not all(isinstance(d, Data) for d in data):
        raise ValueError(f"{where}: `datasets` must be a calib.Data or a non-empty list of "
                         "them")
    for d in data:
        d.scene.check_pinn(where)
    infer = (infer,) if isinstance(infer, str) else tuple(infer)
    bad = [k for k in infer if k not in _INFERABLE]
    if bad or not infer or len(set(infer)) != len(infer):
        raise ValueError(f"{where}: `infer` must be distinct names among {_INFERABLE}, got "
                         f"{infer!r}")
    known = dict(known or {})
    unknown = sorted(set(known) - set(_INFERABLE) - {"t0"})
    if unknown:
        raise ValueError(f"{where}: `known` has unknown keys {unknown}")
    clash = sorted(set(known) & set(infer))
    if clash:
        raise ValueError(f"{where}: {clash} are both in `infer` and in `known`")
    missing = [k for k in _INFERABLE if k not in infer and k not in known]
    if missing:
        raise ValueError(f"{where}: `known` must give {missing} (not inferred)")
    known.setdefault("t0", DEFAULT_T0)
    for k, v in known.items():
        if not (math.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"{where}: `known[{k!r}]` must be a finite positive number")
    init = dict(init or {})
    if set(init) - set(infer):
        raise ValueError(f"{where}: `init` has keys {sorted(set(init) - set(infer))} that "
                         "are not inferred")
    start = {k: float(init.get(k, _DEFAULT_INIT[k])) for k in infer}
    for k, v in start.items():
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{where}: `init[{k!r}]` must be a finite positive number")
    seeds = warm_start if isinstance(warm_start, list | tuple) else [warm_start] * len(data)
    if len(seeds) != len(data):
        raise ValueError(f"{where}: `warm_start` lists {len(seeds)} seeds for {len(data)} "
                         "datasets")
    # Going on from trained paper networks: from their scalars too, unless `init` says.
    carried = [w for w in seeds if _is_paper_solution(w)]
    if carried and not isinstance(warm_start, list | tuple) and len(data) > 1:
        raise ValueError(f"{where}: a paper PinnSolution as `warm_start` is one dataset's "
                         f"network; for {len(data)} datasets give a list, one per dataset")
    for k in (k for k in infer if k not in init and carried):
        values = {float(w.params[k]) for w in carried}
        if len(values) > 1:
            raise ValueError(f"{where}: the PinnSolutions in `warm_start` disagree on {k} "
                             f"({sorted(values)}); say where it starts with `init`")
        start[k] = values.pop()
    form = as_formulation(formulation)
    adam_steps = _check_budget(where, "adam_steps", adam_steps)
    lbfgs_steps = _check_budget(where, "lbfgs_steps", lbfgs_steps)
    if not isinstance(form, Reduced) and any(d.wall_stress is not None for d in data):
        raise ValueError(f"{where}: the paper formulation has no wall-stress term; a "
                         "measured wall stress needs formulation='reduced' (nothing is "
                         "dropped silently)")

    guess = as_material({**known, **start})
    problems, g_inits = [], []
    for d in data:
        T = None if d.t is None else float(np.max(d.t))
        if T is not None and not T > 0:
            raise ValueError(f"{where}: a transient dataset must have times after 0")
        scales = _scene_scales(d.scene, guess, T, u_data=d.u,
                               g_scale=getattr(form, "g_scale", None))
        problems.append(_problem(form, d.scene, scales))
        g_inits.append(float(1e-2 * d.scene.g_scale()))
    for d in data:
        if not float(np.max(np.abs(d.u))) > 0:
            raise PinnCollapseError(
                f"{where}: a dataset shows no flow (u = 0 everywhere): g = 0 fits it for "
                "every A, so it bounds A (e.g. above a channel's critical A_c) but gives a "
                "point estimate nothing to fit. Use calib.fit, whose likelihood handles "
                "no-flow data.")
    if "A" in infer and "A" not in init and not carried:
        # A default start above a channel's critical A_c is a rigid state (a scene that
        # can stop): start A where the seed flows (lowered by 0.8 until it does), so
        # fields and A agree.
        for w, d in zip(seeds, data, strict=True):
            if w in ("auto", "spectral") and d.scene.can_stop and d.t is None:
                flowing, A_flow = _spectral_seed(d.scene, guess)
                # No flowing state within the tries: keep the start (no seed follows).
                if flowing is not None and A_flow < start["A"]:
                    start["A"] = A_flow
                    guess = as_material({**known, **start})
    warm = [_warm_target(where, w, p, guess) for w, p in zip(seeds, problems, strict=True)]
    problems = list(_with_own_scales(form, problems, [w[0] for w in warm]))
    model, info, ratios = _train(where, tuple(problems), form, tuple(g_inits), tuple(data),
                                 known, infer, start, adam_steps, lbfgs_steps, seed,
                                 progress, learning_rate, tol,
                                 targets=tuple(w[0] for w in warm),
                                 stresses=tuple(w[1] for w in warm),
                                 monitor=lambda m: pinn.values(m.scalars))
    hint = _HINT
    misfit = ""
    for p, part, d in zip(problems, model.parts, data, strict=True):
        _collapsed(p, part, model.material(), where, hint)
        misfit += _check_data(p, part, d, where)
    estimate = {k: float(v) for k, v in pinn.values(model.scalars).items()}
    finite = np.isfinite(info.loss) and all(np.isfinite(v) for v in estimate.values())
    converged, message = _verdict(info, finite, misfit)
    params = {**known, **estimate}
    solutions = tuple(PinnSolution(d.scene, params, form.name, _single(model, i), p, info)
                      for i, (d, p) in enumerate(zip(data, problems, strict=True)))
    return PinnEstimate(estimate, info.wall_time, info.iterations, info.history, form.name,
                        converged, message, ratios, info, solutions)


def _verdict(info, finite, misfit):
    """(converged, message) of a trained estimate: finite, every residual term on its
    batch below 1e-4, no misfit to the readings, and none far larger off the batch."""
    # The data terms are judged by `_check_data` against the noise; a perfect fit of noisy
    # data leaves them near (sigma / U)^2, which may exceed 1e-4.
    residuals = [v for k, v in info.parts.items() if not k.startswith(("data", "stress"))]
    on_batch = bool(finite and max(residuals, default=0.0) < 1e-4 and not misfit)
    fitted_to_batch = _fitted_to_batch(info)
    message = (f"{info.stopped}; final loss {info.loss:.3e} after {info.adam_steps} Adam + "
               f"{info.lbfgs_steps} L-BFGS steps" + misfit + fitted_to_batch
               # A network fitted to its batch has its own advice (more points), not this.
               + ("" if on_batch else " (not converged: a residual term is above 1e-4; "
                  "raise the budgets)"))
    return on_batch and not fitted_to_batch, message


def _fitted_to_batch(info, factor=10.0, floor=1e-4):
    """A note on every residual term that, on points no stage trained on
    (`TrainInfo.parts_unseen`), is above `floor` and `factor` x its value on L-BFGS's
    fixed batch: a network that fits its collocation points, not the equations between
    them (benchmarks/results/pinn_channel_seed.md: the paper network's channel, 0.037
    on its 256 points against 1.4e4 on fresh ones). "" when there is none."""
    worse = {k: (v, info.parts[k]) for k, v in info.parts_unseen.items()
             if not k.startswith(("data", "stress", "seed")) and k in info.parts
             and v > max(floor, factor * info.parts[k])}
    if not worse:
        return ""
    listing = ", ".join(f"{k} {v:.2g} (on its batch {b:.2g})" for k, (v, b) in worse.items())
    return (f"; on points it never trained on, the residual is far larger: {listing}. The "
            "network fits its collocation points, not the equations between them: raise "
            "the formulation's `n_collocation`")


def _single(model, i):
    """The model restricted to experiment i (for a PinnSolution)."""
    return NGFModel((model.parts[i],), model.scalars, model.known)


__all__ = ["PinnBranchError", "PinnCollapseError", "PinnEstimate", "PinnSolution", "Paper",
           "Reduced", "pinn_estimate", "pinn_forward"]
