"""The NGF equations as PINN problems (built on the general `pinn` engine).

Two formulations of the same physics (docs/model.md):

* `Reduced` (the default): the planar reduction. Inputs y (steady) or (y, t)
  (quasi-static transient); outputs u and g >= 0; the scene's stress law
  tau = tau0(t) - G y with tau0 a trainable scalar (steady) or a small network of t;
  residuals of the constitutive law du/dy = g tau / P and of the fluidity equation
  t0 dg/dt = A^2 d^2 g_yy - (mu_s - mu) g - b sqrt(rho_s d^2 / P) mu g^2, with the
  scene's fluidity condition at each wall: dg/dy = 0 (the default) as a soft boundary
  term, a prescribed value (g = 0, `calib.ZeroFluidity`; g = g_loc at the wall's
  stress, `calib.LocalFluidity`) as a hard constraint of the output (a factor that
  takes g to the wall value, `ReducedProblem.fields`; at a stiff wall the stress
  follows from the wall's fluidity instead, `ReducedProblem.anchor`). Transients take
  no `calib.LocalFluidity` wall (`calib._pinn.ngf._problem` says why). The wall velocities
  are hard constraints of the output.
* `Paper`: the paper's 2D system (Zolfaghari & Jamali, arXiv 2602.16081): inputs
  (x, y[, t]), outputs (u, v, P, sigma_xx, sigma_yy, sigma_xy), continuity, both
  momentum equations with gravity, the tensorial NGF closure of docs/model.md and the
  fluidity equation with g = P gamma_dot / tau_eq. It imposes no fluidity condition at
  the walls (g follows from the stresses), so it takes only the default zero-flux scenes.

Every residual is made of the functions of `calib._forward.physics` (one source of truth with
the spectral solver) and divided by a scale taken from the scene, so that each loss
term is O(1). The problems ask the scene for its physics and never branch on its type:
its stress law (`scene.stress`, `stress_scalar`, `stress_scale`), its closure
(`moving_wall`: a wall's speed or a body force fixes the stress), its wall speeds and
pressure. They take the planar scenes whose `pinn` is True: heights y in [0, H], the
Laplacian g'' and du/dy = g tau / P (`calib._scenes.planar`; other scenes say why not in
`pinn_refusal`). The choice of scales decides whether A is identifiable at all: with g
measured in sqrt(Pw / (rho_s d^2)) (the local-rheology scale) the fluidity residual of
a slow shear flow is ~1e-8 of the loss and its gradient with respect to A vanishes.
Here g is measured relative to the flow's own shear rate (U / H for the shear scene),
and by default the fluidity residual is divided by g itself (g = g_ref exp(raw)), which
weighs the creeping zone, where A sets the decay length A d / sqrt(mu_s - mu), as much as
the shear band, and keeps g > 0 without a kink.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import pinn

from .._forward import physics as phys
from .._scenes.boundary import LocalFluidity, ZeroFluidity
from .._scenes.planar import Scene


class Reduced(eqx.Module):
    """Options of the reduced (planar) PINN formulation.

    Args:
        width, depth: hidden units and layers of the (u, g) network.
        n_collocation: residual points (per unit of the (y, t) box for a transient).
        positivity: how g >= 0 is kept: "exp" (g = g_ref exp(raw); the fluidity
            residual is divided by g, i.e. relative) or "softplus" (g = g_ref
            softplus(raw); the residual is divided by g_ref mu_s, i.e. absolute).
        g_scale: g_ref [1/s]; None chooses it from the scene (U / (H mu_s) for shear).
            Passing scene.g_scale() (the local-rheology scale) reproduces the bad
            scaling of the issue: with "softplus" the A gradient vanishes.
        w_ic, w_bc: loss weights of the initial condition and the boundary conditions
            (50 and 20 as in the paper).
        w_data: weight of the velocity data; None (default) chooses it from the data's
            noise: 1e-4 / (sigma / U)^2 clipped to [1, 100], so that a misfit at the
            noise level costs what a converged residual does (1e-4). Clean data (no
            sigma, or sigma <= 1e-3 U) get 100, not 1: A moves a shear profile only by
            about 1e-3 U per 0.5 % (the creeping zone's decay length), so the misfit
            that decides A is a mean square far below the residual floor a small
            network reaches, and with equal weights the residual wins that trade-off.
            Noisy data get 1: with 100 the network fits the noise. The measured effect
            of both choices: benchmarks/results/pinn.md. The misfit is relative to the
            scene's speed.
        time_map: how a transient's t enters the network and is sampled: "linear"
            (t / T, points uniform in t), "log" (tau = log(1 + t/t0) / log(1 + T/t0),
            points uniform in tau) or "linear-early" (t / T with half the points in the
            first tenth of the window: the former default). "linear" is the default:
            on the quasi-static start-up log g falls nearly linearly in t (rate ~ mu_s /
            t0), there is no layer at t ~ t0 for "log" to resolve (the comparison:
            benchmarks/results/pinn.md).
        hard_ic: build g(y, 0) = g_init into the output of a transient ("exp" only):
            log g = log g_init + t / (t + t0) (log(g_ref / g_init) + raw), so the start
            cannot be traded against the residual (with it the quasi-static shear
            start-up is accurate; without, the start drifts: benchmarks/results/pinn.md).
    """

    width: int = 32
    depth: int = 3
    n_collocation: int = 128
    positivity: str = "exp"
    g_scale: float | None = None
    w_ic: float = 50.0
    w_bc: float = 20.0
    w_data: float | None = None
    time_map: str = "linear"
    hard_ic: bool = True

    def __check_init__(self):
        if self.time_map not in ("log", "linear", "linear-early"):
            raise ValueError("calib.pinn: `Reduced(time_map=...)` must be 'log', 'linear' "
                             f"or 'linear-early', got {self.time_map!r}")
        if self.positivity not in ("exp", "softplus"):
            raise ValueError("calib.pinn: `Reduced(positivity=...)` must be 'exp' or "
                             f"'softplus', got {self.positivity!r}")
        for name in ("width", "depth", "n_collocation"):
            if getattr(self, name) < 1:
                raise ValueError(f"calib.pinn: `Reduced({name}=...)` must be positive")

    name = "reduced"


class Paper(eqx.Module):
    """Options of the paper-faithful 2D formulation: 6 hidden layers of 60 tanh units,
    outputs (u, v, P, sigma_xx, sigma_yy, sigma_xy), loss = residuals + 50 IC + 20 BC.

    Three choices the paper does not state decide whether it converges on steady shear
    (with and without them: benchmarks/results/pinn.md). Two are options, the third is
    built in: the shear scene's sigma_xy starts at -tau_ref (raw output 0), not at 0,
    where g = P gamma_dot / tau_eq is unbounded (from 0 the training stays there).

    * fluidity_norm: the fluidity residual divided by g itself ("relative", default)
      or by the scene's g_ref ("absolute"). g = P gamma_dot / tau_eq follows from the
      network's derivatives and spans orders of magnitude, so the absolute residual
      starts orders of magnitude above the other terms and dominates the loss.
    * periodic_x: x enters the network as (cos, sin)(2 pi x / H), so every field is
      periodic in the dummy direction (the planar cell is unbounded in x). Without it
      the x-momentum balance admits 2D states in which dP/dx balances a non-uniform
      shear stress: the loss falls while u stays far from the profile (nearly linear,
      g nearly uniform, tau falling across the layer).

    Start-ups from rest (a transient, `t`; the paper's figures). The ablation behind
    these options is benchmarks/pinn_ablation.py (results/pinn_ablation.md); none of
    them reaches the paper's accuracy (results/pinn.md, "Start-ups"):

    * hard_ic: the paper's only initial condition is rest (u = v = 0), which leaves the
      fluidity's own initial value free: g = P gamma_dot / tau_eq is 0 / 0 at t = 0, and
      the fluidity equation is first order in time. With hard_ic (default) u, v and the
      stresses share a factor phi(t) = 1 - exp(-t / t_r) (t_r: the moving wall's ramp,
      else t0), so rest holds exactly, g stays finite as t -> 0 (phi cancels in the
      ratio), and the initial condition is the missing one, g(y, 0+) = g_init.
    * hard_bc: no slip and P(H) = Pw built into the output. Off by default: with it
      the shear start-up's training diverges (results/pinn_ablation.md). A likely
      cause, not shown: the
      exact wall speed forces u / phi towards a step at the moving wall as t -> 0 (the
      momentum layer is sqrt(nu t) thin), which the soft condition lets the network
      smooth over.
    * time_map: "log" (default) feeds and samples t as log(1 + t / t0) / log(1 + T / t0),
      so the first t0 (the ramp, the momentum layer) gets log 2 / log(1 + T / t0) of the
      points (against t0 / T linear); "linear" is t / T, as in the paper.
    * causal, causal_bins: causal weighting of the residual in time (Wang, Sankaran &
      Perdikaris 2024): slice i of `causal_bins` (in mapped time) counts with
      w_i = exp(-causal sum_{k<i} L_k); 0 (default) switches it off.
    * time_features: n Fourier features of the mapped time, sin / cos (k pi tau) for
      k = 1..n, appended to a transient's inputs (0, default: none; see the ablation
      for what they changed). Deterministic harmonics of t alone,
      beside the raw inputs, unlike `pinn.MLP(fourier=...)`, whose random features
      mix every input (x, y and t) and replace them.

    * wall_flux: add the zero-flux condition dg/dy = 0 at the walls (the scenes' default,
      docs/model.md; the paper states only no slip, and its fluidity equation, second order
      in y, is left without a boundary condition) as a wall residual H (dg/dy) / g.
      Off by default: on the seeded shear start-up it ended further off the reference
      than without (benchmarks/results/pinn.md).

    * ramp_fraction: the share of a transient's collocation points drawn inside the
      moving wall's ramp (mapped times up to t = 2 t_r, `start_time`), half of them in
      the quarter of the layer next to the moving wall, where the momentum layer forms;
      the rest as usual. 0 by default (every point stratified over the window): on the
      seeded shear start-up 0.25 left the ramp 13 % of U off, as without it
      (benchmarks/results/pinn.md, `startups_size`).

    * rad_rounds: run L-BFGS in this many rounds, each on its own fixed batch whose
      residual points are drawn by residual-based adaptive distribution from 8x as
      many candidates at the network of the round's start (`pinn.residual_adaptive`,
      k = 1, c = 1: Wu et al., CMAME 403, 115671 (2023)). 0 by default (one batch
      drawn as usual): on the seeded shear start-up 4 rounds changed neither the ramp's
      13 % nor the figure's times' 3 % (benchmarks/results/pinn.md, `startups_size`).
      On the channel inverse, at width 128 and depth 8, 8 rounds and the seed's fluidity
      weight 0.1 keep the reduced steady inverse's A = 0.4815 within -0.20 / +0.33 % of
      the truth over 8000 L-BFGS steps, with the equations held off the batch (PDE term
      0.0091 on fresh points at 4000 steps, 0.016 on the batch); one fixed batch at that
      size ends -0.93 %, and 6 x 60 with RAD -3.5 % (seed weight 0.1) and -7.1 % (0.03)
      (results/pinn_channel_seed.md). It keeps A rather than finds it: started at
      +5.3 %, it is at +3.95 % after 4000 steps and +3.88 % after 8000.

    * seed_fluidity_weight, seed_lbfgs: the warm start's fit to a guess of the fields
      (`seed_residual`) weighs the log of the closure's g by this (0.3, default: a 30 %
      error in g counts as a 10 % error of U in u) and polishes with this many L-BFGS
      steps after 2000 Adam (500, default). g = P gamma_dot / tau_eq holds u's
      derivatives, so the two pull apart: on the steady channel (81 heights) 0.3 leaves
      u 5.0 % of the peak off and 0.03 0.9 %, with the fitted fields' PDE residual 0.16
      and 206. Seeded with 0.03, the paper stage of the two-stage channel inverse stalls
      at A +0.05 % off for 2000 steps (with 0.3 it drifts to -5 %), but started 5 %
      higher it runs on to -14 %; the stall is a network fitted to its 256 residual
      points (PDE term 0.037 on them, 1.4e4 on fresh ones; with 1024 it falls to -22 %),
      and with 0.1 it ends -2 to -3 % from both starts, -0.93 % at width 128 and depth 8
      (with 1024 points it turns at -0.83 % and rises again, through the truth at
      4750 steps to +4.54 % at 8000 and still rising, and from +5 % it is at +1.11 %
      at 4000 and falling: A wanders by ~5 % as the network trains;
      benchmarks/pinn_channel_seed.py, results/pinn_channel_seed.md).

    From a random start every variant settles on the same state without a band. It is
    not the loss's minimum: descent from a network fitted to the reference start-up
    reaches a far lower loss nearer the reference (benchmarks/pinn_diagnosis.py,
    results/pinn_diagnosis.md). So the paper
    formulation needs a start in the right basin, `pinn_forward(...,
    warm_start="reduced")`: the reduced PINN's quasi-static start-up, to which the
    paper network is fitted before its own loss takes over.
    """

    width: int = 60
    depth: int = 6
    n_collocation: int = 256
    w_ic: float = 50.0
    w_bc: float = 20.0
    w_data: float = 1.0
    fluidity_norm: str = "relative"
    periodic_x: bool = True
    hard_ic: bool = True
    hard_bc: bool = False
    time_map: str = "log"
    causal: float = 0.0
    causal_bins: int = 16
    time_features: int = 0
    wall_flux: bool = False
    ramp_fraction: float = 0.0
    rad_rounds: int = 0
    seed_fluidity_weight: float = 0.3
    seed_lbfgs: int = 500

    def __check_init__(self):
        if not self.seed_fluidity_weight >= 0:
            raise ValueError("calib.pinn: `Paper(seed_fluidity_weight=...)` must be >= 0, "
                             f"got {self.seed_fluidity_weight!r}")
        if not (isinstance(self.seed_lbfgs, int) and self.seed_lbfgs >= 0):
            raise ValueError("calib.pinn: `Paper(seed_lbfgs=...)` must be a whole number "
                             f">= 0, got {self.seed_lbfgs!r}")
        if not (isinstance(self.rad_rounds, int) and self.rad_rounds >= 0):
            raise ValueError("calib.pinn: `Paper(rad_rounds=...)` must be a whole number "
                             f">= 0, got {self.rad_rounds!r}")
        if not 0.0 <= self.ramp_fraction < 1.0:
            raise ValueError("calib.pinn: `Paper(ramp_fraction=...)` must be in [0, 1), got "
                             f"{self.ramp_fraction!r}")
        for name in ("width", "depth", "n_collocation", "causal_bins"):
            if getattr(self, name) < 1:
                raise ValueError(f"calib.pinn: `Paper({name}=...)` must be positive")
        if not (isinstance(self.time_features, int) and self.time_features >= 0):
            raise ValueError("calib.pinn: `Paper(time_features=...)` must be a whole number "
                             f">= 0, got {self.time_features!r}")
        if self.fluidity_norm not in ("relative", "absolute"):
            raise ValueError("calib.pinn: `Paper(fluidity_norm=...)` must be 'relative' "
                             f"or 'absolute', got {self.fluidity_norm!r}")
        if self.time_map not in ("linear", "log"):
            raise ValueError("calib.pinn: `Paper(time_map=...)` must be 'linear' or 'log', "
                             f"got {self.time_map!r}")
        if not self.causal >= 0:
            raise ValueError(f"calib.pinn: `Paper(causal=...)` must be >= 0, got {self.causal}")
        if self.causal > 0 and self.n_collocation % self.causal_bins:
            raise ValueError("calib.pinn: `Paper(n_collocation=...)` must be a multiple of "
                             f"`causal_bins` ({self.causal_bins}) with causal weighting, got "
                             f"{self.n_collocation}")

    name = "paper"


def as_formulation(formulation):
    if isinstance(formulation, Reduced | Paper):
        return formulation
    if formulation == "reduced":
        return Reduced()
    if formulation == "paper":
        return Paper()
    raise ValueError("calib.pinn: `formulation` must be 'reduced', 'paper', or a "
                     f"calib.pinn Reduced/Paper object, got {formulation!r}")


# ----------------------------------------------------------------------------- scales

@dataclasses.dataclass(frozen=True)
class Scales:
    """Characteristic sizes of one experiment (floats, fixed during training)."""

    H: float  # layer height [m]
    T: float | None  # time window [s] (None: steady)
    U: float  # velocity [m/s]
    g: float  # fluidity [1/s]
    tau: float  # shear stress [Pa]
    mu: float  # stress ratio (mu_s of the starting material)
    t0: float | None = None  # fluidity time scale [s] (transients)
    g0: float | None = None  # initial fluidity g_init [1/s] (transients)


def local_speed(scene, material) -> float:
    """Peak speed of the local rheology (A = 0) with the quasi-static stress at its scale
    (`scene.stress_scale`: the channel's symmetric G (H/2 - y)): an upper bound on the
    nonlocal flow, used only as the velocity scale of a scene no wall drives."""
    y = np.linspace(0.0, float(scene.H), 401)
    P = np.asarray(scene.pressure(y))
    tau = np.asarray(scene.stress(float(scene.stress_scale(material.mu_s)), y))
    g = np.asarray(phys.local_fluidity(np.abs(tau) / P, P, material, scene))
    rate = g * tau / P
    u = np.concatenate([[0.0], np.cumsum((rate[1:] + rate[:-1]) / 2 * np.diff(y))])
    return float(np.max(np.abs(u)))


def scene_scales(scene, material, T=None, u_data=None, g_scale=None) -> Scales:
    """Scales from the scene (and, in an inverse problem, from the data's speed)."""
    H, mu = float(scene.H), max(float(material.mu_s), 0.05)
    tau = float(scene.stress_scale(mu))
    if scene.moving_wall:  # the wall's speed is the flow's
        U = max(abs(float(w)) for w in scene.wall_speeds())
    else:  # a body force drives it: the data's speed, else the local rheology's bound
        U = float(np.max(np.abs(u_data))) if u_data is not None else local_speed(
            scene, material)
        if not U > 0:
            U = 1e-3 * float(np.sqrt(float(scene.grav) * float(scene.d)))
    g = U / (H * mu) if g_scale is None else float(g_scale)
    t0 = g0 = None
    if T is not None:
        t0, g0 = float(material.t0), float(1e-2 * scene.g_scale())
    return Scales(H=H, T=None if T is None else float(T), U=U, g=g, tau=tau, mu=mu, t0=t0,
                  g0=g0)


# ------------------------------------------------------------------ reduced formulation

def _wall_velocity(scene, s: Scales):
    """Hard Dirichlet conditions through the output: u = the scene's wall speeds at y = 0
    and y = H (`scene.wall_speeds`), their linear lift plus a bubble eta (1 - eta) times
    the network. Beside a moving wall's lift the bubble is a correction on the scale U;
    between fixed walls it carries the whole profile and is scaled to peak at U
    (4 eta (1 - eta) <= 1)."""
    u_lo, u_hi = (float(w) for w in scene.wall_speeds())
    gain = s.U if scene.moving_wall else 4 * s.U

    def u_of(y, raw):
        eta = y / s.H
        return u_lo * (1 - eta) + u_hi * eta + gain * eta * (1 - eta) * raw

    return u_of


def _moves(speed) -> bool:
    """Whether a wall speed of `scene.wall_speeds` is a moving wall's: a fixed wall's is a
    literal 0 (a scene field, possibly traced here, is the moving one)."""
    return not (isinstance(speed, int | float) and speed == 0.0)


class _TimeMap(eqx.Module):
    """Inputs (y[, t]) onto [-1, 1]: y linearly, t through
    tau = log(1 + t / t0) / log(1 + T / t0) (time_map "log") or t / T ("linear")."""

    H: float = eqx.field(static=True)
    T: float | None = eqx.field(static=True, default=None)
    t0: float = eqx.field(static=True, default=1.0)
    log: bool = eqx.field(static=True, default=False)
    with_y: bool = eqx.field(static=True, default=True)

    def tau(self, t):
        if self.log:
            return jnp.log1p(t / self.t0) / np.log1p(self.T / self.t0)
        return t / self.T

    def t_of(self, tau):
        """The inverse of `tau` (NumPy or JAX arrays)."""
        if self.log:
            return self.t0 * jnp.expm1(tau * np.log1p(self.T / self.t0))
        return tau * self.T

    def __call__(self, x):
        if not self.with_y:
            return jnp.atleast_1d(2 * self.tau(x[0]) - 1)
        z = 2 * x[0] / self.H - 1
        if self.T is None:
            return jnp.atleast_1d(z)
        return jnp.stack([z, 2 * self.tau(x[1]) - 1])


class ReducedProblem(eqx.Module):
    """One experiment in the reduced formulation: its scene, scales and options."""

    scene: Scene
    scales: Scales = eqx.field(static=True)
    options: Reduced = eqx.field(static=True)

    @property
    def transient(self) -> bool:
        return self.scales.T is not None

    @property
    def hard_ic(self) -> bool:
        """The initial fluidity is built into the output (transient, "exp" positivity)."""
        return self.transient and self.options.hard_ic and self.options.positivity == "exp"

    @property
    def time_map(self) -> _TimeMap:
        s = self.scales
        return _TimeMap(s.H, s.T, s.t0 or 1.0, self.options.time_map == "log")

    # --- the model of one experiment: a (u, g) field and the stress tau0
    def init(self, key):
        s, o = self.scales, self.options
        k1, k2 = jax.random.split(key)
        n_in = 2 if self.transient else 1
        net = pinn.MLP(n_in, 2, o.width, o.depth, key=k1)
        lower = [0.0] + ([0.0] if self.transient else [])
        upper = [s.H] + ([s.T] if self.transient else [])
        u_of = _wall_velocity(self.scene, s)
        positive = jnp.exp if o.positivity == "exp" else jax.nn.softplus

        def transform(x, raw):
            return jnp.stack([u_of(x[0], raw[0]), s.g * positive(raw[1])])

        if self.hard_ic:
            # g(y, 0) = g_init exactly: log g = log g_init + r(t) (log(g_ref / g_init) +
            # raw), with r = t / (t + t0), so the start cannot be traded off against the
            # residual; for t >> t0, g = g_ref exp(raw) as in the steady formulation.
            shift = float(np.log(s.g / s.g0))

            def transform(x, raw):  # noqa: F811
                r = x[1] / (x[1] + s.t0)
                return jnp.stack([u_of(x[0], raw[0]), s.g0 * jnp.exp(r * (shift + raw[1]))])

        if self.transient:
            inputs = self.time_map
        else:
            inputs = pinn.Affine.from_bounds(lower, upper)
        field = pinn.Field(net, inputs, transform)
        if self.transient:
            tnet = pinn.MLP(1, 1, 16, 2, key=k2)
            tmap = _TimeMap(s.H, s.T, s.t0, self.options.time_map == "log", with_y=False)
            stress = pinn.Field(tnet, tmap, lambda t, raw: s.tau * (1.0 + raw))
        else:
            # Unused (no gradient) where a wall anchors the stress (`anchor`).
            stress = pinn.Real(s.tau, scale=s.tau)
        return (field, stress)

    def _walls(self):
        """(condition, y_wall) of each wall."""
        return ((self.scene.g_bottom, 0.0), (self.scene.g_top, self.scales.H))

    @property
    def anchor(self):
        """(condition, y_wall) of the `calib.LocalFluidity` wall whose stress follows from
        its fluidity (steady problems), or None: a moving wall (the top wall of a shear,
        its most stressed), else, between fixed walls (a channel), the bottom wall, else
        the top one.

        g_w = g_loc(|tau_w| / P_w) is stiff in tau_w where the wall sits just above yield:
        under the moving wall of a shear mu_w exceeds mu_s by 0.15 % (A = 0.97), and a
        1e-3 relative change of a trainable tau0 moves g_w by ~5 g_ref. With tau0 trained
        and g_w = g_loc(tau0) built into g (`fields`), the network drifted to tau0 at
        yield, g_w ~ 0, onto a false state (docs/reference/numerics.md, "PINN wall
        conditions", has the run). Inverted, |tau_w|
        = `LocalFluidity.wall_stress`(g_n,w) = P_w mu_s / (1 - b g_n,w sqrt(rho_s d^2 /
        P_w)) with g_n,w the network's own wall value, it is smooth (tau_w moves by 0.15 %
        per unit of log g_n,w) and above yield, as the top wall of a flowing shear is
        (below yield it would act as g = 0, which needs tau_w = 0.35 P_w here). Not for
        the bottom wall of a shear (P there is 4 P_w by default: below yield, g_w = 0),
        which keeps the trainable tau0, as does a channel's second LocalFluidity wall
        (mu_w = 0.52 against mu_s = 0.382 in the default channel: not stiff).
        Transients take no LocalFluidity wall (`calib._pinn.ngf._problem` says why)."""
        if self.transient:
            return None
        walls = self._walls()
        if self.scene.moving_wall:  # only a moving wall sits just above yield
            walls = tuple(w for w, v in zip(walls, self.scene.wall_speeds(), strict=True)
                          if _moves(v))
        for condition, y_wall in walls:
            if isinstance(condition, LocalFluidity):
                return condition, y_wall
        return None

    def tau0(self, part, material, t=None):
        """tau0(t) of the stress law tau = tau0(t) - G y: the trainable scalar (steady) or
        small network of t (transient); with an `anchor`, the stress at which the local
        rheology gives the network's fluidity at that wall."""
        if self.anchor is None:
            stress = part[1]
            return stress() if not self.transient else stress(jnp.atleast_1d(t))[0]
        condition, y_wall = self.anchor
        scene = self.scene
        g_wall = part[0](jnp.array([y_wall]))[1]
        magnitude = condition.wall_stress(g_wall, scene.pressure(y_wall), material, scene)
        # The wall stress's sign: that of the scene's stress law there at the scale of
        # the stress scalar (positive under a shear's moving wall; a channel's
        # tau = tau0 - G y is positive at the bottom wall, negative at the top).
        sign = jnp.sign(scene.stress(self.scales.tau, y_wall))
        return scene.stress_scalar(sign * magnitude, y_wall)

    def stress(self, part, material, y, t=None):
        """The scene's quasi-static stress law (`scene.stress`: tau = tau0(t) - G y)."""
        return self.scene.stress(self.tau0(part, material, t), y)

    def fields(self, part, material):
        """x -> (u, g): the network's fields with each prescribed wall value built in.

        A wall that prescribes g (calib.ZeroFluidity, calib.LocalFluidity) is a hard
        constraint of the output: with g_n the network's fluidity, g_n,w its value at the
        wall and g_w the condition's `wall_value` at the wall's stress tau0(t) - G y_w
        (so it moves with the stress, and with mu_s, b when they are learned),

            g = g_n(y) (1 + phi(y) (g_w / g_n,w - 1)),  phi = y / H (top) or 1 - y / H,

        one factor per such wall. It is g_w at the wall and stays >= 0 everywhere (the
        factor is (1 - phi) + phi g_w / g_n,w); g_w = 0 gives the factor 1 - phi of a
        zero-fluidity wall. A linear lift, (1 - phi) g_n + phi g_w, would not do: with
        g_n >= 0 it bounds g below by phi g_w, while under the moving wall of a shear
        the fluidity falls by orders of magnitude within a fraction of the layer (g_w ~
        7 g_ref at the top, 0.26 g_ref at mid-height for A = 0.97). The wall that
        anchors the stress of a steady problem (`anchor`) needs no factor: its g_w is
        g_n,w, and the stress follows from it.

        In a transient (a zero-fluidity wall) phi = (y / H) exp(-(1 - y / H) t0 / t),
        likewise at the bottom: a layer that is the wall point alone at t = 0, so that
        the hard initial condition g(y, 0) = g_init holds everywhere else, and ~ y / H
        for t >> t0. (With phi = y / H from t = 0 the start was (1 - y / H) g_init, and
        the initial-condition term took the log of g = 0 at the wall, and the shear
        start-up with g = 0 at the top turned NaN; docs/reference/numerics.md, "PINN wall
        conditions", has the run with this form.)"""
        field = part[0]
        walls = [(c, y_w) for c, y_w in self._walls()
                 if c.prescribes_value and (c, y_w) != self.anchor]
        if not walls:
            return field
        s, scene = self.scales, self.scene

        def ratio(condition, y_wall, x_wall):
            """g_w / g_n,w at the wall point x_wall."""
            if isinstance(condition, ZeroFluidity):
                return 0.0  # g_w = 0: no need to evaluate the network at the wall
            t = x_wall[1] if self.transient else None
            g_wall = condition.wall_value(self.stress(part, material, y_wall, t),
                                          scene.pressure(y_wall), material, scene)
            return g_wall / jnp.maximum(field(x_wall)[1], jnp.finfo(float).tiny)

        # Steady: one wall point for all x (not one network evaluation per point).
        steady = None if self.transient else [ratio(c, y_w, jnp.array([y_w]))
                                              for c, y_w in walls]

        def at(x):
            out = field(x)
            eta = x[0] / s.H
            factor = 1.0
            for k, (condition, y_wall) in enumerate(walls):
                share = eta if y_wall > 0 else 1.0 - eta
                if self.transient:
                    # t0 / t, finite at t = 0 (1e12 there: the layer is below 1e-10 H).
                    share = share * jnp.exp(-(1.0 - share) * s.t0 / (x[1] + 1e-12 * s.t0))
                    r = ratio(condition, y_wall, x.at[0].set(y_wall))
                else:
                    r = steady[k]
                factor = factor * (1.0 + share * (r - 1.0))
            return out.at[1].multiply(factor)

        return at

    # --- residuals
    def _pde(self, part, material, x):
        s, o, scene = self.scales, self.options, self.scene
        field = self.fields(part, material)
        y = x[0]
        _, f_y, f_yy = pinn.value_and_derivatives(field, x, 0)
        u_y, g_yy = f_y[0], f_yy[1]
        u, g = field(x)
        t = x[1] if self.transient else None
        tau = self.stress(part, material, y, t)
        P = scene.pressure(y)
        mu = phys.stress_ratio(tau, P)
        r_u = (u_y - phys.shear_rate(g, tau, P)) * s.H / s.U
        rate = phys.fluidity_rate(g, g_yy, mu, P, material, scene)
        if self.transient:
            g_t = pinn.derivative(field, 1)(x)[1]
            rate = rate - material.t0 * g_t
        norm = g if o.positivity == "exp" else s.g
        return jnp.stack([r_u, rate / (norm * s.mu)])

    def residual(self, part, material, x):
        return jax.vmap(lambda xi: self._pde(part, material, xi))(x)

    def wall_flux(self, part, x, material):
        """The fluidity condition of each wall at the points x (on the walls): zero flux
        as H g_y / g (exp) or H g_y / g_ref (softplus). A prescribed value
        (calib.ZeroFluidity, calib.LocalFluidity at the wall's stress) is built into the
        output (`fields`), so its rows are 0."""
        s = self.scales
        field = self.fields(part, material)

        def point(xi):
            g = field(xi)[1]
            g_y = pinn.derivative(field, 0)(xi)[1]
            # g = 0 at a zero-fluidity wall: keep that point's unused flux row finite.
            norm = jnp.where(g > 0, g, 1.0) if self.options.positivity == "exp" else s.g
            rows = [0.0 if c.prescribes_value else s.H * g_y / norm
                    for c, _ in self._walls()]
            return jnp.where(xi[0] > s.H / 2, rows[1], rows[0])

        if all(c.prescribes_value for c, _ in self._walls()):
            return jnp.zeros(x.shape[0])
        return jax.vmap(point)(x)

    def _on_prescribed_wall(self, x):
        """Points of x on a wall whose condition prescribes g (there g may be 0, and at
        t = 0 the condition, not g_init, holds)."""
        mask = jnp.zeros(x.shape[0], bool)
        for condition, y_wall in self._walls():
            if condition.prescribes_value:
                mask = mask | (x[:, 0] == y_wall)
        return mask

    def initial(self, part, g_init, x, material):
        """g(y, 0) = g_init (a log ratio for exp, else relative to g_ref), except on a
        wall that prescribes g."""
        g = jax.vmap(self.fields(part, material))(x)[:, 1]
        wall = self._on_prescribed_wall(x)
        if self.options.positivity == "exp":
            return jnp.where(wall, 0.0, jnp.log(jnp.where(wall, g_init, g) / g_init))
        return jnp.where(wall, 0.0, (g - g_init) / self.scales.g)

    def velocity(self, part, x):
        return jax.vmap(part[0])(x)[:, 0]

    def seed_residual(self, part, target, material):
        """Misfit to a guess of the fields (log g, and u when given) on points: the
        pre-training that keeps a stress-driven flow off the rigid branch."""
        x, log_g, u = target
        f = jax.vmap(self.fields(part, material))(x)
        # A prescribed wall value may be g = 0, which has no log: such points are left out.
        g = f[:, 1]
        r_g = jnp.where(g > 0, jnp.log(jnp.where(g > 0, g, 1.0) / self.scales.g) - log_g, 0.0)
        return jnp.concatenate([r_g, (f[:, 0] - u) / self.scales.U])

    def local_guess(self, material, n=64):
        """Fields of the local rheology (A = 0) with the stress scalar at its scale (the
        shear's mu_s Pw, the channel's symmetric G H / 2), floored at 1e-3 of their peak:
        a scene-only starting guess of log g and u, which meets the wall speeds."""
        s, scene = self.scales, self.scene
        y = np.linspace(0.0, s.H, n)
        P = np.asarray(scene.pressure(y))
        tau = np.asarray(scene.stress(s.tau, y))
        g = np.asarray(phys.local_fluidity(np.abs(tau) / P, P, material, scene))
        g = np.maximum(g, 1e-3 * max(float(g.max()), s.g))
        rate = g * tau / P
        u = np.concatenate([[0.0], np.cumsum((rate[1:] + rate[:-1]) / 2 * np.diff(y))])
        if scene.moving_wall:  # the wall's speed fixes the stress: scale to meet it
            u = u * float(scene.wall_speeds()[1]) / max(u[-1], 1e-300)
        else:  # fixed walls: u(H) = 0 by a linear correction
            u = u - u[-1] * y / s.H
        points = y[:, None] if not self.transient else np.stack([y, np.zeros_like(y)], 1)
        return points, np.log(g / s.g), u

    # --- points
    def sample(self, key):
        s, o = self.scales, self.options
        k1, k2 = jax.random.split(key)
        if not self.transient:
            return {"pde": pinn.stratified(k1, 0.0, s.H, o.n_collocation),
                    "bc": jnp.array([[0.0], [s.H]])}
        n = 2 * o.n_collocation
        tmap = self.time_map
        pde = pinn.stratified(k1, [0.0, 0.0], [s.H, 1.0], n)
        pde = pde.at[:, 1].set(tmap.t_of(pde[:, 1]))
        if o.time_map == "linear-early":
            # Half the points in the first tenth of the window. Every other row: the
            # stratified rows are sorted by y, so a contiguous half would leave the
            # lower half of the layer unchecked at late times.
            pde = pde.at[::2, 1].multiply(0.1)
        early = pde
        tb = tmap.t_of(pinn.uniform(k2, [0.0], [1.0], o.n_collocation // 4))
        walls = jnp.concatenate([jnp.concatenate([jnp.zeros_like(tb), tb], 1),
                                 jnp.concatenate([jnp.full_like(tb, s.H), tb], 1)])
        y0 = jnp.linspace(0.0, s.H, o.n_collocation // 2)[:, None]
        return {"pde": early, "bc": walls,
                "ic": jnp.concatenate([y0, jnp.zeros_like(y0)], 1)}


# -------------------------------------------------------------------- paper formulation

def _unit(x, i):
    return jnp.zeros_like(x).at[i].set(1.0)


class _PaperInputs(eqx.Module):
    """(x, y[, t]) onto O(1) network inputs: x as (cos, sin)(2 pi x / H) (periodic) or
    onto [-1, 1], y onto [-1, 1], and t through the `_TimeMap` (linear or log)."""

    H: float = eqx.field(static=True)
    periodic: bool = eqx.field(static=True)
    tmap: _TimeMap | None
    time_features: int = eqx.field(static=True, default=0)

    def __call__(self, x):
        if self.periodic:
            phase = 2 * jnp.pi * x[0] / self.H
            parts = [jnp.cos(phase), jnp.sin(phase)]
        else:
            parts = [2 * x[0] / self.H - 1]
        parts.append(2 * x[1] / self.H - 1)
        if self.tmap is not None:
            tau = self.tmap.tau(x[2])
            parts.append(2 * tau - 1)
            # Fourier features of the mapped time: sin / cos (k pi tau), k = 1..n.
            k = jnp.arange(1, self.time_features + 1) * jnp.pi * tau
            return jnp.concatenate([jnp.stack(parts), jnp.sin(k), jnp.cos(k)])
        return jnp.stack(parts)


class PaperProblem(eqx.Module):
    """One experiment in the paper's 2D variables.

    Inputs (x, y[, t]) on [0, H] x [0, H] (x is a dummy direction: the planar flow does
    not depend on it); outputs (u, v, P, sigma_xx, sigma_yy, sigma_xy), each scaled
    (u, v by U; P by Pw + rho grav H, kept positive by a softplus; stresses by tau_ref).
    The fluidity is not an output
    but follows from the closure, g = P gamma_dot / tau_eq with
    gamma_dot = sqrt(2 u_x^2 + 2 v_y^2 + (u_y + v_x)^2) and
    tau_eq = sqrt(sigma_xy^2 + ((sigma_xx - sigma_yy) / 2)^2), so the fluidity equation
    needs third derivatives of u. Residuals: continuity, x- and y-momentum (the sign
    convention of docs/model.md: rho Dv/Dt = -grad P - div sigma + body force), the closure
    g sigma = -P (grad v + grad v^T) and the fluidity equation. The walls (no slip,
    u(H) = U for shear, P(H) = Pw) are soft constraints weighted w_bc; a transient starts
    from rest (u = v = 0, w_ic), as in the paper, with the moving wall ramped up.
    """

    scene: Scene
    scales: Scales = eqx.field(static=True)
    options: Paper = eqx.field(static=True)
    # The columns of `residual`, in `_pde`'s order: continuity, x- and y-momentum, the
    # fluidity equation, the closure's xx, yy and xy components.
    equations: ClassVar[tuple[str, ...]] = ("cont", "mom_x", "mom_y", "fluidity",
                                            "clo_xx", "clo_yy", "clo_xy")

    @property
    def transient(self) -> bool:
        return self.scales.T is not None

    @property
    def P_scale(self):
        return float(self.scene.pressure(0.0))  # the largest, at the bottom

    @property
    def time_map(self) -> _TimeMap | None:
        s = self.scales
        if not self.transient:
            return None
        return _TimeMap(s.H, s.T, s.t0 or 1.0, self.options.time_map == "log", with_y=False)

    @property
    def start_time(self) -> float:
        """t_r of the start-up factor phi(t) = 1 - exp(-t / t_r) of `Paper(hard_ic=True)`:
        the moving wall's ramp where the scene has one (then u(H, t) = U phi(t) is the
        ramped wall itself), else t0."""
        return float(getattr(self.scene, "ramp", None) or self.scales.t0 or 1.0)

    def init(self, key):
        s, o = self.scales, self.options
        n_in = (3 if self.transient else 2) + (1 if o.periodic_x else 0)
        features = o.time_features if self.transient else 0
        net = pinn.MLP(n_in + 2 * features, 6, o.width, o.depth, key=key)
        inputs = _PaperInputs(s.H, o.periodic_x, self.time_map, features)
        out = jnp.array([s.U, s.U, self.P_scale, s.tau, s.tau, s.tau])

        # sigma_xy = -tau starts (raw = 0) at the scene's stress law mid-layer with the
        # stress scalar at its scale: -tau_ref in the shear's uniform stress rather than
        # 0, where g = P gamma_dot / tau_eq is unbounded; 0 at the channel's centre line.
        offset = -float(self.scene.stress(s.tau, s.H / 2)) / s.tau
        scene, transient, t_r = self.scene, self.transient, self.start_time
        rho_grav_H = float(scene.rho * scene.grav * s.H)
        hard_ic, hard_bc = o.hard_ic and transient, o.hard_bc
        norm_p = float(jax.nn.softplus(1.0))

        def transform(x, raw):
            # P > 0 through the output (sqrt(rho_s d^2 / P) in the fluidity equation).
            f = out * raw.at[2].set(jax.nn.softplus(raw[2] + 1.0)).at[5].add(offset)
            if not (hard_ic or hard_bc):
                return f
            t = x[2] if transient else 0.0
            # From rest: u, v and the stresses share one factor phi(t), phi(0) = 0, so the
            # fluidity g = P gamma_dot / tau_eq, a ratio in which phi cancels, stays finite
            # at t = 0, where the paper's system leaves it undetermined (0 / 0).
            phi = -jnp.expm1(-t / t_r) if hard_ic else 1.0
            f = f.at[1].multiply(phi).at[3:].multiply(phi)
            if not hard_bc:
                return f.at[0].multiply(phi)
            eta = x[1] / s.H
            bubble = 4 * eta * (1 - eta)
            top = scene.wall_velocity(t, transient)  # the bottom wall is at rest
            u = top * eta + phi * bubble * s.U * raw[0]
            # P(H) = Pw; raw = 0 is the lithostatic pressure, and P >= Pw > 0 everywhere.
            P = scene.Pw + rho_grav_H * (1 - eta) * jax.nn.softplus(raw[2] + 1.0) / norm_p
            return f.at[0].set(u).at[1].multiply(bubble).at[2].set(P)

        field = pinn.Field(net, inputs, transform)
        return (field,)

    def _fluidity(self, field, x):
        """g = P gamma_dot / tau_eq (regularised by 1e-12 of the scales against 0/0).

        Only the x and y derivatives enter, so two forward passes suffice (a full
        Jacobian would differentiate along t too, and this function is itself
        differentiated twice more for the Laplacian)."""
        s = self.scales
        f, f_x = jax.jvp(field, (x,), (_unit(x, 0),))
        f_y = jax.jvp(field, (x,), (_unit(x, 1),))[1]
        u_x, u_y, v_x, v_y = f_x[0], f_y[0], f_x[1], f_y[1]
        eps_rate, eps_tau = 1e-12 * s.U / s.H, 1e-12 * s.tau
        gamma_dot = jnp.sqrt(2 * u_x**2 + 2 * v_y**2 + (u_y + v_x) ** 2 + eps_rate**2)
        tau_eq = jnp.sqrt(f[5] ** 2 + ((f[3] - f[4]) / 2) ** 2 + eps_tau**2)
        return f[2] * gamma_dot / tau_eq

    def _pde(self, part, material, x):
        s, scene = self.scales, self.scene
        field = part[0]
        f = field(x)
        jac = jax.jacfwd(field)(x)
        u, v, P = f[0], f[1], f[2]
        sxx, syy, sxy = f[3], f[4], f[5]
        d = lambda k, i: jac[k, i]  # noqa: E731  (output k, input i)
        def acc(k):  # the material derivative D(output k)/Dt
            return (d(k, 2) if self.transient else 0.0) + u * d(k, 0) + v * d(k, 1)

        rho = scene.rho
        # The body force along x balances the planar stress law's slope: G = -d tau / dy.
        body_force = scene.stress(0.0, 0.0) - scene.stress(0.0, 1.0)
        mom_x = rho * acc(0) + d(2, 0) + d(3, 0) + d(5, 1) - body_force
        mom_y = rho * acc(1) + d(2, 1) + d(5, 0) + d(4, 1) + rho * scene.grav
        cont = d(0, 0) + d(1, 1)
        gfun = lambda z: self._fluidity(field, z)  # noqa: E731
        # The Laplacian from two second directional derivatives by nested forward
        # passes (Taylor mode along x and along y), not the full (x, y, t) Hessian by
        # forward-over-reverse: g already holds first derivatives of the network, so
        # these are its third derivatives, the dominant cost of this formulation.
        g, _, g_yy = pinn.value_and_derivatives(gfun, x, 1)
        g_xx = pinn.derivative(pinn.derivative(gfun, 0), 0)(x)
        mu = jnp.sqrt(sxy**2 + ((sxx - syy) / 2) ** 2) / P
        rate = phys.fluidity_rate(g, g_xx + g_yy, mu, P, material, scene)
        if self.transient:
            rate = rate - material.t0 * pinn.derivative(gfun, 2)(x)
        # Closure g sigma = -P (grad v + grad v^T), scaled by P U / H.
        closure_scale = self.P_scale * s.U / s.H
        clo = jnp.stack([g * sxx + 2 * P * d(0, 0), g * syy + 2 * P * d(1, 1),
                         g * sxy + P * (d(0, 1) + d(1, 0))]) / closure_scale
        mom_scale = s.tau / s.H
        norm = g if self.options.fluidity_norm == "relative" else s.g
        return jnp.concatenate([jnp.stack([cont * s.H / s.U, mom_x / mom_scale,
                                           mom_y / (self.P_scale / s.H),
                                           rate / (norm * s.mu)]), clo])

    def residual(self, part, material, x):
        r = jax.vmap(lambda xi: self._pde(part, material, xi))(x)
        if not (self.transient and self.options.causal > 0):
            return r
        # Causal weighting (Wang, Sankaran & Perdikaris, CMAME 421, 116813 (2024)): the
        # residual of time slice i counts with w_i = exp(-eps sum_{k<i} L_k), L_k the
        # mean square of slice k, held fixed (a stop-gradient), so later times enter the
        # loss only once the earlier ones are resolved.
        bins, L = self._slice_losses(r, x)
        w = jax.lax.stop_gradient(self._weights(L))
        return r * jnp.sqrt(w[bins])[:, None]

    def _weights(self, L):
        """w_i = exp(-eps sum_{k<i} L_k) of the slices' mean squares L."""
        return jnp.exp(-self.options.causal * (jnp.cumsum(L) - L))

    def _slice_losses(self, r, x):
        """Each point's time slice (`causal_bins` equal slices of the mapped time) and
        each slice's mean square residual L_k."""
        tmap, n_bins = self.time_map, self.options.causal_bins
        assert tmap is not None, "time slices need a transient"
        bins = jnp.clip(jnp.floor(tmap.tau(x[:, 2]) * n_bins).astype(int), 0, n_bins - 1)
        per_point = jnp.mean(jnp.square(r), axis=1)
        counts = jnp.maximum(jax.ops.segment_sum(jnp.ones_like(per_point), bins, n_bins), 1)
        return bins, jax.ops.segment_sum(per_point, bins, n_bins) / counts

    def causal_weights(self, part, material, x):
        """(w_k, L_k) of the time slices at the points x: the causal weights (how far
        along the window the training has got) and the slices' mean square residuals."""
        r = jax.vmap(lambda xi: self._pde(part, material, xi))(x)
        _, L = self._slice_losses(r, x)
        return self._weights(L), L

    def walls(self, part, x):
        """No slip (u = 0 at the bottom, the top wall's speed, ramped in a transient, at the
        top; v = 0) and P = Pw at the top."""
        s, scene = self.scales, self.scene
        f = jax.vmap(part[0])(x)
        top = x[:, 1] > s.H / 2
        # The scene's wall speeds (a moving wall ramped up in a transient from rest).
        t = x[:, 2] if self.transient else 0.0
        wall_u = jnp.where(top, scene.wall_velocity(t, self.transient), 0.0)
        r_p = jnp.where(top, (f[:, 2] - scene.Pw) / self.P_scale, 0.0)
        r = [(f[:, 0] - wall_u) / s.U, f[:, 1] / s.U, r_p]
        if self.options.wall_flux:
            # Zero fluidity flux, dg/dy = 0 (the scenes' default, docs/model.md), relative to
            # g / H: g = P gamma_dot / tau_eq, so this is a second derivative of u.
            field = part[0]
            g, g_y = jax.vmap(lambda z: jax.jvp(lambda w: self._fluidity(field, w), (z,),
                                                (_unit(z, 1),)))(x)
            r.append(g_y * s.H / g)
        return jnp.stack(r, 1)

    def initial(self, part, g_init, x, material=None):
        """Start from rest: u = v = 0 (the paper's only initial condition; g follows from
        the stresses, so g(y, 0) is left free). With `Paper(hard_ic=True)` rest is built
        into the output, and the condition is the missing one, the initial fluidity
        log(g / g_init) = 0, taken at t = 1e-6 t_r where phi(t) > 0 (at t = 0 exactly
        the ratio g = P gamma_dot / tau_eq is 0 / 0 in floating point)."""
        if self.options.hard_ic:
            field = part[0]
            xt = x.at[:, 2].set(1e-6 * self.start_time)
            g = jax.vmap(lambda z: self._fluidity(field, z))(xt)
            return jnp.log(g / g_init)[:, None]
        f = jax.vmap(part[0])(x)
        return jnp.stack([f[:, 0] / self.scales.U, f[:, 1] / self.scales.U], 1)

    def velocity(self, part, yt):
        """u at points (y[, t]) on the line x = H / 2."""
        x = jnp.concatenate([jnp.full_like(yt[:, :1], self.scales.H / 2), yt], 1)
        return jax.vmap(part[0])(x)[:, 0]

    def seed_grid(self, n=33):
        """Heights and times (None: steady) of a warm start's guess: n heights, and n - 1
        times evenly spaced in the mapped time (most of them early with the log map)."""
        y = np.linspace(0.0, self.scales.H, n)
        if not self.transient:
            return y, None
        tmap = self.time_map
        assert tmap is not None
        return y, np.asarray(tmap.t_of(np.linspace(0.0, 1.0, n)[1:]))

    def seed_target(self, y, t, u, g, tau, key, start_up=False):
        """The six outputs of a planar guess (u, g, tau on heights y [and times t], arrays
        (ny,) or (nt, ny)): u, v = 0, the lithostatic P, sigma_xx = sigma_yy = 0 and
        sigma_xy = -tau, at random x (the dummy direction), with g floored at 1e-12 of
        its peak for its log. Returns (points, outputs, g) for `seed_residual`.

        start_up: the guess is quasi-static, at full speed from t = 0: multiply its u and
        tau by the start-up factor phi(t) = 1 - exp(-t / t_r) of `Paper(hard_ic=True)`
        (the moving wall's own ramp), which leaves g = P gamma_dot / tau_eq as it is and
        makes the guess meet the ramped wall and rest at t = 0."""
        if start_up and self.transient and self.options.hard_ic:
            phi = -np.expm1(-np.asarray(t) / self.start_time)[:, None]
            u, tau = np.asarray(u) * phi, np.asarray(tau) * phi
        Y = np.broadcast_to(y, np.shape(u))
        P = np.asarray(self.scene.pressure(Y))
        zero = np.zeros_like(Y)
        outputs = np.stack([u, zero, P, zero, zero, -np.asarray(tau)], -1).reshape(-1, 6)
        x = np.asarray(jax.random.uniform(key, Y.shape)) * self.scales.H
        columns = [x, Y] + ([np.broadcast_to(np.asarray(t)[:, None], Y.shape)]
                            if self.transient else [])
        points = np.stack(columns, -1).reshape(len(outputs), -1)
        g = np.asarray(g, float).ravel()
        g = np.maximum(g, 1e-12 * float(np.max(g)))
        return tuple(jnp.asarray(a) for a in (points, outputs, g))

    def seed_residual(self, part, target, material=None):
        """Misfit to a guess of the fields (`seed_target`): each output in its scale, and
        the log of the fluidity the closure derives from them, g = P gamma_dot / tau_eq,
        which holds the derivatives of u (weight `Paper(seed_fluidity_weight=...)`, 0.3 by
        default: a 30 % error in g counts as a 10 % error of U in u)."""
        x, outputs, g_target = target
        field, s = part[0], self.scales
        scale = jnp.array([s.U, s.U, self.P_scale, s.tau, s.tau, s.tau])
        f = jax.vmap(field)(x)
        g = jax.vmap(lambda z: self._fluidity(field, z))(x)
        return jnp.concatenate([((f - outputs) / scale[None, :]).ravel(),
                                self.options.seed_fluidity_weight * jnp.log(g / g_target)])

    def _ramp_points(self, key, m):
        """m points (x, y, t) inside the moving wall's ramp, t <= 2 t_r stratified in
        the mapped time; every other one in the quarter of the layer by the moving
        wall (the top unless only the bottom moves), the others anywhere in y."""
        s, tmap = self.scales, self.time_map
        assert tmap is not None and s.T is not None
        kx, kt, ky = jax.random.split(jax.random.fold_in(key, 7), 3)
        end = tmap.tau(jnp.minimum(2.0 * self.start_time, s.T))
        tau = (jnp.arange(m) + jax.random.uniform(kt, (m,))) / m * end
        unit = jax.random.uniform(ky, (m,))
        bottom, top = self.scene.wall_speeds()
        near = s.H * (1 - 0.25 * unit) if top != 0 or bottom == 0 else 0.25 * s.H * unit
        y = jnp.where(jnp.arange(m) % 2 == 0, near, s.H * unit)
        x = jax.random.uniform(kx, (m,)) * s.H
        return jnp.stack([x, y, tmap.t_of(tau)], 1)

    def sample(self, key):
        s, o = self.scales, self.options
        k1, k2 = jax.random.split(key)
        lower = [0.0, 0.0] + ([0.0] if self.transient else [])
        upper = [s.H, s.H] + ([s.T] if self.transient else [])
        pde = pinn.uniform(k1, lower, upper, o.n_collocation)
        nb = max(o.n_collocation // 8, 4)
        wall = pinn.uniform(k2, lower, upper, 2 * nb)
        wall = wall.at[:, 1].set(jnp.where(jnp.arange(2 * nb) < nb, 0.0, s.H))
        if self.transient:
            # Times stratified in the mapped time tau (one point per slice of [0, 1]):
            # uniform in t (linear) or in log(1 + t / t0) (log), and equally many points
            # in each causal slice.
            tmap = self.time_map
            assert tmap is not None and s.T is not None
            k3, k4 = jax.random.split(k1)
            n = o.n_collocation
            tau = (jnp.arange(n) + jax.random.uniform(k3, (n,))) / n
            tau = jax.random.permutation(k4, tau)
            pde = pde.at[:, 2].set(tmap.t_of(tau))
            wall = wall.at[:, 2].set(tmap.t_of(wall[:, 2] / s.T))
            m = int(round(o.ramp_fraction * n))
            if m:
                pde = pde.at[:m].set(self._ramp_points(k3, m))
        batch = {"pde": pde, "bc": wall}
        if self.transient:
            batch["ic"] = wall.at[:, 1].set(jnp.linspace(0.0, s.H, 2 * nb)).at[:, 2].set(0.0)
        return batch
