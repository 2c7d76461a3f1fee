"""`calib.Fit`: the posterior as an ArviZ DataTree, with estimates, diagnostics and plots."""

from __future__ import annotations

import dataclasses
import os
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # ArviZ and xarray load where first used: they double the import
    import xarray as xr

from .._files import atomic_path, check_room
from .checks import (
    MISFIT_LEVEL,
    loo_checks,
    loo_tree,
    misfit,
    misfit_message,
    one_sided_message,
    tension_message,
)
from .modes import SECOND_MODE_MASS

# The share of no-flow predictions above which every draw counts as rigid.
_ALL_RIGID = 0.99
# One interval convention everywhere (summary, interval, the plots' marginals and
# predictive bands, the command line): the 94 % highest-density interval, ArviZ's
# long-standing default (ArviZ 1.x's own default is an 89 % equal-tailed interval, so
# every ArviZ call here is told).
INTERVAL_PROB = 0.94
INTERVAL_KIND = "hdi"


def _hdi_band(draws, prob):
    """The pointwise highest-density band (lower, upper) of draws (draws x points)."""
    from arviz_stats.base.array import array_stats

    band = np.asarray(array_stats.hdi(np.asarray(draws), prob, axis=0))
    return band[:, 0], band[:, 1]


def _position_label(scene):
    """The axis label of a scene's coordinate in grain diameters: y / d, r / d."""
    return f"{scene.coordinate} / d"


@dataclasses.dataclass
class Fit:
    """The result of `calib.fit`.

    Attributes:
        posterior: ArviZ DataTree with groups posterior, sample_stats, observed_data,
            posterior_predictive, log_likelihood.
        estimate: posterior means of the inferred parameters (the mode for "map" is in
            `.mode`).
        mode: the point estimate the sampler started from.
        point_estimates: every point estimate made, by method ("map", "pinn").
        pinn: the `calib.PinnEstimate` record (wall time, iterations, loss history)
            when the PINN ran.
        infer: the names of the inferred parameters.
        known: the values held fixed, by name.
        method: "nuts", "map" or "pinn" (a MAP whose importance correction could not be
            trusted and fell back to NUTS is "nuts"; `importance` says so).
        timings: seconds per stage (setup, point_estimate, sampling,
            posterior_predictive, total), compilation included in each; `compile` is
            the part of the total spent compiling (0 when this process had compiled a fit of
            the same kind before: the programs take the data's values as arguments).
        models: which forward model served each experiment, and why.
        solver_failures: posterior-predictive draws whose forward solve failed.
        rigid_shares: per experiment, the share of posterior-predictive draws that
            predict no flow (status NO_FLOW).
        modes: with two or more parameters inferred (one fit, not a batch of
            `calib.fit_many`), every mode the search found, best first (the first is
            the one reported; a maximum of the natural-coordinate density only comes
            after the potential's modes): `values`, `log_posterior` (the log posterior
            density in the unconstrained coordinates, the log-Jacobian included, up to
            a constant: minus NumPyro's potential), `log_density_natural` (log prior +
            log likelihood in the natural parameters, no Jacobian: what a search in A,
            mu_s, b maximises), `weight` (share of the Laplace evidence), `steps`,
            `natural_only` (True: a maximum of the natural-coordinate density that is
            no mode of the potential) and `prior_sd` (per
            parameter, how many prior sd of the log it lies from the prior's centre,
            signed, as the prior-data conflict check measures it).
        notes: cautions from the fit (an inexact mode, a prior-dominated parameter, ...),
            each {kind, message, parameter, severity, experiment}, repeated in the
            diagnostics' checks and verdict.
        misfit: per experiment, the posterior-predictive check of the readings against
            the model (chi^2, p-value, standardized residuals, the worst readings);
            `diagnostics["misfit"]` adds PSIS-LOO and LOO-PIT.
        tension: with several experiments, what each alone says about the shared
            parameters, compared pairwise; None when not checked (one experiment, or
            `check_tension=False`).
        solves: the forward solves the fit spent, per stage, in evaluations of the joint
            potential: one evaluation solves every experiment once, with or without the
            gradient (or the forward-mode tangents) riding along. "mode": the L-BFGS search
            (its start, every line-search trial point, every step; with two or more
            parameters also the hunt for other modes: the screen's points and the extra
            searches); "modes_hessian": the Hessians that weigh
            several modes (the best one's then serves the later stages); "hessian": 4 dim
            (the Hessian at the mode, by central differences of exact gradients; 8 dim in
            a batch of `calib.fit_many`); "identifiability": 1 (the forward-mode
            Jacobian of the predictions; two or more inferred parameters); "importance": the
            Laplace proposals weighed against the exact posterior (the plain Laplace check
            weighs every draw); "nuts_warmup", "nuts": leapfrog steps (value and gradient)
            of all chains in warm-up and in sampling; "noise_levels": 1 (a PINN's point's
            noise levels); "inference": their sum; "posterior_predictive": the draws solved
            for the predictive (not in "inference"; 0 for MAP, whose weighed draws keep
            their solves). The tension check's single-experiment fits are not counted.
            `diagnostics["solves"]` repeats it.
        programs: the compiled programs this fit (or its batch) had to compile, by name,
            and where each came from: "loaded" (a stored program: Speed and compilation,
            in the how-to guides), "traced and stored" or "traced"; empty when every
            program was compiled before in this process.
        importance: a MAP fit's importance correction (None for plain Laplace, NUTS and
            the PINN): "proposals" (Laplace draws weighed), "pareto_k" (the shape of the
            weights' tail, PSIS: <= 0.7 reliable), "efficiency" (the weights' effective
            sample size over the proposals), "failed" (proposals whose solve failed),
            "trusted", "reason" (why not), "fallback" (None; "nuts": NUTS was run
            instead; "warn": the plain Laplace draws were kept, with a note).
            `diagnostics["importance"]` repeats it.
    """

    posterior: xr.DataTree
    estimate: dict
    mode: dict
    infer: tuple
    known: dict
    method: str
    timings: dict
    models: list
    experiments: list = dataclasses.field(repr=False)
    solver_failures: int = 0
    point_estimates: dict = dataclasses.field(default_factory=dict)
    rigid_shares: list = dataclasses.field(default_factory=list)
    one_sided: list = dataclasses.field(default_factory=list)
    modes: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)
    pinn: object = dataclasses.field(default=None, repr=False)
    misfit: list = dataclasses.field(default_factory=list, repr=False)
    tension: list | None = dataclasses.field(default=None, repr=False)
    solves: dict = dataclasses.field(default_factory=dict)
    importance: dict | None = dataclasses.field(default=None, repr=False)
    programs: dict = dataclasses.field(default_factory=dict, repr=False)
    # The method object that made the draws (`calib._inference.methods`): it states the
    # checks that belong to it (`diagnostics`).
    sampler: Any = dataclasses.field(default=None, repr=False)
    _loo: list | None = dataclasses.field(default=None, repr=False, compare=False)

    @classmethod
    def build(cls, *, samples, sample_stats, predictive, loglik, experiments, infer, known,
              method, mode, timings, num_chains, num_samples, ppc_draws, ppc_thin=1,
              predictive_failures=0, point_estimates=None, pinn=None, rigid_shares=None,
              one_sided=None, modes=None,
              notes=None, tension=None, solves=None, importance=None, programs=None):
        import arviz as az

        checks = misfit(experiments, predictive, single_point=method.single_point)
        shape = (num_chains, ppc_draws)
        posterior = dict(samples)
        observed, ppc, ll, constant = {}, {}, {}, {}
        for k, exp in enumerate(experiments):
            observed[f"u_{k}"] = exp.data.u
            constant[f"y_{k}"] = exp.data.y
            if exp.data.t is not None:
                constant[f"t_{k}"] = exp.data.t
            # u_sd: each draw's noise sd per reading (the noise model's scale), and the
            # model's wall stress: what the misfit check reads, kept for a saved fit.
            for name in (f"u_{k}", f"u_mean_{k}", f"u_sd_{k}", f"wall_stress_{k}",
                         f"wall_stress_mean_{k}"):
                if name in predictive:
                    ppc[name] = np.asarray(predictive[name]).reshape(*shape, -1)
            ll[f"u_{k}"] = np.asarray(loglik[f"u_{k}"]).reshape(*shape, -1)
            if exp.data.wall_stress is not None:
                observed[f"wall_stress_{k}"] = np.atleast_1d(exp.data.wall_stress)
                ll[f"wall_stress_{k}"] = np.asarray(loglik[f"wall_stress_{k}"]).reshape(
                    *shape, -1)
        full = (num_chains, num_samples)
        stats = dict(sample_stats) if sample_stats else {
            "diverging": np.zeros(full, dtype=bool)}
        dims = {}
        for k, exp in enumerate(experiments):
            for name in (f"u_{k}", f"u_mean_{k}", f"u_sd_{k}"):
                dims[name] = [f"point_{k}"]
            dims[f"y_{k}"] = [f"point_{k}"] + ([f"coordinate_{k}"] if np.ndim(
                exp.data.y) == 2 else [])
            dims[f"t_{k}"] = [f"point_{k}"]
            dims[f"wall_stress_{k}"] = [f"wall_{k}"]
            dims[f"wall_stress_mean_{k}"] = [f"wall_{k}"]
        tree = az.from_dict({
            "posterior": posterior,
            "sample_stats": stats,
            "posterior_predictive": ppc,
            "log_likelihood": ll,
            "observed_data": observed,
            "constant_data": constant,
        }, dims=dims)
        # The predictive groups hold every `ppc_thin`-th draw: label them by the draws of
        # the posterior they came from, so that selecting by `draw` pairs them correctly.
        draw = np.arange(ppc_draws) * ppc_thin
        for group in ("posterior_predictive", "log_likelihood"):
            if group in tree.children:
                tree[group] = tree[group].to_dataset().assign_coords(draw=draw)
        estimate = {p: float(np.mean(posterior[p])) for p in posterior}
        models = [f"experiment {k}: {exp.model.name} ({exp.reason})"
                  for k, exp in enumerate(experiments)]
        return cls(posterior=tree, estimate=estimate, mode=mode, infer=tuple(infer),
                   known=dict(known), method=method.name, sampler=method,
                   timings=dict(timings), models=models,
                   experiments=list(experiments), solver_failures=int(predictive_failures),
                   point_estimates=dict(point_estimates or {}), pinn=pinn,
                   rigid_shares=list(rigid_shares or []), one_sided=list(one_sided or []),
                   modes=list(modes or []),
                   notes=list(notes or []),
                   misfit=checks, tension=None if tension is None else list(tension),
                   solves=dict(solves or {}),
                   importance=None if importance is None else dict(importance),
                   programs=dict(programs or {}))

    def summary(self, prob=INTERVAL_PROB):
        """ArviZ's summary table (mean, sd, highest-density interval, MCSE, ESS, R-hat) of
        the parameters; the interval is the 94 % HDI, as in `interval` and the plots.

        A `status` column says what the checks found about each parameter ("ok", or the
        kinds of the checks that name it: "prior-dominated parameter", "one-sided
        likelihood", ...; a finding on the whole fit is in `diagnostics`), and the table's
        `attrs["method"]` states the method's caveat once (no chain diagnostics for a
        MAP fit, no uncertainty for a PINN estimate), which the verdict does not repeat."""
        import arviz as az

        table = az.summary(self.posterior, var_names=list(self.estimate), ci_prob=prob,
                           ci_kind=INTERVAL_KIND)
        checks = self.diagnostics["checks"]
        table["status"] = [", ".join(dict.fromkeys(
            c["kind"] for c in checks if c["parameter"] == name
            and c["severity"] != "info")) or "ok" for name in table.index]
        table.attrs["method"] = "; ".join(c["message"] for c in checks
                                          if c["kind"] == "method")
        return table

    @property
    def diagnostics(self) -> dict:
        """R-hat, bulk and tail ESS, divergences and solver failures; the forward solves
        spent (`solves`) and a MAP's importance correction (`importance`); the misfit of
        every experiment (`misfit`: chi^2, posterior-predictive p-value, residuals,
        PSIS-LOO and LOO-PIT) and the tension between experiments (`tension`; the
        guide *Read the diagnostics* explains each).

        `checks`: every finding, in order of consequence, as {kind, severity ("problem",
        "caution" or "info"), message, parameter, experiment}: first what is wrong with
        the answer (misfit, tension, a one-sided likelihood, no flow in any draw), then
        the method's caveat (information, left out of the verdict: `summary().attrs`),
        the fit's notes (a prior-dominated parameter, a prior-data conflict, a collapsed
        PINN stage, ...), failed solves, and the sampler's statistics. `ok` is False when
        any is a problem. Where the search found several modes, a "several modes" check
        (some other mode carries more than 1 % of the approximate mass) or a "reported
        mode" one (information: which mode is reported, that it holds all but a
        negligible share of the mass, how far out in the prior it lies, and the others'
        values, log posteriors and weights). `verdict`: a headline ("Not ok: misfit,
        sampler", "Ok, with cautions", or "all checks passed"), then the modes' message,
        then every other message in that order."""
        (rhat, ess_bulk, ess_tail), caveats, sampling = self.sampler.diagnose(self)
        stats = self.posterior["sample_stats"].to_dataset()
        divergences = int(np.asarray(stats["diverging"]).sum())
        failures = self.solver_failures
        no_flow = any(share > 0 for share in self.rigid_shares)
        misfit = self.misfit_checks()
        checks = []  # (kind, severity, message, parameter, experiment), in verdict order

        def add(kind, severity, message, parameter=None, experiment=None):
            checks.append({"kind": kind, "severity": severity, "message": message,
                           "parameter": parameter, "experiment": experiment})

        # The consequences lead: the model does not make the data; experiments disagree;
        # an end of an interval is the prior's; the readings show no flow at all.
        for e in misfit:
            if e["flagged"]:
                add("misfit", "problem", misfit_message(e), experiment=e["experiment"])
        tense = [e for e in self.tension or [] if e.get("flagged")]
        if any(e["kind"] == "parameter" for e in tense):  # the combination says it again
            tense = [e for e in tense if e["kind"] == "parameter"]
        for e in tense:
            add("tension", "problem", tension_message(e), parameter=e.get("parameter"))
        for e in self.one_sided:
            add("one-sided likelihood", "problem",
                one_sided_message(e, self.interval(e["parameter"]), no_flow),
                parameter=e["parameter"])
        if self.rigid_shares and min(self.rigid_shares) >= _ALL_RIGID:
            add("no flow in any draw", "problem", self._all_rigid_message())
        others = [m for m in self.modes[1:] if not m["weight"] <= SECOND_MODE_MASS]
        if others:
            # A Laplace approximation or draws about one mode miss the others' mass; NUTS
            # chains started at every mode let R-hat judge whether they mixed.
            chains = not (self.sampler.independent_draws or self.sampler.single_point)
            add("several modes", "caution" if chains else "problem",
                _modes_message(self.modes, chains))
        elif len(self.modes) > 1:
            # The others hold next to none of the mass: which mode is reported, and why.
            add("reported mode", "info", _reported_mode_message(self.modes))
        # Then what the method cannot say (a Laplace approximation, a single point), the
        # fit's notes, failed solves, and last the sampler's statistics.
        # The method's caveat is information (stated once, in `summary`), not a finding.
        for caveat in caveats:
            add("method", "info", caveat)
        # A parameter the data leave at its prior is a caution on that parameter while
        # others are identified (the fit answers them), a problem when none is.
        blind = {n["parameter"] for n in self.notes if n["kind"] == "prior-dominated parameter"}
        unfit = {e["experiment"] for e in misfit if e["flagged"]}
        for note in self.notes:
            caution = note["parameter"] in blind and len(blind) < len(self.infer)
            severity = note.get("severity") or ("caution" if caution else "problem")
            if note["kind"] == "hyperparameter collapse":  # matters where readings misfit
                severity = "caution" if note.get("experiment") in unfit else "info"
            add(note["kind"], severity, note["message"], parameter=note["parameter"],
                experiment=note.get("experiment"))
        if failures:
            add("failed solves", "problem",
                f"{failures} posterior-predictive draws hold a failed solve")
        if no_flow and divergences:
            # The divergences sit at the kink where the flow starts: not a step-size issue.
            sampling = [a if "divergent transitions" not in a else
                        f"{divergences} divergent transitions, at the flow/no-flow threshold "
                        "(the likelihood has a kink where the flow starts): a higher "
                        "target_accept does not remove them" for a in sampling]
        for a in sampling:
            add("sampler", "problem", a)
        # A physical no-flow prediction is information, not a failure of the fit.
        for k, share in enumerate(self.rigid_shares):
            if share > 0:
                add("no flow", "info", f"experiment {k}: {share:.0%} of the draws predict "
                    "no flow (the rigid state: A above the critical value of the scene)",
                    experiment=k)
        # Cautions that do not fail the fit.
        for e in misfit:
            if e["note"] and not e["flagged"]:
                add("misfit", "caution", e["note"], experiment=e["experiment"])
        if self.importance is not None and not self.sampler.independent_draws:
            add("fallback", "caution", f"MAP fell back to NUTS: the Laplace approximation "
                f"cannot be trusted here ({self.importance['reason']})")
        ok = not any(c["severity"] == "problem" for c in checks)
        return {"rhat": rhat, "ess_bulk": ess_bulk, "ess_tail": ess_tail,
                "divergences": divergences, "solver_failures": failures,
                "misfit": misfit, "tension": self.tension, "solves": dict(self.solves),
                "importance": self.importance, "ok": ok, "checks": checks,
                "modes": self.modes,
                "verdict": _verdict(checks, ok)}

    def _all_rigid_message(self) -> str:
        """Every draw predicts the rigid layer: the likelihood is the same for all of them,
        and the posterior is the prior cut to the no-flow region."""
        post = self.posterior["posterior"].to_dataset()
        ranges = ", ".join(f"{n} in [{float(post[n].min()):.3g}, {float(post[n].max()):.3g}]"
                           for n in self.infer if n in post)
        return ("every posterior draw predicts no flow (the rigid layer), so the readings "
                "fit every draw alike: they say only that the material does not flow here "
                f"(the draws span {ranges}; for A, the lowest draws lie near the critical "
                "value of the scene), and the far end of each interval is the prior's, not "
                "the data's; readings of a flowing state would measure A")

    def misfit_checks(self) -> list[dict]:
        """`misfit` with each experiment's PSIS-LOO and LOO-PIT added ("loo": per
        observable, elpd, its se, p_loo, Pareto k per reading, the readings whose k is
        above ArviZ's reliable range, LOO-PIT values; None for the PINN's single point)."""
        if self._loo is None:
            self._loo = loo_checks(self.posterior, self.experiments,
                                   independent=self.sampler.independent_draws)
        return [dict(e, loo=loo) for e, loo in zip(self.misfit, self._loo, strict=True)]

    def pit(self, level=MISFIT_LEVEL) -> list[dict | None]:
        """The LOO-PIT of every experiment's velocity readings and the test of their
        uniformity, as `plot` draws them in pit.png.

        The LOO-PIT value of reading i is p(u_rep,i <= u_i | the other readings) under
        the posterior predictive (PSIS-weighted draws, Pareto-smoothed tails: ArviZ's
        `loo_pit(pareto_pit=True)`, as `arviz_plots.plot_loo_pit` computes it); for a
        model that could have made the readings they are uniform on [0, 1]. The test is
        ArviZ's pointwise-order test with a Cauchy combination ("pot_c", Tesso et al.,
        arXiv:2603.02928, 2026; valid for the dependent LOO-PIT values, unlike the
        simultaneous envelope it replaced), whose p-value the plot prints; below `level`
        (the misfit check's 1 %) the ECDF leaves its band and `flagged` is True. A noise
        level declared too small piles the values at 0 and 1, a profile the model
        cannot make puts them at one end where it misses.

        Returns, per experiment: {"pit": values per reading, "p_value", "level",
        "flagged"}, or None without draws to weigh (the PINN's point) or where ArviZ
        cannot form them (readings no draw changes).
        """
        import warnings

        import arviz as az
        from arviz_stats.base.array import array_stats

        sub = loo_tree(self.posterior)
        out = []
        for k in range(len(self.experiments)):
            if sub is None:
                out.append(None)
                continue
            try:
                with warnings.catch_warnings():
                    # ArviZ warns on large Pareto k; `misfit_checks` reports those.
                    warnings.simplefilter("ignore")
                    values = az.loo_pit(sub, var_names=[f"u_{k}"], pareto_pit=True,
                                        random_state=0)
            except ValueError:
                out.append(None)
                continue
            pit = np.asarray(values[f"u_{k}"], dtype=float).ravel()
            p = float(array_stats.uniformity_test(pit, method="pot_c")[0])
            out.append({"pit": pit, "p_value": p, "level": level, "flagged": p < level})
        return out

    def interval(self, name, prob=INTERVAL_PROB):
        """Highest-density interval of a parameter."""
        import arviz as az

        if name not in self.posterior["posterior"]:
            given = (f" ({name} was given in `known`: {self.known[name]:g})"
                     if name in self.known else "")
            held = sorted(str(v) for v in self.posterior["posterior"].data_vars)
            raise ValueError(f"calib.Fit.interval: {name!r} was not inferred{given}; the "
                             f"posterior holds {held}")
        hdi = az.hdi(self.posterior, prob=prob, var_names=[name])
        return tuple(float(v) for v in np.asarray(hdi["posterior"][name] if "posterior" in
                                                   hdi else hdi[name]).ravel())

    def plot(self, out_dir, *, prob=INTERVAL_PROB):
        """Save the data with the posterior-predictive band, the LOO-PIT ECDF of the
        readings (pit.png, `pit`), the marginal posteriors (and pair plot) and the traces
        as PNG files in `out_dir`; return their paths. Every interval drawn is the
        `prob` highest-density one, as in `summary` and `interval`.

        The figures are saved and closed, never shown, and the backend is the caller's
        (the library does not call `matplotlib.use`; headless, matplotlib picks Agg)."""
        import matplotlib.pyplot as plt

        os.makedirs(out_dir, exist_ok=True)
        paths = []
        ppc = self.posterior["posterior_predictive"].to_dataset()
        n = len(self.experiments)
        fig, axes = plt.subplots(1, n, figsize=(4.5 * n, 4), squeeze=False,
                                 constrained_layout=True)
        for k, exp in enumerate(self.experiments):
            ax = axes[0, k]
            mean = np.asarray(ppc[f"u_mean_{k}"]).reshape(-1, len(exp.data))
            noisy = np.asarray(ppc[f"u_{k}"]).reshape(-1, len(exp.data))
            if hasattr(exp, "plot"):  # an experiment that draws itself (H_stop data)
                exp.plot(ax, mean, noisy, prob, _hdi_band)
                continue
            d = float(exp.data.scene.d)
            groups = [(None, np.arange(len(exp.data)))] if exp.data.t is None else [
                (tv, np.flatnonzero(exp.data.t == tv)) for tv in np.unique(exp.data.t)]
            for j, (tv, idx) in enumerate(groups):
                idx = idx[np.argsort(exp.data.y[idx])]
                yd = exp.data.y[idx] / d
                first = j == 0
                ax.fill_betweenx(yd, *_hdi_band(noisy[:, idx], prob),
                                 alpha=0.2, color="C0",
                                 label=f"{prob:.0%} HDI predictive" if first else None)
                ax.fill_betweenx(yd, *_hdi_band(mean[:, idx], prob),
                                 alpha=0.5, color="C0",
                                 label=f"{prob:.0%} HDI model velocity" if first else None)
                ax.plot(exp.data.u[idx], yd, "k.", ms=4, label="data" if first else None)
            ax.set(xlabel="u [m/s]", ylabel=_position_label(exp.data.scene),
                   title=f"experiment {k}: {type(exp.data.scene).__name__}")
        axes[0, 0].legend(fontsize=7)
        fig.suptitle("posterior predictive", fontsize=10)
        paths.append(os.path.join(out_dir, "posterior_predictive.png"))
        save_figure(fig, paths[-1])

        # The posterior's own plots are ArviZ's (arviz_plots, matplotlib backend): the
        # marginals with their pairs, the traces beside their densities, and the rank
        # ECDFs of the chains with their simultaneous envelope (NUTS, several chains).
        import warnings

        import arviz_plots as azp

        # The pair plot shows the parameters and a population's median, spread or trend
        # exponent; not each experiment's value ("A[k]", in `summary`) nor the sampler's
        # offsets (a grid of every pair would outgrow ArviZ's subplot limit).
        names = [n for n in self.estimate if "_offset_" not in n and "[" not in n]
        chains = int(self.posterior["posterior"].sizes["chain"])
        draws = int(self.posterior["posterior"].sizes["draw"])
        from arviz_base import rc_context

        with warnings.catch_warnings(), rc_context({"stats.ci_prob": prob,
                                                    "stats.ci_kind": INTERVAL_KIND}):
            # arviz_plots 1.x calls xarray's deprecated Dataset.to_array (its own warning,
            # nothing the caller can act on).
            warnings.filterwarnings("ignore", "Dataset.to_array is deprecated",
                                    FutureWarning)
            pit = self._plot_pit(out_dir, azp)
            if pit is not None:
                paths.insert(1, pit)
            paths += self._plot_posterior(out_dir, azp, names, chains, draws)
        paths.append(self._plot_log_predictive(out_dir, prob))
        paths.append(self._plot_residuals(out_dir))
        return paths

    def _plot_pit(self, out_dir, azp):
        """The LOO-PIT ECDF of each experiment's readings against the uniform one
        (arviz_plots' `plot_ecdf_pit`, the Delta-ECDF with the "pot_c" test's p-value;
        the values and the test are `pit`'s); its path, or None without values."""
        import xarray as xr

        checks = self.pit()
        values = {f"u_{k}": xr.DataArray(c["pit"], dims=[f"point_{k}"])
                  for k, c in enumerate(checks) if c is not None}
        if not values:
            return None
        level = next(c["level"] for c in checks if c is not None)
        tree = xr.DataTree.from_dict({"loo_pit": xr.Dataset(values)})
        dims = [f"point_{k}" for k, c in enumerate(checks) if c is not None]
        pc = azp.plot_ecdf_pit(tree, group="loo_pit", sample_dims=dims, method="pot_c",
                               envelope_prob=1.0 - level, backend="matplotlib",
                               visuals={"xlabel": {"text": "LOO-PIT"}})
        for k, c in enumerate(checks):
            if c is not None:
                scene = type(self.experiments[k].data.scene).__name__
                flag = " FLAGGED" if c["flagged"] else ""
                pc.viz["title"][f"u_{k}"].item().set_text(f"experiment {k}: {scene}{flag}")
                pc.viz["plot"][f"u_{k}"].item().set_ylabel("ECDF - uniform CDF")
        fig = _arviz_figure(pc)
        fig.set_layout_engine("constrained")
        fig.suptitle(f"LOO-PIT of the readings (uniform if the model made them; "
                     f"flagged at p < {level:g})", fontsize=9)
        path = os.path.join(out_dir, "pit.png")
        save_figure(fig, path)
        return path

    def _plot_posterior(self, out_dir, azp, names, chains, draws):
        """ArviZ's posterior plots (see `plot`); their paths."""
        paths = []
        if draws > 1:
            # A grid of every pair grows as the square: with many sites (noise levels of
            # several experiments) the pairs of the material parameters (and a
            # population's sites) only, the rest in the trace plot.
            paired = paired_names(names, self.infer)
            if len(paired) > 1:
                pc = azp.plot_pair(self.posterior, var_names=paired, marginal=True,
                                   backend="matplotlib")
            else:
                pc = azp.plot_dist(self.posterior, var_names=names, backend="matplotlib")
            paths.append(os.path.join(out_dir, "posterior.png"))
            save_figure(_arviz_figure(pc), paths[-1])
            pc = azp.plot_trace_dist(self.posterior, var_names=names, backend="matplotlib")
            paths.append(os.path.join(out_dir, "trace.png"))
            save_figure(_arviz_figure(pc), paths[-1])
            if chains > 1:
                pc = azp.plot_rank(self.posterior, var_names=names, backend="matplotlib")
                paths.append(os.path.join(out_dir, "rank.png"))
                save_figure(_arviz_figure(pc), paths[-1])
        return paths

    def _plot_log_predictive(self, out_dir, prob):
        """The posterior predictive on a logarithmic velocity axis: the creeping zone
        beyond the sheared band spans decades that a linear axis shows as zero. Readings
        at or below zero (noise around a creeping or rigid zone) have no logarithm: they
        are drawn at the axis floor as open triangles."""
        import matplotlib.pyplot as plt

        ppc = self.posterior["posterior_predictive"].to_dataset()
        n = len(self.experiments)
        fig, axes = plt.subplots(1, n, figsize=(4.5 * n, 4), squeeze=False,
                                 constrained_layout=True)
        for k, exp in enumerate(self.experiments):
            ax, data = axes[0, k], exp.data
            mean = np.asarray(ppc[f"u_mean_{k}"]).reshape(-1, len(data))
            noisy = np.asarray(ppc[f"u_{k}"]).reshape(-1, len(data))
            median = np.median(mean, axis=0)
            top = max(float(np.abs(data.u).max()), float(np.abs(median).max()), 1e-300)
            positive = np.concatenate([data.u[data.u > 0], median[median > 0]])
            floor = max(1e-8 * top, 0.3 * float(positive.min()) if positive.size else 0.0)
            d = float(data.scene.d)
            groups = [(None, np.arange(len(data)))] if data.t is None else [
                (tv, np.flatnonzero(data.t == tv)) for tv in np.unique(data.t)]
            for j, (tv, idx) in enumerate(groups):
                idx = idx[np.argsort(data.y[idx])]
                yd, first = data.y[idx] / d, j == 0
                color = "C0" if tv is None else f"C{j % 10}"
                band = np.maximum(_hdi_band(noisy[:, idx], prob), floor)
                ax.fill_betweenx(yd, *band, alpha=0.2, color=color,
                                 label=f"{prob:.0%} HDI predictive" if first else None)
                model = np.maximum(_hdi_band(mean[:, idx], prob), floor)
                ax.fill_betweenx(yd, *model, alpha=0.5, color=color,
                                 label=(f"{prob:.0%} HDI model velocity" if tv is None else
                                        f"t = {tv:.3g} s"))
                u = data.u[idx]
                up = u > 0
                ax.plot(u[up], yd[up], "k.", ms=4, label="data" if first else None)
                if np.any(~up):
                    ax.plot(np.full(int(np.sum(~up)), floor), yd[~up], "k<", mfc="none",
                            ms=5, label="u <= 0 (at the floor)")
            ax.set_xscale("log")
            ax.set_xlim(left=floor)
            ax.set(xlabel="u [m/s]", ylabel=_position_label(data.scene),
                   title=f"experiment {k}: {type(data.scene).__name__}")
            ax.legend(fontsize=7)
        fig.suptitle("posterior predictive, logarithmic velocity", fontsize=10)
        path = os.path.join(out_dir, "posterior_predictive_log.png")
        save_figure(fig, path)
        return path

    def _plot_residuals(self, out_dir):
        """Standardized residuals (reading minus the posterior-mean model, over the noise
        sd) against the position, with the misfit check's chi^2 and p-value; the wall
        stress's residual at the wall it is read at (`scene.stress_wall`: the top wall
        of a planar scene, the Couette cell's inner wall)."""
        import matplotlib.pyplot as plt

        n = len(self.experiments)
        fig, axes = plt.subplots(1, n, figsize=(4.5 * n, 4), squeeze=False,
                                 constrained_layout=True)
        for k, (exp, entry) in enumerate(zip(self.experiments, self.misfit, strict=True)):
            ax, data = axes[0, k], exp.data
            d = float(data.scene.d)
            resid = np.asarray(entry["residuals"])
            ax.axvspan(-2, 2, color="0.9", zorder=0, label="+-2 sd")
            ax.axvline(0.0, color="0.5", lw=0.8)
            if data.t is None:
                ax.plot(resid, data.y / d, "ko-", ms=3, lw=0.6, label="velocity")
            else:
                for j, tv in enumerate(np.unique(data.t)):
                    idx = np.flatnonzero(data.t == tv)
                    idx = idx[np.argsort(data.y[idx])]
                    ax.plot(resid[idx], data.y[idx] / d, "o-", ms=3, lw=0.6,
                            color=f"C{j % 10}", label=f"t = {tv:.3g} s")
            if entry["wall_stress_residual"] is not None:
                ax.plot(entry["wall_stress_residual"], float(data.scene.stress_wall) / d,
                        "rs", ms=7, label="wall stress")
            flag = " FLAGGED" if entry["flagged"] else ""
            ax.set(xlabel="(reading - model) / noise sd", ylabel=_position_label(data.scene),
                   title=f"experiment {k}: chi^2 = {entry['chi2']:.1f} / {entry['n']}, "
                         f"p = {entry['p_value']:.2g}{flag}")
            ax.title.set_fontsize(9)
            ax.legend(fontsize=7)
        fig.suptitle("standardized residuals at the posterior-mean model", fontsize=10)
        path = os.path.join(out_dir, "residuals.png")
        save_figure(fig, path)
        return path

    def save(self, out_dir):
        """Write the posterior (NetCDF) and summary.json into `out_dir`; return the paths."""
        import json

        os.makedirs(out_dir, exist_ok=True)
        nc = os.path.join(out_dir, "posterior.nc")
        # HDF5 may crash (not raise) when the disk or the file-size limit runs out
        # mid-write: check for room first (the arrays plus HDF5's headers, a few per cent).
        arrays = sum(node.dataset.nbytes for node in self.posterior.subtree)
        check_room("calib.Fit.save: posterior.nc", out_dir, int(1.05 * arrays) + 2**16)
        with atomic_path(nc) as tmp:
            self.posterior.to_netcdf(tmp)
        summary = self.summary()
        diag = self.diagnostics
        doc = {"estimate": self.estimate, "mode": self.mode, "known": self.known,
               "infer": list(self.infer), "method": self.method, "timings": self.timings,
               "models": self.models,
               "intervals_94": {n: self.interval(n) for n in self.estimate},
               "diagnostics": diag,
               "summary": json.loads(summary.to_json())}
        js = os.path.join(out_dir, "summary.json")
        with atomic_path(js) as tmp, open(tmp, "w") as f:
            json.dump(doc, f, indent=2, default=float)
        return nc, js


# At most this many parameters in the pair plot (ArviZ draws at most 40 subplots).
_MAX_PAIRED = 6


def paired_names(names, infer) -> list:
    """The sites of a fit's pair plot: all of `names` up to `_MAX_PAIRED`; beyond, the
    material parameters and their population's sites ("A_spread", "A_exponent") only."""
    if len(names) <= _MAX_PAIRED:
        return list(names)
    return [n for n in names if any(n == p or n.startswith(f"{p}_") for p in infer)][
        :_MAX_PAIRED]


def _arviz_figure(plot_collection):
    """The matplotlib figure an arviz_plots plot drew into."""
    return plot_collection.viz["figure"].item()


def save_figure(fig, path):
    import matplotlib.pyplot as plt

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)


def _verdict(checks, ok) -> str:
    """One headline (what is wrong, in order of consequence; or that nothing is), then
    every check's message in the same order, which mode is reported first."""
    # The method's caveat is in `Fit.summary().attrs["method"]`, not repeated here; a
    # noise-model parameter at an end of its prior where the readings fit is in `checks`.
    checks = [c for c in checks if c["kind"] != "method" and not (
        c["kind"] == "hyperparameter collapse" and c["severity"] == "info")]
    if not checks:
        return "all checks passed"
    kinds = list(dict.fromkeys(c["kind"] for c in checks if c["severity"] == "problem"))
    if not ok:
        headline = "Not ok: " + ", ".join(kinds)
    elif any(c["severity"] == "caution" for c in checks):
        headline = "Ok, with cautions"
    else:
        headline = "Ok"
    modes = [c for c in checks if c["kind"] in _MODE_KINDS]
    checks = modes + [c for c in checks if c["kind"] not in _MODE_KINDS]
    return headline + ". " + "; ".join(c["message"] for c in checks)


# The checks that say which mode is reported: first after the verdict's headline.
_MODE_KINDS = ("several modes", "reported mode")


def _mode_values(m) -> str:
    return ", ".join(f"{p} = {v:.3g}" for p, v in m["values"].items())


def _furthest_out(m) -> str:
    """" and lies N prior sd out in p" for the mode's parameter furthest from its prior's
    centre (as the prior-data conflict check measures it), or ""."""
    sds = {p: abs(v) for p, v in m.get("prior_sd", {}).items() if v == v}
    if not sds:
        return ""
    p = max(sds, key=sds.__getitem__)
    return f" and lies {sds[p]:.1f} prior sd out in {p}"


def _modes_message(modes, sampled: bool) -> str:
    """The verdict on several modes: their values and weights, which one is reported."""
    listed = "; ".join(f"{_mode_values(m)} (log posterior {m['log_posterior']:.1f}, "
                       + (f"{m['weight']:.0%} of the mass" if m["weight"] == m["weight"]
                          else "weight unknown: its Hessian is not positive definite")
                       + (", a maximum of the density in the natural parameters only)"
                          if m.get("natural_only") else ")")
                       for m in modes)
    how = ("the chains started at the modes, so R-hat says whether they mixed" if sampled
           else "the estimate and its interval describe the first only; use method='nuts'")
    return (f"the posterior has {len(modes)} modes: {listed}; the best one (highest log "
            f"posterior{_furthest_out(modes[0]).replace(' and', ',')}) is reported, {how}")


def _reported_mode_message(modes) -> str:
    """Which of several modes is reported, and why (the others hold next to none of the
    approximate mass): its values, log posterior and distance from the prior's centre,
    then each other's values, log posteriors and weight."""
    best, others = modes[0], modes[1:]
    rest = sum(m["weight"] for m in others if m["weight"] == m["weight"])
    share = f"all but {rest:.1g}" if rest < 0.01 else f"{best['weight']:.0%}"
    words = [f"of the {len(modes)} modes found, the one reported ({_mode_values(best)}; log "
             f"posterior {best['log_posterior']:.1f}) holds {share} of the approximate "
             f"mass{_furthest_out(best)}"]
    other = "the other" if len(others) == 1 else "another"
    for m in others:
        weight = (f"weight {m['weight']:.1g}" if m["weight"] == m["weight"]
                  else "weight unknown: its Hessian is not positive definite")
        if m.get("natural_only"):
            words.append(f"{other} ({_mode_values(m)}; log posterior "
                         f"{m['log_posterior']:.1f}, {m['log_density_natural']:.1f} in the "
                         f"natural parameters, {weight}) is a maximum of the density in "
                         "the natural parameters only, not in the sampler's coordinates")
        else:
            words.append(f"{other} ({_mode_values(m)}; log posterior "
                         f"{m['log_posterior']:.1f}, {weight}) is a local maximum")
    return "; ".join(words)
