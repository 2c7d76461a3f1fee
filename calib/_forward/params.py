"""Material parameters: a mapping with keys A, mu_s, b and optionally t0."""

from __future__ import annotations

from collections.abc import Mapping

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._validate import finite_scalar, is_concrete

DEFAULT_T0 = 1e-3  # fluidity time scale [s], docs/model.md
_KEYS = ("A", "mu_s", "b", "t0")


class Material(eqx.Module):
    """NGF material parameters as a pytree of float64 scalars (or batched arrays).

    A: nonlocal amplitude [-]; mu_s: static friction coefficient [-];
    b: rate sensitivity [-]; t0: fluidity time scale [s].
    """

    A: Float[Array, "*batch"]
    mu_s: Float[Array, "*batch"]
    b: Float[Array, "*batch"]
    t0: Float[Array, "*batch"]


def as_material(params, where: str = "params") -> Material:
    """Validate a parameter mapping and return a `Material`.

    Raises:
        ValueError: a key is missing or unknown, or a value is not a finite positive number.
    """
    if isinstance(params, Material):
        # A user-built Material is checked like a mapping (traced fields are not).
        for k in _KEYS:
            value = getattr(params, k)
            if is_concrete(value) and jnp.ndim(value) == 0:
                finite_scalar(f"calib.Material({k}=...)", k, value)
        return params
    if not isinstance(params, Mapping):
        raise ValueError(f"`{where}` must be a mapping with keys A, mu_s, b (and t0), "
                         f"got {type(params).__name__}")
    missing = [k for k in ("A", "mu_s", "b") if k not in params]
    if missing:
        raise ValueError(f"`{where}` is missing {', '.join(missing)}")
    unknown = sorted(set(params) - set(_KEYS))
    if unknown:
        raise ValueError(f"`{where}` has unknown keys {unknown}; expected {list(_KEYS)}")
    values = {k: params.get(k, DEFAULT_T0) for k in _KEYS}
    for k, v in values.items():
        if isinstance(v, str):
            raise ValueError(f"`{where}[{k!r}]` must be a number, got the string {v!r}")
        if jnp.ndim(v) != 0 and is_concrete(v):
            raise ValueError(
                f"`{where}[{k!r}]` has shape {jnp.shape(v)}: one call solves one parameter "
                "set. For many, map over them with jax.vmap, e.g. jax.vmap(lambda A: "
                "calib.simulate(scene, {**params, 'A': A}, y, model='steady'))(A_values)")
        finite_scalar(where, k, v)
    return Material(**{k: jnp.asarray(v, dtype=float) for k, v in values.items()})


PARAMETERS = ("A", "mu_s", "b", "t0")
"""The material parameters a fit may infer or be given, in this order."""


def material(values: dict, known: dict) -> Material:
    """The `Material` of inferred `values` over `known` ones (each as a float array)."""
    merged = dict(known) | dict(values)
    return Material(**{p: jnp.asarray(merged[p], dtype=float) for p in PARAMETERS})
