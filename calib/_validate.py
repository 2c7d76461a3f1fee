"""Checks of user input that raise `ValueError` naming the argument.

Values are checked only when they are concrete: inside `jit` or `vmap` they are
tracers, and the checks belong to whoever built the batch.
"""

from __future__ import annotations

import math

import jax
import numpy as np


def is_concrete(x) -> bool:
    """True when `x` holds values (not a JAX tracer)."""
    return not isinstance(x, jax.core.Tracer)


def finite_scalar(where: str, name: str, value, *, positive: bool = True) -> None:
    """Raise unless `value` is a finite (positive) real scalar."""
    if not is_concrete(value):
        return
    if isinstance(value, str | bytes):
        raise ValueError(f"{where}: `{name}` must be a real number, got the string {value!r}")
    arr = np.asarray(value)
    if arr.shape != ():
        raise ValueError(f"{where}: `{name}` must be a scalar, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise ValueError(f"{where}: `{name}` must be a real number, got {value!r}")
    v = float(arr)
    if not math.isfinite(v):
        raise ValueError(f"{where}: `{name}` must be finite, got {v}")
    if positive and v <= 0:
        raise ValueError(f"{where}: `{name}` must be positive, got {v}")


def finite_vector(where: str, name: str, value) -> np.ndarray | jax.Array:
    """Return `value` as a 1-D float array, raising if it is not finite."""
    if not is_concrete(value):
        return value
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{where}: `{name}` must be a non-empty 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: `{name}` contains NaN or infinite values")
    return arr


def real_array(where: str, name: str, value, shapes: str = "a scalar or a 1-D array"):
    """`value` as a float array of at least one dimension, and its entries finite; a
    ValueError from `where` naming `name` when it holds complex values, non-numbers or
    NaN or infinite values (the index of the first few rows that do). `shapes` says in
    the message what `name` may be."""
    raw = np.asarray(value)
    if np.iscomplexobj(raw):
        raise ValueError(f"{where}: `{name}` must be real, got complex values")
    try:
        arr = np.atleast_1d(raw.astype(float))
    except (TypeError, ValueError):
        raise ValueError(f"{where}: `{name}` must be numbers ({shapes}), got "
                         f"{type(value).__name__} {str(value)[:40]!r}") from None
    finite = np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1)
    if not finite.all():
        raise ValueError(f"{where}: `{name}` contains NaN or infinite values at index "
                         f"{np.flatnonzero(~finite)[:5].tolist()}")
    return arr

