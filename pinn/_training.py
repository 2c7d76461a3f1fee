"""Training: Adam with resampled collocation points, then L-BFGS on a fixed set.

Each optimiser step is a pure function `step(params, state, batch) -> (params, state,
loss)`; `train` runs them in compiled chunks (`jax.lax.scan` under `eqx.filter_jit`), so
Python only sees one call per chunk, where it records the history, prints progress and
checks the stopping rules. This two-stage schedule is the common PINN practice (Adam
finds the basin, quasi-Newton converges in it; e.g. Markidis, Front. Big Data 4 (2021)).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._losses import Loss


@dataclasses.dataclass(frozen=True)
class TrainInfo:
    """What `train` did.

    Attributes:
        history: total loss at every step (Adam then L-BFGS), a NumPy array.
        adam_steps, lbfgs_steps: steps taken in each stage.
        wall_time: seconds spent in `train`, compilation (and any `monitor`) included.
        steps_per_second: {"adam": ..., "lbfgs": ...}, excluding each stage's first
            (compiling) chunk when there was more than one.
        parts: the loss terms at the end, {name: mean square}, on L-BFGS's fixed batch.
        parts_unseen: the same terms at the end on a batch no stage trained on (`sample`
            at a key of its own). L-BFGS fits one fixed set of points: a residual term
            far above its `parts` value here is a network that fits its collocation
            points, not the equations between them (raise the points per batch).
        scalars: the reported scalars at the end ({} without a `report`).
        stopped: why training stopped.
        monitored: (iteration, seconds, {name: value}) after every chunk, from the
            `monitor` given to `train` (seconds: training time so far, the monitor's own
            time left out); () without one.
    """

    history: np.ndarray
    adam_steps: int
    lbfgs_steps: int
    wall_time: float
    steps_per_second: dict
    parts: dict
    scalars: dict
    stopped: str
    monitored: tuple = ()
    parts_unseen: dict = dataclasses.field(default_factory=dict)

    @property
    def iterations(self) -> int:
        return self.adam_steps + self.lbfgs_steps

    @property
    def loss(self) -> float:
        return float(self.history[-1]) if self.history.size else math.nan


@functools.lru_cache(maxsize=32)
def _adam(learning_rate):
    # One object per setting: a fresh optax transformation is a new static argument
    # of the compiled chunk, and would recompile it on every call of `train`.
    return optax.adam(learning_rate)


@functools.lru_cache(maxsize=8)
def _lbfgs(memory_size):
    return optax.lbfgs(memory_size=memory_size)


def _strong(tree):
    """Optimiser states start with weakly typed scalars that become strongly typed after
    one step, which would compile every chunk twice; fix their types up front."""
    return jax.tree.map(lambda x: jnp.array(x, dtype=jnp.asarray(x).dtype)
                        if eqx.is_array_like(x) else x, tree)


def _check_count(name, n):
    if int(n) != n or n < 0:
        raise ValueError(f"pinn.train: `{name}` must be a non-negative integer, got {n!r}")
    return int(n)


@eqx.filter_jit
def _adam_chunk(params, static, opt_state, key, loss, sample, optimizer, n):
    """n Adam steps, each on freshly sampled points."""

    def step(carry, key):
        params, opt_state = carry
        value_fn = lambda p: loss(eqx.combine(p, static), sample(key))[0]  # noqa: E731
        value, grads = jax.value_and_grad(value_fn)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (eqx.apply_updates(params, updates), opt_state), value

    (params, opt_state), values = jax.lax.scan(step, (params, opt_state),
                                               jax.random.split(key, n))
    return params, opt_state, values


@eqx.filter_jit
def _lbfgs_chunk(params, static, opt_state, batch, loss, optimizer, n):
    """n L-BFGS steps on one fixed batch (its line search compares losses, so the
    function must not change within a step)."""
    value_fn = lambda p: loss(eqx.combine(p, static), batch)[0]  # noqa: E731
    value_and_grad = optax.value_and_grad_from_state(value_fn)

    def step(carry, _):
        params, opt_state = carry
        value, grads = value_and_grad(params, state=opt_state)
        updates, opt_state = optimizer.update(grads, opt_state, params, value=value,
                                              grad=grads, value_fn=value_fn)
        return (eqx.apply_updates(params, updates), opt_state), value

    (params, opt_state), values = jax.lax.scan(step, (params, opt_state), None, length=n)
    return params, opt_state, values


@eqx.filter_jit
def _parts(model, loss, batch):
    return loss(model, batch)


def _format(stage, done, total, value, parts, scalars, rate):
    terms = ", ".join(f"{k} {float(v):.2e}" for k, v in parts.items())
    named = "".join(f"  {k}={float(v):.6g}" for k, v in scalars.items())
    return (f"[pinn] {stage:5s} {done:6d}/{total:<6d} loss {value:.3e} ({terms}){named}"
            f"  {rate:.0f} it/s")


def train(model, loss: Loss, sample: Callable, *, key, adam_steps: int = 2000,
          lbfgs_steps: int = 1000, learning_rate=1e-3, tol: float = 0.0, ftol: float = 1e-13,
          chunk: int = 250, report: Callable | None = None, progress: bool = False,
          lbfgs_batch: dict | None = None, memory_size: int = 20,
          monitor: Callable | None = None):
    """Train a PINN: Adam on resampled points, then L-BFGS on a fixed set.

    Args:
        model: any equinox pytree; its inexact arrays are trained (networks, `Positive`
            and `Real` scalars). Freeze something by keeping it out of the model.
        loss: the `Loss`.
        sample: `sample(key) -> batch`, the points (and data) of every term.
        key: PRNG key (keyword only): the same key gives the same run.
        adam_steps, lbfgs_steps: budgets of the two stages (0 skips a stage).
        learning_rate: Adam's step (a float or an optax schedule).
        tol: stop as soon as the loss is below this (early stopping).
        ftol: L-BFGS stops when a chunk lowers the loss by less than `ftol` times it.
        chunk: steps per compiled call, and between progress lines.
        report: `report(model) -> {name: value}` of scalars to print and record (e.g. A).
        progress: print a line per chunk (loss terms, scalars, iterations per second).
        lbfgs_batch: the fixed batch of L-BFGS (default: `sample` at a key split from `key`).
        memory_size: L-BFGS history length.
        monitor: `monitor(model) -> {name: float}`, called after every chunk (e.g. the
            error against a reference solution); recorded in `TrainInfo.monitored`.

    Returns:
        (trained model, `TrainInfo`).

    Raises:
        ValueError: a negative budget or a bad `chunk`/`tol`.
    """
    adam_steps = _check_count("adam_steps", adam_steps)
    lbfgs_steps = _check_count("lbfgs_steps", lbfgs_steps)
    chunk = _check_count("chunk", chunk)
    if chunk == 0:
        raise ValueError("pinn.train: `chunk` must be positive")
    if not tol >= 0:
        raise ValueError(f"pinn.train: `tol` must be non-negative, got {tol}")
    report = report or (lambda m: {})
    start = time.perf_counter()
    params, static = eqx.partition(model, eqx.is_inexact_array)
    adam_key, lbfgs_key = jax.random.split(key)
    # Folded in rather than split off, so the two stages keep the keys they always had;
    # a large number, as fold_in(key, 1) gave split(key)[1] exactly: L-BFGS's own batch.
    unseen_key = jax.random.fold_in(key, 2**31 - 1)
    history, rates, monitored = [], {}, []
    monitor_time = [0.0]
    stopped = "budget exhausted"
    done = {"adam": 0, "lbfgs": 0}

    def finished(values, stage):
        """Record a chunk; return a reason to stop, or None."""
        values = np.asarray(values)
        bad = ~np.isfinite(values)
        if bad.any():
            history.append(values[:np.argmax(bad)])
            return f"{stage}: the loss became NaN/inf (lower the learning rate or rescale)"
        history.append(values)
        if values[-1] <= tol:
            return f"loss {values[-1]:.3e} <= tol {tol:g}"
        return None

    def run_stage(stage, total, run, report_batch):
        nonlocal params, stopped
        if total == 0 or stopped not in ("budget exhausted",):
            return
        chunks, times = 0, []
        while done[stage] < total:
            n = min(chunk, total - done[stage])
            t0 = time.perf_counter()
            new_params, values = run(params, n)
            values = jax.block_until_ready(values)
            times.append((n, time.perf_counter() - t0))
            chunks += 1
            reason = finished(values, stage)
            if reason is not None and "NaN" in reason:
                stopped = reason  # keep the last finite parameters
                done[stage] += len(history[-1])
                break
            params = new_params
            done[stage] += n
            if monitor is not None:
                t_mon = time.perf_counter()
                trained_for = t_mon - start - monitor_time[0]
                values_now = {k: float(v) for k, v in
                              monitor(eqx.combine(params, static)).items()}
                monitor_time[0] += time.perf_counter() - t_mon
                monitored.append((done["adam"] + done["lbfgs"], trained_for, values_now))
            if progress:
                model_now = eqx.combine(params, static)
                _, parts = _parts(model_now, loss, report_batch)
                steady = times[1:] or times
                rate = sum(k for k, _ in steady) / sum(s for _, s in steady)
                print(_format(stage, done[stage], total, float(values[-1]), parts,
                              report(model_now), rate), flush=True)
            if reason is not None:
                stopped = reason
                break
            if stage == "lbfgs" and len(values) > 1:
                drop = float(values[0] - values[-1])
                if 0 <= drop <= ftol * abs(float(values[0])):
                    stopped = f"lbfgs: the loss stopped decreasing (relative drop < {ftol:g})"
                    break
        steady = times[1:] or times
        rates[stage] = sum(k for k, _ in steady) / max(sum(s for _, s in steady), 1e-12)

    # --- Adam, fresh points every step
    optimizer = _adam(learning_rate) if isinstance(learning_rate, float | int) else \
        optax.adam(learning_rate)
    opt_state = [_strong(optimizer.init(params))]
    keys = iter(jax.random.split(adam_key, max(1, -(-adam_steps // chunk))))

    def adam_run(p, n):
        p, opt_state[0], values = _adam_chunk(p, static, opt_state[0], next(keys), loss,
                                              sample, optimizer, n)
        return p, values

    run_stage("adam", adam_steps, adam_run, sample(adam_key))

    # --- L-BFGS, one fixed set of points
    batch = lbfgs_batch if lbfgs_batch is not None else sample(lbfgs_key)
    lbfgs = _lbfgs(memory_size)
    lstate = [_strong(lbfgs.init(params))]

    def lbfgs_run(p, n):
        p, lstate[0], values = _lbfgs_chunk(p, static, lstate[0], batch, loss, lbfgs, n)
        return p, values

    run_stage("lbfgs", lbfgs_steps, lbfgs_run, batch)

    model = eqx.combine(params, static)
    _, parts = _parts(model, loss, batch)
    _, unseen = _parts(model, loss, sample(unseen_key))
    info = TrainInfo(
        history=np.concatenate(history) if history else np.zeros(0),
        adam_steps=done["adam"], lbfgs_steps=done["lbfgs"],
        wall_time=time.perf_counter() - start, steps_per_second=rates,
        parts={k: float(v) for k, v in parts.items()},
        scalars={k: float(v) for k, v in report(model).items()}, stopped=stopped,
        monitored=tuple(monitored), parts_unseen={k: float(v) for k, v in unseen.items()})
    return model, info


def evaluate(model, loss: Loss, batch: dict):
    """(total, {name: mean square}) of the loss at a batch, compiled."""
    total, parts = _parts(model, loss, batch)
    return float(total), {k: float(v) for k, v in parts.items()}

