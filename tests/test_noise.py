"""Noise models (calib.KnownNoise, ScaledNoise, NoiseFloor, StudentT, GPDiscrepancy): each
recovers what
was planted in its data, the predictive groups follow it, files keep it, bad arguments are
refused. MAP + Laplace fits of A in steady shear (mu_s, b known), small budgets."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

import calib
from calib._inference.programs import design_key, observations
from calib._observations.experiments import Experiment

from conftest import SHEAR_CASE

KNOWN = dict(mu_s=SHEAR_CASE["mu_s"], b=SHEAR_CASE["b"])
N = 40
BUDGET = dict(known=KNOWN, method=calib.MAP(num_draws=400), max_predictive=400,
              progress=False)


@pytest.fixture(scope="module")
def profile():
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), N + 2)[1:-1]
    u = np.asarray(calib.simulate(scene, SHEAR_CASE, jnp.asarray(y), model="steady"))
    return scene, y, u, 0.01 * float(scene.U)


@pytest.fixture(scope="module")
def scaled_and_floor(profile):
    """One fit of two experiments of one material: readings with 3x the noise their error
    bars say (ScaledNoise), and readings with error bars of 0.3 % of U plus an unreported
    2 % of U (NoiseFloor)."""
    scene, y, u, sigma = profile
    U = float(scene.U)
    small, floor = 0.003 * U, 0.02 * U
    rng = np.random.default_rng(2)
    data = [calib.Data(scene, y, u + 3 * sigma * rng.standard_normal(N), sigma=sigma,
                       noise=calib.ScaledNoise()),
            calib.Data(scene, y, u + np.hypot(small, floor) * rng.standard_normal(N),
                       sigma=small, noise=calib.NoiseFloor())]
    return calib.fit(data, **BUDGET), floor


@pytest.mark.heavy
def test_scaled_noise_recovers_a_planted_factor(scaled_and_floor):
    fit, _ = scaled_and_floor
    lo, hi = fit.interval("noise_scale_0")
    assert lo < 3.0 < hi and hi < 4.0, (lo, hi)
    assert fit.estimate["A"] == pytest.approx(SHEAR_CASE["A"], rel=0.05)


@pytest.mark.heavy
def test_noise_floor_recovers_a_planted_floor(scaled_and_floor):
    """The floor [m/s] is found, and the predictive's log-likelihood is Gaussian with sd
    sqrt(sigma^2 + s^2) per draw."""
    fit, floor = scaled_and_floor
    lo, hi = fit.interval("noise_floor_1")
    assert lo < floor < hi and hi < 2 * floor, (lo / floor, hi / floor)
    data = fit.experiments[1].data
    s = fit.posterior["posterior"]["noise_floor_1"].values.reshape(-1)
    mean = fit.posterior["posterior_predictive"]["u_mean_1"].values.reshape(s.size, N)
    ll = fit.posterior["log_likelihood"]["u_1"].values.reshape(s.size, N)
    sd = np.sqrt(data.sigma**2 + s[:, None] ** 2)
    np.testing.assert_allclose(ll, scipy.stats.norm.logpdf(data.u, mean, sd), rtol=1e-10)
    # The scaled experiment: sd = c sigma.
    c = fit.posterior["posterior"]["noise_scale_0"].values.reshape(-1, 1)
    mean = fit.posterior["posterior_predictive"]["u_mean_0"].values.reshape(s.size, N)
    ll = fit.posterior["log_likelihood"]["u_0"].values.reshape(s.size, N)
    np.testing.assert_allclose(
        ll, scipy.stats.norm.logpdf(fit.experiments[0].data.u, mean,
                                    c * fit.experiments[0].data.sigma), rtol=1e-10)


@pytest.fixture(scope="module")
def outlier_fits(profile):
    scene, y, u, sigma = profile
    rng = np.random.default_rng(0)
    observed = u + sigma * rng.standard_normal(N)
    observed[N // 2] += 40 * sigma  # one reading 40 error bars off, mid-layer
    return {type(noise).__name__: calib.fit(calib.Data(scene, y, observed, sigma=sigma,
                                                        noise=noise), **BUDGET)
            for noise in (calib.KnownNoise(), calib.StudentT(nu=4))}


@pytest.mark.heavy
def test_student_t_is_robust_to_an_outlier(outlier_fits):
    shift = {}
    for name, fit in outlier_fits.items():
        draws = fit.posterior["posterior"]["A"].values
        shift[name] = (fit.estimate["A"] - SHEAR_CASE["A"]) / draws.std()
    assert shift["KnownNoise"] > 2.0, shift  # the Gaussian is pulled off the truth
    assert abs(shift["StudentT"]) < 1.0, shift


@pytest.mark.heavy
def test_student_t_predictive_groups(outlier_fits):
    """Pointwise log-likelihood: Student-t with nu = 4 and scale sigma; the replicated
    readings have the t's heavy tails (kurtosis far above a Gaussian's)."""
    fit = outlier_fits["StudentT"]
    data = fit.experiments[0].data
    mean = fit.posterior["posterior_predictive"]["u_mean_0"].values.reshape(-1, N)
    ll = fit.posterior["log_likelihood"]["u_0"].values.reshape(-1, N)
    np.testing.assert_allclose(
        ll, scipy.stats.t.logpdf(data.u, 4.0, loc=mean, scale=data.sigma), rtol=1e-10)
    noise = (fit.posterior["posterior_predictive"]["u_0"].values.reshape(-1, N) - mean)
    assert scipy.stats.kurtosis((noise / data.sigma).ravel()) > 2.0
    gaussian = outlier_fits["KnownNoise"]
    noise = (gaussian.posterior["posterior_predictive"]["u_0"].values.reshape(-1, N)
             - gaussian.posterior["posterior_predictive"]["u_mean_0"].values.reshape(-1, N))
    assert abs(scipy.stats.kurtosis((noise / data.sigma).ravel())) < 0.3


def test_default_noise_keeps_the_design(profile):
    """KnownNoise (given or by default) adds nothing to a design; any other model is a
    different program."""
    scene, y, u, sigma = profile
    keys = []
    for noise in (None, calib.KnownNoise(), calib.ScaledNoise(), calib.ScaledNoise(2.0),
                  calib.StudentT(nu=4), calib.StudentT(nu=5)):
        exp = Experiment.build(calib.Data(scene, y, u, sigma=sigma, noise=noise), None)
        keys.append(design_key([exp], ("A",), KNOWN, calib._inference.priors.default_priors(), {}))
        assert set(observations([exp], KNOWN)["data"][0]) == {"design", "mask", "u", "sigma",
                                                              "weight"}
    assert keys[0] == keys[1]
    assert len(set(keys[1:])) == 5


def test_noise_models_round_trip_through_files(tmp_path, profile):
    scene, y, u, sigma = profile
    for noise in (calib.KnownNoise(), calib.ScaledNoise(log_sd=0.5),
                  calib.NoiseFloor(prior_scale=0.05), calib.StudentT(nu=3)):
        data = calib.Data(scene, y, u, sigma=sigma, noise=noise)
        path = data.to_csv(tmp_path / "d.csv", overwrite=True)
        back = calib.Data.read(path)
        assert back.noise == noise
        if isinstance(noise, calib.KnownNoise):  # the default writes no [noise] table
            assert "[noise]" not in path.with_suffix(".toml").read_text()
    text = path.with_suffix(".toml").read_text()
    assert '[noise]\nkind = "student_t"\nnu = 3.0' in text
    for table, match in (('kind = "gauss"', "kind = one of"),
                         ('kind = "student_t"\nnu = -1.0', "`nu` must be finite and positive"),
                         ('kind = "scaled"\nnu = 4.0', "takes no fields")):
        path.with_suffix(".toml").write_text(text.split("[noise]")[0] + "[noise]\n" + table)
        with pytest.raises(ValueError, match=match):
            calib.Data.read(path)


@pytest.mark.parametrize("make, match", [
    (lambda: calib.StudentT(nu=0), r"StudentT: `nu` must be finite and positive"),
    (lambda: calib.StudentT(nu=-2.0), r"`nu` must be finite and positive"),
    (lambda: calib.StudentT(nu=float("inf")), r"`nu` must be finite and positive"),
    (lambda: calib.StudentT(nu="four"), r"`nu` must be a number"),
    (lambda: calib.ScaledNoise(log_sd=0.0), r"ScaledNoise: `log_sd`"),
    (lambda: calib.NoiseFloor(prior_scale=float("nan")), r"NoiseFloor: `prior_scale`"),
])
def test_bad_noise_parameters(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_noise_models_that_need_sigma(profile):
    scene, y, u, _ = profile
    for noise in (calib.ScaledNoise(), calib.NoiseFloor()):
        with pytest.raises(ValueError, match=r"needs `sigma`"):
            calib.Data(scene, y, u, noise=noise)
    with pytest.raises(ValueError, match=r"`noise` must be calib.KnownNoise\(\)"):
        calib.Data(scene, y, u, sigma=1e-6, noise="student_t")
    # StudentT without sigma infers its scale (named like an unknown noise level).
    exp = Experiment.build(calib.Data(scene, y, u, noise=calib.StudentT()), None)
    assert "u_max" in observations([exp], KNOWN)["data"][0]


# -- GPDiscrepancy ---------------------------------------------------------------------


def _gp_case(sigma_given=True):
    """Seven uneven readings of the default shear scene, heteroscedastic error bars, a
    smooth made-up model profile, and GP values (eta = 3 % of U, l = 2.2 d)."""
    scene = calib.Shear()
    d, U = float(scene.d), float(scene.U)
    y = d * np.array([1.0, 2.5, 3.0, 5.0, 6.5, 9.0, 11.0])
    mean = U * (y / float(scene.H)) ** 2
    sigma = U * np.array([0.01, 0.02, 0.012, 0.008, 0.015, 0.01, 0.02])
    u = mean + U * np.array([0.03, -0.01, 0.02, 0.04, -0.02, 0.0, 0.05])
    data = calib.Data(scene, y, u, sigma=sigma if sigma_given else None,
                      noise=calib.GPDiscrepancy())
    eta, length = 0.03, 2.2
    # The covariance written out element by element, apart from the library's.
    cov = np.array([[(eta * U) ** 2 * np.exp(-((a - b) / d) ** 2 / (2 * length**2))
                     for b in y] for a in y]) + np.diag(sigma**2)
    return data, mean, sigma, {"gp_amplitude": eta, "gp_length": length}, cov


def test_gp_likelihood_is_the_multivariate_normal():
    """The model's likelihood is scipy's multivariate normal of covariance K + diag(sigma^2)
    (with sigma given, and with one inferred level)."""
    for given in (True, False):
        data, mean, sigma, values, cov = _gp_case(given)
        noise = data.noise
        o = noise.observe(data, data.scene)
        s = sigma if given else 0.011 * float(data.scene.U)
        if not given:
            cov = cov - np.diag(sigma**2) + s**2 * np.eye(sigma.size)
        lp = noise.likelihood(jnp.asarray(mean), jnp.asarray(s), values, o).log_prob(
            jnp.asarray(data.u))
        expected = scipy.stats.multivariate_normal(mean, cov).logpdf(data.u)
        assert float(lp) == pytest.approx(expected, rel=1e-8, abs=1e-6)
        # Padded (as the fit's programs pad readings to a bucket), with junk past the
        # readings: the padding adds log(2 pi) / 2 per entry and nothing else.
        extra = 5
        padded = {k: jnp.concatenate([jnp.asarray(v), jnp.full((extra, *np.shape(v)[1:]), 7.0)])
                  if np.ndim(v) >= 1 else v for k, v in o.items()}
        padded["mask"] = jnp.arange(sigma.size + extra) < sigma.size
        padded["u"] = jnp.concatenate([jnp.asarray(data.u), jnp.zeros(extra)])
        s_pad = jnp.concatenate([jnp.broadcast_to(jnp.asarray(s), sigma.shape),
                                 jnp.full(extra, 3.0)])
        lp_pad = noise.likelihood(jnp.concatenate([jnp.asarray(mean), jnp.full(extra, 2.0)]),
                                  s_pad, values, padded).log_prob(padded["u"])
        assert float(lp_pad) + 0.5 * extra * np.log(2 * np.pi) == pytest.approx(
            float(lp), rel=1e-12, abs=1e-9)


def test_gp_loo_whitening_and_replicates_against_brute_force():
    """Pointwise log-likelihoods: the closed-form leave-one-out conditional equals, per
    reading and draw, the normal conditional of u_i on the other readings computed by
    partitioning the covariance; the whitened residuals' squares sum to r^T C^-1 r; the
    replicates have covariance C."""
    data, mean, sigma, values, cov = _gp_case()
    noise = data.noise
    S = 3
    means = mean[None, :] + float(data.scene.U) * np.array([[0.0], [0.01], [-0.02]])
    draws = {k: np.full((S, 1), v) for k, v in values.items()}
    groups = noise.predictive(data, means, sigma[None, :], draws, np.random.default_rng(0))
    n = data.u.size
    for s in range(S):
        r = data.u - means[s]
        for i in range(n):
            rest = np.delete(np.arange(n), i)
            w = np.linalg.solve(cov[np.ix_(rest, rest)], cov[rest, i])
            mu = means[s, i] + w @ r[rest]
            var = cov[i, i] - cov[i, rest] @ w
            assert groups["loglik"][s, i] == pytest.approx(
                scipy.stats.norm.logpdf(data.u[i], mu, np.sqrt(var)), rel=1e-7, abs=1e-7)
        assert np.sum(groups["white"][s] ** 2) == pytest.approx(r @ np.linalg.solve(cov, r),
                                                                rel=1e-7)
    np.testing.assert_allclose(groups["sd"], np.sqrt(np.diag(cov))[None, :].repeat(S, 0),
                               rtol=1e-7)
    many = 20000
    rep = noise.predictive(data, np.repeat(mean[None, :], many, 0), sigma[None, :],
                           {k: np.full((many, 1), v) for k, v in values.items()},
                           np.random.default_rng(1))["u"]
    empirical = np.cov((rep - mean).T)
    # Sampling error of a covariance entry from 20000 draws: ~1 % of the largest.
    assert np.max(np.abs(empirical - cov)) < 0.04 * np.max(cov)


@pytest.fixture(scope="module")
def bump_fits(profile):
    """Readings of the shear profile (A = 0.83, mu_s, b known) with 1 % noise plus a smooth
    bump of 4 sigma, 2.5 d wide, at mid-layer: under KnownNoise and GPDiscrepancy."""
    scene, y, u, sigma = profile
    d = float(scene.d)
    rng = np.random.default_rng(0)
    observed = u + 4 * sigma * np.exp(-0.5 * ((y / d - 12.0) / 2.5) ** 2) \
        + sigma * rng.standard_normal(N)
    return {type(noise).__name__: calib.fit(calib.Data(scene, y, observed, sigma=sigma,
                                                        noise=noise), **BUDGET)
            for noise in (calib.KnownNoise(), calib.GPDiscrepancy())}


def test_gp_discrepancy_absorbs_a_planted_bump(bump_fits):
    """KnownNoise is flagged and its A misses the truth (measured over 5 noise seeds: A
    0.907-0.919, 94 % interval lower end >= 0.89, p = 0); the GP is not flagged (p 0.08-0.94),
    its interval covers A = 0.83 (0.70-0.79 to 0.95-1.00: wider, as the discrepancy
    competes with A), and PSIS-LOO prefers it (elpd +25 to +42)."""
    known, gp = bump_fits["KnownNoise"], bump_fits["GPDiscrepancy"]
    m_known, m_gp = known.diagnostics["misfit"][0], gp.diagnostics["misfit"][0]
    assert m_known["flagged"] and m_known["p_value"] < 0.01, m_known["p_value"]
    assert not m_gp["flagged"] and m_gp["p_value"] > 0.2, m_gp["p_value"]
    # The GP's chi^2 is whitened with the full covariance: far below the diagonal one's.
    assert m_gp["chi2"] < 0.5 * m_known["chi2"], (m_gp["chi2"], m_known["chi2"])
    lo, hi = known.interval("A")
    assert lo > SHEAR_CASE["A"] + 0.03, (lo, hi)
    lo, hi = gp.interval("A")
    assert lo < SHEAR_CASE["A"] - 0.05 and SHEAR_CASE["A"] + 0.05 < hi, (lo, hi)
    # A discrepancy is found: eta's interval stays clear of zero.
    lo, hi = gp.interval("gp_amplitude")
    assert 0.005 < lo and hi < 0.06, (lo, hi)
    table = calib.compare({"known": known, "gp": gp}, round_to="none")
    assert table.index[0] == "gp" and table.loc["known", "elpd_diff"] < -15.0, table


def test_gp_round_trips_through_files(tmp_path, profile):
    scene, y, u, sigma = profile
    for noise in (calib.GPDiscrepancy(), calib.GPDiscrepancy(4.0, amplitude_scale=0.05),
                  calib.GPDiscrepancy(length_median=2.0, length_log_sd=0.3)):
        data = calib.Data(scene, y, u, sigma=sigma, noise=noise)
        path = data.to_csv(tmp_path / "d.csv", overwrite=True)
        assert calib.Data.read(path).noise == noise
    assert '[noise]\nkind = "gp"' in path.with_suffix(".toml").read_text()


@pytest.mark.parametrize("make, match", [
    (lambda: calib.GPDiscrepancy(length=-2.0),
     r"GPDiscrepancy: `length` must be finite and positive, got -2.0"),
    (lambda: calib.GPDiscrepancy(length="3d"), r"GPDiscrepancy: `length` must be a number"),
    (lambda: calib.GPDiscrepancy(amplitude_scale=0.0), r"`amplitude_scale` must be finite"),
    (lambda: calib.GPDiscrepancy(length_log_sd=float("inf")), r"`length_log_sd` must be"),
])
def test_bad_gp_parameters(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_gp_refuses_what_it_cannot_serve(profile):
    """Transient readings, and lengths below the reading spacing or above the readings'
    span, are refused with the argument named."""
    scene, y, u, sigma = profile
    with pytest.raises(ValueError, match=r"GPDiscrepancy\(\)` models a discrepancy in height "
                                         r"only and refuses transient data"):
        calib.Data(scene, y, u, t=np.full(y.size, 0.1), sigma=sigma,
                   noise=calib.GPDiscrepancy())
    # The readings are 0.49 d apart and span 19.5 d.
    with pytest.raises(ValueError, match=r"`length` = 0.2 d is below the readings' spacing"):
        calib.Data(scene, y, u, sigma=sigma, noise=calib.GPDiscrepancy(length=0.2))
    with pytest.raises(ValueError, match=r"`length_median` = 50 d exceeds the readings' span"):
        calib.Data(scene, y, u, sigma=sigma, noise=calib.GPDiscrepancy(length_median=50.0))
