import os

os.environ.setdefault("MPLBACKEND", "Agg")  # the suite saves figures, shows none

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

import calib  # noqa: E402

SHEAR_CASE = dict(A=0.83, mu_s=0.205, b=1.35)  # the paper's first inverse case
CHANNEL_CASE = dict(A=0.48, mu_s=0.382, b=0.938)  # Henann & Kamrin's glass beads

# MODEL.md: the paper's Table 1 and the forward shear cases.
PAPER_SHEAR_CASES = [
    dict(A=0.83, mu_s=0.205, b=1.35),
    dict(A=0.84, mu_s=0.290, b=1.50),
    dict(A=0.85, mu_s=0.245, b=1.35),
    dict(A=1.03, mu_s=0.145, b=1.20),
    dict(A=1.05, mu_s=0.106, b=1.25),
    dict(A=0.97, mu_s=0.145, b=1.20),
]


# Strict dtype promotion (no silent int32/int64 or float32/float64 mixing) where the code
# under test is ours alone: the forward solvers, the inputs and files. Not around fits:
# optax's L-BFGS adds its int32 step counter to int64 indices under x64 and fails
# strict promotion inside optax (measured: every MAP fit, `optax/transforms/_combining`).
_STRICT_MODULES = {"test_chebyshev", "test_steady", "test_properties", "test_transient",
                   "test_input", "test_data"}


@pytest.fixture(autouse=True)
def _strict_dtype_promotion(request):
    if request.module.__name__.rsplit(".", 1)[-1] in _STRICT_MODULES:
        with jax.numpy_dtype_promotion("strict"):
            yield
    else:
        yield


@pytest.fixture(autouse=True)
def _free_compiled_programs():
    """One process runs the whole suite: free the executables once they near a third of
    the kernel's memory-map limit (vm.max_map_count, 65530 by default), or they pile up
    and LLVM aborts ("Unable to allocate section memory")."""
    yield
    before = _memory_maps()
    if before > 20000:
        calib.clear_caches()
        if os.environ.get("NGF_CALIB_REPORT_MAPS"):
            print(f"\n[memory maps: {before}, after freeing: {_memory_maps()}]")


def _memory_maps():
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return -1


@pytest.fixture
def cli_cache(tmp_path, monkeypatch):
    """The command line turns on JAX's persistent cache: keep it in this test's folder and
    switch it off again, so the rest of the suite neither reads nor fills ~/.cache. It
    also sets XLA_FLAGS (host devices), restored here for any later subprocess."""
    from jax.experimental.compilation_cache import compilation_cache

    monkeypatch.setenv("NGF_CALIB_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))
    saved = {name: getattr(jax.config, name) for name in (
        "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")}
    yield
    for name, value in saved.items():
        jax.config.update(name, value)
    compilation_cache.reset_cache()  # JAX keeps the cache it opened until told to forget it


@pytest.fixture
def shear():
    return calib.Shear()


@pytest.fixture
def channel():
    return calib.Channel()
