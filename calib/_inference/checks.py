"""Model-against-data checks of a fit: misfit, tension between experiments, comparison.

A sampler that converged says nothing about whether the model can make the data. These
checks do:

* **Misfit** (`misfit`), per experiment, by a posterior-predictive check (A. Gelman,
  X.-L. Meng & H. Stern, "Posterior predictive assessment of model fitness via realized
  discrepancies", Statistica Sinica 6, 1996). The discrepancy is the chi^2 of the
  readings, velocities and wall stress together, in units of their noise,

      D(y, theta) = sum_i ((y_i - m_i(theta)) / s_i(theta))^2,

  with m the model's prediction and s the noise sd of the draw (`u_sd_{k}` of the
  predictive: the given sigma, or the inferred one). A noise model of correlated readings
  (`calib.GPDiscrepancy`) gives the residuals whitened by its full covariance C instead
  (`u_white_{k}`, `u_white_rep_{k}`): D = r^T C^-1 r, still chi^2_n under the model. Its
  p-value is the share of posterior draws theta_s whose replicated readings y_rep,s (the
  predictive group's `u_{k}`, `wall_stress_{k}`) are at least as discrepant: p = mean_s
  [D(y_rep,s, theta_s) >= D(y, theta_s)]. NUTS uses its draws, MAP its Laplace draws;
  the PINN, a single point, gets the plain chi^2 test P(chi^2_n >= D(y, theta_hat)) with
  n degrees of freedom (no correction for the fitted parameters, so it errs towards
  passing).

  The level: a fit's misfit alarm fires with probability `MISFIT_LEVEL` = 1 % when the
  model and its noise are right, shared over the experiments (Bonferroni: each of K
  experiments is flagged below 1 % / K). One in a hundred correct calibrations flagged
  is a cost a user can bear (refit, look at the residuals); a wrong model reported as
  fine is not. The posterior-predictive p-value is conservative (its draws fit the data
  they are checked against), so the realised rate is at or below the level: measured by
  `calib.sbc` (`Calibration.false_alarm_rate`, benchmarks/sbc.py). With S draws the
  p-value resolves 1/S; the flag needs (count + 1) / (S + 1) < level, a Monte Carlo
  p-value that keeps the level at any S (A. C. Davison & D. V. Hinkley, "Bootstrap
  methods and their application", 1997, section 4.2). An inferred noise level absorbs
  misfit into sigma: the check then sees misfit of shape only, weakly.

  Beside the p-value: the standardized residuals at the posterior-mean prediction (in
  units of the rms noise sd of the draws), where the worst of them lie (heights, times),
  and ArviZ's PSIS-LOO (elpd, Pareto k per reading: A. Vehtari, A. Gelman & J. Gabry,
  Statistics and Computing 27, 2017) and LOO-PIT values where there are draws.

* **Tension** (`tension`): with several experiments sharing parameters, each one alone
  (same priors and known values; the joint fit's programs with the other experiments'
  likelihoods weighted by 0, so nothing new compiles) gives a MAP and a Laplace
  covariance in the prior's unconstrained coordinates (log A, log mu_s, ... for the
  default log-normal priors).
  Two experiments are compared on what both of them identify: a quantity whose
  posterior variance is at most `IDENTIFIED` (2 %) of its prior variance in each, i.e.
  data that beat the prior at least 49-fold in that direction (the prior's pull on the
  mode is then below ~1/7 of the prior-to-data distance). Each parameter so identified
  by both is compared, |m_i - m_j| / sqrt(s_i^2 + s_j^2); and on the whole subspace both
  identify (e.g. mu_s / A^2 and b / A^2 for two steady shear profiles, docs/model.md,
  "Identifiability"), the Mahalanobis distance, chi^2 with r degrees of freedom under
  agreement, is turned into the normal sd of equal tail probability and reported with
  its worst combination. Above `TENSION_SD` = 3 sd the fit is flagged.

* **One-sided likelihood** (`one_sided`): a posterior that the readings bound on one
  side only, its other end set by the prior. The draws are ordered by a parameter, and
  the log-likelihood of the readings (the pointwise values of the predictive, summed) is
  compared between the middle fifth of the draws and each outer twentieth: in a posterior
  the data bound on both sides it falls by ~1.9 towards either end (z ~ 1.96 in the
  tails, chi^2 / 2); where the likelihood is flat (no-flow readings, whose every A above
  the critical value predicts the same rigid layer; or readings that cannot tell A = 50
  from A = 1000) it does not fall at all. Flagged when it falls by less than
  `FLAT_DROP` on one side and by more than `BOUNDED_DROP` on the other.

* **Comparison** (`compare`): ArviZ's PSIS-LOO comparison of fits of the same readings
  under different models (noise models, slip, boundary conditions).
"""

from __future__ import annotations

import math
import re
import warnings

import jax.numpy as jnp
import numpy as np

from .programs import observations, programs_for

MISFIT_LEVEL = 0.01
TENSION_SD = 3.0
IDENTIFIED = 0.02
_WORST = 3  # readings named in `worst`


def _chi2_sf(x, dof):
    """P(chi^2_dof >= x): the regularized upper incomplete gamma function."""
    import jax.scipy.special as jsp

    return float(jsp.gammaincc(0.5 * dof, 0.5 * np.maximum(x, 0.0)))


def _equivalent_sd(p):
    """The two-sided normal deviate of tail probability p."""
    import jax.scipy.special as jsp

    return float(-jsp.ndtri(0.5 * max(float(p), 1e-300)))


# -- misfit ------------------------------------------------------------------------------


def misfit(experiments, predictive, *, single_point, level=MISFIT_LEVEL) -> list[dict]:
    """Per experiment: the chi^2 discrepancy, its posterior-predictive p-value, the
    standardized residuals and where they are worst (see the module docstring).

    Args:
        experiments: the fit's `Experiment`s.
        predictive: flat draws (draw, point) by name, as `calib._inference.fit._predictive_groups`
            makes them: `u_{k}` (replicated readings), `u_mean_{k}` (the model),
            `u_sd_{k}` (the noise sd of each draw and reading), optionally `u_white_{k}`
            and `u_white_rep_{k}` (whitened residuals of data and replicates, which then
            make the chi^2), and with a wall stress
            `wall_stress_{k}`, `wall_stress_mean_{k}` (and optionally
            `wall_stress_sd_{k}`; else the data's `wall_stress_sigma`).
        single_point: the fit is one point (a PINN estimate): the chi^2 test there.
        level: the family-wise level, shared over the experiments.
    """
    K = len(experiments)
    out = []
    for k, exp in enumerate(experiments):
        data = exp.data
        mean = np.asarray(predictive[f"u_mean_{k}"], dtype=float)
        S, n = mean.shape
        sd = predictive.get(f"u_sd_{k}")
        if sd is None:  # no noise model's sd recorded: the given sigma
            sd = np.broadcast_to(data.sigma[None, :], mean.shape)
        sd = np.broadcast_to(np.asarray(sd, dtype=float), mean.shape)
        if f"u_white_{k}" in predictive:  # correlated readings: whitened by the noise model
            obs = [(np.asarray(predictive[f"u_white_{k}"], dtype=float),
                    np.asarray(predictive[f"u_white_rep_{k}"], dtype=float))]
        else:
            rep = np.asarray(predictive[f"u_{k}"], dtype=float)
            obs = [((data.u[None, :] - mean) / sd, (rep - mean) / sd)]
        wall = None
        if data.wall_stress is not None:
            w_mean = np.asarray(predictive[f"wall_stress_mean_{k}"], dtype=float).reshape(S, 1)
            w_sd = predictive.get(f"wall_stress_sd_{k}", data.wall_stress_sigma)
            w_sd = np.broadcast_to(np.asarray(w_sd, dtype=float).reshape(-1, 1), (S, 1))
            w_rep = np.asarray(predictive[f"wall_stress_{k}"], dtype=float).reshape(S, 1)
            obs.append(((float(data.wall_stress) - w_mean) / w_sd, (w_rep - w_mean) / w_sd))
            wall = float((float(data.wall_stress) - w_mean.mean()) / np.sqrt(np.mean(w_sd**2)))
        d_obs = sum(np.sum(r**2, axis=1) for r, _ in obs)
        d_rep = sum(np.sum(r**2, axis=1) for _, r in obs)
        readings = n + (wall is not None)
        alpha = level / K
        note = None
        if single_point or S == 1:
            p = _chi2_sf(float(d_obs[0]), readings)
            p_flag = p
            kind = f"chi^2 test at the point estimate ({readings} degrees of freedom)"
        else:
            count = int(np.sum(d_rep >= d_obs))
            p = count / S
            p_flag = (count + 1) / (S + 1)
            kind = f"posterior predictive, {S} draws"
            if 1.0 / (S + 1) >= alpha:
                note = (f"experiment {k}: {S} predictive draws cannot resolve the misfit "
                        f"level {alpha:.2g}; draw more (calib.NUTS(num_samples=...), "
                        f"calib.MAP(num_draws=...)) or raise max_predictive")
        resid = (data.u - mean.mean(axis=0)) / np.sqrt(np.mean(sd**2, axis=0))
        order = np.argsort(-np.abs(resid))[:_WORST]
        worst = [{**data.reading(i), "residual": float(resid[i])} for i in order]
        out.append({
            "experiment": k, "scene": type(data.scene).__name__, "n": int(readings),
            "quantity": data.quantity,
            "chi2": float(np.mean(d_obs)), "chi2_replicated": float(np.mean(d_rep)),
            "p_value": float(p), "level": alpha, "flagged": bool(p_flag < alpha), "draws": S,
            "method": kind, "residuals": [float(r) for r in resid],
            "wall_stress_residual": wall, "worst": worst, "note": note,
        })
    return out


def misfit_message(entry) -> str:
    """The verdict's words for a flagged experiment: which, how badly, and where."""
    k = entry["experiment"]
    where = [f"{w['at']} ({w['residual']:+.1f} sd)" for w in entry["worst"]]
    p = entry["p_value"]
    p = f"p = {p:.2g}" if p > 0 else f"p < {1 / entry['draws']:.1g}"
    text = (f"misfit: experiment {k} ({entry['scene']}) disagrees with the model: chi^2 = "
            f"{entry['chi2']:.1f} for {entry['n']} readings, {p} < {entry['level']:.2g} "
            f"({entry['method']}); ")
    wall = entry["wall_stress_residual"]
    velocity = f"{entry['quantity']} residuals worst at " + ", ".join(where)
    if wall is not None and abs(wall) > max(abs(w["residual"]) for w in entry["worst"]):
        text += f"worst: the wall stress ({wall:+.1f} sd); " + velocity
    else:
        text += velocity + ("" if wall is None else f"; wall stress {wall:+.1f} sd")
    return text + (" (check the noise level, the known values and the model choices; "
                   "see fit.diagnostics['misfit'] and the residual plot)")


def loo_checks(tree, experiments, *, independent) -> list[dict | None]:
    """PSIS-LOO (elpd, Pareto k per reading) and LOO-PIT of every experiment's velocity
    readings (and wall stress), from the fit's DataTree; None without draws to weigh.

    `independent`: the draws are independent (Laplace), so the relative efficiency is 1.
    """
    import arviz as az

    sub = loo_tree(tree)
    if sub is None:
        return [None] * len(experiments)
    out = []
    for k, exp in enumerate(experiments):
        entry = {}
        with warnings.catch_warnings():
            # ArviZ warns on large Pareto k; the values are returned for the caller.
            warnings.simplefilter("ignore")
            for name in (f"u_{k}", f"wall_stress_{k}"):
                if name not in sub["log_likelihood"].data_vars:
                    continue
                key = "u" if name.startswith("u_") else "wall_stress"
                res = _loo(sub, name, reff=1.0 if independent else None)
                if isinstance(res, str):
                    entry[key] = {"skipped": res}
                    continue
                try:
                    pit = az.loo_pit(sub, var_names=[name])
                    pit = [float(v) for v in np.asarray(pit[name]).ravel()]
                except ValueError:  # the same constant readings: no PIT there either
                    pit = [math.nan] * int(np.asarray(res.pareto_k).size)
                ks = np.asarray(res.pareto_k).ravel()
                entry[key] = {"elpd": float(res.elpd), "se": float(res.se), "p": float(res.p),
                              "pareto_k": [float(v) for v in ks], "good_k": float(res.good_k),
                              "high_k": [int(i) for i in np.flatnonzero(ks > res.good_k)],
                              "pit": pit}
        out.append(entry)
    return out


def _loo(sub, name, *, reff=None):
    """ArviZ's pointwise PSIS-LOO of one log-likelihood variable (one reading axis), or a
    string saying why not. Readings whose likelihood no draw changes (a reading at a
    wall, fixed by the boundary condition; every draw rigid) are left out of PSIS, whose
    tail fit fails on them, and get their exact LOO: leaving one out changes nothing, so
    elpd_i is the likelihood itself and k = 0."""
    import copy

    import arviz as az
    import xarray as xr

    ll = sub["log_likelihood"][name]
    dim = next(d for d in ll.dims if d not in ("chain", "draw"))
    values = np.asarray(ll.transpose("chain", "draw", dim))
    constant = np.ptp(values.reshape(-1, values.shape[-1]), axis=0) == 0.0
    if constant.all():
        return "no draw changes the likelihood of these readings: nothing to cross-validate"
    kw = {} if reff is None else {"reff": reff}
    part = sub
    if constant.any():
        part = sub.copy()
        part["log_likelihood"] = sub["log_likelihood"].to_dataset()[[name]].isel(
            {dim: np.flatnonzero(~constant)})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ArviZ warns on large k; the values are returned
        try:
            res = az.loo(part, var_name=name, pointwise=True, **kw)
        except ValueError as err:
            return f"PSIS-LOO failed: {err}"
    if not constant.any():
        return res
    elpd_i = values[0, 0].copy()
    elpd_i[~constant] = np.asarray(res.elpd_i)
    k = np.zeros(constant.size)
    k[~constant] = np.asarray(res.pareto_k)
    coords = {dim: ll[dim]}
    full = copy.copy(res)
    full.elpd_i = xr.DataArray(elpd_i, dims=(dim,), coords=coords)
    full.pareto_k = xr.DataArray(k, dims=(dim,), coords=coords)
    full.elpd = float(elpd_i.sum())
    full.se = float(np.sqrt(elpd_i.size * np.var(elpd_i)))
    full.n_data_points = int(elpd_i.size)
    return full


def loo_tree(tree):
    """posterior (at the predictive draws), log_likelihood, posterior_predictive and
    observed_data, as one DataTree for ArviZ's LOO; None with fewer than 2 draws."""
    import xarray as xr

    ll = tree["log_likelihood"].to_dataset()
    if ll.sizes["chain"] * ll.sizes["draw"] < 2:
        return None
    post = tree["posterior"].to_dataset().sel(draw=ll["draw"].values)
    return xr.DataTree.from_dict({
        "posterior": post, "log_likelihood": ll,
        "posterior_predictive": tree["posterior_predictive"].to_dataset(),
        "observed_data": tree["observed_data"].to_dataset()})


# -- tension -----------------------------------------------------------------------------


def _prior_precision(prior, z):
    """-d^2 log p / dz^2 of a prior in its unconstrained coordinate z (Jacobian included)."""
    import jax
    import jax.numpy as jnp
    from numpyro.distributions.transforms import biject_to

    transform = biject_to(prior.support)

    def negative_log_density(z):
        x = transform(z)
        return -(prior.log_prob(x) + transform.log_abs_det_jacobian(z, x))

    return float(jax.hessian(negative_log_density)(jnp.asarray(float(z))))


def _alone(experiments, k, infer, known, priors, start, settings):
    """(unconstrained MAP of the shared parameters, their Laplace covariance) of
    experiment k alone, or a string saying why there is none.

    The joint fit's own programs, with every other experiment's likelihood weighted by
    0 (`observations`' "weight"): their latent sites (noise level, slip) then feel their
    priors only and decouple from the shared parameters, so the shared block of the
    inverse Hessian is that of experiment k alone; nothing new is compiled."""

    programs = programs_for(experiments, infer, known, priors, **settings)
    obs = observations(experiments, known)
    for j, entry in enumerate(obs["data"]):
        entry["weight"] = jnp.asarray(float(j == k))
    # From the joint mode; sites it lacks (none, normally) at their usual starts.
    values = dict(programs.start_values(obs))
    values |= {name: start[name] for name in programs.supports if name in start}
    x, *_ = programs.find_mode(obs, values)
    x = np.asarray(x)
    if not np.all(np.isfinite(x)):
        return "its MAP search failed (solves failed near the joint mode)"
    hess, _ = programs.hessian(obs, x)
    hess = 0.5 * (hess + hess.T)
    try:
        np.linalg.cholesky(hess)
    except np.linalg.LinAlgError:
        return "its Hessian at the mode is not positive-definite (no Laplace approximation)"
    index = programs._unravel(np.arange(x.size, dtype=float))
    idx = [int(index[p]) for p in infer]
    cov = np.linalg.inv(hess)
    return x[idx], cov[np.ix_(idx, idx)]


def _log_coordinates(priors, infer):
    from numpyro.distributions import constraints

    return all(priors[p].support is constraints.positive for p in infer)


def _combination(c, infer, logs):
    """A readable name of the functional c (coefficients on the unconstrained
    coordinates): a power law when those are logs."""
    c = np.asarray(c) / c[np.argmax(np.abs(c))]
    terms = [(p, v) for p, v in zip(infer, c, strict=True) if abs(v) >= 0.005]
    if logs:
        return " ".join(p if abs(v - 1) < 0.005 else f"{p}^{v:.2f}" for p, v in terms)
    return " + ".join(f"{v:.2f} z({p})" for p, v in terms)


def tension(experiments, infer, known, priors, start, settings, *, threshold=TENSION_SD,
            identified=IDENTIFIED, compared=None) -> list[dict]:
    """What each experiment alone says about the shared parameters, compared pairwise
    (see the module docstring). One entry per compared parameter (the pair that
    disagrees most), one for the jointly identified combinations ("quantity":
    "combination"), and one per skipped comparison ("sd": None, "skipped": why).

    Args:
        experiments: the fit's `Experiment`s (two or more).
        infer, known, priors: as the joint fit's (checked).
        start: the joint fit's point estimate (each experiment's MAP search starts there).
        settings: the joint fit's program settings (its programs serve each
            experiment alone, `_alone`).
        compared: the parameters compared (default: all of `infer`); a per-experiment or
            trend parameter (`calib._inference.structure`) is not: each alone is fitted
            with all of `infer`, and its marginal on the compared ones (the blocks of the
            Laplace approximation) is what is compared.
    """
    from numpyro.distributions.transforms import biject_to

    K = len(experiments)
    infer = tuple(infer)
    logs = _log_coordinates(priors, infer)
    z0 = np.array([float(biject_to(priors[p].support).inv(start[p])) for p in infer])
    precision = np.array([max(_prior_precision(priors[p], z), 1e-12)
                          for p, z in zip(infer, z0, strict=True)])
    L = np.sqrt(precision)  # whitened coordinates: the prior has unit variance there
    alone, skipped = {}, []
    for k in range(K):
        result = _alone(experiments, k, infer, known, priors, start, settings)
        if isinstance(result, str):
            skipped.append({"quantity": "all", "experiments": [k], "sd": None,
                            "skipped": f"experiment {k} alone: {result}"})
        else:
            alone[k] = result
    if compared is not None:
        keep_idx = [infer.index(p) for p in compared]
        alone = {k: (m[keep_idx], S[np.ix_(keep_idx, keep_idx)]) for k, (m, S) in alone.items()}
        infer, logs = tuple(compared), _log_coordinates(priors, compared)
        precision, L = precision[keep_idx], L[keep_idx]
        if not infer:
            return skipped

    def value(p, z):
        return float(biject_to(priors[p].support)(z))

    best = {}  # quantity -> the entry of the pair that disagrees most

    def keep(entry):
        q = entry["quantity"]
        if q not in best or entry["sd"] > best[q]["sd"]:
            best[q] = entry

    never = set(infer)
    keys = sorted(alone)
    for a, i in enumerate(keys):
        for j in keys[a + 1:]:
            (mi, Si), (mj, Sj) = alone[i], alone[j]
            delta = mi - mj
            compared = 0
            for n, p in enumerate(infer):
                ri, rj = Si[n, n] * precision[n], Sj[n, n] * precision[n]
                if ri <= identified and rj <= identified:
                    never.discard(p)
                    compared += 1
                    sd = abs(delta[n]) / math.sqrt(Si[n, n] + Sj[n, n])
                    keep({"quantity": p, "experiments": [i, j], "sd": float(sd),
                          "values": [value(p, mi[n]), value(p, mj[n])],
                          "sds": [math.sqrt(Si[n, n]), math.sqrt(Sj[n, n])],
                          "kind": "parameter"})
            # The subspace both identify: eigen-directions of the summed (whitened)
            # covariances within `identified` of the prior variance.
            W = np.diag(L) @ (Si + Sj) @ np.diag(L)
            lam, vec = np.linalg.eigh(0.5 * (W + W.T))
            B = vec[:, lam <= identified]
            r = B.shape[1]
            if r == 0:
                skipped.append({"quantity": "combination", "experiments": [i, j], "sd": None,
                                "skipped": f"experiments {i} and {j} identify no common "
                                           "combination of the parameters"})
                continue
            if r == 1 and compared:
                continue  # one common direction, and a parameter compared along it
            d = B.T @ (L * delta)  # the difference along the common directions, whitened
            M = B.T @ W @ B
            chi2 = float(d @ np.linalg.solve(M, d))
            w = B @ np.linalg.solve(M, d)  # the worst direction (whitened functional)
            c = L * w if np.any(w) else L * B[:, 0]
            keep({"quantity": "combination", "experiments": [i, j],
                  "sd": _equivalent_sd(_chi2_sf(chi2, r)), "chi2": chi2, "dims": r,
                  "worst": _combination(c, infer, logs), "kind": "combination"})
    if len(alone) >= 2:
        for p in sorted(never):
            skipped.append({"quantity": p, "experiments": keys, "sd": None,
                            "skipped": f"no two experiments each identify {p} alone (each "
                                       f"posterior variance within {identified:.0%} of the "
                                       "prior's); see the combination entry"})
    entries = [best[q] for q in (*infer, "combination") if q in best]
    for e in entries:
        e["flagged"] = bool(e["sd"] > threshold)
    return entries + skipped


def tension_message(entry) -> str:
    i, j = entry["experiments"]
    if entry["kind"] == "parameter":
        vi, vj = entry["values"]
        return (f"tension: experiments {i} and {j} alone disagree on {entry['quantity']} by "
                f"{entry['sd']:.1f} sd ({vi:.4g} vs {vj:.4g}): one material cannot explain "
                "both; check each experiment's model choices and known values")
    return (f"tension: experiments {i} and {j} alone disagree by {entry['sd']:.1f} sd on "
            f"what both identify (chi^2 = {entry['chi2']:.1f}, {entry['dims']} dof; worst "
            f"combination {entry['worst']}): one material cannot explain both")


# -- comparison --------------------------------------------------------------------------


def _readings(fit):
    out = []
    for exp in fit.experiments:
        d = exp.data
        out.append((d.y, d.u, d.t, None if d.wall_stress is None else float(d.wall_stress)))
    return out


def _same(a, b):
    if a is None or b is None:
        return a is None and b is None
    return np.shape(a) == np.shape(b) and np.array_equal(a, b)


def _elpd(fit, name):
    """PSIS-LOO over every reading of a fit (velocities and wall stresses together)."""
    import xarray as xr

    tree = fit.posterior
    sub = loo_tree(tree)
    if sub is None:
        raise ValueError("calib.compare: a fit with a single draw (method='pinn') has no "
                         "LOO; compare fits made with method='nuts' or 'map'")
    ll = sub["log_likelihood"].to_dataset()
    chains, draws = ll.sizes["chain"], ll.sizes["draw"]
    values = np.concatenate([np.asarray(ll[name].transpose("chain", "draw", ...)).reshape(
        chains, draws, -1) for name in ll.data_vars], axis=-1)
    joined = xr.DataArray(values, dims=("chain", "draw", "reading"),
                          coords={"chain": ll["chain"], "draw": ll["draw"]})
    one = xr.DataTree.from_dict({"posterior": sub["posterior"].to_dataset(),
                                 "log_likelihood": xr.Dataset({"readings": joined})})
    res = _loo(one, "readings", reff=1.0 if fit.sampler.independent_draws else None)
    if isinstance(res, str):
        raise ValueError(f"calib.compare: no LOO for {name!r}: {res}")
    return res


def compare(fits, **options):
    """Compare fits of the same readings under different models by PSIS-LOO
    (ArviZ's `compare`: elpd, its difference to the best and that difference's
    standard error, stacking weights; Vehtari, Gelman & Gabry 2017; Yao et al.,
    "Using stacking to average Bayesian predictive distributions", Bayesian Analysis
    13, 2018).

    Args:
        fits: a dict of named `calib.Fit`s, or a list of them (named "fit 0", ...). Each
            must have fitted the same readings (heights, velocities, times, wall
            stresses of the same experiments, in the same order); the noise model,
            boundary conditions and known values may differ.
        options: passed to `arviz.compare` (method, reference, ...).

    Which one to report: LOO ranks by expected predictive accuracy, and a richer
    structure that contains the simpler one (A per experiment with a spread near zero,
    a trend with an exponent near zero) predicts as well as it does, so the two tie
    instead of the simpler one winning. The table therefore also says which fit to
    prefer: among those whose elpd lies within `TIE_ELPD` (4) of the best, or within two
    standard errors of that difference (A. Sivula, M. Magnusson & A. Vehtari,
    "Uncertainty in Bayesian leave-one-out cross-validation based model comparison",
    arXiv 2008.10296, 2020: smaller differences are within LOO's own noise), the one
    with the fewest free parameters (ties broken by elpd). A clear winner by elpd is
    always preferred.

    Returns:
        ArviZ's table (a pandas DataFrame), best model first (highest elpd). Its
        `diag_elpd` column counts readings with a Pareto k above the reliable range.
        Two columns are added: `free` (the fit's free parameters: the posterior's
        values less those a population or trend derives per experiment, "A[k]") and
        `preferred` (True on one row); `table.attrs["preferred"]` names that fit and
        `table.attrs["reason"]` says why, in a sentence.

    Raises:
        ValueError: fewer than two fits, or fits of different readings.
    """
    import arviz as az

    if isinstance(fits, dict):
        named = dict(fits)
    else:
        named = {f"fit {i}": f for i, f in enumerate(fits)}
    if len(named) < 2:
        raise ValueError("calib.compare: give at least two fits")
    names = list(named)
    reference = _readings(named[names[0]])
    for name in names[1:]:
        other = _readings(named[name])
        if len(other) != len(reference):
            raise ValueError(f"calib.compare: {name!r} fitted {len(other)} experiment(s) and "
                             f"{names[0]!r} {len(reference)}: LOO compares fits of the same "
                             "readings only")
        for k, (a, b) in enumerate(zip(reference, other, strict=True)):
            for label, x, y in zip(("heights", "velocities", "times", "wall stress"), a, b,
                                   strict=True):
                if not _same(x, y):
                    raise ValueError(
                        f"calib.compare: {name!r} and {names[0]!r} differ in the {label} of "
                        f"experiment {k}: LOO compares fits of the same readings only")
    elpd = {name: _elpd(f, name) for name, f in named.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        table = az.compare(elpd, **options)
    table["free"] = [free_parameters(named[name]) for name in table.index]
    preferred, reason = _preferred(table)
    table["preferred"] = [name == preferred for name in table.index]
    table.attrs["preferred"] = preferred
    table.attrs["reason"] = reason
    return table


# Differences of elpd below this many nats are within LOO's own noise (Sivula, Magnusson
# & Vehtari 2020; the Stan team's cross-validation FAQ uses the same 4).
TIE_ELPD = 4.0

_DERIVED = re.compile(r"\[\d+\]$")  # "A[2]": an experiment's value, derived


def free_parameters(fit) -> int:
    """The number of free parameters of a fit: the scalar values of its posterior, less
    the per-experiment values "A[k]" that a population or a trend derives from the others
    (the population's median, spread and offsets, or the trend's exponent, are free)."""
    posterior = fit.posterior["posterior"]
    return int(sum(math.prod(posterior[name].shape[2:]) for name in posterior.data_vars
                   if not _DERIVED.search(str(name))))


def _preferred(table) -> tuple[str, str]:
    """The fit to report from a comparison table (see `compare`) and why."""
    best = str(table.index[0])
    tied = [str(name) for name in table.index
            if abs(table.loc[name, "elpd_diff"]) < max(TIE_ELPD, 2 * table.loc[name, "dse"])]
    choice = min(tied, key=lambda name: (table.loc[name, "free"], -table.loc[name, "elpd"]))
    if len(tied) == 1:
        return best, f"{best!r} predicts the readings best by PSIS-LOO, beyond LOO's noise"
    others = ", ".join(repr(n) for n in tied if n != choice)
    if choice == best:
        return best, (f"{best!r} predicts best by PSIS-LOO and has the fewest free "
                      f"parameters of those within LOO's noise of it ({others})")
    gap = abs(table.loc[choice, "elpd_diff"])
    return choice, (f"{choice!r} predicts as well as {best!r} within LOO's noise (elpd "
                    f"{gap:.1f} lower, under max({TIE_ELPD:g}, 2 se = "
                    f"{2 * table.loc[choice, 'dse']:.1f})) with fewer free parameters "
                    f"({table.loc[choice, 'free']} against {table.loc[best, 'free']}): the "
                    "simpler structure is the one the readings support")


# The fall of the log-likelihood from the middle of the draws to an outer twentieth below
# which that side counts as flat, and above which it counts as bounded (a Gaussian
# likelihood falls by ~1.9 there; a prior as informative as the data halves that).
FLAT_DROP = 0.25
BOUNDED_DROP = 0.75


def one_sided(draws: dict, loglik: dict, infer, ok=None) -> list[dict]:
    """Parameters whose likelihood is flat towards one end of their posterior (see the
    module docstring): one entry per such parameter with its `side` ("upper" or "lower"),
    the quantile `edge` beyond which the readings no longer discriminate, and the falls
    `flat_drop`, `bounded_drop` of the log-likelihood.

    `draws`: parameter -> (S,) values; `loglik`: name -> (S, n) pointwise
    log-likelihoods of the same draws; `ok`: (S,) draws whose solves succeeded (the
    others are left out)."""
    total = np.sum([np.asarray(v, dtype=float).reshape(np.shape(v)[0], -1).sum(axis=1)
                    for v in loglik.values()], axis=0)
    keep = np.isfinite(total) if ok is None else np.isfinite(total) & np.asarray(ok)
    out = []
    for name in infer:
        values = np.asarray(draws[name], dtype=float).ravel()[keep]
        ll = total[keep]
        if values.size < 100 or np.ptp(values) == 0:
            continue  # too few draws for twentieths of 5 or more
        order = np.argsort(values)
        ll, values = ll[order], values[order]
        S = values.size
        mid = np.median(ll[int(0.4 * S):int(0.6 * S)])
        low, high = mid - np.median(ll[:S // 20]), mid - np.median(ll[-(S // 20):])
        for side, flat, bounded, edge in (("upper", high, low, values[int(0.95 * S)]),
                                          ("lower", low, high, values[S // 20])):
            if flat < FLAT_DROP and bounded > BOUNDED_DROP:
                out.append({"parameter": name, "side": side, "edge": float(edge),
                            "flat_drop": float(flat), "bounded_drop": float(bounded)})
    return out


def one_sided_message(entry, interval, no_flow: bool) -> str:
    """The verdict on a one-sided likelihood: which end of the interval is the prior's."""
    name, side = entry["parameter"], entry["side"]
    end = interval[1] if side == "upper" else interval[0]
    beyond = "above" if side == "upper" else "below"
    why = (" (the readings show no flow where these draws predict the rigid layer: every "
           f"{name} past the critical value fits them alike)" if no_flow else "")
    return (f"the readings bound {name} on one side only: {beyond} {entry['edge']:.3g} every "
            f"value fits them as well as the middle of the posterior does (their "
            f"log-likelihood changes by {-entry['flat_drop']:+.2f} towards that end, by "
            f"{-entry['bounded_drop']:+.2f} towards the other){why}, so the "
            f"{side} end of the interval, {end:.3g}, is the prior's, not the data's: report "
            f"{name} {'>' if side == 'upper' else '<'} "
            f"{(interval[0] if side == 'upper' else interval[1]):.3g}, or add readings "
            "that the far values would change")

