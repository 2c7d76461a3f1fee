"""Public forward-solve entry points: `solve`, `simulate`, `choose_model`."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._forward.aot import repairing_compilation_cache
from ._forward.models import (
    MODELS,
    Inertial,
    QuasiStatic,
    Steady,
    as_arrays,
    choose,
    solve_compiled,
)
from ._forward.params import as_material
from ._forward.solution import Solution
from ._forward.status import MESSAGES, SolverError, Status, raise_if_failed
from ._scenes.planar import check_scene
from ._validate import finite_scalar, finite_vector, is_concrete

Model = Steady | QuasiStatic | Inertial


def require_float64(where):
    """The spectral solvers need float64: refuse to run silently in float32."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            f"{where} needs float64. Call jax.config.update('jax_enable_x64', True) in your "
            "entry point before creating any JAX array.")


def _check_scene(where, scene):
    check_scene(where, scene)


def _check_positions(where, scene, y):
    # The scene checks its own positions (shape (n, scene.dim), inside the scene).
    return jnp.asarray(scene.check_positions(where, "y", y), dtype=float)


def _check_times(where, t):
    t = finite_vector(where, "t", t)
    if is_concrete(t):
        if np.min(t) < 0.0:
            raise ValueError(f"{where}: `t` must be non-negative, got min {np.min(t):g}")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError(f"{where}: `t` must be strictly increasing")
        if t[-1] <= 0.0:
            raise ValueError(f"{where}: `t` must end after 0")
    return jnp.asarray(t, dtype=float)


def choose_model(scene, params, t=None) -> tuple[Model, str]:
    """The least model a scene needs (docs/model.md, "Which model a scene needs"), and why.

    Steady when `t` is None. For a transient, a steady solve measures how fast momentum
    relaxes across the layer, t_m = rho H int_0^H g / P dy (the NGF viscosity P / g in
    series), against the fluidity time t_f = t0 / mu_s: the quasi-static model when
    t_m < 0.1 t_f, else the inertial one. Steady velocities do not depend on inertia at
    all (planar flow has no convective term). Needs concrete (not traced) parameters.

    Returns:
        (model object, a sentence with the numbers behind the choice).
    """
    require_float64("calib.choose_model")
    _check_scene("calib.choose_model", scene)
    material = as_material(params)
    if t is not None:
        t = _check_times("calib.choose_model", t)
    if any(not is_concrete(x) for x in jax.tree.leaves((scene, material))):
        raise ValueError("calib.choose_model: `model='auto'` needs concrete parameters; "
                         "inside jit/vmap pass `model='steady'`, 'quasistatic' or 'inertial'")
    return choose(scene, material, t)


def _as_model(where, model, scene, material, t):
    if isinstance(model, str):
        if model == "auto":
            if t is None:
                return Steady(), "auto: t is None, so the steady model"
            if any(not is_concrete(x) for x in jax.tree.leaves((scene, material, t))):
                raise ValueError(f"{where}: `model='auto'` needs concrete parameters and times "
                                 "to choose; inside jit/vmap pass model='steady', "
                                 "'quasistatic' or 'inertial'")
            m, reason = choose(scene, material, t)
            return m, "auto: " + reason
        if model not in MODELS:
            raise ValueError(f"{where}: `model` must be 'auto', 'steady', 'quasistatic' or "
                             f"'inertial', got {model!r}")
        return MODELS[model](), f"requested: {model}"
    if not isinstance(model, Steady | QuasiStatic | Inertial):
        raise ValueError(f"{where}: `model` must be a string or calib.Steady/QuasiStatic/"
                         f"Inertial, got {type(model).__name__}")
    return model, f"requested: {model.name}"


def solve(scene, params, y, t=None, *, model: str | Model = "auto", g_init=None,
          throw=True) -> Solution:
    """Solve the NGF model in a scene and return every field.

    Args:
        scene: any registered scene (`calib.Shear`, `calib.Channel`, `calib.Couette`,
            `calib.Incline`, `calib.Chute`).
        params: mapping with keys "A", "mu_s", "b" and optionally "t0" (default 1e-3 s).
        y: the n positions [m] where the fields are returned, an (n, scene.dim) array (a
            1D scene also takes a vector): heights in [0, H] (`calib.Couette`: radii in
            [R_in, R_out]; `calib.Chute`: x in [0, W]; `scene.domain`).
        t: None for the steady state, or strictly increasing times >= 0 [s] of a transient
            that starts at t = 0 from g = g_init (and, inertial model, u = 0).
        model: "auto" (the least model the scene needs, see `choose_model`), "steady",
            "quasistatic", "inertial", or a configured `calib.Steady`/`QuasiStatic`/`Inertial`.
        g_init: uniform initial fluidity [1/s] of a transient (default
            1e-2 sqrt(Pw / (rho_s d^2)), docs/model.md).
        throw: raise (also inside jit) when the solve did not succeed — no convergence,
            collapse onto g = 0, no flowing state, a wrong branch, NaN. Under vmap one
            failing member raises for the whole batch. With `throw=False` inspect
            `Solution.status` (one code per member) instead.

    Returns:
        `calib.Solution`; `.model` and `.reason` say which model ran and why.

    Raises:
        ValueError: bad scene, parameters, heights or times (the message names which).
    """
    # Any compilation below may read JAX's persistent cache: repair what it finds damaged.
    with repairing_compilation_cache():
        return _solve(scene, params, y, t, model=model, g_init=g_init, throw=throw)


def _solve(scene, params, y, t, *, model, g_init, throw):
    where = "calib.solve"
    require_float64(where)
    _check_scene(where, scene)
    material = as_material(params)
    y = _check_positions(where, scene, y)
    if t is not None:
        t = _check_times(where, t)
    m, reason = _as_model(where, model, scene, material, t)
    if t is not None and isinstance(m, Steady):
        raise ValueError(f"{where}: the steady model takes no `t`; pass t=None")
    if t is None and not isinstance(m, Steady):
        raise ValueError(f"{where}: the {m.name} model needs times `t`")
    if g_init is None:
        g_init = 1e-2 * scene.g_scale()
    else:
        finite_scalar(where, "g_init", g_init)
    g_init = jnp.asarray(g_init, dtype=float)
    sol = solve_compiled(m, as_arrays(scene), material, y, t, g_init)
    sol = dataclasses.replace(sol, reason=reason)
    if throw:
        if is_concrete(sol.status):
            _raise_if_failed_here(where, scene, material, m, sol.status)
        else:
            fields = lambda s: (s.u, s.g, s.tau, s.mu, s.inertial_number)  # noqa: E731
            sol = eqx.tree_at(fields, sol, raise_if_failed(fields(sol), sol.status, where))
    return sol


def _raise_if_failed_here(where, scene, material, model, status):
    """Outside jit: a `SolverError` that names the scene, the parameters and the model of
    this very call (inside jit, `raise_if_failed` can only carry a fixed message)."""
    codes = np.atleast_1d(np.asarray(status))
    failed = np.flatnonzero(codes != Status.SUCCESS)
    if failed.size == 0:
        return
    code = Status(int(codes[failed[0]]))
    values = ", ".join(f"{k} = {float(np.ravel(np.asarray(getattr(material, k)))[0]):.6g}"
                       for k in ("A", "mu_s", "b", "t0"))
    fields = ", ".join(f"{k}={float(np.asarray(v)):.4g}" for k, v in vars(scene).items()
                       if np.ndim(v) == 0 and isinstance(v, int | float | np.generic | jax.Array))
    batch = f" (member {failed[0]} of {codes.size})" if codes.size > 1 else ""
    raise SolverError(
        f"{where}: {code.name}{batch} for {type(scene).__name__}({fields}) with {values}, "
        f"{model.name} model: {MESSAGES[code]}", code)


def simulate(scene, params, y, t=None, *, model="auto", g_init=None, throw=True):
    """Velocity u [m/s] of the NGF model at n positions `y`: shape (n,) steady, (len(t), n)
    transient.

    Same arguments as `calib.solve`, which returns every field and the status.
    """
    return solve(scene, params, y, t, model=model, g_init=g_init, throw=throw).u
