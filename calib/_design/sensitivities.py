"""Predictions and sensitivities of planned experiments at every draw of a belief.

`calib.design` needs, for each candidate and each draw, the predicted observations (the
velocities at the positions read, the wall stress) and their Jacobian with respect to
the log parameters, together with the solver's status. The forward model is the fits':
`Experiment.predict` (`calib._observations.experiments`), through the same compiled solvers
(`calib._forward.models.solve_compiled`), with steady derivatives from the implicit function
theorem (`calib._forward.newton`) and transient ones in diffrax's forward mode; the Jacobian is
`jax.jacfwd` of it, the value coming with the Jacobian (`has_aux`), so one solve per
draw serves both.

Candidates of one *shape* share one compiled program: the scene's type and wall
conditions and the model are baked in (`Experiment.key`); the scene's settings (wall
speed, pressure, gap, driving force, ...), the positions, the times and the material
values are arguments, padded to the group's largest sizes. Draws are mapped over in
turn (`lax.map`: a batched Newton iteration would run every member as long as the
slowest, and the rigid channel draws take many steps), in chunks of a fixed size (one
program serves any number of draws) and, with several JAX devices
(`XLA_FLAGS=--xla_force_host_platform_device_count=2` on a 2-core CPU), split over the
devices.
"""

from __future__ import annotations

import hashlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .._forward.aot import compile_program
from .._forward.caches import register_cache
from .._forward.params import material
from .._observations.experiments import Experiment


def shape_key(exp: Experiment) -> tuple:
    """What a compiled program of this experiment bakes in, less its padded sizes:
    candidates of one shape key share a program, their values padded to the group's
    largest sizes (`group_sizes`)."""
    return exp.key()[:-1]


def group_sizes(experiments) -> tuple:
    """The padded sizes that fit every experiment of a group (elementwise largest)."""
    return tuple(int(max(sizes)) for sizes in zip(*(e.sizes() for e in experiments),
                                                  strict=True))


# The compiled programs of this process, by everything they bake in (a later design of
# the same shapes compiles nothing). Executables are large and a process has a limit on
# memory maps: keep a few (`calib.clear_caches` frees them).
_PROGRAMS: dict = {}
register_cache(_PROGRAMS.clear)
_CACHE_SIZE = 16
CHUNK = 32  # draws per device and call


class Evaluator:
    """Runs the compiled prediction and sensitivity programs, per candidate shape, and
    measures the compile time (`compile_seconds`) apart from the solves'."""

    def __init__(self):
        self.compile_seconds = 0.0
        self.solve_seconds = 0.0

    def _program(self, kind: str, exp: Experiment, names: tuple, known: dict, args):
        devices = _devices(exp)
        shapes = tuple((np.shape(a), str(a.dtype)) for a in jax.tree.leaves(args))
        key = (kind, shape_key(exp), names, tuple(sorted(known)), shapes, devices)
        if key in _PROGRAMS:
            return _PROGRAMS[key]
        start = time.perf_counter()

        def one(known, arrays, logs):
            def observe(logs):
                mat = material(dict(zip(names, jnp.exp(logs), strict=True)), known)
                u, tau, ok, status = exp.predict(mat, None, arrays)
                out = jnp.append(u, tau)
                return out, (out, ok, status)

            if kind == "predict":
                out, (_, ok, status) = observe(logs)
                return out, ok, status
            jac, (out, ok, status) = jax.jacfwd(observe, has_aux=True)(logs)
            return out, jac, ok, status

        def over_draws(known, arrays, logs):
            return jax.lax.map(lambda x: one(known, arrays, x), logs)

        fn, split = over_draws, {}
        if devices > 1:
            mesh = jax.make_mesh((devices,), ("draw",),
                                 axis_types=(jax.sharding.AxisType.Auto,),
                                 devices=jax.local_devices()[:devices])
            fn = jax.shard_map(over_draws, mesh=mesh,
                               in_specs=(PartitionSpec(),) * 2 + (PartitionSpec("draw"),),
                               out_specs=PartitionSpec("draw"), check_vma=False)
            # Compiled (and, from the store, loaded) on the same mesh: an export made
            # for several devices cannot run in a one-device context.
            whole, draws = NamedSharding(mesh, PartitionSpec()), NamedSharding(
                mesh, PartitionSpec("draw"))
            split = dict(mesh=mesh, in_shardings=(whole, whole, draws), out_shardings=draws)
        tag = hashlib.sha256(repr(key).encode()).hexdigest()
        compiled, _ = compile_program(fn, args, tag=f"design/{tag}", **split)
        if len(_PROGRAMS) >= _CACHE_SIZE:
            _PROGRAMS.pop(next(iter(_PROGRAMS)))
        _PROGRAMS[key] = compiled
        self.compile_seconds += time.perf_counter() - start
        return compiled

    def run(self, kind: str, exp: Experiment, sizes: tuple, names: tuple, known: dict,
            log_draws: np.ndarray):
        """`kind` "predict": (observations (draws, readings + 1), ok, status);
        "sensitivity": (observations, Jacobian (draws, readings + 1, parameters), ok,
        status), as NumPy arrays. The observations are the readings' velocities, then
        the wall stress at `scene.stress_wall`; `sizes` the padded sizes of the group's
        program (`group_sizes`)."""
        n = log_draws.shape[0]
        # Draws go in chunks of a fixed size, so that one program serves any number of
        # them; the last chunk is filled up with copies of the last draw.
        per_call = CHUNK * _devices(exp)
        pad = -n % per_call
        logs = np.concatenate([log_draws, np.repeat(log_draws[-1:], pad, axis=0)])
        fixed = ({p: jnp.asarray(v, dtype=float) for p, v in known.items()},
                 exp.arrays(sizes))
        program = self._program(kind, exp, names, known, fixed + (jnp.asarray(
            logs[:per_call]),))
        start = time.perf_counter()
        parts = [program(*fixed, jnp.asarray(logs[i:i + per_call]))
                 for i in range(0, logs.shape[0], per_call)]
        parts = jax.block_until_ready(parts)
        self.solve_seconds += time.perf_counter() - start
        out = [np.concatenate([np.asarray(p[j]) for p in parts])[:n]
               for j in range(len(parts[0]))]
        readings = len(exp.data)
        rows = np.r_[np.arange(readings), out[0].shape[1] - 1]  # the readings, the wall
        out[0] = out[0][:, rows]
        if kind == "sensitivity":
            out[1] = out[1][:, rows]
        return tuple(out)


def _devices(exp: Experiment) -> int:
    """Devices the draws are split over: all local ones, but one for a transient, whose
    forward-mode derivatives through diffrax's implicit steps fail to trace when split
    (lineax "pytree does not match out_structure", as under `calib.fit`'s pmap)."""
    return 1 if exp.transient else jax.local_device_count()
