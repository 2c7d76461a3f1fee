"""`calib.fit_many`: batched fits equal one-by-one fits, on Dask workers too."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental.compilation_cache import compilation_cache

import calib

KNOWN = dict(mu_s=0.205, b=1.35)
METHOD = calib.MAP(num_draws=200)
OPTIONS = dict(known=KNOWN, method=METHOD, max_predictive=100)


def _datasets(n, seed=0):
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 12)[1:-1]
    u = np.asarray(calib.simulate(scene, dict(A=0.83, **KNOWN), jnp.asarray(y)))
    sigma = 0.01 * float(u.max())
    rng = np.random.default_rng(seed)
    return [calib.Data(scene, y, u + sigma * rng.standard_normal(u.shape), sigma=sigma)
            for _ in range(n)]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A persistent compilation cache (and stored programs) private to this module,
    switched off again afterwards so the rest of the suite neither reads nor fills it."""
    saved = {name: getattr(jax.config, name) for name in (
        "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")}
    folder = tmp_path_factory.mktemp("jax-cache")
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    compilation_cache.reset_cache()
    yield folder
    for name, value in saved.items():
        jax.config.update(name, value)
    compilation_cache.reset_cache()


@pytest.fixture(scope="module")
def batched(store):
    """Four data sets in batches of two: both batches run the same compiled programs."""
    return calib.fit_many(_datasets(4), batch_size=2, progress=False, **OPTIONS)


@pytest.mark.slow
def test_batched_fits_equal_fits_one_by_one(batched):
    # Three of the four, one by one (the single-fit programs), with the seeds fit_many
    # gives them (seed + index).
    for i, data in enumerate(_datasets(4)[:3]):
        alone = calib.fit(data, seed=i, progress=False, **OPTIONS)
        fit = batched[i]
        assert fit.mode["A"] == pytest.approx(alone.mode["A"], rel=1e-10)
        draws = np.asarray(fit.posterior["posterior"]["A"])
        np.testing.assert_allclose(draws, np.asarray(alone.posterior["posterior"]["A"]),
                                   rtol=1e-9)
        assert fit.diagnostics["ok"] == alone.diagnostics["ok"]
        assert fit.misfit[0]["p_value"] == pytest.approx(alone.misfit[0]["p_value"],
                                                         abs=1e-9)
        assert fit.timings["batch"] == 2
    # Different data, different posteriors (the batch axis is not broadcast).
    assert len({round(f.mode["A"], 9) for f in batched}) == 4


@pytest.mark.slow
def test_the_mode_search_stops_early_on_the_mode(batched):
    """L-BFGS stops once a step gains less than 1e-8 nats, well inside its 100-step budget
    (which costs 200+ potential evaluations), and lands on the mode a bounded scalar search
    of the same log posterior (written out here: log-normal prior on A, its log-Jacobian,
    Gaussian readings) finds, to 1e-3 of the posterior sd."""
    from scipy.optimize import minimize_scalar

    for data, fit in zip(_datasets(4), batched, strict=True):
        def potential(z, data=data):
            A = float(np.exp(z))
            u = np.asarray(calib.simulate(data.scene, dict(A=A, **KNOWN), jnp.asarray(data.y)))
            # The default log-normal prior of A with the log-Jacobian: normal in log A.
            log_prior = -0.5 * ((z - np.log(0.8)) / 0.5) ** 2
            return 0.5 * np.sum(((u - data.u) / data.sigma) ** 2) - log_prior

        best = minimize_scalar(potential, bounds=(np.log(0.5), np.log(1.2)),
                               method="bounded", options=dict(xatol=1e-10))
        sd = float(np.std(np.asarray(fit.posterior["posterior"]["A"])))
        assert fit.solves["mode"] < 150, fit.solves
        assert abs(fit.mode["A"] - float(np.exp(best.x))) < 1e-3 * sd


@pytest.mark.slow
def test_dask_workers_give_the_same_fits_from_the_shared_store(batched, store, capsys):
    """Two worker processes on a LocalCluster, pointed at this process's compilation
    cache by fit_many, give the same posteriors as the batched fits here."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        fits = calib.fit_many(_datasets(4), batch_size=2, executor=client, **OPTIONS)
    assert "4/4 fits" in capsys.readouterr().out  # progress per finished batch
    for fit, local in zip(fits, batched, strict=True):
        assert fit.mode["A"] == pytest.approx(local.mode["A"], rel=1e-10)
        np.testing.assert_allclose(np.asarray(fit.posterior["posterior"]["A"]),
                                   np.asarray(local.posterior["posterior"]["A"]), rtol=1e-9)
    # The batches here traced and stored their programs (the workers may load them:
    # measured outside pytest, 32.6 s of compilation here against 5.2 s in the two
    # workers together; `fit.programs` says, per fit, which they loaded).
    assert set(batched[0].programs.values()) == {"traced and stored"}, batched[0].programs
    assert all(set(f.programs.values()) <= {"loaded", "traced and stored", "traced"}
               for f in fits)


def test_bad_requests_name_the_argument():
    data = _datasets(1)
    with pytest.raises(ValueError, match="`datasets` must be a non-empty sequence"):
        calib.fit_many([], **OPTIONS)
    with pytest.raises(ValueError, match=r"`datasets\[1\]` must be a calib.Data"):
        calib.fit_many([data[0], "profile.csv"], **OPTIONS)
    with pytest.raises(ValueError, match="`batch_size` must be a positive integer"):
        calib.fit_many(data, batch_size=0, **OPTIONS)
    with pytest.raises(ValueError, match="`executor` must be a dask.distributed.Client"):
        calib.fit_many(data, executor=object(), **OPTIONS)


@pytest.mark.slow
def test_batched_nuts_gives_each_fit_its_own_chains(monkeypatch):
    """`Programs.nuts_batch` (the accelerator path: several fits' chains advanced in one
    program) run here on the CPU, which fit_many otherwise never does: each fit's draws
    equal its own NUTS run's with the same keys, one fit after another."""
    import calib._inference.fit as fit_module

    method = calib.NUTS(num_chains=2, num_warmup=40, num_samples=30)
    options = dict(known=KNOWN, method=method, max_predictive=20, progress=False)
    datasets = _datasets(3, seed=1)
    one_by_one = calib.fit_many(datasets, batch_size=1, **options)
    calls = []

    def batches(programs, fits):
        calls.append(fits)
        return fits > 1 and programs.batch_chains and programs.devices == 1

    monkeypatch.setattr(fit_module, "_batches_nuts", batches)
    batched = calib.fit_many(datasets, batch_size=3, **options)
    assert calls == [3]  # one batch of three took the batched path
    for fit, alone in zip(batched, one_by_one, strict=True):
        assert fit.method == alone.method == "nuts"
        np.testing.assert_allclose(np.asarray(fit.posterior["posterior"]["A"]),
                                   np.asarray(alone.posterior["posterior"]["A"]), rtol=1e-8)
        assert fit.solves["nuts"] == alone.solves["nuts"]
    assert len({round(f.mode["A"], 9) for f in batched}) == 3
