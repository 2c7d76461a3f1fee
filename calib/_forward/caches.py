"""The registry of this process's caches of compiled programs (`calib.clear_caches`).

Each module that keeps compiled programs (`calib.fit`'s per design, `calib.design`'s per
candidate shape) registers how to empty its cache here, at import; clearing then needs
no import of them (the registry sits below every floor that compiles).
"""

from __future__ import annotations

import gc
from collections.abc import Callable

import jax

_CLEARS: list[Callable[[], None]] = []


def register_cache(clear: Callable[[], None]) -> None:
    """Register `clear`, which empties one module's cache of compiled programs."""
    _CLEARS.append(clear)


def clear_caches() -> None:
    """Free every compiled program this process holds: `calib.fit`'s (per design),
    `calib.design`'s (per candidate shape) and JAX's own. A long session that fits many
    designs, or trains many PINNs, otherwise accumulates executables until the kernel's
    limit on memory maps (vm.max_map_count) stops LLVM ("Unable to allocate section
    memory"). Stored programs on disk stay."""
    for clear in _CLEARS:
        clear()
    jax.clear_caches()
    gc.collect()
