"""Experiment design (`calib.design`): the Fisher gain against the exact linear-Gaussian
answer, the ranking of a symmetry-breaking experiment above a repeat, nested Monte Carlo
against Fisher where the posterior is Gaussian, failures reported, and the candidate
grids, files and command line.

Cost: the shear scene's sensitivity program (64 draws), the channel's, and the shear
prediction program (nested MC, 1000 draws) are compiled once each in a process and
shared by every test here; the independent Jacobian comes from finite differences of
`calib.solve`.
"""

import json

import arviz as az
import jax
import numpy as np
import pytest

import calib
from calib._design.sensitivities import Evaluator
from calib._observations.experiments import Experiment

TRUTH = dict(A=0.83, mu_s=0.205, b=1.35)
NAMES = ("A", "mu_s", "b")
DRAWS = 64  # every Fisher design here uses 64 draws: one compiled program per scene
PRIOR_LOG_SD = 0.5  # the default log-normal priors


@pytest.fixture(scope="module")
def seen():
    """The profile already measured: the default shear scene, 12 interior readings at
    1 % of U, and its Jacobian (velocities / sigma, then wall stress / sigma_tau) in the
    log parameters by central differences of the forward model (independent of the
    implicit derivatives `calib.design` uses; through the design's prediction program,
    which the nested Monte Carlo test needs anyway, so that nothing more is compiled)."""
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 14)[1:-1]
    sigma, sigma_tau = 0.01 * float(scene.U), 0.05
    candidate = calib.Candidate(scene, y, sigma=sigma)
    exp = Experiment.build(candidate.template(), None)
    x0, h = np.log([TRUTH[p] for p in NAMES]), 1e-4
    steps = np.concatenate([x0 + h * np.eye(3), x0 - h * np.eye(3)])
    out, ok, _ = Evaluator().run("predict", exp, exp.sizes(), NAMES, {"t0": 1e-3}, steps)
    assert ok.all()
    whitened = out / np.append(np.full(len(y), sigma), sigma_tau)
    J = ((whitened[:3] - whitened[3:]) / (2 * h)).T
    return dict(scene=scene, y=y, sigma=sigma, sigma_tau=sigma_tau, J=J, x0=x0)


def _gaussian_belief(mean, cov, n, seed=0):
    x = np.random.default_rng(seed).multivariate_normal(mean, cov, n)
    return calib.Belief({p: np.exp(x[:, i]) for i, p in enumerate(NAMES)}, {},
                        covariance=cov)


def test_fisher_gain_is_the_exact_linear_gaussian_answer(seen):
    # A belief at one point with a given (correlated) covariance: the problem linearised
    # there. Exact, in the data space: I(theta; y) = 1/2 log det(J C0 J^T + I) for whitened
    # y = J theta + e; about A alone (mu_s, b nuisances) I(A; y) = I(theta; y) - I(theta_N;
    # y | A), the second with the conditional covariance of (mu_s, b) given A.
    C0 = np.array([[0.04, 0.03, 0.01], [0.03, 0.09, 0.02], [0.01, 0.02, 0.16]])
    belief = calib.Belief({p: np.full(DRAWS, TRUTH[p]) for p in NAMES}, {}, covariance=C0)
    candidate = calib.Candidate(seen["scene"], seen["y"], sigma=seen["sigma"],
                                wall_stress_sigma=seen["sigma_tau"])
    J, k = seen["J"], seen["J"].shape[0]
    exact = 0.5 * np.linalg.slogdet(J @ C0 @ J.T + np.eye(k))[1]
    S, N = [0], [1, 2]
    C_N = C0[np.ix_(N, N)] - C0[np.ix_(N, S)] @ np.linalg.solve(C0[np.ix_(S, S)],
                                                                C0[np.ix_(S, N)])
    exact_A = exact - 0.5 * np.linalg.slogdet(J[:, N] @ C_N @ J[:, N].T + np.eye(k))[1]
    full = calib.design([candidate], belief, method=calib.Fisher(draws=None)).rows[0]
    only_A = calib.design([candidate], belief, infer="A",
                          method=calib.Fisher(draws=None)).rows[0]
    assert full["gain"] == pytest.approx(exact, rel=1e-6)
    assert only_A["gain"] == pytest.approx(exact_A, rel=1e-6)
    # The expected posterior sd of A: the linear-Gaussian posterior covariance.
    post = np.linalg.inv(np.linalg.inv(C0) + J.T @ J)
    assert full["rel_sd_A"] == pytest.approx(np.sqrt(post[0, 0]), rel=1e-6)
    assert full["status"] == "ok" and full["gain_se"] == pytest.approx(0.0, abs=1e-9)


@pytest.fixture(scope="module")
def after_one_profile(seen):
    """What the seen profile taught (its velocities only): the Gaussian posterior of the
    log parameters from the default priors, 64 draws; and a design over a repeat of it,
    the same with the wall stress, a channel profile, a channel too weakly driven to flow,
    and a layer too tall for the fit's resolution."""
    Ju = seen["J"][:-1]
    cov = np.linalg.inv(np.eye(3) / PRIOR_LOG_SD**2 + Ju.T @ Ju)
    belief = _gaussian_belief(seen["x0"], cov, DRAWS, seed=1)
    shear, y, sigma = seen["scene"], seen["y"], seen["sigma"]
    channel = calib.Channel()
    yc = np.linspace(0.0, float(channel.H), 14)[1:-1]
    candidates = [
        calib.Candidate(shear, y, sigma=sigma, label="repeat"),
        calib.Candidate(shear, y, sigma=sigma, wall_stress_noise=0.01, label="wall stress"),
        calib.Candidate(channel, yc, noise=0.01, label="channel"),
        calib.Candidate(calib.Channel(G=2e3), yc, noise=0.01, label="no flow"),
        calib.Candidate(calib.Shear(H=200 * 0.8e-3), np.linspace(0.01, 0.15, 8),
                        noise=0.01, label="too tall"),
    ]
    table = calib.design(candidates, belief, method=calib.Fisher(draws=None))
    return belief, {row["label"]: row for row in table.rows}, table


def test_symmetry_breaking_experiments_rank_above_a_repeat(after_one_profile, seen):
    # One steady shear profile sees mu_s / A^2 and b / A^2 only; a repeat halves the noise
    # on those, while a wall stress or a stress-driven scene fixes the scale lambda of
    # (A, mu_s, b) -> (lambda A, lambda^2 mu_s, lambda^2 b).
    belief, rows, table = after_one_profile
    repeat, wall, channel = rows["repeat"], rows["wall stress"], rows["channel"]
    assert wall["rank"] < repeat["rank"] and channel["rank"] < repeat["rank"]
    assert wall["gain"] > repeat["gain"] + 1.0 and channel["gain"] > repeat["gain"] + 1.0
    # Along the ridge the repeat leaves A almost as uncertain as before; the others do not.
    now = table.belief["rel_sd"]["A"]
    assert repeat["rel_sd_A"] > 0.7 * now
    assert wall["rel_sd_A"] < 0.3 * now and channel["rel_sd_A"] < 0.3 * now
    # A repeat of the profile gains 1/2 log det(I + C1 F), C1 the belief's covariance and F
    # the profile's Fisher information (finite differences at the truth; the design
    # averages over the draws): at most 1/2 log 2 per direction the profile sees.
    Ju = seen["J"][:-1]
    exact = 0.5 * np.linalg.slogdet(np.eye(3) + belief.covariance @ Ju.T @ Ju)[1]
    assert repeat["gain"] == pytest.approx(exact, rel=0.05)
    assert repeat["gain"] < 1.5 * np.log(2)


def test_failed_and_no_flow_candidates_are_reported_not_scored_zero(after_one_profile):
    _, rows, table = after_one_profile
    tall, rigid = rows["too tall"], rows["no flow"]
    assert tall["rank"] is None and np.isnan(tall["gain"]) and tall["failed"] == 1.0
    assert tall["status"].startswith("failed") and "UNDERRESOLVED" in tall["status"]
    assert rigid["rank"] is None and np.isnan(rigid["gain"]) and rigid["no_flow"] == 1.0
    assert rigid["status"].startswith("no flow")
    # Unscored candidates come last, the scored ones carry ranks 1..n.
    assert [r["rank"] for r in table.rows] == [1, 2, 3, None, None]
    assert "no flow" in table.to_markdown() and np.isnan(table.to_dict()["gain"][-1])


def test_nested_mc_agrees_with_fisher_where_the_posterior_is_gaussian(seen):
    # A belief narrow enough (3 % in each parameter) for the model to be linear across
    # it, and readings noisy enough (2 %) for a gain of about one nat, well below the log
    # of the inner draws.
    scene = calib.Shear(U=20 * calib.Shear().U)
    belief = _gaussian_belief(seen["x0"], np.eye(3) * 0.03**2, 1000, seed=2)
    candidate = calib.Candidate(scene, seen["y"], noise=0.02, wall_stress_noise=0.02)
    fisher = calib.design([candidate], belief, method=calib.Fisher(draws=DRAWS)).rows[0]
    nmc = calib.design([candidate], belief, method=calib.NestedMC(draws=1000)).rows[0]
    assert 0.5 < fisher["gain"] < 2.0
    assert abs(nmc["gain"] - fisher["gain"]) < 3 * nmc["gain_se"] + 0.03
    assert nmc["lower"] <= nmc["gain"]
    for p in NAMES:
        assert nmc[f"rel_sd_{p}"] == pytest.approx(fisher[f"rel_sd_{p}"], rel=0.05)


def test_design_grid_spans_any_scene_kind_and_checks_its_keys():
    grid = calib.design_grid("shear", U=[1e-4, 1e-3], Pw=[30.0, 90.0],
                             wall_stress=[False, True], noise=0.01,
                             wall_stress_noise=0.02, points=[10, 20],
                             cost=lambda c: 1.0 + c.scene.U * 1e3)
    assert len(grid) == 16
    assert {c.settings["U"] for c in grid} == {1e-4, 1e-3}
    assert sum(c.wall_stress for c in grid) == 8 and {len(c) for c in grid} == {10, 20}
    assert grid[-1].cost == pytest.approx(2.0)
    assert "U=0.001" in grid[-1].label and "wall stress" in grid[-1].label
    # Scenes come from the registry: the annular cell takes its own settings.
    cells = calib.design_grid("couette", V=[1e-4, 1e-3], heights=[[0.1, 0.5], [0.2, 0.9]],
                              sigma=1e-6)
    assert len(cells) == 4 and cells[0].y.min() >= float(cells[0].scene.R_in)
    with pytest.raises(ValueError, match="no setting \\['U'\\]"):
        calib.design_grid("channel", U=[1.0], noise=0.01)
    with pytest.raises(ValueError, match="unknown `scene_kind`"):
        calib.design_grid("heap", noise=0.01)
    with pytest.raises(ValueError, match="exactly one of `noise`"):
        calib.design_grid("shear")
    with pytest.raises(ValueError, match="wall_stress=True needs"):
        calib.design_grid("shear", wall_stress=True, noise=0.01)
    with pytest.raises(ValueError, match="`y` must lie in"):
        calib.Candidate(calib.Shear(), [0.5], noise=0.01)
    with pytest.raises(ValueError, match="`noise` must be a positive number"):
        calib.Candidate(calib.Shear(), [0.001], noise=-0.01)


def test_candidate_files_and_refused_requests(tmp_path):
    path = tmp_path / "candidates.toml"
    path.write_text('[defaults]\nnoise = 0.01\npoints = 12\n\n'
                    '[[candidate]]\nkind = "shear"\nU = 1e-3\nwall_stress = true\n'
                    'wall_stress_noise = 0.01\ncost = 2.0\nlabel = "fast with torque"\n\n'
                    '[[grid]]\nkind = "channel"\nG = [6e4, 8e4]\n')
    cands = calib.read_candidates(path)
    assert [c.label for c in cands][0] == "fast with torque" and len(cands) == 3
    assert cands[0].wall_stress and cands[0].cost == 2.0 and len(cands[1]) == 12
    path.write_text('[[candidate]]\nkind = "shear"\nU = [1e-3, 1e-2]\nnoise = 0.01\n')
    with pytest.raises(ValueError, match="write ranges in a \\[\\[grid\\]\\]"):
        calib.read_candidates(path)
    belief = calib.Belief.from_prior("A", known={"mu_s": 0.2, "b": 1.3}, draws=20)
    assert len(belief) == 20 and belief.covariance[0, 0] == pytest.approx(0.25)
    one = [calib.Candidate(calib.Shear(), [0.008], noise=0.01)]
    with pytest.raises(ValueError, match="which the belief holds fixed"):
        calib.design(one, belief, infer=("A", "mu_s"))
    with pytest.raises(ValueError, match="needs a `cost`"):
        calib.design(one, belief, rank_by="gain_per_cost")
    with pytest.raises(ValueError, match="`method` must be"):
        calib.design(one, belief, method="bayes")
    three = _gaussian_belief(np.zeros(3), np.eye(3), 20)
    with pytest.raises(ValueError, match="for a subset `infer`"):
        calib.design(one, three, infer="A", method=calib.NestedMC())
    with pytest.raises(ValueError, match="not positive definite"):
        calib.Belief({"A": np.ones(5)}, {"mu_s": 0.2, "b": 1.0})
    with pytest.raises(ValueError, match="`draws` must be an integer"):
        calib.Fisher(draws=0)


@pytest.fixture
def _private_cache(tmp_path, monkeypatch):
    """The command line turns on JAX's persistent cache: keep it in this test's folder and
    switch it off again (as tests/test_cli.py does)."""
    from jax.experimental.compilation_cache import compilation_cache

    monkeypatch.setenv("NGF_CALIB_CACHE", str(tmp_path / "cache"))
    saved = {name: getattr(jax.config, name) for name in (
        "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")}
    yield
    for name, value in saved.items():
        jax.config.update(name, value)
    compilation_cache.reset_cache()


def test_command_line_ranks_candidates_from_a_saved_fit(tmp_path, after_one_profile, capsys,
                                                        _private_cache):
    from calib._cli import EXIT_OK, EXIT_USAGE, main

    belief = after_one_profile[0]
    # A saved fit as `Fit.save` writes it: the posterior group (chain, draw) in
    # posterior.nc, what was inferred and known in summary.json.
    folder = tmp_path / "fit"
    folder.mkdir()
    az.from_dict({"posterior": {p: belief.draws[p].reshape(2, -1) for p in NAMES}}) \
        .to_netcdf(folder / "posterior.nc")
    (folder / "summary.json").write_text(json.dumps({"infer": list(NAMES),
                                                     "known": {"t0": 1e-3}}))
    toml = tmp_path / "candidates.toml"
    toml.write_text('[[grid]]\nkind = "shear"\nwall_stress = [false, true]\n'
                    'wall_stress_noise = 0.01\nnoise = 0.01\npoints = 12\n')
    out = tmp_path / "design"
    assert main(["design", str(folder), "--candidates", str(toml), "--draws", str(DRAWS),
                 "--out", str(out)]) == EXIT_OK
    doc = json.loads((out / "design.json").read_text())
    assert doc["rows"][0]["label"].endswith("+ wall stress")
    assert (out / "design.png").stat().st_size > 1000
    assert (out / "design.csv").exists() and "| 1 |" in (out / "design.md").read_text()
    assert "wall stress" in capsys.readouterr().out
    assert main(["design", str(tmp_path / "nowhere"), "--candidates", str(toml)]) == EXIT_USAGE
    assert "not found" in capsys.readouterr().err


@pytest.mark.full_studies
def test_design_study_smoke(tmp_path):
    """studies/design.py at its tiny budget writes its tables and figures."""
    import csv
    import os
    import sys

    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from studies import design as study

    study.main(["--budget", "tiny", "--out", str(tmp_path)])
    for name in ("design_steps.csv", "design_picks.md", "design_final.md",
                 "design_volume.png", "design_sd.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    with open(tmp_path / "design_steps.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["strategy"] for r in rows} == {"designed", "grid", "random"}
    assert all(np.isfinite(float(r["log_volume"])) for r in rows)


_SPLIT_DESIGN = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
import calib
assert jax.local_device_count() == 2
belief = calib.Belief.from_prior(("A",), known={"mu_s": 0.205, "b": 1.35})
candidates = calib.design_grid("shear", U=[1e-4, 3e-2], noise=0.01)
table = calib.design(candidates, belief, method=calib.Fisher(draws=8))
print(table.rows[0]["label"])
"""


@pytest.mark.slow
def test_a_design_split_over_two_devices_is_stored_and_loaded(tmp_path):
    """Two CPU devices (the command line sets them) with the persistent cache on: the
    sensitivity program, split over the devices, was exported for 2 and then compiled
    in a one-device context, which JAX refuses ("exported for 2 devices and is called in
    a context with 1 devices"). Now traced and stored, then loaded, in fresh processes."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    for _ in range(2):  # the first traces and stores, the second loads
        run = subprocess.run([sys.executable, "-c", _SPLIT_DESIGN, str(tmp_path)], env=env,
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
    assert list((tmp_path / "ngf-calib-programs").glob("*.jaxexport"))
