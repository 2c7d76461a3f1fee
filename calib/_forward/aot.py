"""Ahead-of-time compilation of `calib.fit`'s programs, with their traces kept on disk.

JAX's persistent compilation cache stores XLA executables, but a fresh process must still
trace and lower every program before it can look one up, and for a fit that is seconds.
When the persistent cache is on (`jax.config.jax_compilation_cache_dir`), each program is
also saved as a serialized `jax.export.Exported` (StableHLO) beside it: a later process
deserializes that instead of tracing, and its compilation then hits the cache.

A stored program is found by a digest of everything it depends on: the design (see
`calib._inference.programs.design_key`), the program's name and argument shapes, the versions of
jax, numpyro, diffrax, equinox, lineax and optax, the backend and its device count (a
program split over two CPU devices, `--xla_force_host_platform_device_count=2`, cannot
run in a process with one), and the source of every module of the package (sub-folders
included). Anything that cannot be exported (a host
callback, as in the channel's eigenvalue check) or loaded (a missing `flatbuffers`, a
corrupt file) is traced as usual.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import os
import pathlib
import tempfile
import warnings

import jax
from numpyro.infer.hmc import HMCState
from numpyro.infer.hmc_util import HMCAdaptState

from .status import solver_errors_as_nan

for _cls in (HMCState, HMCAdaptState):
    try:
        jax.export.register_namedtuple_serialization(
            _cls, serialized_name=f"numpyro.{_cls.__name__}")
    except ValueError:  # registered already (a module reload)
        pass


# The folder of the whole package, whose every source file the key digests: this module
# sits one folder below it.
PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]


@functools.cache
def _environment_digest() -> str:
    h = hashlib.sha256()
    h.update(f"backend={jax.default_backend()};devices={jax.device_count()};".encode())
    for dist in ("jax", "jaxlib", "numpyro", "diffrax", "equinox", "lineax", "optax"):
        try:
            h.update(f"{dist}={importlib.metadata.version(dist)};".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{dist}=none;".encode())
    h.update(source_digest(PACKAGE_ROOT).encode())
    return h.hexdigest()


def source_digest(package: pathlib.Path) -> str:
    """A digest of every Python source file under `package`, sub-folders included, with
    its path. A hand-kept list of the modules programs do not run would go stale as
    modules move, and a stale stored program would load: editing any module retraces
    each program once instead."""
    h = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        h.update(path.relative_to(package).as_posix().encode() + b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()


def _store() -> pathlib.Path | None:
    cache = jax.config.jax_compilation_cache_dir
    return None if not cache else pathlib.Path(cache).expanduser() / "ngf-calib-programs"


# The store keeps at most this many traced programs; storing one more removes the least
# recently used (a load touches its file). Programs are stored per kind of experiment,
# not per data set, so a working set is a few dozen files (~0.1-2 MB each).
STORE_LIMIT = 256


def _prune(store: pathlib.Path, limit: int = STORE_LIMIT) -> None:
    """Remove the least recently used stored programs beyond `limit`."""
    try:
        files = sorted(store.glob("*.jaxexport"), key=lambda p: p.stat().st_mtime)
    except OSError:  # a file removed by a concurrent prune
        return
    for path in files[:max(0, len(files) - limit)]:
        with contextlib.suppress(OSError):
            path.unlink()


def _path(tag: str) -> pathlib.Path | None:
    store = _store()
    if store is None:
        return None
    digest = hashlib.sha256((_environment_digest() + tag).encode()).hexdigest()[:40]
    return store / f"{digest}.jaxexport"


_DAMAGED = "Error reading persistent compilation cache entry"


def repair_compilation_cache(directory=None) -> list[pathlib.Path]:
    """Remove the entries of JAX's persistent compilation cache that cannot be read back
    (truncated or corrupt: a full disk, a killed process), and return their paths.

    JAX warns about such an entry and recompiles, but never rewrites it (its cache does
    not overwrite an existing key), so every later process pays the compilation again.
    Removed, the entry is written afresh by the next compilation. `directory` defaults to
    `jax.config.jax_compilation_cache_dir`.
    """
    from jax._src import compilation_cache as cc  # the cache's own (de)compression

    directory = directory or jax.config.jax_compilation_cache_dir
    if not directory:
        return []
    removed = []
    for entry in sorted(pathlib.Path(directory).expanduser().glob("*-cache")):
        try:
            blob = cc.decompress_executable(entry.read_bytes())
            cc.extract_executable_and_time(blob)
        except Exception:  # any failure to read it back is damage
            for path in (entry, entry.with_name(entry.name[:-len("-cache")] + "-atime")):
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass
            removed.append(entry)
    return removed


@contextlib.contextmanager
def repairing_compilation_cache():
    """Run a block that may compile; if JAX reports a damaged persistent-cache entry in
    it, remove the damaged entries (`repair_compilation_cache`) and say so once, in place
    of JAX's warning. Other warnings pass through unchanged."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    damaged = False
    for w in caught:
        if _DAMAGED in str(w.message):
            damaged = True
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno,
                                   source=w.source)
    if damaged:
        removed = repair_compilation_cache()
        warnings.warn(
            f"calib: JAX's persistent compilation cache held {len(removed)} damaged "
            f"entr{'y' if len(removed) == 1 else 'ies'} (truncated or corrupt), removed from "
            f"{jax.config.jax_compilation_cache_dir}; the next run writes them afresh",
            RuntimeWarning, stacklevel=3)


def _compile_exported(exported, args, mesh):
    if mesh is None:
        return jax.jit(exported.call).lower(*args).compile()
    ins = jax.tree.unflatten(exported.in_tree, exported.in_shardings_jax(mesh))[0]
    outs = jax.tree.unflatten(exported.out_tree, exported.out_shardings_jax(mesh))
    return jax.jit(exported.call, in_shardings=ins, out_shardings=outs).lower(*args).compile()


def compile_program(fn, args, *, tag: str, mesh=None, in_shardings=None, out_shardings=None,
                    before_tracing=None):
    """`fn` compiled for `args` (a tuple): from its stored export when there is one, else
    traced (and stored, when the persistent cache is on). Returns (compiled, how), `how`
    one of "loaded", "traced and stored", "traced". `before_tracing` is called when `fn`
    must be traced."""
    # Traced with the libraries' runtime checks returning NaN: a failed solve inside a
    # program is reported by its status, never by aborting (`solver_errors_as_nan`).
    with repairing_compilation_cache(), solver_errors_as_nan():
        return _compile_program(fn, args, tag=tag, mesh=mesh, in_shardings=in_shardings,
                                out_shardings=out_shardings, before_tracing=before_tracing)


def _compile_program(fn, args, *, tag, mesh, in_shardings, out_shardings, before_tracing):
    jit_kw = {} if mesh is None else dict(in_shardings=in_shardings,
                                          out_shardings=out_shardings)
    path = _path(tag)
    if path is not None and path.exists():
        try:
            exported = jax.export.deserialize(bytearray(path.read_bytes()))
            compiled = _compile_exported(exported, args, mesh)
            with contextlib.suppress(OSError):
                os.utime(path)  # recently used: the last to be pruned
            return compiled, "loaded"
        except Exception:  # a stale or unreadable file: trace instead, and rewrite it
            pass
    if before_tracing is not None:
        before_tracing()
    jitted = jax.jit(fn, **jit_kw)
    if path is None:
        return jitted.lower(*args).compile(), "traced"
    try:
        exported = jax.export.export(jitted)(*args)
        blob = exported.serialize()
    except Exception:  # not exportable (host callbacks) or no flatbuffers
        return jitted.lower(*args).compile(), "traced"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, delete=False) as f:
            f.write(blob)
        os.replace(f.name, path)  # atomic: concurrent fits never read half a file
        _prune(path.parent)
    except OSError as err:
        warnings.warn(f"calib.fit: could not store a compiled program in {path.parent}: "
                      f"{err}", RuntimeWarning, stacklevel=3)
    return _compile_exported(exported, args, mesh), "traced and stored"
