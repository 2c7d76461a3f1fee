"""Padded sizes, so that data sets of nearby sizes share their compiled programs.

A compiled program is specialised to the shapes of its arguments. The readings of a
fit (and a transient's heights and times) are padded up to a few sizes (`bucket`),
and a mask drops the padding from the likelihood (`calib._inference.programs`); the
results are trimmed back to the readings before anyone sees them.
"""

from __future__ import annotations

import numpy as np


def bucket(n: int) -> int:
    """The padded length of `n` entries: n itself up to 4, then the next of 6, 8, 12,
    16, 24, 32, 48, ... (2^k and 3 2^(k-1)). Data sets whose sizes share a bucket share
    their compiled programs; the padding is at most half the entries, and it costs only
    interpolation of the solution at the extra positions (the solve is the same)."""
    n = int(n)
    if n <= 4:
        return max(n, 1)
    size = 4
    while size < n:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size


def pad(values, size: int, fill=None) -> np.ndarray:
    """`values` (n, ...) padded along its first axis to `size` with `fill` (default: the
    last entry, e.g. the last row of (n, dim) positions)."""
    values = np.asarray(values)
    extra = size - values.shape[0]
    if extra < 0:
        raise ValueError(f"pad: {values.shape[0]} entries do not fit in {size}")
    fill = values[-1] if fill is None else fill
    filler = np.broadcast_to(np.asarray(fill, dtype=values.dtype), (extra, *values.shape[1:]))
    return np.concatenate([values, filler])
