"""Command line of ngf-calib.

* `calib demo`: the main job. On the built-in default (the shear scene with the
  paper's first case, A = 0.83, mu_s = 0.205, b = 1.35) it simulates 30 velocity
  readings with 1 % noise, calibrates A (mu_s and b known), prints the summary beside
  the truth and writes the plots and the posterior to a folder.
* `calib forward --scene KIND`: solve a scene with its defaults and plot the profile and
  its start-up.
* `calib simulate --scene KIND`: write synthetic data (CSV + scene TOML).

KIND is any scene's name in scene files (`kind`: shear, channel, couette, ...); the
positions of a scene are its own coordinate (heights y, or radii r in the Couette cell).
* `calib fit DATA.csv --scene SCENE.toml --infer A --known mu_s=0.205 b=1.35 --out DIR`:
  calibrate and write summary.json, posterior.nc and the plots. There are no hidden
  material values: every parameter of A, mu_s, b is either inferred (`--infer`) or given
  (`--known`).
* `calib design FIT_DIR --candidates CANDIDATES.toml --out DIR`: rank planned
  experiments by expected information gain against a saved fit's posterior (or the
  priors, `--prior --infer A mu_s b`); writes design.md/.csv/.json and design.png.

Exit codes: 0 success (for `fit` and `demo`: the fit's diagnostics are ok); 1 the fit ran
and wrote its outputs but its diagnostics are not ok (the verdict is printed: sampler
trouble, misfit, tension, an unreliable Laplace approximation, ...); 2 a usage or input
error (bad option, missing or invalid data file, unwritable output folder), printed as one
line; 3 the calculation failed (e.g. the data cannot identify the parameters asked for, or
every solve failed) or its outputs could not be written (a full disk: no partial file is
left); 130 interrupted (Ctrl-C), with one line and no traceback.

JAX's persistent compilation cache is on (in ~/.cache/ngf-calib/jax, or
$NGF_CALIB_CACHE), so repeated runs skip most of the compilation.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

# The package is loaded before this module runs (it is `calib._cli`), so importing it
# here costs nothing; JAX reads XLA_FLAGS when its backend starts, at the first
# computation, which `_setup_jax` precedes in every command.
import calib
from calib._files import ExistingFilesError
from calib._forward.params import PARAMETERS
from calib._inference.results import INTERVAL_PROB
from calib._scenes.planar import SCENES

# The scene kinds, read from the registry (a new scene shows up here by itself).
_KINDS = ", ".join(sorted(SCENES))

EXIT_OK, EXIT_NOT_OK, EXIT_USAGE, EXIT_FAILED = 0, 1, 2, 3
EXIT_INTERRUPTED = 130  # the shell's 128 + SIGINT


class UsageError(Exception):
    """A user error the command line reports in one line (exit code 2)."""


def _check_out_dir(path: str) -> str:
    """Create the output folder and make sure it is writable before any work is done."""
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".calib-write-test-"):
            pass
    except OSError as err:
        raise UsageError(f"--out {path!r} is not a writable folder ({err.strerror or err}); "
                         "give another with --out") from None
    return path


def _progress(msg: str) -> None:
    print(f"[calib] {msg}", file=sys.stderr, flush=True)


def _setup_jax():
    """float64, host devices for parallel chains, and the persistent compilation cache."""
    # One device per core: the chains are split over them (calib._inference.programs).
    devices = os.cpu_count() or 1
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}"
    import jax

    jax.config.update("jax_enable_x64", True)
    cache = os.environ.get("NGF_CALIB_CACHE",
                           os.path.join(os.path.expanduser("~"), ".cache", "ngf-calib", "jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return jax


def _scene_class(kind):
    """The scene class of a `--scene` kind (the registry's)."""
    if kind not in SCENES:
        raise UsageError(f"--scene {kind!r} is not a scene kind; give one of "
                         + _KINDS)
    return SCENES[kind]


def forward(args) -> int:
    _check_out_dir(args.out)
    _setup_jax()
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    scene = _scene_class(args.scene)()
    params = dict(scene.example_params)
    if not params:
        raise UsageError(f"--scene {args.scene}: the scene names no example material")
    # A moving wall's speed is the velocity unit; a body-force driven flow shows m/s.
    u_unit, u_label = ((float(scene.speed_scale()), "u / wall speed") if scene.moving_wall
                       else (1.0, "u [m/s]"))
    d, x = float(scene.d), scene.coordinate
    lo, hi = (float(v) for v in scene.domain)
    y = jnp.linspace(lo, hi, 81)
    times = jnp.array([0.002, 0.005, 0.01, 0.02, 0.05, 0.2])

    _progress(f"steady {args.scene} profile, parameters {params} (compiling, ~2 s)")
    start = time.perf_counter()
    steady = calib.solve(scene, params, y)
    _progress(f"steady state in {time.perf_counter() - start:.2f} s, "
              f"{int(steady.iterations)} Newton/PTC iterations")
    try:
        model, reason = calib.choose_model(scene, params, times)
    except NotImplementedError as err:  # a scene with no transient model (the incline)
        transient, reason = None, f"none ({err})"
    else:
        _progress(f"start-up transient 0-{float(times[-1]):g} s with the {model.name} model "
                  f"({reason}); compiling, ~5 s")
        start = time.perf_counter()
        transient = calib.solve(scene, params, y, times, model=model)
        _progress(f"transient in {time.perf_counter() - start:.2f} s, "
                  f"{int(transient.iterations)} time steps")

    print(f"\nNGF {args.scene} scene, {params}")
    print(f"{x + '/d':>6} {u_label:>14} {'g [1/s]':>12} {'mu':>8}")
    for k in range(0, len(y), 8):
        print(f"{float(y[k]) / d:6.2f} {float(steady.u[k]) / u_unit:14.4e} "
              f"{float(steady.g[k]):12.4e} {float(steady.mu[k]):8.4f}")
    print(f"\nsteady model: {steady.reason}\ntransient model: {reason}")

    os.makedirs(args.out, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4), constrained_layout=True)
    yd = np.asarray(y) / d
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(times)))
    if transient is not None:
        for k, c in enumerate(colours):
            axes[0].plot(np.asarray(transient.u[k]) / u_unit, yd, color=c, lw=1,
                         label=f"t = {float(times[k]) * 1e3:g} ms")
    axes[0].plot(np.asarray(steady.u) / u_unit, yd, "k--", lw=2, label="steady")
    axes[0].set(xlabel=u_label, ylabel=f"{x} / d", title="velocity")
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


_DEFAULT = dict(A=0.83, mu_s=0.205, b=1.35)


def _synthetic(calib, scene, params, n, noise, seed, t=None):
    """n readings at evenly spaced positions inside the scene's domain (and times),
    Gaussian noise of `noise` x peak."""
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(seed)
    lo, hi = (float(v) for v in scene.domain)
    y = np.linspace(lo, hi, n + 2)[1:-1]
    if t is None:
        u = np.asarray(calib.simulate(scene, params, jnp.asarray(y)))
        times = None
    else:
        times = np.resize(np.asarray(t, dtype=float), n)
        grid = np.asarray(calib.simulate(scene, params, jnp.asarray(y),
                                         jnp.asarray(np.unique(times)), model="quasistatic"))
        u = grid[np.searchsorted(np.unique(times), times), np.arange(n)]
    sigma = noise * np.abs(u).max()
    return calib.Data(scene, y, u + sigma * rng.standard_normal(n), t=times, sigma=sigma)


def _report(calib, fit, out, truth=None):
    summary = fit.summary()
    print(summary.to_string())
    if truth:
        for name in fit.estimate:
            lo, hi = fit.interval(name)
            inside = "inside" if lo <= truth[name] <= hi else "OUTSIDE"
            print(f"{name}: truth {truth[name]:.6g}, posterior mean {fit.estimate[name]:.6g}, "
                  f"{INTERVAL_PROB:.0%} HDI [{lo:.6g}, {hi:.6g}] ({inside})")
    diag = fit.diagnostics
    print(f"diagnostics: {diag['verdict']}")
    print("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in fit.timings.items()))
    for line in fit.models:
        print(line)
    nc, js = fit.save(out)
    paths = fit.plot(out)
    _progress(f"wrote {js}, {nc} and {', '.join(os.path.basename(p) for p in paths)}")
    if not diag["ok"]:
        _progress("the diagnostics are not ok (exit code 1): read the verdict above")
    return EXIT_OK if diag["ok"] else EXIT_NOT_OK


def demo(args) -> int:
    _check_out_dir(args.out)
    _setup_jax()
    scene = calib.Shear()
    _progress(f"simulating {args.points} readings of the default shear scene {_DEFAULT}, "
              f"{args.noise:.0%} noise")
    data = _synthetic(calib, scene, _DEFAULT, args.points, args.noise, args.seed)
    fit = calib.fit(data, infer=("A",), known=dict(mu_s=_DEFAULT["mu_s"], b=_DEFAULT["b"]),
                    method=args.method, seed=args.seed)
    return _report(calib, fit, args.out, truth=_DEFAULT)


def simulate(args) -> int:
    _check_out_dir(os.path.dirname(os.path.abspath(args.out)))
    _setup_jax()
    scene = _scene_class(args.scene)()
    params = dict(A=args.A, mu_s=args.mu_s, b=args.b)
    data = _synthetic(calib, scene, params, args.points, args.noise, args.seed, t=args.t)
    try:
        path = data.to_csv(args.out, overwrite=args.force)
    except ExistingFilesError as err:
        raise UsageError(f"--out: {' and '.join(err.paths)} already exist"
                         f"{'s' if len(err.paths) == 1 else ''}; pass --force to replace (the "
                         "scene TOML goes beside the CSV)") from None
    defaults = params == {p: _DEFAULT[p] for p in _MATERIAL}
    _progress(f"wrote {path} and {path.with_suffix('.toml')}: {args.points} readings of the "
              f"{args.scene} scene's defaults at A = {args.A:g}, mu_s = {args.mu_s:g}, "
              f"b = {args.b:g}" + (" (the paper's first shear case: the default material "
                                   "whatever the scene; set --A, --mu-s, --b)"
                                   if defaults else ""))
    return 0


_MATERIAL = ("A", "mu_s", "b")


def _parse_known(items) -> dict:
    known = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            known[name] = float(value)
        except ValueError:
            raise UsageError(f"--known wants NAME=VALUE (e.g. mu_s=0.205), got {item!r}") \
                from None
    return known


def _check_names(option, names) -> None:
    """Refuse names that are not material parameters, suggesting the one meant."""
    for name in names:
        if name not in PARAMETERS:
            close = [p for p in PARAMETERS if p.lower() == name.lower()]
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise UsageError(f"{option}: {name!r} is not a parameter{hint}; the parameters "
                             f"are {', '.join(PARAMETERS)}")


def fit_command(args) -> int:
    known = _parse_known(args.known)
    infer = tuple(args.infer)
    _check_names("--infer", infer)
    _check_names("--known", known)
    clash = sorted(set(known) & set(infer))
    if clash:
        raise UsageError(f"{', '.join(clash)} given both in --infer and in --known; "
                         "name each parameter in one of them")
    missing = [p for p in _MATERIAL if p not in infer and p not in known]
    if missing:
        raise UsageError(
            f"no value for {', '.join(missing)}: give it with --known "
            + " ".join(f"{p}=VALUE" for p in missing) + " or infer it with --infer "
            + " ".join(list(infer) + missing) + " (there are no built-in material values)")
    if os.path.isdir(args.data):
        raise UsageError(f"{args.data!r} is a folder; give the data file (a CSV with "
                         "columns y,u[,sigma][,t]) inside it")
    if not os.path.isfile(args.data):
        raise UsageError(f"data file {args.data!r} not found")
    _check_out_dir(args.out)
    _setup_jax()
    data = calib.Data.read(args.data, scene=args.scene)
    held = ", ".join(f"{p} = {v:g}" for p, v in known.items())
    _progress(f"inferring {', '.join(infer)} from {len(data)} readings of a "
              f"{data.scene.kind} scene" + (f"; held at {held} (--known)" if held else ""))
    if args.method == "nuts":
        method = calib.NUTS(num_samples=args.samples, num_chains=args.chains)
    else:  # the Laplace approximation draws as many as the chains would
        method = calib.MAP(num_draws=args.samples * args.chains)
    fit = calib.fit(data, infer=infer, known=known, method=method, seed=args.seed)
    return _report(calib, fit, args.out)


def design_command(args) -> int:
    """Rank the candidates of a TOML file by expected information gain (`calib.design`)
    against a saved fit's posterior, or the priors (`--prior`)."""
    if (args.belief is None) == (not args.prior):
        raise UsageError("give the folder of a saved fit (written by `calib fit --out`) or "
                         "--prior (with --infer and --known), not both or neither")
    if args.belief is not None and not os.path.isdir(args.belief):
        raise UsageError(f"saved fit {args.belief!r} not found (a folder written by "
                         "`calib fit --out`)")
    if not os.path.isfile(args.candidates):
        raise UsageError(f"candidates file {args.candidates!r} not found")
    known = _parse_known(args.known)
    _check_out_dir(args.out)
    _setup_jax()
    candidates = calib.read_candidates(args.candidates)
    if args.prior:
        if not args.infer:
            raise UsageError("--prior needs --infer (the parameters the prior is over)")
        belief = calib.Belief.from_prior(args.infer, known, draws=args.draws or 1000,
                                         seed=args.seed)
    else:
        belief = calib.Belief.load(args.belief)
    options = {} if args.draws is None else {"draws": args.draws}
    method = calib.Fisher(**options) if args.method == "fisher" else calib.NestedMC(
        **options, seed=args.seed)
    _progress(f"{len(candidates)} candidates against {len(belief)} draws of "
              f"{list(belief.names)} ({belief.source})")
    table = calib.design(candidates, belief, infer=args.infer or None, method=method,
                         rank_by=args.rank_by, progress=True)
    print(table.to_markdown())
    paths = table.save(args.out)
    _progress(f"wrote {', '.join(paths)} (compile {table.timings['compile']:.1f} s, solves "
              f"{table.timings['solve']:.1f} s)")
    if all(row["rank"] is None for row in table.rows):
        _progress("no candidate could be scored (exit code 3): read the status column")
        return EXIT_FAILED
    return EXIT_OK


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="calib", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="simulate noisy shear data and calibrate A (main job)")
    p.add_argument("--points", type=int, default=30, help="number of readings (30)")
    p.add_argument("--noise", type=float, default=0.01, help="noise sd / peak speed (0.01)")
    p.add_argument("--method", choices=["nuts", "map"], default="nuts", help="inference (nuts)")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--out", default="out/demo", help="output folder (out/demo)")
    p.set_defaults(func=demo)

    p = sub.add_parser("forward", help="solve a scene with its defaults and plot it")
    p.add_argument("--scene", default="shear",
                   help=f"scene kind as in scene files ({_KINDS}), with its defaults and "
                        "example material (default: shear, the paper's first case)")
    p.add_argument("--out", default="out/forward", help="output folder (out/forward)")
    p.set_defaults(func=forward)

    p = sub.add_parser("simulate", help="write synthetic data (CSV + scene TOML)")
    p.add_argument("--scene", default="shear",
                   help=f"scene kind as in scene files ({_KINDS}), with its defaults "
                        "(shear)")
    p.add_argument("--A", type=float, default=_DEFAULT["A"], help="nonlocal amplitude (0.83)")
    p.add_argument("--mu-s", dest="mu_s", type=float, default=_DEFAULT["mu_s"],
                   help="static friction (0.205)")
    p.add_argument("--b", type=float, default=_DEFAULT["b"], help="rate sensitivity (1.35)")
    p.add_argument("--points", type=int, default=30, help="number of readings (30)")
    p.add_argument("--noise", type=float, default=0.01, help="noise sd / peak speed (0.01)")
    p.add_argument("--t", type=float, nargs="+", default=None,
                   help="times [s] for transient data, cycled over the readings (steady)")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--out", default="data.csv", help="CSV path; the TOML goes beside it")
    p.add_argument("--force", action="store_true",
                   help="replace the CSV and the TOML beside it if they exist (refused "
                        "otherwise)")
    p.set_defaults(func=simulate)

    p = sub.add_parser("fit", help="calibrate to a data file")
    p.add_argument("data", help="CSV with columns y, u (and t, sigma)")
    p.add_argument("--scene", default=None, help="scene TOML (default: beside the CSV)")
    p.add_argument("--infer", nargs="+", default=["A"], help="parameters to infer (A)")
    p.add_argument("--known", nargs="*", default=[],
                   help="NAME=VALUE for every parameter of A, mu_s, b not inferred (no "
                        "defaults), e.g. --known mu_s=0.205 b=1.35")
    p.add_argument("--method", choices=["nuts", "map"], default="nuts", help="inference (nuts)")
    p.add_argument("--samples", type=int, default=1000, help="draws per chain (1000)")
    p.add_argument("--chains", type=int, default=4, help="chains (4)")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--out", default="out/fit", help="output folder (out/fit)")
    p.set_defaults(func=fit_command)

    p = sub.add_parser("design", help="rank candidate experiments by expected information "
                                      "gain")
    p.add_argument("belief", nargs="?", default=None,
                   help="folder of a saved fit (`calib fit --out`): its posterior is the belief")
    p.add_argument("--prior", action="store_true",
                   help="start from the priors of --infer instead of a fit")
    p.add_argument("--candidates", required=True,
                   help="TOML of candidates ([defaults], [[candidate]], [[grid]]; see "
                        "calib._design.candidates)")
    p.add_argument("--infer", nargs="*", default=[],
                   help="parameters whose information counts (default: the belief's)")
    p.add_argument("--known", nargs="*", default=[],
                   help="with --prior: NAME=VALUE for the parameters not inferred")
    p.add_argument("--method", choices=["fisher", "nmc"], default="fisher",
                   help="Fisher information (fast) or nested Monte Carlo (fisher)")
    p.add_argument("--draws", type=int, default=None,
                   help="belief draws to average over (fisher 256, nmc 2000)")
    p.add_argument("--rank-by", dest="rank_by", choices=["gain", "gain_per_cost"],
                   default="gain", help="ranking (gain)")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--out", default="out/design", help="output folder (out/design)")
    p.set_defaults(func=design_command)

    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:  # Ctrl-C: one line, the shell's code for SIGINT
        print(f"calib {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except UsageError as err:
        print(f"calib {args.command}: {err}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as err:  # bad data, bad scene file, a request calib.fit refuses
        code = EXIT_FAILED if isinstance(err, calib.NotIdentifiableError) else EXIT_USAGE
        print(f"calib {args.command}: {err}", file=sys.stderr)
        return code
    except OSError as err:  # e.g. the disk filled while writing the outputs
        print(f"calib {args.command}: could not write the outputs: {err}", file=sys.stderr)
        return EXIT_FAILED
    except RuntimeError as err:
        print(f"calib {args.command}: {err}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
