"""The paper formulation's loss at the spectral reference itself, not at a network.

benchmarks/pinn_diagnosis.py judged the paper's loss at the reference *projected on
the network* (fitted to it): 0.106, above the 0.0066 the network reaches descending
from there, with the fluidity residual (0.328) dominant. That projection is only
3.3 % of U accurate, and the fluidity residual holds third derivatives of the network,
so it cannot say whether the formulation's minimum is off the reference or the network
cannot hold the reference closely enough.

This script removes the network. The paper's residuals (`PaperProblem._pde`: continuity,
x- and y-momentum, the fluidity equation with its t0 dg/dt, the three closure
components, in the formulation's own scalings) are evaluated on fields built from
`calib.solve(..., model="inertial")`: u and sigma_xy = -tau as Chebyshev series (the
interpolants in y through the solver's values at Chebyshev-Lobatto heights), quadratic
in t through the times t_k - dt, t_k, t_k + dt; v = sigma_xx = sigma_yy = 0 and the
lithostatic P. Derivatives are JAX's, as in training; g = P gamma_dot / tau_eq follows
from the closure as it does for the network. If these residuals are near zero the
formulation's minimum is the reference (within the spectral solver's accuracy) and a
network that misses it is limited by its capacity or its optimisation, not by the loss.

Collocation as in training: times stratified in the log time map over the window,
random heights; shear start-up A = 0.97 (window 0.1 s) and channel A = 0.48 (0.5 s).

It then multiplies u (and so g) by a factor under the same stresses and evaluates the
later times: how much the loss cares about the flow's speed where no wall sets it; and
evaluates the true fields with A multiplied by a factor: how sharply the loss at the
truth's fields picks out the truth's A (the inverse's signal).

Run: `python benchmarks/pinn_reference_loss.py [--out DIR]` (about 10 CPU-minutes).
Writes pinn_reference_loss.json and .md.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import calib  # noqa: E402
from calib._pinn import ngf  # noqa: E402
from calib._pinn.problems import Paper  # noqa: E402

CASES = {"shear": (calib.Shear(), dict(A=0.97, mu_s=0.145, b=1.20), 0.1),
         "channel": (calib.Channel(), dict(A=0.48, mu_s=0.382, b=0.938), 0.5)}
# Bands of |y / H - 1/2|.
BANDS = [(0.0, 0.02), (0.02, 0.1), (0.1, 0.3), (0.3, 0.5)]
COMPONENTS = ["continuity", "x-momentum", "y-momentum", "fluidity", "closure xx",
              "closure yy", "closure xy"]


def lobatto(H, n):
    """Chebyshev-Lobatto heights on [0, H]."""
    return 0.5 * H * (1 - np.cos(np.pi * np.arange(n + 1) / n))


def chebyshev_coefficients(values):
    """Coefficients c_k of the degree-n polynomial through values at the n + 1 Lobatto
    nodes (last axis), in x = 1 - 2 y / H's Chebyshev basis: exact interpolation."""
    n = values.shape[-1] - 1
    x = np.cos(np.pi * np.arange(n + 1) / n)
    V = np.polynomial.chebyshev.chebvander(x, n)
    return np.linalg.solve(V, np.moveaxis(values, -1, 0)).T


def chebyshev(c, y, H):
    """sum_k c_k T_k(x) at x = 1 - 2 y / H by the three-term recurrence: stable, and
    JAX's derivatives of it are the polynomial's (unlike the barycentric formula's,
    which cancel near a node)."""
    x = 1 - 2 * y / H

    def step(carry, ck):
        t_prev, t_k, total = carry
        return (t_k, 2 * x * t_k - t_prev, total + ck * t_k), None

    (_, _, total), _ = jax.lax.scan(step, (x, 1.0 + 0 * x, 0.0 * x), c)
    return total


@functools.lru_cache(maxsize=4)
def _reference(name, nodes, t_all, degree, rtol):
    """The inertial start-up's u, tau, g at the heights `nodes` and times `t_all` (tuples),
    solved once for every residual evaluated on it."""
    scene, params, _ = CASES[name]
    model_ = calib.Inertial(**({} if degree is None else dict(n=degree)),
                            **({} if rtol is None else dict(rtol=rtol, atol=rtol * 1e-3)))
    sol = calib.solve(scene, params, jnp.asarray(nodes), jnp.asarray(t_all), model=model_)
    return tuple(np.asarray(a) for a in (sol.u, sol.tau, sol.g))


def case_terms(name, n_times=40, n_heights=25, n_nodes=64, rel_dt=1e-3, seed=0, degree=None,
               rtol=None, fluidity_norm="relative", speed_factor=1.0, t_min=1e-4,
               a_factor=1.0):
    """The residuals on the reference start-up (`_reference`); `a_factor` multiplies the
    A the residual is evaluated with (the fields stay the truth's): how sharply the loss
    at the true fields picks out the true A."""
    scene, params, T = CASES[name]
    H = float(scene.H)
    material_ = calib.Material(**dict(params, A=a_factor * params["A"]), t0=1e-3)
    form = Paper(hard_ic=True, time_map="log", fluidity_norm=fluidity_norm)
    scales = ngf._scene_scales(scene, material_, T)
    problem = ngf._problem(form, scene, scales)
    model = ngf.NGFModel((problem.init(jax.random.key(0)),), {}, {
        k: jnp.asarray(float(getattr(material_, k))) for k in ("A", "mu_s", "b", "t0")})
    material = model.material()
    rng = np.random.default_rng(seed)
    # Times stratified in the mapped time, as the training batch (`PaperProblem.sample`),
    # kept off the first 1e-4 of the window where the spectral start is resolved worst.
    tmap = problem.time_map
    tau = (np.arange(n_times) + rng.uniform(size=n_times)) / n_times
    times = np.asarray(tmap.t_of(jnp.asarray(tau)))
    times = np.sort(times[times > t_min * T])
    dt = rel_dt * times
    t_all = np.sort(np.concatenate([times - dt, times, times + dt]))
    nodes = lobatto(H, n_nodes)
    u_all, tau_all, g_all = _reference(name, tuple(nodes), tuple(t_all), degree, rtol)
    # A slower flow under the same stresses: u and (through the closure) g scaled.
    u_all, g_all = speed_factor * u_all, speed_factor * g_all
    index = {float(t): i for i, t in enumerate(t_all)}

    def residuals(U3, S3, tk, dtk, ys):
        """The seven residuals at heights ys and time tk; U3, S3: u and tau at the nodes
        at tk - dtk, tk, tk + dtk."""
        def field(x):
            s = (x[2] - tk) / dtk  # quadratic (Lagrange) in t through -1, 0, 1
            lag = jnp.stack([0.5 * s * (s - 1), 1 - s**2, 0.5 * s * (s + 1)])
            u = chebyshev(lag @ U3, x[1], H)
            tau_ = chebyshev(lag @ S3, x[1], H)
            P = scene.pressure(x[1])
            zero = 0.0 * x[0]
            return jnp.stack([u, zero, P, zero, zero, -tau_])

        def one(y):
            return problem._pde((field,), material, jnp.stack([0.37 * H, y, tk]))

        def closure_g(y):
            return problem._fluidity(field, jnp.stack([0.37 * H, y, tk]))

        return jax.vmap(one)(ys), jax.vmap(closure_g)(ys)

    residuals = jax.jit(residuals)
    rows, g_mismatch, where, g_share = [], [], [], []
    for tk, dtk in zip(times, dt, strict=True):
        picks = [index[float(tk - dtk)], index[float(tk)], index[float(tk + dtk)]]
        ys = rng.uniform(0.02 * H, 0.98 * H, n_heights)
        r, g_closure = residuals(jnp.asarray(chebyshev_coefficients(u_all[picks])),
                                 jnp.asarray(chebyshev_coefficients(tau_all[picks])),
                                 tk, dtk, jnp.asarray(ys))
        rows.append(np.asarray(r))
        where += [(float(y), float(tk)) for y in ys]
        # The closure's g against the solver's own g (interpolated at ys): a check that
        # the fields handed to the residual are the solver's.
        g_solver = np.asarray(jax.vmap(lambda y, c=chebyshev_coefficients(g_all[picks[1]]):
                                       chebyshev(jnp.asarray(c), y, H))(jnp.asarray(ys)))
        g_mismatch.append(np.abs(np.asarray(g_closure) / g_solver - 1))
        g_share.append(g_solver / np.max(g_all[picks[1]]))  # g against its peak then
    r = np.concatenate(rows)
    ms = np.mean(r**2, axis=0)
    per_time = np.array([np.mean(x**2) for x in rows])
    worst = np.argmax(np.abs(r[:, 3]))
    # Where the fluidity residual lives: by distance from mid-height (near the channel's
    # line of tau = 0, where u_y = tau = 0 and the closure's g is a ratio of two zeros).
    dist = np.abs(np.array([w[0] for w in where]) / H - 0.5)
    bands = {}
    for lo, hi in BANDS:
        inside = (dist >= lo) & (dist < hi)
        bands[f"{lo:g}-{hi:g}"] = (float(np.mean(r[inside, 3] ** 2)) if inside.any()
                                   else float("nan"))
    return dict(case=name, A=params["A"], window=T, points=int(len(r)),
                mean_squares=dict(zip(COMPONENTS, map(float, ms), strict=True)),
                pde=float(np.mean(r**2)),
                fluidity_max_abs=float(np.max(np.abs(r[:, 3]))),
                fluidity_worst_at=dict(zip(("y", "t"), where[worst], strict=True),
                                       g_over_peak=float(np.concatenate(g_share)[worst])),
                fluidity_median_abs=float(np.median(np.abs(r[:, 3]))),
                fluidity_by_distance=bands,
                per_time=[(float(t), float(v)) for t, v in zip(times, per_time, strict=True)],
                closure_g_vs_solver=float(np.max(np.concatenate(g_mismatch))),
                nodes=n_nodes, rel_dt=rel_dt, degree=degree, fluidity_norm=fluidity_norm,
                speed_factor=speed_factor, t_min=t_min, a_factor=a_factor)


def markdown(rows, grid=None) -> str:
    every = rows
    # The first table: the reference as it is (its speed, its A).
    rows = [r for r in every if r.get("a_factor", 1.0) == 1.0 and r["t_min"] <= 1e-3]
    lines = ["# The paper formulation's residuals at the spectral reference", "",
             "Fields from calib.solve(..., model=Inertial(n=degree)) (Chebyshev series in "
             "y through the solver's values at the Lobatto heights, quadratic in t), put "
             "through the paper's residual (PaperProblem._pde) in its own scalings, with "
             "the fluidity residual divided by g ('relative', the default) or by g_ref "
             "('absolute'); mean squares over 1000 collocation points (times stratified in "
             "the log time map, random heights). 'pde' is the loss's residual term (mean "
             "over the seven components; continuity, y-momentum and the closures are 0 or "
             "< 1e-24, x-momentum < 1e-9); the walls and the start hold exactly. The "
             "fluidity residual's mean square by distance from mid-height |y/H - 1/2|.",
             "",
             "| case | degree | fluidity residual | pde | fluidity | median abs | "
             + " | ".join(f"{lo:g}-{hi:g}" for lo, hi in BANDS) + " | closure g vs solver g |",
             "|---|---|---|---|---|---|" + "---|" * len(BANDS) + "---|"]
    for r in rows:
        lines.append(f"| {r['case']} (A = {r['A']}) | {r['degree']} | {r['fluidity_norm']} | "
                     f"{r['pde']:.2g} | {r['mean_squares']['fluidity']:.2g} | "
                     f"{r['fluidity_median_abs']:.1e} | "
                     + " | ".join(f"{v:.1e}" for v in r["fluidity_by_distance"].values())
                     + f" | {r['closure_g_vs_solver']:.1e} |")
    if grid is not None:
        lines += ["", f"The shear reference at its default degree against degree 128 on "
                  f"benchmarks/pinn.py's error grid (t >= 1e-4 s): {grid:.1e} of the peak."]
    lines += ["", "For comparison (benchmarks/results/pinn_diagnosis.md, shear A = 0.97, "
              "relative): the network fitted to the reference, pde 0.0536 (fluidity 0.328) "
              "at 3.3 % of U; after L-BFGS on the paper loss from there, pde 0.00361 "
              "(fluidity 0.00573) at 6.9 % of U.", ""]
    profile = [r for r in every if r.get("a_factor", 1.0) != 1.0]
    slow = [r for r in every if r["t_min"] > 1e-3]
    if profile:
        lines += ["## The loss at the true fields against the A it is evaluated with", "",
                  "The reference start-up's fields (the truth's A) put through the residual "
                  "with A multiplied by a factor: the part of the loss that tells A apart, "
                  "if the network held the true fields. 0.625 is the channel inverse's "
                  "guess (0.3 / 0.48). An inverse can resolve A only where this difference "
                  "stands above the residual the network itself leaves (benchmarks/"
                  "results/pinn.md: channel losses 0.011-0.021, shear 4e-4 to 1.5e-3).", "",
                  "| case | degree | fluidity residual | "
                  + " | ".join(f"A x {f:g}" for f in A_FACTORS) + " |",
                  "|---|---|---|" + "---|" * len(A_FACTORS)]
        for case in dict.fromkeys(r["case"] for r in profile):
            for norm in ("relative", "absolute"):
                by = {r["a_factor"]: r for r in profile + rows
                      if r["case"] == case and r["fluidity_norm"] == norm
                      and r["degree"] == DEGREES[case][-1] and r["speed_factor"] == 1.0
                      and r["t_min"] <= 1e-3}
                lines.append(f"| {case} | {DEGREES[case][-1]} | {norm} | " + " | ".join(
                    f"{by[f]['pde']:.2g}" if f in by else "-" for f in A_FACTORS) + " |")
        lines.append("")
    if slow:
        lines += ["## A slower flow under the same stresses", "",
                  "u (and with it the closure's g = P gamma_dot / tau_eq) multiplied by a "
                  "factor, tau and P kept: the residuals over the later times only (t >= "
                  "0.1 of the window), where the start no longer holds the speed. The shear's "
                  "moving wall adds (1 - factor)^2 x 20 to the loss through the wall term; "
                  "the channel's walls (u = 0) add nothing.", "",
                  "| case | degree | fluidity residual | speed factor | pde | fluidity | "
                  "x-momentum |", "|---|---|---|---|---|---|---|"]
        for r in slow:
            ms = r["mean_squares"]
            lines.append(f"| {r['case']} | {r['degree']} | {r['fluidity_norm']} | "
                         f"{r['speed_factor']:g} | {r['pde']:.2g} | {ms['fluidity']:.2g} | "
                         f"{ms['x-momentum']:.2g} |")
        lines.append("")
    for r in rows:
        worst = max(r["per_time"], key=lambda p: p[1])
        lines.append(f"- {r['case']}, degree {r['degree']}, {r['fluidity_norm']}: the "
                     f"largest fluidity residual |r| = {r['fluidity_max_abs']:.3g} at "
                     f"y = {r['fluidity_worst_at']['y']:.4g} m, t = "
                     f"{r['fluidity_worst_at']['t']:.3g} s, where g is "
                     f"{r['fluidity_worst_at']['g_over_peak']:.1e} of its peak; the worst "
                     f"time's mean square "
                     f"{worst[1]:.3g} at t = {worst[0]:.3g} s")
    return "\n".join(lines) + "\n"


DEGREES = {"shear": (32, 64, 96), "channel": (64, 128)}


def grid_accuracy(name="shear"):
    """max |u_n - u_128| / max |u_128| of the default degree n against degree 128 on
    benchmarks/pinn.py's error grid (41 heights; 40 times over the window and 10
    log-spaced from 1e-4 s): is the reference the PINN errors are taken against
    converged where they are taken?"""
    scene, params, T = CASES[name]
    y = np.linspace(0.0, float(scene.H), 41)
    t = np.unique(np.concatenate([np.geomspace(1e-4, 0.02 * T, 10),
                                  np.linspace(0.0, T, 41)[1:]]))
    u = {n: np.asarray(calib.simulate(scene, params, jnp.asarray(y), jnp.asarray(t),
                                      model=calib.Inertial(n=n))) for n in (None, 128)}
    return float(np.max(np.abs(u[None] - u[128])) / np.max(np.abs(u[128])))
SPEED_FACTORS = (1.0, 0.3, 0.1, 0.01)
# A in the residual, against the truth's, on the true fields: the inverse's guess for the
# channel (0.3 / 0.48) and steps of 1 % and 10 %.
A_FACTORS = (0.625, 0.9, 0.99, 1.0, 1.01, 1.1)


def main(args):
    rows = []
    for name in args.cases:
        for degree in DEGREES[name]:
            for norm in ("relative", "absolute"):
                rows.append(case_terms(name, n_nodes=max(degree, 64), degree=degree,
                                       rel_dt=args.rel_dt, fluidity_norm=norm))
                print(json.dumps({k: v for k, v in rows[-1].items() if k != "per_time"}),
                      flush=True)
        for norm in ("relative", "absolute"):
            for factor in SPEED_FACTORS:
                rows.append(case_terms(name, n_nodes=max(DEGREES[name][-1], 64),
                                       degree=DEGREES[name][-1], rel_dt=args.rel_dt,
                                       fluidity_norm=norm, speed_factor=factor, t_min=0.1))
                print(json.dumps({k: v for k, v in rows[-1].items() if k != "per_time"}),
                      flush=True)
        for norm in ("relative", "absolute"):
            for factor in (f for f in A_FACTORS if f != 1.0):  # 1.0: the rows above
                rows.append(case_terms(name, n_nodes=max(DEGREES[name][-1], 64),
                                       degree=DEGREES[name][-1], rel_dt=args.rel_dt,
                                       fluidity_norm=norm, a_factor=factor))
                print(json.dumps({k: v for k, v in rows[-1].items() if k != "per_time"}),
                      flush=True)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "pinn_reference_loss.json"), "w") as f:
        json.dump(rows, f, indent=1)
    grid = grid_accuracy() if "shear" in args.cases else None
    text = markdown(rows, grid)
    with open(os.path.join(args.out, "pinn_reference_loss.md"), "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(_HERE, "results"))
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--rel-dt", type=float, default=1e-3)
    main(parser.parse_args())
