"""Why the paper formulation stalls on the shear start-up: start it at the answer.

The ablation (benchmarks/pinn_ablation.py) shows every variant of the paper's 2D
(x, y, t) PINN settling within ~1000 Adam steps on a state 50 % of U off, with no
shear band. Two explanations predict different things:

  * an optimisation failure (the loss's minimum is the true start-up, the optimiser
    never reaches it): then a network started *at* the reference stays there under the
    PINN loss, and its loss is below the plateau's;
  * a formulation failure (at this network size and in this loss, the true start-up
    is not a minimum): then the network started at the reference drifts away from it
    while its PINN loss falls.

This script tells them apart. It trains the paper's network (6 x 60 tanh, outputs u,
v, P, sigma_xx, sigma_yy, sigma_xy, `Paper()` defaults) from its random start for
`--plateau-steps` Adam steps (the ablation's default row), so that both states are
judged on one batch; then, from the same start, it fits the network to the reference
fields of
`calib.solve(..., model="inertial")` (u, lithostatic P, sigma_xy = -tau, and the
fluidity g = P gamma_dot / tau_eq that the closure derives from them, on a log scale),
then trains it on the PINN loss alone (no reference) by L-BFGS (pure descent on that
loss) and by Adam at 1e-4, recording after every chunk the loss, its terms and
max |u - u_ref| / U over 41 heights x 50 times.

Run: `python benchmarks/pinn_diagnosis.py [--fit-steps N] [--pinn-steps N] [--out DIR]`
(about 20 min on 2 cores at the defaults). Writes pinn_diagnosis.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import equinox as eqx  # noqa: E402
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import calib  # noqa: E402
import pinn  # noqa: E402
from calib._pinn import ngf  # noqa: E402
from calib._pinn.problems import Paper  # noqa: E402

PARAMS, T = dict(A=0.97, mu_s=0.145, b=1.20), 0.1
# The figures' times (40 evenly over the window): after the wall's 1 ms ramp and the
# inertial momentum layer it drives.
AFTER_RAMP = 0.025 * T
COMPONENTS = ["continuity", "x-momentum", "y-momentum", "fluidity", "closure xx",
              "closure yy", "closure xy"]


def grid():
    scene = calib.Shear()
    y = np.linspace(0, float(scene.H), 41)
    t = np.unique(np.concatenate([np.geomspace(1e-4, 0.02 * T, 10),
                                  np.linspace(0, T, 41)[1:]]))
    return scene, y, t


def reference(scene, y, t):
    sol = calib.solve(scene, PARAMS, jnp.asarray(y), jnp.asarray(t), model="inertial")
    return (np.asarray(sol.u), np.asarray(sol.g), np.asarray(sol.tau))


class FitTerm(eqx.Module):
    """Residual of the supervised fit: every output against the reference, in the
    problem's scales, plus log(g / g_ref) of the derived fluidity (weight `w_g`)."""

    problem: object = eqx.field(static=True)
    w_g: float = eqx.field(static=True, default=0.3)

    def __call__(self, model, batch):
        x, target, g_ref = batch
        p, field = self.problem, model.parts[0][0]
        s = p.scales
        scale = jnp.array([s.U, s.U, p.P_scale, s.tau, s.tau, s.tau])
        f = jax.vmap(field)(x)
        g = jax.vmap(lambda z: p._fluidity(field, z))(x)
        return jnp.concatenate([(f - target) / scale,
                                self.w_g * jnp.log(g / g_ref)[:, None]], 1)


def fit_batch(problem, scene, key):
    """Reference fields on a (41 heights x 64 times) grid, x random (the dummy axis)."""
    y = np.linspace(0, float(scene.H), 41)
    t = np.unique(np.concatenate([np.geomspace(2e-5, 2e-3, 24), np.linspace(0, T, 41)[1:]]))
    u, g, tau = reference(scene, y, t)
    Y, Tt = np.meshgrid(y, t)
    P = np.asarray(scene.pressure(Y))
    x = np.asarray(jax.random.uniform(key, Y.shape)) * float(scene.H)
    zero = np.zeros_like(Y)
    target = np.stack([u, zero, P, zero, zero, -tau], -1).reshape(-1, 6)
    points = np.stack([x, Y, Tt], -1).reshape(-1, 3)
    g = np.maximum(g, 1e-12 * g.max()).ravel()
    return tuple(jnp.asarray(a) for a in (points, target, g))


def main(args):
    os.makedirs(args.out, exist_ok=True)
    scene, y, t = grid()
    u_ref, _, _ = reference(scene, y, t)
    U = float(np.max(np.abs(u_ref)))
    material = calib.Material(**PARAMS, t0=1e-3)
    form = Paper()
    scales = ngf._scene_scales(scene, material, T)
    problem = ngf._problem(form, scene, scales)
    g_init = float(1e-2 * scene.g_scale())
    key = jax.random.key(0)
    model = ngf.NGFModel((problem.init(key),), {}, {k: jnp.asarray(float(getattr(
        material, k))) for k in ("A", "mu_s", "b", "t0")})
    loss = ngf._loss((problem,), form, (g_init,), (None,))
    sample = ngf._sampler((problem,), (None,))
    eval_batch = sample(jax.random.key(7))
    residual = jax.jit(lambda m, x: problem.residual(m.parts[0], m.material(), x))

    def state(m):
        sol = ngf.PinnSolution(scene, PARAMS, "paper", m, problem, None)
        err = np.max(np.abs(sol.u(y, t) - u_ref), axis=1) / U
        total, parts = loss(m, eval_batch)
        r = np.asarray(residual(m, eval_batch["pde0"]))
        return dict(err=float(err.max()), t_worst=float(t[np.argmax(err)]),
                    err_after_ramp=float(err[t >= AFTER_RAMP].max()),
                    err_by_t=[(float(a), float(b)) for a, b in zip(t, err, strict=True)],
                    loss=float(total), parts={k: float(v) for k, v in parts.items()},
                    components=dict(zip(COMPONENTS, np.mean(r ** 2, 0).tolist(),
                                        strict=True)))

    result = dict(params=PARAMS, T=T, fit_steps=args.fit_steps, fit_lbfgs=args.fit_lbfgs,
                  pinn_steps=args.pinn_steps, plateau_steps=args.plateau_steps)
    result["start"] = state(model)
    print("random start", json.dumps(result["start"]), flush=True)
    if args.plateau_steps:  # the ablation's default row, evaluated on the same batch
        start = time.perf_counter()
        plateau, _ = pinn.train(model, loss, sample, key=key, adam_steps=args.plateau_steps,
                                lbfgs_steps=0, learning_rate=1e-3)
        result["plateau"] = dict(state(plateau), wall_s=time.perf_counter() - start)
        print("plateau", json.dumps(result["plateau"]), flush=True)

    fit = pinn.Loss({"fit": pinn.Term(FitTerm(problem), 1.0, "data")})
    batch = fit_batch(problem, scene, jax.random.key(1))
    start = time.perf_counter()
    fitted, info = pinn.train(model, fit, lambda k: {"fit": batch}, key=key,
                              adam_steps=args.fit_steps, lbfgs_steps=args.fit_lbfgs,
                              learning_rate=1e-3)
    result["fitted"] = dict(state(fitted), fit_loss=float(info.loss),
                            wall_s=time.perf_counter() - start)
    print("fitted", json.dumps(result["fitted"]), flush=True)

    def monitor(m):
        s = state(m)
        return dict(err=s["err"], loss=s["loss"], fluidity=s["components"]["fluidity"])

    for name, adam, lbfgs, rate in (("lbfgs", 0, args.pinn_lbfgs, 1e-3),
                                    ("adam 1e-4", args.pinn_steps, 0, 1e-4)):
        start = time.perf_counter()
        trained, info = pinn.train(fitted, loss, sample, key=jax.random.key(2),
                                   adam_steps=adam, lbfgs_steps=lbfgs, learning_rate=rate,
                                   monitor=monitor, chunk=args.chunk)
        result[name] = dict(state(trained), wall_s=time.perf_counter() - start,
                            history=[(i, d) for i, _, d in info.monitored])
        print(name, json.dumps({k: v for k, v in result[name].items() if k != "history"}),
              flush=True)
        save(args.out, result)  # after each arm: a cut-off run keeps what it measured
    print(markdown(result))


def save(out, result):
    for name, text in (("pinn_diagnosis.json", json.dumps(result, indent=1)),
                       ("pinn_diagnosis.md", markdown(result))):
        with open(os.path.join(out, name), "w") as f:
            f.write(text)


def markdown(r) -> str:
    lines = ["# Paper formulation started at the answer (shear start-up, A = 0.97, "
             f"t <= {r['T']} s)", "",
             "error = max |u - u_ref| / U over 41 heights x 50 times; 'after the ramp': "
             f"over t >= {AFTER_RAMP} s (the figures' times); loss and residual terms "
             "(mean squares) on one fixed batch (IC weighted 50, walls 20).", "",
             "| state | error | after the ramp | loss | pde | fluidity residual | "
             "momentum x | closure xy |", "|---|---|---|---|---|---|---|---|"]
    for name, label in (("start", "random initialisation"),
                        ("plateau", f"trained from it, {r.get('plateau_steps')} Adam (the "
                         "ablation's plateau)"),
                        ("fitted", f"fitted to the reference ({r['fit_steps']} Adam + "
                         f"{r.get('fit_lbfgs')} L-BFGS)"),
                        ("lbfgs", "then L-BFGS on the PINN loss"),
                        ("adam 1e-4", "then Adam 1e-4 on the PINN loss")):
        if name not in r:
            continue
        s = r[name]
        c = s["components"]
        lines.append(f"| {label} | {s['err']:.3g} | {s.get('err_after_ramp', np.nan):.3g} | "
                     f"{s['loss']:.3g} | "
                     f"{s['parts']['pde0']:.3g} | {c['fluidity']:.3g} | "
                     f"{c['x-momentum']:.3g} | {c['closure xy']:.3g} |")
    for name in ("lbfgs", "adam 1e-4"):
        if name in r:
            hist = ", ".join(f"{i}: {d['err']:.3f} ({d['loss']:.3g})" for i, d in r[name]
                             ["history"])
            lines += ["", f"{name}, error (loss) by iteration: {hist}"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(_HERE, "results"))
    parser.add_argument("--fit-steps", type=int, default=6000)
    parser.add_argument("--fit-lbfgs", type=int, default=1000)
    parser.add_argument("--pinn-steps", type=int, default=1500)
    parser.add_argument("--pinn-lbfgs", type=int, default=400)
    parser.add_argument("--chunk", type=int, default=100)
    parser.add_argument("--plateau-steps", type=int, default=3000,
                        help="Adam steps from the random start (0 skips that arm)")
    main(parser.parse_args())
