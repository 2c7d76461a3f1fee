"""Regression tests of silent wrong answers and unclear errors found by trying bad inputs
(the reliability issue): each case here once returned a wrong answer as a success, or an
error that did not say what was wrong."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from jax.experimental.compilation_cache import compilation_cache

import calib
from calib._forward.aot import repair_compilation_cache

from conftest import CHANNEL_CASE, SHEAR_CASE


def _shear_data(scene, n=20, noise=0.01, seed=0, **params):
    y = np.linspace(0.05, 0.95, n) * float(scene.H)
    u = np.asarray(calib.simulate(scene, dict(SHEAR_CASE, **params), jnp.asarray(y)))
    sigma = noise * float(np.abs(u).max())
    return y, u + sigma * np.random.default_rng(seed).standard_normal(n), sigma


# -- silent wrong answers -------------------------------------------------------------------

@pytest.mark.heavy
@pytest.mark.slow
def test_map_at_the_edge_of_no_flow_is_not_ok(channel):
    """No-flow channel readings: the mode sits at the critical A, on the edge of the flat
    (rigid) region; a Laplace interval there was 3000x too narrow and reported ok."""
    y = np.linspace(0.02, 0.98, 30) * float(channel.H)
    fit = calib.fit(calib.Data(channel, y=y, u=np.zeros(30), sigma=1e-4), infer=("A",),
                    known={"mu_s": 0.382, "b": 0.938}, method="map", progress=False)
    diag = fit.diagnostics
    assert not diag["ok"]
    assert "flow/no-flow threshold" in diag["verdict"]
    # The importance weights catch it and the fit falls back to NUTS, whose interval
    # reaches far into the flat region; the verdict says what the readings measure.
    assert fit.method == "nuts" and "MAP fell back to NUTS" in diag["verdict"]
    assert fit.interval("A")[1] > 1.5
    assert diag["verdict"].startswith("Not ok: no flow in any draw")


@pytest.mark.heavy
@pytest.mark.slow
def test_map_at_the_edge_of_no_flow_with_a_small_budget_is_not_ok(channel):
    """The same with 200 draws: Pareto k 0.68 at 20 % efficiency slipped under the trust
    rule and the fit said ok True, [0.8289, 0.8300] (NUTS: [0.829, 1.94]). The edge is now
    found by what it is (draws on both sides of the flow threshold), whatever k says."""
    y = np.linspace(0.02, 0.98, 30) * float(channel.H)
    fit = calib.fit(calib.Data(channel, y, np.zeros(30), sigma=1e-4), infer="A",
                    known={"mu_s": 0.382, "b": 0.938}, method=calib.MAP(num_draws=200),
                    seed=0, progress=False)
    assert fit.importance["trusted"]  # the budget's luck, as in the report
    assert not fit.diagnostics["ok"]
    assert "straddles the flow/no-flow threshold" in fit.diagnostics["verdict"]


@pytest.mark.heavy
@pytest.mark.slow
def test_nuts_on_no_flow_readings_says_what_they_measure(channel):
    """No-flow channel readings under NUTS were flagged only by 2134 divergences with
    "raise target_accept". Now the verdict leads with what is true (every draw is rigid:
    the readings say only that the layer does not flow; the far end is the prior's), and
    the divergences are put at the flow threshold, without the step-size advice."""
    y = np.linspace(0.02, 0.98, 30) * float(channel.H)
    fit = calib.fit(calib.Data(channel, y, np.zeros(30), sigma=1e-4), infer="A",
                    known={"mu_s": 0.382, "b": 0.938}, seed=0, progress=False)
    verdict = fit.diagnostics["verdict"]
    assert not fit.diagnostics["ok"]
    assert verdict.startswith("Not ok: no flow in any draw")
    assert fit.diagnostics["checks"][0]["kind"] == "no flow in any draw"
    assert verdict.split(". ", 1)[1].startswith("every posterior draw predicts no flow")
    assert "the far end of each interval is the prior's" in verdict
    if fit.diagnostics["divergences"]:
        assert "at the flow/no-flow threshold" in verdict and "raise target_accept" not in verdict


def test_steady_shear_at_tiny_A_is_not_a_success(shear):
    """A d far below the node spacing: the profile rang negative between the nodes yet the
    status was SUCCESS (A <= 1e-4)."""
    y = jnp.linspace(0, shear.H, 9)
    for A in (1e-6, 1e-4, 1e-3):
        sol = calib.solve(shear, dict(SHEAR_CASE, A=A), y, throw=False)
        assert calib.Status(int(sol.status)) == calib.Status.UNDERRESOLVED
    with pytest.raises(calib.SolverError, match=r"UNDERRESOLVED for Shear\(.*A = 1e-06") as e:
        calib.solve(shear, dict(SHEAR_CASE, A=1e-6), y)
    assert e.value.status == calib.Status.UNDERRESOLVED and "raise the resolution" in str(e.value)
    # Resolved profiles keep their SUCCESS, down to where the velocity error is ~1e-5 U.
    fine = jnp.linspace(0, shear.H, 201)
    for A in (0.05, 0.3):
        sol = calib.solve(shear, dict(SHEAR_CASE, A=A), fine, throw=False)
        ref = calib.solve(shear, dict(SHEAR_CASE, A=A), fine, model=calib.Steady(n=96))
        assert calib.Status(int(sol.status)) == calib.Status.SUCCESS
        assert float(jnp.max(jnp.abs(sol.u - ref.u))) < 2e-5 * float(shear.U)


def test_steady_shear_at_large_A_converges(shear):
    """A = 50: n = 32 and n = 64 agreed to 1e-13 of U, yet the status was NOT_CONVERGED
    (the diffusion rows' round-off sits above the strict convergence test)."""
    y = jnp.linspace(0, shear.H, 21)
    sol = calib.solve(shear, dict(SHEAR_CASE, A=50.0), y)
    ref = calib.solve(shear, dict(SHEAR_CASE, A=50.0), y, model=calib.Steady(n=64))
    assert int(sol.iterations) < 10
    assert float(jnp.max(jnp.abs(sol.u - ref.u))) < 1e-10 * float(shear.U)


@pytest.mark.heavy
@pytest.mark.slow
def test_all_zero_readings_with_unknown_noise_keep_a_noise_scale(shear):
    """sigma=None and u = 0 everywhere: the noise prior's scale was 0.1 max|u| = 0 and the
    inferred noise collapsed to 1e-31."""
    y = np.linspace(0.05, 0.95, 10) * float(shear.H)
    fit = calib.fit(calib.Data(shear, y=y, u=np.zeros(10)), known={"mu_s": 0.205, "b": 1.35},
                    method=calib.NUTS(num_warmup=100, num_samples=100, num_chains=2),
                    progress=False)
    assert np.quantile(fit.posterior["posterior"]["sigma"], 0.03) > 1e-2 * float(shear.U)
    assert "carry no noise scale" in fit.diagnostics["verdict"]


@pytest.mark.heavy
def test_a_reading_at_the_fixed_wall_carries_no_information(shear):
    """One point at y = 0, where u = 0 by the boundary condition: the posterior is the
    prior, and the fit must say so."""
    data = calib.Data(shear, y=[0.0], u=[0.0], sigma=1e-6)
    fit = calib.fit(data, known={"mu_s": 0.205, "b": 1.35}, method="map", progress=False)
    diag = fit.diagnostics
    assert not diag["ok"] and "no information about A" in diag["verdict"]


@pytest.mark.heavy
def test_posterior_piled_against_a_prior_bound_is_noted(shear):
    y, u, sigma = _shear_data(shear)
    data = calib.Data(shear, y=y, u=u, sigma=sigma)
    known = {"mu_s": 0.205, "b": 1.35}
    fit = calib.fit(data, known=known, priors={"A": dist.Uniform(0.9, 2.0)}, method="map",
                    progress=False)
    assert "piled against the prior's lower bound 0.9" in fit.diagnostics["verdict"]
    # A bound far from the posterior says nothing.
    fit = calib.fit(data, known=known, priors={"A": dist.Uniform(0.3, 2.0)}, method="map",
                    progress=False)
    assert "piled" not in fit.diagnostics["verdict"]


def test_a_damaged_persistent_cache_entry_is_removed(tmp_path, shear):
    """A truncated entry made JAX warn and recompile in every later process (it never
    overwrites an existing key)."""
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    saved = {name: getattr(jax.config, name) for name in names}
    y = jnp.linspace(0, shear.H, 7)  # a shape no other test compiles
    try:
        jax.config.update("jax_compilation_cache_dir", str(tmp_path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
        compilation_cache.reset_cache()
        calib.clear_caches()
        expected = calib.simulate(shear, SHEAR_CASE, y)
        entries = sorted(tmp_path.glob("*-cache"))
        assert entries
        for entry in entries:  # a full disk or a killed process
            entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])
        calib.clear_caches()
        with pytest.warns(RuntimeWarning, match="damaged entr"):
            again = calib.simulate(shear, SHEAR_CASE, y)
        np.testing.assert_array_equal(again, expected)
        assert repair_compilation_cache() == []  # nothing damaged is left
        calib.clear_caches()
        calib.simulate(shear, SHEAR_CASE, y)  # written afresh, read back: no warning
        assert sorted(tmp_path.glob("*-cache"))
    finally:
        for name, value in saved.items():
            jax.config.update(name, value)
        compilation_cache.reset_cache()
        calib.clear_caches()


def test_stored_programs_are_kept_apart_by_device_count(tmp_path, monkeypatch):
    """A program exported split over two CPU devices (the command line's
    --xla_force_host_platform_device_count) raised "exported for 2 devices and is called
    in a context with 1 devices" when a one-device process loaded it from the same
    store (found by the docs' page tests sharing a cache)."""
    from calib._forward import aot

    monkeypatch.setattr(aot, "_store", lambda: tmp_path / "ngf-calib-programs")
    aot._environment_digest.cache_clear()
    try:
        one = aot._path("design/x")
        monkeypatch.setattr(jax, "device_count", lambda *a: 2)
        aot._environment_digest.cache_clear()
        two = aot._path("design/x")
    finally:
        aot._environment_digest.cache_clear()
    assert one is not None and two is not None and one != two
    assert one.parent == two.parent == tmp_path / "ngf-calib-programs"


# -- unclear errors ---------------------------------------------------------------------------

@pytest.mark.parametrize("make, match", [
    (lambda: calib.Shear(d="0.8mm"), "`d` must be a real number, got the string '0.8mm'"),
    (lambda: calib.Channel(G=[1.0, 2.0]), "`G` must be a scalar"),
])
def test_scene_fields_of_the_wrong_kind(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_batch_of_parameters_says_how_to_map(shear):
    y = jnp.linspace(0, shear.H, 5)
    with pytest.raises(ValueError, match=r"`params\['A'\]` has shape \(2,\).*jax.vmap"):
        calib.simulate(shear, dict(SHEAR_CASE, A=jnp.array([0.8, 0.9])), y)


@pytest.mark.parametrize("kw, match", [
    (dict(known={"mu_s": "0.205", "b": 1.35}), r"`known\['mu_s'\]` must be a number"),
    (dict(known={"mu_s": 0.205, "b": 1.35}, priors=[dist.LogNormal(0, 1)]),
     "`priors` must be a mapping"),
    (dict(known=[("mu_s", 0.205)]), "`known` must be a mapping"),
    (dict(infer=3, known={"mu_s": 0.205, "b": 1.35}), "`infer` must be a parameter name"),
    # A single name is one parameter, not a sequence of letters.
    (dict(infer="mu_s", known={"b": 1.35}), r"give \['A'\] in `known`"),
])
def test_fit_requests_of_the_wrong_kind(shear, kw, match):
    data = calib.Data(shear, y=[0.5 * float(shear.H)], u=[1e-6], sigma=1e-7)
    with pytest.raises(ValueError, match=match):
        calib.fit(data, progress=False, **kw)


def test_throw_outside_jit_names_the_call(channel):
    """The message stands on its own: the scene, the parameters and the model of this call."""
    y = jnp.linspace(0, channel.H, 5)
    with pytest.raises(calib.SolverError, match=r"NO_FLOW for Channel\(.*A = 0\.9, mu_s = "
                                                 r"0\.382.*steady model: no flowing"):
        calib.solve(channel, dict(CHANNEL_CASE, A=0.9), y)


def test_stored_program_key_covers_every_source_file(tmp_path):
    """The key of stored programs hashes every module, in sub-folders too (a moved module
    must not drop out of it and let a stale program load)."""
    from calib._forward.aot import source_digest

    (tmp_path / "forward").mkdir()
    (tmp_path / "_fit.py").write_text("a = 1\n")
    (tmp_path / "forward" / "_steady.py").write_text("b = 1\n")
    before = source_digest(tmp_path)
    (tmp_path / "forward" / "_steady.py").write_text("b = 2\n")
    assert source_digest(tmp_path) != before
    (tmp_path / "forward" / "_steady.py").write_text("b = 1\n")
    assert source_digest(tmp_path) == before
    (tmp_path / "_fit.py").write_text("a = 2\n")  # no module is exempt
    assert source_digest(tmp_path) != before
    (tmp_path / "_fit.py").write_text("a = 1\n")
    (tmp_path / "forward" / "_steady.py").rename(tmp_path / "_steady.py")  # a move counts
    assert source_digest(tmp_path) != before
    # The key digests the package's root, so every folder of calib is in it.
    import pathlib

    from calib._forward.aot import PACKAGE_ROOT

    assert PACKAGE_ROOT == pathlib.Path(calib.__file__).resolve().parent
    folders = {p.parent for p in PACKAGE_ROOT.rglob("*.py")}
    assert {"_scenes", "_forward", "_inference"} <= {f.name for f in folders}


def test_the_program_store_is_bounded(tmp_path):
    """Storing beyond the limit removes the least recently used programs (oldest mtime;
    a load touches its file), and nothing else in the folder."""

    from calib._forward.aot import _prune

    for i in range(6):
        path = tmp_path / f"{i}.jaxexport"
        path.write_bytes(b"x")
        os.utime(path, (1000 + i, 1000 + i))
    os.utime(tmp_path / "0.jaxexport", (5000, 5000))  # used last
    (tmp_path / "other.txt").write_text("kept")
    _prune(tmp_path, limit=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "0.jaxexport", "4.jaxexport", "5.jaxexport", "other.txt"]


def test_a_user_built_material_is_validated(shear):
    y = jnp.linspace(0, shear.H, 5)
    bad = calib.Material(A=jnp.asarray(-0.8), mu_s=jnp.asarray(0.205), b=jnp.asarray(1.35),
                         t0=jnp.asarray(1e-3))
    with pytest.raises(ValueError, match=r"calib.Material\(A=...\).*`A` must be positive"):
        calib.simulate(shear, bad, y)


# -- issue #29's reproductions: each was silent, a crash or an unclear error -------------

def test_a_layer_thinner_than_two_grains_is_refused():
    with pytest.raises(ValueError, match=r"`H` = 0.0004 m is 0.5 grain diameters.*continuum"):
        calib.Shear(H=0.0004)
    with pytest.raises(ValueError, match="`W`"):
        calib.Chute(W=0.001)
    calib.Shear(H=0.0016)  # two grains: allowed


def test_stopping_heights_below_a_grain_are_refused():
    with pytest.raises(ValueError, match="below one grain diameter"):
        calib.HStopData(theta=np.radians([22, 26, 30]), h_stop=[1e-6] * 3, sigma=1e-7,
                        d=8e-4)


def _written(tmp_path, toml_text, csv_text="y,u\n0.001,1e-6\n0.002,2e-6\n"):
    (tmp_path / "d.csv").write_text(csv_text)
    (tmp_path / "d.toml").write_text(toml_text)
    return tmp_path / "d.csv"


@pytest.mark.parametrize("table", ["wall_stres", "noize"])
def test_a_misspelt_toml_table_is_an_error(tmp_path, table):
    path = _written(tmp_path, f'[scene]\nkind = "shear"\n\n[{table}]\nvalue = 1.0\n')
    with pytest.raises(ValueError, match=rf"unknown table\(s\) \['{table}'\].*\[wall_stress\]"):
        calib.Data.read(path)


def test_a_scene_field_with_units_names_the_file_and_field(tmp_path):
    path = _written(tmp_path, '[scene]\nkind = "shear"\nH = "0.016 m"\n')
    with pytest.raises(ValueError, match=r"d.toml: \[scene\] H = '0.016 m' must be a number"):
        calib.Data.read(path)


def test_csv_files_as_spreadsheets_write_them(tmp_path):
    """A byte-order mark is read past; a semicolon file says what it found; a binary file
    is named."""
    toml = '[scene]\nkind = "shear"\n'
    path = _written(tmp_path, toml, "\ufeffy,u\n0.001,1e-6\n0.002,2e-6\n")
    assert calib.Data.read(path).y.tolist() == [0.001, 0.002]
    path = _written(tmp_path, toml, "y;u\n0,001;1e-6\n")
    with pytest.raises(ValueError, match=r"header, split at commas: 'y;u'\).*';'-separated"):
        calib.Data.read(path)
    (tmp_path / "d.csv").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(ValueError, match=r"d.csv is not a text CSV file"):
        calib.Data.read(tmp_path / "d.csv")
    with pytest.raises(ValueError, match="is a folder"):
        calib.Data.read(tmp_path)


def test_the_command_line_names_a_wrong_parameter_and_a_folder(tmp_path, capsys):
    from calib._cli import EXIT_USAGE, main

    data = _written(tmp_path, '[scene]\nkind = "shear"\n')
    assert main(["fit", str(data), "--infer", "a", "--known", "mu_s=0.2", "b=1"]) \
        == EXIT_USAGE
    err = capsys.readouterr().err
    assert "'a' is not a parameter (did you mean A?)" in err and len(err.splitlines()) == 1
    assert main(["fit", str(tmp_path), "--known", "mu_s=0.2", "b=1"]) == EXIT_USAGE
    assert "is a folder" in capsys.readouterr().err


def test_ctrl_c_is_one_line_and_exit_130(tmp_path, capsys, monkeypatch):
    from calib import _cli

    def interrupted(args):
        raise KeyboardInterrupt

    data = _written(tmp_path, '[scene]\nkind = "shear"\n')
    monkeypatch.setattr(_cli, "fit_command", interrupted)
    assert _cli.main(["fit", str(data), "--known", "mu_s=0.2", "b=1"]) == 130
    assert capsys.readouterr().err.strip() == "calib fit: interrupted"


def test_lammps_readers_name_a_binary_file(tmp_path):
    from calib.dem import read_lammps

    binary = tmp_path / "profile.txt"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(ValueError, match=r"profile file .*profile.txt is not a text file"):
        read_lammps(binary, binary)


def test_simulate_and_fit_echo_the_material(tmp_path, capsys, monkeypatch, cli_cache):
    """`calib simulate --scene channel` says which material it used (the shear case's,
    by default); `calib fit` echoes the values --known holds."""
    from calib import _cli

    out = tmp_path / "c.csv"
    assert _cli.main(["simulate", "--scene", "channel", "--points", "6",
                      "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "the channel scene's defaults at A = 0.83, mu_s = 0.205, b = 1.35" in err
    assert "set --A, --mu-s, --b" in err

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(calib, "fit", interrupted)
    assert _cli.main(["fit", str(out), "--known", "mu_s=0.2", "b=1"]) == 130
    assert "held at mu_s = 0.2, b = 1 (--known)" in capsys.readouterr().err


# -- data loss ------------------------------------------------------------------------------

def test_to_csv_refuses_to_overwrite_and_writes_atomically(tmp_path, shear, monkeypatch):
    """`Data.to_csv` once replaced the CSV and the TOML beside it (which the caller never
    named), neither atomically: now it refuses unless asked, and a write that fails
    half-way (a full disk) leaves the old file whole and no temporary file behind."""
    y, u, sigma = _shear_data(shear, n=6)
    data = calib.Data(shear, y, u, sigma=sigma)
    precious = tmp_path / "precious.csv"
    precious.write_text("y,u\n0.001,1e-5\n")
    with pytest.raises(FileExistsError, match=r"calib.Data.to_csv: .*precious.csv already "
                                              r"exists; pass overwrite=True") as refused:
        data.to_csv(precious)
    assert str(refused.value).startswith("calib.Data.to_csv: ")  # the message, as it reads
    assert refused.value.paths == [str(precious)]
    assert precious.read_text() == "y,u\n0.001,1e-5\n"
    # Only the TOML beside it exists: refused too, naming it.
    (tmp_path / "other.toml").write_text("[scene]\n")
    with pytest.raises(FileExistsError, match=r"other.toml already exists"):
        data.to_csv(tmp_path / "other.csv")
    assert not (tmp_path / "other.csv").exists()
    # Asked to: replaced, and read back as written.
    data.to_csv(precious, overwrite=True)
    np.testing.assert_array_equal(calib.Data.read(precious).u, data.u)
    before = precious.read_text()

    def disk_full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)
    with pytest.raises(OSError, match="No space left"):
        calib.Data(shear, y, 2 * u, sigma=sigma).to_csv(precious, overwrite=True)
    assert precious.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.toml", "precious.csv",
                                                          "precious.toml"]


def test_simulate_refuses_to_overwrite_without_force(tmp_path, capsys):
    """`calib simulate --out keep.csv` once replaced keep.csv and keep.toml, rc 0."""
    from calib import _cli

    keep = tmp_path / "keep.csv"
    keep.write_text("mine\n")
    args = ["simulate", "--points", "4", "--out", str(keep)]
    assert _cli.main(args) == _cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "keep.csv already exists; pass --force to replace" in err
    assert err.count("\n") == 1 and keep.read_text() == "mine\n"
    assert _cli.main([*args, "--force"]) == _cli.EXIT_OK
    assert calib.Data.read(keep).u.size == 4


# -- right flag, wrong advice ---------------------------------------------------------------

def test_one_reading_cannot_identify_a_noise_parameter(shear):
    """ScaledNoise on one reading was fitted and flagged with "R-hat 1.23, run more
    warm-up": the sampler's advice for what is an unidentifiable noise parameter."""
    y, u = np.array([0.5 * float(shear.H)]), np.array([1e-5])
    known = {"mu_s": 0.205, "b": 1.35}
    for kwargs, named in ((dict(sigma=1e-6, noise=calib.ScaledNoise()), "noise_scale"),
                          (dict(sigma=1e-6, noise=calib.NoiseFloor()), "noise_floor"),
                          (dict(sigma=None), "unknown noise level")):
        # Refused by the fit (before anything compiles), not by Data: a design's template
        # of one planned reading has no sigma yet.
        data = calib.Data(shear, y, u, **kwargs)
        with pytest.raises(ValueError, match=rf"calib.fit \(experiment 0\): one reading "
                                             rf"cannot identify .*{named}.*give more readings"):
            calib.fit(data, infer="A", known=known, progress=False)
    # Two readings may scale their error bars (no refusal: the check passes).
    two = calib.Data(shear, np.array([0.4, 0.6]) * float(shear.H), np.array([1e-5, 2e-5]),
                     sigma=1e-6, noise=calib.ScaledNoise())
    two.check_known(known, "calib.fit")


def test_one_sided_check_on_built_likelihoods():
    """`one_sided` on draws whose log-likelihood is built to be: Gaussian (bounded both
    ways: nothing), flat above the middle (the upper end is the prior's), flat below,
    flat everywhere (the prior's posterior: not one-sided, the no-information note's)."""
    from calib._inference.checks import one_sided

    rng = np.random.default_rng(0)
    a = rng.lognormal(0.0, 0.3, 2000)
    z = (np.log(a) - np.log(a).mean()) / np.log(a).std()
    cases = {"gaussian": -0.5 * z**2, "flat above": -0.5 * np.minimum(z, 0.0) ** 2,
             "flat below": -0.5 * np.maximum(z, 0.0) ** 2, "flat": 0.0 * z}
    found = {name: one_sided({"A": a}, {"u_0": ll[:, None]}, ["A"])
             for name, ll in cases.items()}
    assert found["gaussian"] == [] and found["flat"] == []
    assert [e["side"] for e in found["flat above"]] == ["upper"]
    assert [e["side"] for e in found["flat below"]] == ["lower"]
    assert found["flat above"][0]["edge"] == pytest.approx(np.quantile(a, 0.95), rel=0.02)
    # Draws whose solve failed (their predictions set to 0) are left out: here the upper
    # tail's, whose junk log-likelihood would otherwise read as a flat side.
    failed = (a > np.quantile(a, 0.9)) & (rng.uniform(size=a.size) < 0.8)
    broken = np.where(failed, 0.0, cases["gaussian"])
    assert one_sided({"A": a}, {"u_0": broken[:, None]}, ["A"]) != []
    assert one_sided({"A": a}, {"u_0": broken[:, None]}, ["A"], ~failed) == []


@pytest.mark.slow
def test_large_A_says_the_upper_end_is_the_prior(shear):
    """Readings made at A = 1e3 cannot tell A >= 50 from 1000: the fit gave A = 15
    [11.5, 19.2] with ok True. Now the verdict leads with the one-sided likelihood and the
    prior-data conflict (A sits far up the prior's tail)."""
    y, u, sigma = _shear_data(shear, A=1e3)
    fit = calib.fit(calib.Data(shear, y, u, sigma=sigma), infer=("A",),
                    known={"mu_s": 0.205, "b": 1.35}, method="map", progress=False)
    diag = fit.diagnostics
    assert not diag["ok"]
    assert diag["verdict"].startswith("Not ok: one-sided likelihood, prior-data conflict. "
                                      "the readings bound A on one side only: above ")
    first = diag["checks"][0]
    assert (first["kind"], first["severity"], first["parameter"]) == (
        "one-sided likelihood", "problem", "A")
    assert "the upper end of the interval" in diag["verdict"]
    assert "is the prior's, not the data's: report A > " in diag["verdict"]
    assert [(e["parameter"], e["side"]) for e in fit.one_sided] == [("A", "upper")]
    assert "prior-data conflict" in diag["verdict"]


def test_hstop_reports_speak_of_angles_and_conflicts():
    """H_stop data: at an angle below atan(mu_s) (mu_s known) nothing can stop; a misfit
    speaks of stopping heights at angles, not of "velocity residuals at y = 654 d"; data
    that put A eight prior sd up its tail say so (a prior-data conflict)."""
    theta = np.radians([22.0, 26.0, 30.0])
    known = {"mu_s": 0.382, "b": 0.938}
    with pytest.raises(ValueError, match=r"theta = \[18.0\] deg lie at or below atan\(mu_s\) "
                                         r"= 20.91 deg \(mu_s = 0.382, known\)"):
        calib.fit(calib.HStopData(np.radians([18.0, 26.0, 30.0]), [2e-3] * 3, 1e-4, d=8e-4),
                  infer="A", known=known, progress=False)
    misfit = calib.fit(calib.HStopData(theta, [2e-3] * 3, 1e-5, d=8e-4), infer="A",
                       known=known, progress=False).diagnostics["verdict"]
    assert misfit.startswith("Not ok: misfit. misfit: experiment 0 (Incline)")
    assert "stopping-height residuals worst at theta = 30 deg" in misfit
    assert "velocity" not in misfit and " d (" not in misfit
    hs = np.asarray(calib.h_stop(dict(A=50.0, mu_s=0.382), theta, d=8e-4))
    fit = calib.fit(calib.HStopData(theta, hs, 0.01 * hs, d=8e-4), infer="A", known=known,
                    progress=False)
    assert fit.interval("A")[0] > 40
    assert not fit.diagnostics["ok"]
    assert "sits 8 prior sd from the prior's centre" in fit.diagnostics["verdict"]


@pytest.mark.slow
def test_wrong_sign_readings_lead_with_the_misfit(shear):
    """Readings of the wrong sign: the verdict led with ESS and divergences and named the
    misfit last. The consequence leads now (here MAP falls back to NUTS: the sampler's
    statistics, if any, come after it)."""
    y, u, sigma = _shear_data(shear)
    fit = calib.fit(calib.Data(shear, y, -u, sigma=sigma), infer=("A",),
                    known={"mu_s": 0.205, "b": 1.35}, method="map", progress=False)
    verdict = fit.diagnostics["verdict"]
    assert not fit.diagnostics["ok"]
    assert verdict.startswith("Not ok: misfit")
    assert verdict.split(". ", 1)[1].startswith(
        "misfit: experiment 0 (Shear) disagrees with the model")
    assert fit.diagnostics["checks"][0]["experiment"] == 0


@pytest.mark.slow
def test_a_prior_dominated_parameter_is_a_caution_while_others_are_answered(shear):
    """A slow shear profile fixes A (mu_s known) but hardly b, the quasi-static regime: the
    fit was "flagged" for b alone. b is now a caution on b, the fit ok; a fit whose every
    parameter is its prior stays not ok (`test_a_reading_at_the_fixed_wall_...`)."""
    y, u, sigma = _shear_data(shear)
    fit = calib.fit(calib.Data(shear, y, u, sigma=sigma), infer=("A", "b"),
                    known={"mu_s": 0.205}, method="map", progress=False)
    diag = fit.diagnostics
    blind = [c for c in diag["checks"] if c["kind"] == "prior-dominated parameter"]
    assert [(c["parameter"], c["severity"]) for c in blind] == [("b", "caution")]
    assert diag["ok"] and diag["verdict"].startswith("Ok, with cautions. ")
    assert "no information about b" in diag["verdict"]
    lo, hi = fit.interval("A")
    assert lo < SHEAR_CASE["A"] < hi


def test_a_noise_model_parameter_at_an_end_of_its_prior_is_named(shear):
    """The GP-discrepancy MAP on a DEM profile went to an amplitude of 0.001 (its prior:
    half-normal, scale 0.1) with the misfit still flagged. Such a mode is named with its
    value and the prior's quantile it passed; an amplitude inside the prior is not."""
    from calib._inference.bounds import hyperparameter_notes
    from calib._inference.fit import make_job, plan_for

    y, u, sigma = _shear_data(shear)
    data = calib.Data(shear, y, u, sigma=sigma, noise=calib.GPDiscrepancy())
    job = make_job(data, ("A",), {"mu_s": 0.205, "b": 1.35}, None, plan_for("map"), 0)
    job.mode = dict(job.start_values, gp_amplitude=0.001)
    hyperparameter_notes(job)
    (note,) = job.notes
    assert note["kind"] == "hyperparameter collapse" and note["parameter"] == "gp_amplitude"
    assert "went to 0.001 at the mode, below its prior's 1% quantile 0.00125" in \
        note["message"]
    job.notes, job.mode["gp_amplitude"] = [], 0.05
    hyperparameter_notes(job)
    assert job.notes == []


@pytest.mark.slow
def test_a_mode_search_that_runs_out_of_steps_says_so(shear):
    """`calib.MAP(max_steps=...)` is the search's budget, an argument of the compiled
    search (the design of the prior-dominated test above: nothing new compiles); a
    search stopped by it is named with its budget, one that converges is not."""
    y, u, sigma = _shear_data(shear)
    data = calib.Data(shear, y, u, sigma=sigma)
    request = dict(infer=("A", "b"), known={"mu_s": 0.205}, progress=False)
    short = calib.fit(data, method=calib.MAP(max_steps=2), **request)
    inexact = [c for c in short.diagnostics["checks"] if c["kind"] == "inexact mode"]
    assert inexact and "ran out of its budget of 2 L-BFGS steps" in inexact[0]["message"]
    full = calib.fit(data, method="map", **request)
    assert short.solves["mode"] < full.solves["mode"]
    assert not any(c["kind"] == "inexact mode" for c in full.diagnostics["checks"])
