"""Inference methods of `calib.fit` as option objects, like diffrax's solvers.

`calib.fit(data, method=calib.NUTS(num_samples=2000))` instead of method strings, a
`pinn_options` dict and loose budget keywords: each method's options live on its object,
are checked when it is built (an error names the option), and print as what they are.
The strings "nuts", "map" and "pinn" stay as shorthands for the defaults.

* `NUTS`: a point estimate (`start`: `MAP()` or `PINN(...)`), then the No-U-Turn sampler
  (Hoffman & Gelman, JMLR 15, 1593, 2014; NumPyro's implementation) from it.
* `MAP`: the posterior mode by L-BFGS and the Laplace approximation (a Gaussian with the
  inverse Hessian of the negative log posterior as covariance, in the unconstrained
  parameters) as the proposal of Pareto-smoothed importance sampling against the exact
  posterior (`calib._inference.fit`), with NUTS as the fallback where that cannot be trusted.
* `PINN`: the inverse PINN's point estimate only (no uncertainty), with the formulation
  (`calib.Reduced(...)` or `calib.Paper(...)`) and training budgets.

Each object also runs its stages of a fit: `point_estimate(stages)` makes the point the
sampler starts from, `infer(stages)` the draws, and `diagnose(fit)` the checks that
belong to the method (chain statistics for NUTS; what a Laplace approximation or a
single point cannot say). `stages` is `calib._inference.fit.Stages`, which holds the
fits of one call and their compiled programs; nothing compares method names.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

from .._pinn.problems import Paper, Reduced, as_formulation


def _integer(where, name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        kind = "non-negative" if minimum == 0 else "positive"
        raise ValueError(f"calib.{where}: `{name}` must be a {kind} integer, got {value!r}")


class PINN(eqx.Module):
    """The inverse PINN (`calib.pinn_estimate`): a point estimate, no uncertainty.

    As `method`, the fit is that estimate alone; as `NUTS(start=...)` or `MAP(start=...)`
    it is the first stage (NUTS starts at it; the mode search starts from it).

    Args:
        formulation: `calib.Reduced(...)` (the planar reduction, default) or
            `calib.Paper(...)` (the paper's 2D system); "reduced" / "paper" name their
            defaults.
        adam_steps, lbfgs_steps: training budgets (2000, 10000).
        learning_rate: Adam's step (3e-3).
        tol: stop early below this loss (0: never).
        warm_start: how each network is seeded before training (see
            `calib.pinn_estimate`: "auto", "spectral", "local", "none").
        init: starting values of the inferred scalars (None: A = 1, mu_s = 0.3, b = 1).
    """

    formulation: Reduced | Paper = Reduced()
    adam_steps: int = 2000
    lbfgs_steps: int = 10000
    learning_rate: float = 3e-3
    tol: float = 0.0
    warm_start: str = "auto"
    init: dict | None = None
    name = "pinn"

    def __init__(self, formulation=Reduced(), *, adam_steps=2000, lbfgs_steps=10000,
                 learning_rate=3e-3, tol=0.0, warm_start="auto", init=None):
        self.formulation = as_formulation(formulation)
        _integer("PINN", "adam_steps", adam_steps, 0)
        _integer("PINN", "lbfgs_steps", lbfgs_steps, 0)
        if not (isinstance(learning_rate, int | float) and learning_rate > 0):
            raise ValueError(f"calib.PINN: `learning_rate` must be positive, got "
                             f"{learning_rate!r}")
        if not (isinstance(tol, int | float) and tol >= 0):
            raise ValueError(f"calib.PINN: `tol` must be non-negative, got {tol!r}")
        if init is not None and not isinstance(init, dict):
            raise ValueError(f"calib.PINN: `init` must be a dict of starting values or "
                             f"None, got {init!r}")
        self.adam_steps, self.lbfgs_steps = adam_steps, lbfgs_steps
        self.learning_rate, self.tol = float(learning_rate), float(tol)
        self.warm_start, self.init = warm_start, init

    single_point = True  # one point: no draws, no chains
    independent_draws = False
    searches = False

    def first_stage(self) -> PINN:
        return self

    def sampler(self) -> NUTS:
        """The NUTS whose budgets key this fit's programs (a PINN fit compiles no
        sampler; with the defaults it shares the default NUTS fits' programs)."""
        return NUTS()

    def posterior_draws(self) -> int:
        return 1

    def search_steps(self) -> int:
        """A PINN estimate searches no mode (the budget of a mode search it never runs)."""
        return MAP().max_steps

    def point_estimate(self, stages):
        stages.noise_at_points()

    def infer(self, stages):
        return stages.single_points()

    def diagnose(self, fit):
        """(chain statistics (NaN: one point), caveats, problems)."""
        nan = {n: float("nan") for n in fit.estimate}
        problems = []
        if fit.pinn is not None and not fit.pinn.converged:
            problems.append(f"the PINN did not converge: {fit.pinn.message}")
        return (nan, nan, nan), ["PINN point estimate: no uncertainty; use method=calib."
                                 "NUTS(start=calib.PINN(...)) to sample from it for "
                                 "credible intervals"], problems

    def options(self) -> dict:
        """Keyword arguments of `calib.pinn_estimate`."""
        out = dict(formulation=self.formulation, adam_steps=self.adam_steps,
                   lbfgs_steps=self.lbfgs_steps, learning_rate=self.learning_rate,
                   tol=self.tol, warm_start=self.warm_start)
        if self.init is not None:
            out["init"] = dict(self.init)
        return out


class MAP(eqx.Module):
    """The posterior mode (L-BFGS) and its Laplace approximation, corrected by Pareto-
    smoothed importance sampling (PSIS).

    The Laplace approximation (the inverse Hessian of the potential at the mode, in
    NumPyro's unconstrained parameters) gives the first *proposal*: a Student-t with 3
    degrees of freedom and 1.3 times that scale (tails heavier than the posterior's).
    Half of the `num_draws` proposals come from it; their weights (exact posterior
    density over the proposal's) fit the second proposal, which draws the other half: a
    quadratic triangular transport map (in the Laplace eigen-coordinates, each a
    Student-t whose centre is quadratic in the softer ones), so that a curved posterior
    (a banana, as the joint shear + channel one of (A, mu_s, b)) gets proposals along its
    ridge. All are weighed against the two rounds'
    mixture, the weights are Pareto-smoothed (Vehtari, Simpson, Gelman, Yao & Gabry,
    "Pareto smoothed importance sampling", JMLR 25, 2024; ArviZ's `psislw`), and the
    posterior draws are a systematic resample of the proposals with those weights:
    equal-weight draws of the exact posterior, at one potential evaluation per proposal.
    The estimated Pareto k of the weights' tail says whether that can be trusted: k <=
    0.7 (or an efficiency of 50 % or more) yes; above, the proposals miss mass the
    posterior has (skewed, bounded or flat on one side of the mode), and `fallback`
    (below) decides.

    Args:
        num_draws: proposals, and posterior draws (700: with the mode search's ~215 and
            the Hessian, a 3-parameter fit stays under 1000 potential evaluations; up to
            `calib.fit(max_predictive=...)` of them give the posterior predictive).
        importance: weigh and resample the proposals (True); False gives the plain
            Laplace approximation, its draws weighed against the exact posterior as a
            check (a note when it misdescribes the posterior; the same solves serve the
            posterior predictive).
        fallback: what a correction that cannot be trusted (Pareto k > 0.7 and an
            efficiency below 50 %) leads to: "nuts" (default) runs NUTS from the mode
            with its default budgets, a `calib.NUTS(...)` with that one's (its `start` is
            ignored: it starts at this mode); the fit is then a NUTS fit (`method`
            "nuts") and its diagnostics say why. "warn": keep the plain Laplace draws,
            with a note.
        start: where the mode search starts: None (the prior medians) or a `PINN(...)`
            (its estimate).
        max_steps: the L-BFGS budget of each mode search. A search stops where a step
            gains less than 1e-8 nats (converged); one that runs out of steps first is
            reported in the verdict ("inexact mode") with its gradient.
    """

    num_draws: int = 700
    importance: bool = True
    fallback: str | NUTS = "nuts"
    start: PINN | None = None
    max_steps: int = 1000

    def __check_init__(self):
        _integer("MAP", "num_draws", self.num_draws, 1)
        _integer("MAP", "max_steps", self.max_steps, 1)
        if not isinstance(self.importance, bool):
            raise ValueError(f"calib.MAP: `importance` must be True or False, got "
                             f"{self.importance!r}")
        # The string first: NUTS's default `start=MAP()` is built before NUTS exists.
        if not ((isinstance(self.fallback, str) and self.fallback in ("nuts", "warn"))
                or isinstance(self.fallback, NUTS)):
            raise ValueError(f"calib.MAP: `fallback` must be 'nuts', 'warn' or "
                             f"calib.NUTS(...), got {self.fallback!r}")
        if self.start is not None and not isinstance(self.start, PINN):
            raise ValueError(f"calib.MAP: `start` must be None or calib.PINN(...), got "
                             f"{self.start!r}")

    name = "map"
    single_point = False
    independent_draws = True  # importance-resampled (or plain Laplace) draws
    searches = True

    def fallback_sampler(self) -> NUTS | None:
        """The NUTS that replaces an untrusted correction (None: "warn")."""
        if isinstance(self.fallback, NUTS):
            return self.fallback
        return NUTS() if self.fallback == "nuts" else None

    def first_stage(self) -> PINN | None:
        return self.start

    def search_steps(self) -> int:
        """The L-BFGS budget of each mode search (an argument of the compiled search)."""
        return self.max_steps

    def sampler(self) -> NUTS:
        """The NUTS whose budgets key this fit's programs: the fallback's."""
        return self.fallback_sampler() or NUTS()

    def posterior_draws(self) -> int:
        return self.num_draws

    def point_estimate(self, stages):
        stages.search(hessians=True)

    def infer(self, stages):
        """The importance-corrected Laplace draws; the fits whose correction cannot be
        trusted run the fallback sampler from their mode."""
        samples, stats = stages.laplace(self)
        fallen = [i for i, s in enumerate(samples) if s is None]
        if fallen:
            sampler = self.fallback_sampler()
            assert sampler is not None  # "warn" keeps its plain draws
            more, more_stats = sampler.infer(stages, fallen)
            for i in fallen:
                samples[i], stats[i] = more[i], more_stats[i]
        return samples, stats

    def diagnose(self, fit):
        """(chain statistics (none), caveats, problems)."""
        nan = {n: float("nan") for n in fit.estimate}
        imp = fit.importance
        if imp is not None and imp["trusted"]:
            caveat = (f"MAP + importance sampling (PSIS: Pareto k = {imp['pareto_k']:.2f}, "
                      f"efficiency {imp['efficiency']:.0%} of {imp['proposals']} Laplace "
                      "draws): no chain diagnostics")
        else:
            caveat = ("Laplace approximation: no chain diagnostics; check with "
                      "method='nuts' when the posterior may be skewed")
        return (nan, nan, nan), [caveat], []


class NUTS(eqx.Module):
    """The No-U-Turn sampler (NumPyro) from a point estimate.

    Args:
        num_warmup, num_samples, num_chains: budgets (500, 1000, 4): num_samples *
            num_chains draws.
        target_accept: target acceptance probability of the step-size adaptation (0.8).
        start: the point estimate the chains start at: `MAP()` (default: the mode, found
            from the prior medians) or `PINN(...)` (its estimate; no mode search).
    """

    num_warmup: int = 500
    num_samples: int = 1000
    num_chains: int = 4
    target_accept: float = 0.8
    start: MAP | PINN = MAP()

    def __check_init__(self):
        _integer("NUTS", "num_warmup", self.num_warmup, 0)
        _integer("NUTS", "num_samples", self.num_samples, 1)
        _integer("NUTS", "num_chains", self.num_chains, 1)
        if not (isinstance(self.target_accept, int | float)
                and 0.0 < self.target_accept < 1.0):
            raise ValueError(f"calib.NUTS: `target_accept` must lie in (0, 1), got "
                             f"{self.target_accept!r}")
        if not isinstance(self.start, MAP | PINN):
            raise ValueError(f"calib.NUTS: `start` must be calib.MAP() or calib.PINN(...), "
                             f"got {self.start!r}")

    name = "nuts"
    single_point = False
    independent_draws = False
    # R-hat below this, and bulk and tail ESS above `ESS_OK`, or the fit is flagged.
    RHAT_OK = 1.01
    ESS_OK = 400

    @property
    def searches(self) -> bool:
        """From MAP(...) the chains start at the mode; from a PINN, at its estimate."""
        return isinstance(self.start, MAP)

    def first_stage(self) -> PINN | None:
        return self.start if isinstance(self.start, PINN) else self.start.start

    def search_steps(self) -> int:
        """The L-BFGS budget of a mode search: its start's (a PINN start searches not)."""
        return (self.start if isinstance(self.start, MAP) else MAP()).search_steps()

    def sampler(self) -> NUTS:
        return self

    def posterior_draws(self) -> int:
        return self.num_samples

    def point_estimate(self, stages):
        if self.searches:
            stages.search(hessians=False)
        else:
            stages.starts()

    def infer(self, stages, which=None):
        """NUTS chains from each fit's point estimate (`which`: those fits only)."""
        return stages.nuts(which)

    def diagnose(self, fit):
        """(R-hat, bulk ESS, tail ESS by parameter; caveats (none); problems: chains that
        disagree, too few effective draws, divergences)."""
        import arviz as az  # ArviZ loads where first used (`calib._inference.results`)

        post = fit.posterior["posterior"].to_dataset()
        names = list(fit.estimate)
        rhat = {n: float(az.rhat(post[n])) for n in names}
        ess_bulk = {n: float(az.ess(post[n], method="bulk")) for n in names}
        ess_tail = {n: float(az.ess(post[n], method="tail")) for n in names}
        problems = []
        chains = int(post.sizes.get("chain", 1))
        for n in names:
            if chains < 2:
                problems.append(f"R-hat of {n} needs two or more chains to compare, and this "
                                "fit ran one: run calib.NUTS(num_chains=2 or more)")
            elif not rhat[n] < self.RHAT_OK:
                problems.append(f"R-hat of {n} is {rhat[n]:.3f} >= {self.RHAT_OK}: chains "
                                "disagree; run more warm-up and draws "
                                "(calib.NUTS(num_warmup=..., num_samples=...))")
            if not min(ess_bulk[n], ess_tail[n]) >= self.ESS_OK:
                problems.append(f"ESS of {n} is {min(ess_bulk[n], ess_tail[n]):.0f} < "
                                f"{self.ESS_OK}: draw more samples")
        divergences = int(np.asarray(fit.posterior["sample_stats"]["diverging"]).sum())
        if divergences:
            problems.append(f"{divergences} divergent transitions (rejected proposals, "
                            "including failed solves): raise target_accept (e.g. 0.95) or "
                            "give a tighter prior")
        return (rhat, ess_bulk, ess_tail), [], problems


Method = NUTS | MAP | PINN

_SHORTHANDS = {"nuts": NUTS, "map": MAP, "pinn": PINN}


def as_method(method) -> Method:
    """The method object for `method` (an object, or a shorthand string)."""
    if isinstance(method, NUTS | MAP | PINN):
        return method
    if isinstance(method, str) and method in _SHORTHANDS:
        return _SHORTHANDS[method]()
    raise ValueError("calib.fit: `method` must be calib.NUTS(...), calib.MAP(...), "
                     "calib.PINN(...) or one of the shorthands 'nuts', 'map', 'pinn', got "
                     f"{method!r}")


def first_stage(method: Method) -> PINN | None:
    """The PINN that gives the point estimate, if any (the method itself, or its start)."""
    return method.first_stage()
