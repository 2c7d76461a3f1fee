"""Command line: `calib demo` — the forward model on built-in defaults.

Until calibration lands, the main job solves the default scene (the paper's first
shear case, A = 0.83, mu_s = 0.205, b = 1.35), prints the profile and the model that
was chosen, and writes a figure of the steady state and the start-up transient.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def _progress(msg: str) -> None:
    print(f"[calib] {msg}", file=sys.stderr, flush=True)


def demo(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import calib

    if args.scene == "shear":
        scene, params = calib.Shear(), dict(A=0.83, mu_s=0.205, b=1.35)
        u_unit, u_label = float(calib.Shear().U), "u / U"
    else:
        scene, params = calib.Channel(), dict(A=0.48, mu_s=0.382, b=0.938)
        u_unit, u_label = 1.0, "u [m/s]"
    d = float(scene.d)
    y = jnp.linspace(0.0, float(scene.H), 81)
    times = jnp.array([0.002, 0.005, 0.01, 0.02, 0.05, 0.2])

    _progress(f"steady {args.scene} profile, parameters {params} (compiling, ~2 s)")
    start = time.perf_counter()
    steady = calib.solve(scene, params, y)
    _progress(f"steady state in {time.perf_counter() - start:.2f} s, "
              f"{int(steady.iterations)} Newton/PTC iterations")
    model, reason = calib.choose_model(scene, params, times)
    _progress(f"start-up transient 0-{float(times[-1]):g} s with the {model.name} model "
              f"({reason}); compiling, ~5 s")
    start = time.perf_counter()
    transient = calib.solve(scene, params, y, times, model=model)
    _progress(f"transient in {time.perf_counter() - start:.2f} s, "
              f"{int(transient.iterations)} time steps")

    print(f"\nNGF {args.scene} scene, {params}")
    print(f"{'y/d':>6} {u_label:>12} {'g [1/s]':>12} {'mu':>8}")
    for k in range(0, len(y), 8):
        print(f"{float(y[k]) / d:6.2f} {float(steady.u[k]) / u_unit:12.4e} "
              f"{float(steady.g[k]):12.4e} {float(steady.mu[k]):8.4f}")
    print(f"\nsteady model: {steady.reason}\ntransient model: {reason}")

    os.makedirs(args.out, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4), constrained_layout=True)
    yd = np.asarray(y) / d
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(times)))
    for k, c in enumerate(colours):
        axes[0].plot(np.asarray(transient.u[k]) / u_unit, yd, color=c, lw=1,
                     label=f"t = {float(times[k]) * 1e3:g} ms")
    axes[0].plot(np.asarray(steady.u) / u_unit, yd, "k--", lw=2, label="steady")
    axes[0].set(xlabel=u_label, ylabel="y / d", title="velocity")
    axes[0].legend(fontsize=7)
    axes[1].semilogx(np.maximum(np.asarray(steady.g), 1e-300), yd, "k")
    axes[1].set(xlabel="g [1/s]", title="fluidity (steady)")
    axes[2].plot(np.asarray(steady.mu), yd, "k", label="mu = |tau| / P")
    axes[2].axvline(params["mu_s"], color="r", ls=":", label="mu_s")
    axes[2].set(xlabel="mu", title="stress ratio (steady)")
    axes[2].legend(fontsize=7)
    fig.suptitle(f"NGF {args.scene}: A = {params['A']}, mu_s = {params['mu_s']}, "
                 f"b = {params['b']}")
    path = os.path.join(args.out, f"{args.scene}_profile.png")
    fig.savefig(path, dpi=120)
    _progress(f"figure written to {path}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="calib", description="ngf-calib command line")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="solve the default scene and plot it",
                       description=__doc__)
    p.add_argument("--scene", choices=["shear", "channel"], default="shear",
                   help="which built-in scene (default: shear, the paper's first case)")
    p.add_argument("--out", default="out/demo", help="folder for the figure (default out/demo)")
    p.set_defaults(func=demo)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
