"""Parameters that are not one value for every experiment: per experiment, or a trend.

A joint fit assumes one material: every experiment shares A, mu_s, b. When experiments
disagree (`calib._inference.checks.tension`), the next question is what is true instead.
Two structures answer it, each a NumPyro hierarchical model around the same solver:

* **Per experiment** (`per_experiment=("A",)`): experiment k has its own value
  p_k ~ LogNormal(log p, s), a population around the median p (the parameter's usual
  prior) with log-spread s ~ HalfNormal(SPREAD_SCALE). Sites: "p" (the median),
  "p_spread", "p_offset_k", and the values "p[0]", "p[1]", ... (deterministic).

  Which form samples well depends on the data (Papaspiliopoulos, Roberts & Skold, "A
  general framework for the parametrization of hierarchical models", Statistical
  Science 22, 2007). Where the experiments agree (s no larger than what each resolves),
  the centred form (log p_k sampled) has a funnel at s -> 0 and its mode is there;
  where each experiment fixes its own value far tighter than they differ, the
  non-centred one (p_k = p exp(s z_k), z_k ~ N(0, 1)) puts a curved ridge between p, s
  and the z_k, along which NUTS mixes slowly. The model is partially non-centred with a
  weight w (ibid., section 4; Gorinova, Moore & Hoffman, "Automatic reparameterisation
  of probabilistic programs", ICML 2020): the offset o_k ~ Normal(w log p, s^w) and
  log p_k = log p + s^(1 - w) (o_k - w log p), centred at w = 1, non-centred at w = 0.
  The mode is searched at w = 0 (a proper mode always); NUTS runs at w = the pooling
  factor s^2 / (s^2 + sigma^2) of the experiments' values at the mode (sigma: what each
  resolves alone; s^2 by moments, their variance less sigma^2), the weight that theory
  gives for a normal hierarchy. w is an observation (an argument of the programs), so
  no form compiles programs of its own; the draws are reported at w = 0 (o_k = z_k).
* **Trend** (`trend={"A": "Pw"}`): p_k = p * (c_k / c_ref)^alpha, a power law in a
  condition c of each experiment's scene (wall pressure "Pw", wall speed "U", body
  force "G", any scene value), or "I" (the scene's nominal inertial number, its speed
  scale over H times d / sqrt(Pw / rho_s)); c_ref is the geometric mean of the
  experiments' c, so p is the value at a typical condition and alpha and p are nearly
  uncorrelated. alpha ~ Normal(0, EXPONENT_SCALE). Sites: "p", "p_exponent"; reported
  also as "p[k]".

The conditions' ratios c_k / c_ref are observations (arguments of the compiled
programs, `calib._inference.programs.observations`), so a new set of pressures compiles
nothing; the structure (which parameter, which condition's name) is part of the design.
`calib.compare` ranks one material, per-experiment values and trends by PSIS-LOO.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints

# Log-spread of a per-experiment parameter: half-normal with this scale (a factor e^0.5 =
# 1.65 between experiments at one sd: wide, for a material parameter that should be one).
SPREAD_SCALE = 0.5
# Exponent of a trend: normal with this sd around 0 (no trend); DEM fits of A against
# pressure give exponents of order 0.1-0.5 (docs/how-to/particle-data.md).
EXPONENT_SCALE = 1.0
# Conditions that are not scene fields.
NOMINAL_INERTIAL = "I"


def condition_value(scene, name: str) -> float:
    """The value of condition `name` for an experiment in `scene` (see the module
    docstring); a clear error when the scene has no such positive value."""
    if name == NOMINAL_INERTIAL:
        value = float(scene.speed_scale()) / float(scene.H) * float(scene.d) / math.sqrt(
            float(scene.Pw) / float(scene.rho_s))
    else:
        value = getattr(scene, name, None)
        if value is None or isinstance(value, str | bool) or np.ndim(value) != 0:
            raise ValueError(f"calib.fit: `trend` names the condition {name!r}, which a "
                             f"{type(scene).__name__} scene does not have as a number; "
                             f"choose a scene value (e.g. 'Pw', 'U', 'G') or 'I' (the "
                             "nominal inertial number)")
        value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"calib.fit: `trend` needs a positive condition {name!r} in every "
                         f"experiment, got {value} ({type(scene).__name__})")
    return value


@dataclasses.dataclass(frozen=True)
class Structure:
    """Which inferred parameters are per experiment and which follow a trend (see the
    module docstring). The empty structure is one material."""

    per_experiment: tuple[str, ...] = ()
    trend: tuple[tuple[str, str], ...] = ()  # (parameter, condition) pairs

    def __bool__(self):
        return bool(self.per_experiment or self.trend)

    @property
    def varying(self) -> tuple[str, ...]:
        """The parameters that take a value per experiment."""
        return self.per_experiment + tuple(p for p, _ in self.trend)

    def key(self) -> tuple:
        return (self.per_experiment, self.trend)

    # -- the model's extra latent sites ---------------------------------------------------

    def supports(self, num_experiments: int) -> dict:
        """The extra latent sites, in the order the model samples them: name -> support."""
        out = {}
        for p in self.per_experiment:
            out[f"{p}_spread"] = constraints.positive
            out |= {f"{p}_offset_{k}": constraints.real for k in range(num_experiments)}
        for p, _ in self.trend:
            out[f"{p}_exponent"] = constraints.real
        return out

    def sample(self, values: Mapping, data: Sequence[Mapping]) -> dict:
        """The extra sites, sampled (NumPyro) given the shared values and the
        experiments' observation entries (their pooling weights w): inside a model."""
        out = {}
        for p in self.per_experiment:
            spread = out[f"{p}_spread"] = numpyro.sample(f"{p}_spread",
                                                         dist.HalfNormal(SPREAD_SCALE))
            for k, entry in enumerate(data):
                w = entry["pooling"][p]
                out[f"{p}_offset_{k}"] = numpyro.sample(
                    f"{p}_offset_{k}", dist.Normal(w * jnp.log(values[p]), spread ** w))
        for p, _ in self.trend:
            out[f"{p}_exponent"] = numpyro.sample(f"{p}_exponent",
                                                  dist.Normal(0.0, EXPONENT_SCALE))
        return out

    def start(self, num_experiments: int) -> dict:
        """Starting values of those sites (at w = 0): each experiment at the shared
        start, a small spread, no trend."""
        out = {}
        for p in self.per_experiment:
            out[f"{p}_spread"] = 0.1
            out |= {f"{p}_offset_{k}": 0.0 for k in range(num_experiments)}
        out |= {f"{p}_exponent": 0.0 for p, _ in self.trend}
        return out

    def values_for(self, values: Mapping, entry: Mapping, k: int) -> dict:
        """Experiment k's values of the material parameters, from the shared ones and
        the structure's sites in `values` (traced or batched arrays) and its observation
        entry (the conditions' ratios)."""
        out = dict(values)
        for p in self.per_experiment:
            out[p] = _value(values[p], values[f"{p}_spread"], values[f"{p}_offset_{k}"],
                            entry["pooling"][p], jnp)
        for p, _ in self.trend:
            out[p] = values[p] * entry["condition_ratio"][p] ** values[f"{p}_exponent"]
        return out

    # -- observations and reporting -------------------------------------------------------

    def ratios(self, scenes: Sequence) -> list[dict]:
        """Per experiment, {parameter: c_k / c_ref} of each trend (empty without)."""
        out = [{} for _ in scenes]
        for p, name in self.trend:
            c = np.array([condition_value(s, name) for s in scenes])
            if c.max() <= c.min() * (1 + 1e-9):
                raise ValueError(f"calib.fit: `trend` of {p!r} in {name!r}: every experiment "
                                 f"has {name} = {c[0]:.6g}; a trend needs experiments at "
                                 "different conditions")
            ref = math.exp(float(np.mean(np.log(c))))
            for k, ck in enumerate(c):
                out[k][p] = ck / ref
        return out

    def derived(self, samples: Mapping, ratios: Sequence[Mapping]) -> dict:
        """Each experiment's value "p[k]" of each varying parameter, per draw (sites at
        w = 0)."""
        out = {}
        for k, entry in enumerate(ratios):
            for p in self.per_experiment:
                out[f"{p}[{k}]"] = _value(np.asarray(samples[p]),
                                          np.asarray(samples[f"{p}_spread"]),
                                          np.asarray(samples[f"{p}_offset_{k}"]), 0.0, np)
            for p, _ in self.trend:
                out[f"{p}[{k}]"] = np.asarray(samples[p]) * entry[p] ** np.asarray(
                    samples[f"{p}_exponent"])
        return out

    # -- the weight of the partially non-centred form -------------------------------------

    def reweight(self, values: Mapping, num_experiments: int, w_from: dict,
                 w_to: dict) -> dict:
        """The same point (or draws) with the offsets of weight `w_from` expressed at
        weight `w_to` (per parameter): o' = w' m + s^(w' - 1) (log p_k - m), m = log p."""
        out = dict(values)
        for p in self.per_experiment:
            m, s = np.log(np.asarray(values[p])), np.asarray(values[f"{p}_spread"])
            for k in range(num_experiments):
                log_pk = np.log(_value(np.asarray(values[p]), s,
                                       np.asarray(values[f"{p}_offset_{k}"]), w_from[p], np))
                out[f"{p}_offset_{k}"] = w_to[p] * m + s ** (w_to[p] - 1.0) * (log_pk - m)
        return out


def _value(median, spread, offset, w, xp):
    """p_k = p exp(s^(1 - w) (o_k - w log p)) (see the module docstring)."""
    return median * xp.exp(spread ** (1.0 - w) * (offset - w * xp.log(median)))


def as_structure(per_experiment, trend, infer: tuple, num_experiments: int) -> Structure:
    """Check `calib.fit`'s `per_experiment` and `trend` arguments."""
    if isinstance(per_experiment, str):
        per_experiment = (per_experiment,)
    if per_experiment is None:
        per_experiment = ()
    if not isinstance(per_experiment, Sequence) or not all(
            isinstance(p, str) for p in per_experiment):
        raise ValueError("calib.fit: `per_experiment` must be a parameter name or a sequence "
                         f"of them (e.g. ('A',)), got {per_experiment!r}")
    trend = {} if trend is None else trend
    if not isinstance(trend, Mapping) or not all(
            isinstance(p, str) and isinstance(c, str) for p, c in trend.items()):
        raise ValueError("calib.fit: `trend` must map parameter names to a condition's name "
                         f"(e.g. {{'A': 'Pw'}}), got {trend!r}")
    per_experiment = tuple(per_experiment)
    for label, names in (("per_experiment", per_experiment), ("trend", tuple(trend))):
        outside = [p for p in names if p not in infer]
        if outside:
            raise ValueError(f"calib.fit: `{label}` names {outside}, which are not inferred; "
                             f"add them to `infer` (now {list(infer)})")
    both = sorted(set(per_experiment) & set(trend))
    if both:
        raise ValueError(f"calib.fit: {both} are both `per_experiment` and in `trend`; "
                         "a parameter takes one structure")
    if len(set(per_experiment)) != len(per_experiment):
        raise ValueError("calib.fit: `per_experiment` names a parameter twice")
    structure = Structure(per_experiment=per_experiment,
                          trend=tuple((p, trend[p]) for p in infer if p in trend))
    if structure and num_experiments < 2:
        raise ValueError("calib.fit: `per_experiment` and `trend` need two or more "
                         f"experiments, got {num_experiments}")
    return structure
