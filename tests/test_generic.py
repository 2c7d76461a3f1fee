"""Programs generic over data: one compile per kind of experiment, not per data set.

A fit's programs take the data's values (scene, positions, times, sigmas, wall stress)
as arguments and bake in only the structure (`calib._inference.programs.design_key`).
Each check here could fail: a value that leaked into a program as a constant would
either recompile (the compile counts) or give the first data set's answer for the
second (the predictions checked against `calib.simulate` of the second's own scene).
"""

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import calib
from calib._observations.padding import bucket, pad

from conftest import SHEAR_CASE

KNOWN = dict(mu_s=SHEAR_CASE["mu_s"], b=SHEAR_CASE["b"])
METHOD = calib.MAP(num_draws=100, fallback="warn")


def _data(scene, n, lo, hi, seed, t=None):
    rng = np.random.default_rng(seed)
    y = np.linspace(lo, hi, n) * float(scene.H)
    if t is None:
        u = np.asarray(calib.simulate(scene, SHEAR_CASE, jnp.asarray(y)))
    else:
        grid = np.asarray(calib.simulate(scene, SHEAR_CASE, jnp.asarray(y),
                                         jnp.asarray(np.unique(t)), model="quasistatic"))
        u = grid[np.searchsorted(np.unique(t), t), np.arange(n)]
    sigma = 0.01 * np.abs(u).max()
    return calib.Data(scene, y, u + sigma * rng.standard_normal(n), t=t, sigma=sigma)


def test_buckets():
    """Sizes up to 4 are their own; above, 6, 8, 12, 16, 24, 32, ...: never more than half
    padding, and nearby sizes share one."""
    assert [bucket(n) for n in (1, 4, 5, 7, 9, 13, 17, 25, 28, 30, 33, 100)] == \
        [1, 4, 6, 8, 12, 16, 24, 32, 32, 32, 48, 128]
    for n in range(5, 300):
        assert n <= bucket(n) < 1.5 * n + 1
    np.testing.assert_array_equal(pad(np.array([1.0, 2.0]), 4), [1.0, 2.0, 2.0, 2.0])
    np.testing.assert_array_equal(pad(np.array([1, 2]), 3, 0), [1, 2, 0])
    with pytest.raises(ValueError, match="do not fit"):
        pad(np.arange(5), 3)


@pytest.fixture(scope="module")
def two_scenes():
    """Two steady shear data sets of different scene values, positions and sizes (30 and
    26 readings: one bucket), fitted one after the other in this process."""
    first = _data(calib.Shear(), 30, 0.02, 0.98, 0)
    second = _data(calib.Shear(H=1.1 * calib.Shear().H, Pw=0.8 * calib.Shear().Pw,
                               U=1.3 * calib.Shear().U), 26, 0.05, 0.9, 1)
    fits = [calib.fit(d, infer="A", known=KNOWN, method=METHOD, progress=False)
            for d in (first, second)]
    return (first, second), fits


def test_a_new_data_set_of_a_kind_compiles_nothing(two_scenes):
    (_, _), (_, second) = two_scenes
    assert second.programs == {}
    assert second.timings["compile"] == 0.0
    # New known values (another of the paper's cases) are arguments too: a third data set
    # of the kind, made and fitted with them, compiles nothing and finds its own A.
    case = dict(A=1.03, mu_s=0.29, b=1.2)
    scene = calib.Shear()
    y = np.linspace(0.1, 0.9, 28) * float(scene.H)
    u = np.asarray(calib.simulate(scene, case, jnp.asarray(y)))
    noisy = u + 0.01 * u.max() * np.random.default_rng(2).standard_normal(y.size)
    third = calib.fit(calib.Data(scene, y, noisy, sigma=0.01 * u.max()), infer="A",
                      known=dict(mu_s=case["mu_s"], b=case["b"]), method=METHOD,
                      progress=False)
    assert third.timings["compile"] == 0.0
    lo, hi = third.interval("A", 0.999)
    assert lo < case["A"] < hi


def test_each_data_set_gets_its_own_answer(two_scenes):
    """The predictions of each fit are `calib.simulate` of its own scene at its own
    positions (for a few posterior draws), and each estimate is near the truth."""
    for data, fit in zip(*two_scenes, strict=True):
        mean = fit.posterior["posterior_predictive"]["u_mean_0"].values.reshape(
            -1, len(data))
        draws = fit.posterior["posterior"]["A"].values.reshape(-1)
        for i in (0, len(draws) // 2, len(draws) - 1):
            expected = calib.simulate(data.scene, dict(KNOWN, A=float(draws[i])),
                                      jnp.asarray(data.y))
            np.testing.assert_allclose(mean[i], expected, rtol=1e-8,
                                       atol=1e-10 * float(data.scene.U))
        lo, hi = fit.interval("A", 0.999)
        assert lo < SHEAR_CASE["A"] < hi


def test_padding_leaves_the_posterior_unchanged(two_scenes, monkeypatch):
    """The padded program's potential equals the unpadded one's: the same data fitted
    with exact sizes (the bucket patched to the readings' count)."""
    import calib._observations.experiments as experiments
    from calib._inference import fit as fit_module

    (_, second), _ = two_scenes
    plan = fit_module.plan_for(METHOD, progress=False)
    x = np.linspace(-0.4, 0.2, 5)[:, None] + np.log(SHEAR_CASE["A"])

    def potentials():
        job = fit_module.make_job(second, ("A",), KNOWN, None, plan, 0)
        return job.obs["data"][0]["u"].shape, job.programs.potentials(job.obs, x)[0]

    shape, padded = potentials()
    assert shape == (32,)
    monkeypatch.setattr(experiments, "bucket", int)
    shape, exact = potentials()
    assert shape == (26,)
    np.testing.assert_allclose(padded, exact, rtol=1e-11)


def test_transient_data_sets_share_programs():
    """Transient start-ups with other times, heights and wall speed: one compile."""
    times = np.linspace(0.01, 0.2, 5)
    first = _data(calib.Shear(), 20, 0.05, 0.95, 0, t=times[np.arange(20) % 5])
    other_times = np.linspace(0.012, 0.18, 5)
    second = _data(calib.Shear(U=0.9 * calib.Shear().U), 19, 0.04, 0.9, 1,
                   t=other_times[np.arange(19) % 5])
    method = calib.MAP(num_draws=50, fallback="warn")
    calib.fit(first, infer="A", known=KNOWN, method=method, progress=False)
    fit = calib.fit(second, infer="A", known=KNOWN, method=method, progress=False)
    assert fit.programs == {}
    mean = fit.posterior["posterior_predictive"]["u_mean_0"].values.reshape(-1, 19)[0]
    a = float(fit.posterior["posterior"]["A"].values.reshape(-1)[0])
    grid = calib.simulate(second.scene, dict(KNOWN, A=a), jnp.asarray(second.y),
                          jnp.asarray(other_times), model=calib.QuasiStatic())
    expected = np.asarray(grid)[np.arange(19) % 5, np.arange(19)]
    # The fit's step tolerance follows the noise (1e-3 here): about 0.2 rtol max|u|.
    np.testing.assert_allclose(mean, expected, atol=2e-3 * float(second.scene.U))


def test_fit_many_batches_data_sets_of_different_values():
    """Data sets of one kind but other scenes, positions and sizes form one batch, and
    each batched fit gives its own data set's answer (its fit alone's mode)."""
    sh = calib.Shear()
    datasets = [_data(sh, 30, 0.02, 0.98, 0), _data(calib.Shear(H=1.05 * sh.H), 27, 0.1,
                                                    0.9, 1),
                _data(calib.Shear(U=0.7 * sh.U, Pw=1.2 * sh.Pw), 25, 0.03, 0.97, 2)]
    fits = calib.fit_many(datasets, infer="A", known=KNOWN, method=METHOD)
    assert [f.timings.get("batch") for f in fits] == [3, 3, 3]
    for i, (data, batched) in enumerate(zip(datasets, fits, strict=True)):
        alone = calib.fit(data, infer="A", known=KNOWN, method=METHOD, progress=False,
                          seed=i)
        assert batched.mode["A"] == pytest.approx(alone.mode["A"], rel=1e-8)
        assert batched.estimate["A"] == pytest.approx(alone.estimate["A"], rel=1e-8)


_WORKER = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np, jax.numpy as jnp
    import calib
    H, U, n, shift = (float(v) for v in sys.argv[1:5])
    scene = calib.Shear(H=H, U=U)
    y = (np.linspace(0.02, 0.98, int(n)) + shift) * H
    u = np.asarray(calib.simulate(scene, dict(A=0.83, mu_s=0.205, b=1.35), jnp.asarray(y)))
    data = calib.Data(scene, y, u * (1 + 0.01 * np.sin(np.arange(int(n)))), sigma=0.01 * U)
    fit = calib.fit(data, infer="A", known=dict(mu_s=0.205, b=1.35), progress=False,
                    method=calib.MAP(num_draws=100, fallback="warn"))
    print("RESULT " + json.dumps({"programs": fit.programs,
                                  "compile": fit.timings["compile"],
                                  "A": fit.estimate["A"]}))
""")


def test_a_fresh_process_fits_new_data_from_the_store(tmp_path):
    """Process 1 compiles and stores the kind's programs; process 2 fits a data set of
    other values, positions and size from the store: every program it needs is loaded
    (none traced)."""
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp_path / "cache"))

    def run(*args):
        proc = subprocess.run([sys.executable, "-c", _WORKER, *map(str, args)], env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
        return json.loads(line[len("RESULT "):])

    sh = calib.Shear()
    first = run(float(sh.H), float(sh.U), 30, 0.0)
    assert first["programs"] and all(v == "traced and stored"
                                     for v in first["programs"].values())
    second = run(1.08 * float(sh.H), 0.9 * float(sh.U), 27, 0.004)
    assert second["programs"], "the fresh process compiled nothing at all"
    assert set(second["programs"]) == set(first["programs"])
    assert set(second["programs"].values()) == {"loaded"}
    assert abs(second["A"] - 0.83) < 0.05


def test_the_solver_error_setting_is_scoped_and_thread_safe():
    """`solver_errors_as_nan` restores equinox's setting (after an error too), and two
    threads that fit at once both get the answers they get one at a time."""
    import equinox._errors as eqx_errors

    from calib._forward.status import solver_errors_as_nan

    before = eqx_errors.EQX_ON_ERROR
    with solver_errors_as_nan():
        assert eqx_errors.EQX_ON_ERROR == "nan"
        with solver_errors_as_nan():  # nested (a solve traced inside a program)
            assert eqx_errors.EQX_ON_ERROR == "nan"
        assert eqx_errors.EQX_ON_ERROR == "nan"
    assert eqx_errors.EQX_ON_ERROR == before
    with pytest.raises(RuntimeError), solver_errors_as_nan():
        raise RuntimeError("inside")
    assert eqx_errors.EQX_ON_ERROR == before

    # Two threads fitting at once, on this module's compiled kind (so that CI stays
    # short; `test_two_threads_that_trace_at_once` has them trace at the same time).
    datasets = [_data(calib.Shear(), 30, 0.03, 0.97, 7), _data(calib.Shear(U=2.0), 29,
                                                                0.05, 0.95, 8)]
    _fit_in_two_threads(datasets, METHOD)
    assert eqx_errors.EQX_ON_ERROR == before


def _fit_in_two_threads(datasets, method):
    """Fit `datasets` in two threads at once, and each again alone: the same modes."""
    import concurrent.futures

    def fit(data):
        return calib.fit(data, infer="A", known=KNOWN, method=method, progress=False).mode

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        together = list(pool.map(fit, datasets))
    for data, mode in zip(datasets, together, strict=True):
        assert fit(data)["A"] == pytest.approx(mode["A"], rel=1e-12)


@pytest.mark.heavy
def test_two_threads_that_trace_at_once():
    """Two kinds this process has not compiled (12 and 11 readings: other buckets), so
    that both threads trace while the other does: each gets its own answer."""
    import equinox._errors as eqx_errors

    before = eqx_errors.EQX_ON_ERROR
    _fit_in_two_threads([_data(calib.Shear(), 12, 0.05, 0.95, 5),
                         _data(calib.Channel(), 11, 0.05, 0.95, 6)],
                        calib.MAP(num_draws=50, fallback="warn"))
    assert eqx_errors.EQX_ON_ERROR == before
