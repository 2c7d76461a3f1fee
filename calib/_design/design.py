"""`calib.design`: which experiment to run next, ranked by what it would teach.

A planned experiment (`calib.Candidate`) is worth its expected information gain (EIG)
about the material parameters theta: the expected drop in entropy from the current
belief p(theta) to the posterior after its readings y,

    EIG = E_{p(theta) p(y | theta)} [ log p(y | theta) - log p(y) ].

Two estimators (method objects, like `calib.fit`'s):

* `Fisher()` (the default, fast): Bayesian D-optimality (Chaloner & Verdinelli,
  Statist. Sci. 10, 273, 1995). Locally the model is linear with Jacobian J of the
  predicted observations with respect to the log parameters; with Gaussian noise of
  covariance S the Fisher information is F = J^T S^-1 J and a Gaussian belief of
  covariance C0 becomes one of precision C0^-1 + F, so that
  EIG(theta) = 1/2 [log det(C0^-1 + F(theta)) - log det C0^-1], averaged over the
  belief's draws. For a subset of the parameters (`infer`; the others are nuisances) it
  is 1/2 [log det C0_SS - log det C_post,SS] (Ds-optimality). J comes from the solver's
  implicit derivatives (`calib._design.sensitivities`), C0 is the belief's covariance of log
  parameters (`calib.Belief`). The expected posterior sd of each parameter is the mean
  over draws of theta sqrt(C_post,ii) (in log parameters, sqrt(C_post,ii)).
* `NestedMC()`: the nested Monte Carlo estimator (Ryan, J. Comput. Graph. Stat. 12, 585,
  2003; the form of `pyro.contrib.oed.eig.nmc_eig`, Foster et al., NeurIPS 2019) over the
  belief's draws: for each draw theta_n, simulated readings y_n, and
  log p(y_n) ~ log mean_{m != n} p(y_n | theta_m), the other draws reused as the inner
  sample. It assumes no Gaussian posterior, so it scores what the Fisher information
  cannot see: flow against no flow in a channel near its critical A, a posterior that
  is curved or cut by the prior. Its bias is O(1/M) in the M inner draws; with
  log p(y | theta) sharply peaked it needs M of order exp(EIG), and a score near log M
  is flagged. Its prior-contrastive lower bound (the inner mean over every draw, n
  included; Foster et al. 2020) is reported too (`lower`).

Failures are reported, never scored as zero: a candidate whose solve fails at some draws
is scored over the rest and says so; failing at all, or predicting no flow at every draw
(a channel whose driving force cannot overcome friction), it is left unscored (gain NaN,
ranked last) with the reason; predicting no flow at some draws, it says that the Fisher
score counts those draws as teaching nothing (locally true, globally not: seeing no flow
bounds A) and suggests `NestedMC()`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence

import equinox as eqx
import numpy as np

from .._files import atomic_path
from .._forward.params import material as _material
from .._forward.status import Status
from .._observations.experiments import Experiment
from .._solve import require_float64
from .belief import Belief, as_belief
from .candidates import Candidate
from .plot import plot_table
from .sensitivities import Evaluator, group_sizes, shape_key


class Fisher(eqx.Module):
    """The Fisher-information (D-optimal) expected information gain; see the module
    docstring.

    Args:
        draws: the belief's draws the expectation averages over (evenly thinned; None:
            all). The covariance is always that of every draw. The Monte Carlo error of
            each score is reported (`gain_se`); candidates are compared on the same draws,
            so their differences are known better still.
    """

    draws: int | None = 256
    name = "fisher"

    def __check_init__(self):
        _positive_or_none("Fisher", "draws", self.draws, minimum=1)


class NestedMC(eqx.Module):
    """The nested Monte Carlo expected information gain; see the module docstring.

    Args:
        draws: the belief's draws used, outer and inner (evenly thinned; None: all).
        seed: seed of the simulated readings.
    """

    draws: int | None = 2000
    seed: int = 0
    name = "nmc"

    def __check_init__(self):
        _positive_or_none("NestedMC", "draws", self.draws, minimum=3)


def _positive_or_none(where, name, value, minimum):
    if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                              or value < minimum):
        raise ValueError(f"calib.{where}: `{name}` must be an integer >= {minimum} or None, "
                         f"got {value!r}")


def _as_method(method):
    if isinstance(method, Fisher | NestedMC):
        return method
    if method == "fisher":
        return Fisher()
    if method in ("nmc", "nested_mc"):
        return NestedMC()
    raise ValueError("calib.design: `method` must be calib.Fisher(...), calib.NestedMC(...), "
                     f"'fisher' or 'nmc', got {method!r}")


@dataclasses.dataclass
class DesignTable:
    """The ranked candidates of `calib.design`.

    Attributes:
        rows: one dict per candidate, best first: rank (None when unscored), label, kind,
            gain (expected information gain, nats), gain_se (its Monte Carlo error),
            lower (NestedMC: the lower bound), sd_<p> (the expected posterior sd of each
            parameter of `infer`), rel_sd_<p> (the same in log parameters: a relative
            sd), cost and gain_per_cost, no_flow and failed (shares of the draws), status
            ("ok" or what went wrong), index (the candidate's place in the input), and
            the grid settings.
        candidates: the candidates in the same order.
        infer: the parameters scored; belief: the belief's names, draws and source.
        current_sd: the belief's sd of each parameter before the experiment, as the
            expected ones are computed (the mean of theta times the sd of log theta).
        method: the estimator; timings: seconds (compile, solve, score, total).
    """

    rows: list
    candidates: list
    infer: tuple
    current_sd: dict
    method: object
    timings: dict
    belief: dict

    @property
    def best(self) -> Candidate:
        """The highest-ranked candidate."""
        return self.candidates[0]

    def __len__(self) -> int:
        return len(self.rows)

    def columns(self) -> list:
        keys = []
        for row in self.rows:
            keys += [k for k in row if k not in keys]
        return keys

    def to_dict(self) -> dict:
        """Column name -> NumPy array in rank order: floats (NaN where a value is missing,
        e.g. the rank of an unscored candidate) for numbers, objects for text."""
        out = {}
        for k in self.columns():
            values = [row.get(k) for row in self.rows]
            numeric = all(v is None or (isinstance(v, int | float) and not isinstance(v, bool))
                          for v in values)
            out[k] = (np.array([np.nan if v is None else v for v in values], dtype=float)
                      if numeric else np.asarray(values, dtype=object))
        return out

    def to_dataframe(self):
        """The table as a pandas DataFrame (pandas comes with ArviZ)."""
        import pandas as pd

        return pd.DataFrame(self.rows, columns=self.columns())

    def to_markdown(self, top: int | None = None) -> str:
        """The table in markdown: rank, candidate, gain, expected sds, cost, status."""
        heads = ["rank", "candidate", "gain [nats]"] + [f"sd {p}" for p in self.infer]
        has_cost = any(r["cost"] is not None for r in self.rows)
        if has_cost:
            heads += ["cost", "gain / cost"]
        heads.append("status")
        lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        now = ["", "(now)", ""] + [f"{self.current_sd[p]:.3g}" for p in self.infer]
        lines.append("| " + " | ".join(now + [""] * (len(heads) - len(now))) + " |")
        for row in self.rows[:top]:
            gain = "—" if not np.isfinite(row["gain"]) else (
                f"{row['gain']:.3f} ± {row['gain_se']:.3f}")
            cells = [str(row["rank"] or "—"), row["label"], gain]
            cells += [_num(row[f"sd_{p}"]) for p in self.infer]
            if has_cost:
                cells += [_num(row["cost"]), _num(row["gain_per_cost"])]
            cells.append(row["status"])
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    def __str__(self) -> str:
        return self.to_markdown()

    def to_csv(self, path):
        import csv

        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns())
            writer.writeheader()
            writer.writerows(self.rows)
        return path

    def save(self, out_dir, *, top: int = 30) -> list:
        """Write design.md, design.csv, design.json (the rows, the belief, the method,
        the timings) and design.png (`plot`) into `out_dir`; return the paths. Each file
        is written under a temporary name and renamed into place."""
        import json
        import os

        os.makedirs(out_dir, exist_ok=True)
        paths = [os.path.join(out_dir, f"design.{ext}") for ext in ("md", "csv", "json")]
        with atomic_path(paths[0]) as tmp, open(tmp, "w") as f:
            f.write(self.to_markdown())
        with atomic_path(paths[1]) as tmp:
            self.to_csv(tmp)
        doc = {"infer": list(self.infer), "method": repr(self.method),
               "belief": self.belief, "current_sd": self.current_sd,
               "timings": self.timings, "rows": [_finite(r) for r in self.rows]}
        with atomic_path(paths[2]) as tmp, open(tmp, "w") as f:
            json.dump(doc, f, indent=2, default=str)
        paths.append(self.plot(os.path.join(out_dir, "design.png"), top=top))
        return paths

    def plot(self, path, *, top: int = 30):
        """Save a figure of the gains: the ranked candidates (bars, with their Monte Carlo
        error; unscored ones named in grey), and the gain against every numeric setting
        that varies over the grid (one panel each; logarithmic where it spans a decade)."""

        return plot_table(self, path, top=top)


def _finite(row: dict) -> dict:
    """A row for JSON: NaN (an unscored candidate) as null."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in row.items()}


def _num(value) -> str:
    return "—" if value is None or not np.isfinite(value) else f"{value:.3g}"


def _check_candidates(candidates) -> list:
    if isinstance(candidates, Candidate):
        candidates = [candidates]
    if not isinstance(candidates, Sequence) or not candidates or not all(
            isinstance(c, Candidate) for c in candidates):
        raise ValueError("calib.design: `candidates` must be a non-empty list of "
                         "calib.Candidate (e.g. from calib.design_grid)")
    return list(candidates)


def _check_infer(infer, belief: Belief, method) -> tuple:
    if infer is None:
        return belief.names
    infer = (infer,) if isinstance(infer, str) else tuple(infer)
    if not infer or len(set(infer)) != len(infer):
        raise ValueError(f"calib.design: `infer` must name distinct parameters, got {infer!r}")
    outside = [p for p in infer if p not in belief.names]
    if outside:
        raise ValueError(
            f"calib.design: `infer` names {outside}, which the belief holds fixed (known: "
            f"{ {p: belief.known[p] for p in outside} }); a belief over them is a fit that "
            "inferred them, or calib.Belief.from_prior(...)")
    if isinstance(method, NestedMC) and set(infer) != set(belief.names):
        raise ValueError("calib.design: NestedMC scores every parameter of the belief "
                         f"({list(belief.names)}); for a subset `infer` (the others as "
                         "nuisances) use calib.Fisher()")
    return infer


def design(candidates, belief, *, infer=None, method: Fisher | NestedMC | str = "fisher",
           rank_by="gain", progress=False) -> DesignTable:
    """Rank planned experiments by their expected information gain about the material.

    Args:
        candidates: a list of `calib.Candidate` (e.g. `calib.design_grid(...)`).
        belief: what is believed now: a `calib.Fit` (its posterior draws), a
            `calib.Belief` (e.g. `calib.Belief.from_prior(("A", "mu_s", "b"))`) or the
            folder of a saved fit.
        infer: the parameters whose information counts (default: all of the belief's);
            the belief's others are nuisances, marginalised (Fisher only).
        method: `calib.Fisher(draws=256)` (default, "fisher") or
            `calib.NestedMC(draws=2000, seed=0)` ("nmc"); see the module docstring.
        rank_by: "gain" or "gain_per_cost" (every candidate then needs a cost).
        progress: print a line per candidate shape.

    Returns:
        `calib.DesignTable`, best first (`.rows`, `.to_dict()`, `.to_dataframe()`,
        `.to_markdown()`, `.plot(path)`, `.best`).

    Raises:
        ValueError: bad candidates, belief, `infer`, `method` or `rank_by`.
    """

    require_float64("calib.design")
    start = time.perf_counter()
    candidates = _check_candidates(candidates)
    belief = as_belief(belief)
    method = _as_method(method)
    infer = _check_infer(infer, belief, method)
    if rank_by not in ("gain", "gain_per_cost"):
        raise ValueError(f"calib.design: `rank_by` must be 'gain' or 'gain_per_cost', got "
                         f"{rank_by!r}")
    if rank_by == "gain_per_cost" and any(c.cost is None for c in candidates):
        raise ValueError("calib.design: rank_by='gain_per_cost' needs a `cost` on every "
                         "candidate")
    used = belief.thinned(method.draws)
    guess = _material(belief.median(), belief.known)
    experiments = [Experiment.build(c.template(), guess) for c in candidates]
    groups: dict = {}
    for k, exp in enumerate(experiments):
        groups.setdefault(shape_key(exp), []).append(k)
    evaluator = Evaluator()
    kind = "predict" if isinstance(method, NestedMC) else "sensitivity"
    outputs: list = [None] * len(candidates)
    for members in groups.values():
        template = experiments[members[0]]
        if progress:
            print(f"[calib.design] {len(members)} candidate(s) like "
                  f"{candidates[members[0]].label!r} ({template.model.name} model), "
                  f"{len(used)} draws", flush=True)
        sizes = group_sizes([experiments[k] for k in members])
        for k in members:
            outputs[k] = evaluator.run(kind, experiments[k], sizes, belief.names,
                                       belief.known, used.log_draws())
    t_score = time.perf_counter()
    score = _fisher_scores if isinstance(method, Fisher) else _nmc_scores
    rows = [score(c, out, used, belief, infer, method) | {"index": k}
            for k, (c, out) in enumerate(zip(candidates, outputs, strict=True))]
    for row, c in zip(rows, candidates, strict=True):
        row["cost"] = c.cost
        row["gain_per_cost"] = None if c.cost is None else row["gain"] / c.cost
        row.update({k: v for k, v in c.settings.items() if k not in row})
    key = "gain" if rank_by == "gain" else "gain_per_cost"
    order = sorted(range(len(rows)), key=lambda k: (not np.isfinite(rows[k][key]),
                                                    -np.nan_to_num(rows[k][key])))
    ranked = []
    for place, k in enumerate(order):
        row = {"rank": place + 1 if np.isfinite(rows[k][key]) else None,
               "label": candidates[k].label, "kind": candidates[k].kind} | rows[k]
        ranked.append(row)
    timings = {"compile": evaluator.compile_seconds, "solve": evaluator.solve_seconds,
               "score": time.perf_counter() - t_score}
    timings["total"] = time.perf_counter() - start
    log_sd = np.sqrt(np.diag(np.asarray(belief.covariance)))
    return DesignTable(
        rows=ranked, candidates=[candidates[k] for k in order], infer=infer,
        current_sd={p: float(np.mean(used.draws[p]) * log_sd[belief.names.index(p)])
                    for p in infer}, method=method, timings=timings,
        belief={"names": belief.names, "draws": len(belief), "used": len(used),
                "source": belief.source,
                "rel_sd": {p: float(s) for p, s in zip(belief.names, log_sd, strict=True)}})


# -- the scores -------------------------------------------------------------------------


def _noise_scales(candidate: Candidate, out, flowing):
    """The sd of each observation (velocities, then the wall stress; None where not
    recorded): absolute as planned, or relative to the median over the flowing draws of
    the largest |u| (of |tau| for the wall stress)."""
    m = len(candidate)
    if candidate.sigma is not None:
        sigma = np.broadcast_to(np.asarray(candidate.sigma, dtype=float), (m,))
    elif candidate.noise is not None and flowing.any():
        sigma = np.full(m, candidate.noise * np.median(np.max(np.abs(out[flowing, :m]),
                                                              axis=1)))
    else:
        sigma = np.full(m, np.nan)  # nothing flows: no scale, and nothing to score
    if candidate.wall_stress_sigma is not None:
        return sigma, candidate.wall_stress_sigma
    if candidate.wall_stress_noise is None:  # no wall stress recorded
        return sigma, None
    tau = np.median(np.abs(out[flowing, m])) if flowing.any() else np.nan
    return sigma, candidate.wall_stress_noise * tau


def _classify(ok, status):
    flowing = ok & (status == Status.SUCCESS)
    rigid = ok & (status == Status.NO_FLOW)
    return flowing, rigid, ~ok


def _failure_text(status, failed) -> str:
    names = {}
    for code in status[failed]:
        try:
            name = Status(int(code)).name
        except ValueError:
            name = str(int(code))
        names[name] = names.get(name, 0) + 1
    return ", ".join(f"{n} {k}" for k, n in sorted(names.items(), key=lambda kv: -kv[1]))


def _status(n, flowing, rigid, failed, status, fisher: bool):
    """(status text, scoreable): what went wrong with this candidate, if anything."""
    notes = []
    if failed.all():
        return (f"failed: the solve failed at every draw ({_failure_text(status, failed)}); "
                "not scored"), False
    if rigid.all() or not flowing.any():
        if fisher:
            return ("no flow: every working draw predicts the rigid state (velocity 0), "
                    "where the Fisher information is 0; not scored (NestedMC scores the "
                    "flow/no-flow outcome)"), False
        return ("no flow at every draw: the outcome is certain, so it teaches nothing "
                "(scored 0)"), True
    if failed.any():
        notes.append(f"solve failed at {int(failed.sum())} of {n} draws "
                     f"({_failure_text(status, failed)}): scored over the rest")
    if rigid.any():
        share = f"{int(rigid.sum())} of {n} draws predict no flow"
        notes.append(share + (": the Fisher score counts them as teaching nothing and misses "
                              "what seeing (no) flow says about A; compare calib.NestedMC()"
                              if fisher else ""))
    return ("; ".join(notes) or "ok"), True


def _empty_row(infer, status_text, flowing, rigid, failed):
    n = flowing.size
    row = {"gain": math.nan, "gain_se": math.nan, "lower": None,
           "no_flow": float(rigid.sum() / n), "failed": float(failed.sum() / n),
           "status": status_text}
    for p in infer:
        row[f"sd_{p}"] = math.nan
        row[f"rel_sd_{p}"] = math.nan
    return row


def _fisher_scores(candidate, out, used: Belief, belief: Belief, infer, method):
    values, jac, ok, status = out
    flowing, rigid, failed = _classify(ok, status)
    text, scoreable = _status(len(ok), flowing, rigid, failed, status, fisher=True)
    if not scoreable:
        return _empty_row(infer, text, flowing, rigid, failed)
    sigma, tau_sd = _noise_scales(candidate, values, flowing)
    m = len(candidate)
    scale = sigma if tau_sd is None else np.append(sigma, tau_sd)
    rows = slice(0, m if tau_sd is None else m + 1)
    keep = ~failed
    J = jac[keep][:, rows] / scale[None, :, None]
    # The rigid state does not move with the parameters (its velocity is exactly 0 and its
    # stress undetermined): no local information there.
    J = np.where(rigid[keep][:, None, None], 0.0, J)
    F = np.einsum("dki,dkj->dij", J, J)
    cov = np.asarray(belief.covariance)
    post_cov = np.linalg.inv(np.linalg.inv(cov)[None] + F)
    idx = [belief.names.index(p) for p in infer]
    _, logdet0 = np.linalg.slogdet(cov[np.ix_(idx, idx)])
    _, logdet = np.linalg.slogdet(post_cov[:, idx][:, :, idx])
    gains = 0.5 * (logdet0 - logdet)
    row = {"gain": float(np.mean(gains)),
           "gain_se": float(np.std(gains) / math.sqrt(gains.size)),
           "lower": None, "no_flow": float(rigid.mean()), "failed": float(failed.mean()),
           "status": text}
    rel = np.sqrt(np.diagonal(post_cov, axis1=1, axis2=2))  # (draws, parameters)
    theta = np.exp(used.log_draws()[keep])
    for i, p in zip(idx, infer, strict=True):
        row[f"sd_{p}"] = float(np.mean(theta[:, i] * rel[:, i]))
        row[f"rel_sd_{p}"] = float(np.mean(rel[:, i]))
    return row


def _logsumexp(a, axis):
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    return np.squeeze(top, axis) + np.log(np.sum(np.exp(a - top), axis=axis))


def _nmc_scores(candidate, out, used: Belief, belief: Belief, infer, method):
    values, ok, status = out
    flowing, rigid, failed = _classify(ok, status)
    text, scoreable = _status(len(ok), flowing, rigid, failed, status, fisher=False)
    if not scoreable:
        return _empty_row(infer, text, flowing, rigid, failed)
    keep = ~failed
    n = int(keep.sum())
    if n < 3:
        return _empty_row(infer, f"only {n} draws solved: too few for nested Monte Carlo",
                          flowing, rigid, failed)
    if not flowing.any():  # every working draw rigid: one certain outcome
        row = _empty_row(infer, text, flowing, rigid, failed)
        row.update(gain=0.0, gain_se=0.0, lower=0.0)
        for i, p in enumerate(used.names):
            rel = float(np.std(used.log_draws()[keep][:, i]))
            row[f"rel_sd_{p}"] = rel
            row[f"sd_{p}"] = float(np.std(used.draws[p][keep]))
        return row
    sigma, tau_sd = _noise_scales(candidate, values, flowing)
    scale = sigma if tau_sd is None else np.append(sigma, tau_sd)
    mean = values[keep][:, : scale.size] / scale  # whitened predictions (n, k)
    rng = np.random.default_rng(method.seed)
    y = mean + rng.standard_normal(mean.shape)  # readings simulated at each outer draw
    logs = used.log_draws()[keep]
    theta = np.exp(logs)
    nmc, lower = np.empty(n), np.empty(n)
    post_sd = np.empty((n, logs.shape[1]))
    block = 256  # outer draws at a time: an (n_block, n) matrix of log-likelihoods
    sq_mean = np.sum(mean**2, axis=1)
    for start in range(0, n, block):
        stop = min(n, start + block)
        yb = y[start:stop]
        # log p(y_a | theta_b) up to the common constant: -|y_a - mean_b|^2 / 2
        d2 = np.sum(yb**2, axis=1)[:, None] + sq_mean[None, :] - 2.0 * yb @ mean.T
        loglik = -0.5 * np.maximum(d2, 0.0)
        own = loglik[np.arange(stop - start), np.arange(start, stop)]
        others = loglik.copy()
        others[np.arange(stop - start), np.arange(start, stop)] = -np.inf
        nmc[start:stop] = own - (_logsumexp(others, 1) - math.log(n - 1))
        lower[start:stop] = own - (_logsumexp(loglik, 1) - math.log(n))
        w = np.exp(others - _logsumexp(others, 1)[:, None])  # posterior weights of the
        mu = w @ logs                                         # inner draws given y_a
        post_sd[start:stop] = np.sqrt(np.maximum(w @ logs**2 - mu**2, 0.0))
    gain = float(np.mean(nmc))
    row = {"gain": gain, "gain_se": float(np.std(nmc) / math.sqrt(n)),
           "lower": float(np.mean(lower)), "no_flow": float(rigid.mean()),
           "failed": float(failed.mean()), "status": text}
    if gain > math.log(n - 1) - 1.0:
        saturated = (f"the gain nears the log of the {n - 1} inner draws "
                     f"({math.log(n - 1):.2f}): more draws needed (or calib.Fisher())")
        row["status"] = saturated if text == "ok" else f"{text}; {saturated}"
    for i, p in enumerate(used.names):
        row[f"sd_{p}"] = float(np.mean(theta[:, i] * post_sd[:, i]))
        row[f"rel_sd_{p}"] = float(np.mean(post_sd[:, i]))
    return row
