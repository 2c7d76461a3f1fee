"""Run the tutorials (docs/tutorials/*.py) and record what each of their sections prints.

A tutorial is a plain Python script that a reader can run as it is
(`python docs/tutorials/own_data.py`). Comment lines `# --8<-- [start:NAME]` and
`# --8<-- [end:NAME]` mark the sections the pages show: pymdownx.snippets includes a
section's code by name (`--8<-- "docs/tutorials/own_data.py:fit"`), and this runner
executes the script piece by piece, in one namespace, and writes what each piece
printed to OUT/<tutorial>/<NAME>.txt, where the page includes it as the output below
the code. Code between an end marker and the next start marker belongs to the section
before it. A tutorial is written as a reader would paste it into a fresh Python in the
repository's root folder: it reads the repository's files (examples/, tests/data/) by
their relative paths and writes its own files and figures beside it. The runner runs it
in OUT/<tutorial>/ instead, with links to those folders, so its files land there.

The budget is outside the shown code: "docs" (the default) runs the code as shown,
and "tiny" (the CI tests, `make docs-quick`) runs the same code with `tiny_budget()`'s
caps on the public calls' costs (NUTS with 2 chains of 30 draws, MAP + Laplace with 200
draws, few PINN steps, few SBC data sets and design draws, no tension check): seconds
instead of minutes, numbers meaningless, every figure still drawn; the command line also
compiles with XLA's cheaper optimisation level then (`cheap_compilation`).

`make docs` runs every tutorial in one process (a design compiled by one tutorial is
reused by the next), then builds the site. A tutorial that raises stops the run with
its traceback: a broken example never reaches the site.

    python docs/run_tutorials.py --out build/docs-tutorials [--budget tiny] [NAME ...]
    python docs/run_tutorials.py --page docs/how-to/own-data.md --budget tiny --out DIR

The second form runs what a reader of that page sees (`shown_code`: its Python blocks,
the tutorial sections they include, in order) in one fresh namespace: the CI test
that every block a reader sees runs when pasted (tests/test_docs.py).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import json
import os
import pathlib
import re
import sys
import textwrap
import time
import traceback

TUTORIALS = pathlib.Path(__file__).resolve().parent / "tutorials"
ROOT = TUTORIALS.parent.parent
# The order the pages are read in; a tutorial missing here runs after these.
ORDER = ("forward", "own_data", "diagnostics", "joint", "transient", "noise_slip_walls",
         "pinn_route", "particle_data", "couette", "incline", "design")

_MARKER = re.compile(r"^\s*#\s*--8<--\s*\[(start|end):([\w-]+)\]\s*$")
_END_MARKER = re.compile(r"^\s*#\s*--8<--\s*\[end:[\w-]+\]\s*$", re.M)


# What the pasted code reads from the repository: linked into the folder it runs in.
REPOSITORY_FOLDERS = ("examples", "tests")

# The tiny budget's caps.
TINY_DRAWS, TINY_PINN_STEPS, TINY_SBC_DATASETS, TINY_DESIGN_DRAWS = 200, 20, 3, 32
TINY_NUTS = (30, 30, 2)  # warm-up, draws, chains


def _replaced(module, **changes):
    """`module` (an equinox method object) with some fields replaced (`eqx.tree_at`)."""
    import equinox as eqx

    names = tuple(changes)
    return eqx.tree_at(lambda m: tuple(getattr(m, n) for n in names), module,
                       tuple(changes.values()), is_leaf=lambda x: x is None)


def _tiny_method(method):
    """The tiny budget's stand-in for a `calib.fit` method (an object or a shorthand, as
    calib resolves it): NUTS with 2 short chains, so that everything a NUTS fit draws
    (rank plots, chain diagnostics) still exists; the MAP's draws and a PINN's steps
    capped."""
    import calib
    from calib._inference.methods import as_method

    method = as_method(method)
    if isinstance(method, calib.NUTS):
        return _replaced(method, num_warmup=min(method.num_warmup, TINY_NUTS[0]),
                         num_samples=min(method.num_samples, TINY_NUTS[1]),
                         num_chains=min(method.num_chains, TINY_NUTS[2]),
                         start=_tiny_method(method.start))
    if isinstance(method, calib.MAP):
        start = None if method.start is None else _tiny_method(method.start)
        return _replaced(method, num_draws=min(method.num_draws, TINY_DRAWS), start=start,
                         fallback="warn")
    return _replaced(method, adam_steps=min(method.adam_steps, TINY_PINN_STEPS),
                     lbfgs_steps=min(method.lbfgs_steps, TINY_PINN_STEPS))


@contextlib.contextmanager
def tiny_budget():
    """Cap the cost of calib's public calls while the tutorials run (see the module
    docstring); the shown code is unchanged. Restores calib's functions afterwards."""
    import calib

    saved = {name: getattr(calib, name) for name in (
        "fit", "fit_many", "sbc", "design", "pinn_estimate", "pinn_forward")}

    @functools.wraps(saved["fit"])
    def fit(data, *args, method="nuts", check_tension=False, **kwargs):
        return saved["fit"](data, *args, method=_tiny_method(method),
                            check_tension=check_tension, **kwargs)

    @functools.wraps(saved["fit_many"])
    def fit_many(datasets, *args, method="map", **kwargs):
        return saved["fit_many"](datasets, *args, method=_tiny_method(method),
                                 **kwargs)

    @functools.wraps(saved["sbc"])
    def sbc(*args, n_datasets=100, method="map", **kwargs):
        return saved["sbc"](*args, n_datasets=min(n_datasets, TINY_SBC_DATASETS),
                            method=_tiny_method(method), **kwargs)

    @functools.wraps(saved["design"])
    def design(*args, method="fisher", **kwargs):
        from calib._design.design import _as_method

        method = _as_method(method)
        if method.draws is not None:
            method = _replaced(method, draws=min(method.draws, TINY_DESIGN_DRAWS))
        return saved["design"](*args, method=method, **kwargs)

    def steps(name):
        @functools.wraps(saved[name])
        def capped(*args, adam_steps=2000, lbfgs_steps=3000, **kwargs):
            return saved[name](*args, adam_steps=min(adam_steps, TINY_PINN_STEPS),
                               lbfgs_steps=min(lbfgs_steps, TINY_PINN_STEPS), **kwargs)
        return capped

    replacements = dict(fit=fit, fit_many=fit_many, sbc=sbc, design=design,
                        pinn_estimate=steps("pinn_estimate"),
                        pinn_forward=steps("pinn_forward"))
    try:
        for name, function in replacements.items():
            setattr(calib, name, function)
        yield
    finally:
        for name, function in saved.items():
            setattr(calib, name, function)


def tutorials() -> list[pathlib.Path]:
    """The tutorial scripts, in reading order."""
    found = {p.stem: p for p in sorted(TUTORIALS.glob("*.py")) if not p.stem.startswith("_")}
    return [found[n] for n in ORDER if n in found] + [p for n, p in found.items()
                                                      if n not in ORDER]


def sections(source: str) -> list[tuple[str, str]]:
    """Split a script at its start markers into (name, code) pieces; the code before the
    first marker is the piece "_setup". Line numbers are kept (blank padding), so a
    traceback points at the script's own line."""
    pieces, name, lines, seen = [], "_setup", [], set()
    for number, line in enumerate(source.splitlines(keepends=True)):
        match = _MARKER.match(line)
        if match and match.group(1) == "start":
            pieces.append((name, lines))
            name = match.group(2)
            if name in seen:
                raise ValueError(f"section {name!r} starts twice")
            seen.add(name)
            lines = ["\n"] * (number + 1)
        else:
            lines.append(line)
    pieces.append((name, lines))
    return [(n, "".join(code)) for n, code in pieces]


@contextlib.contextmanager
def in_folder(folder):
    """Run in `folder`, with links to the repository's folders that pasted code reads
    (REPOSITORY_FOLDERS), as if it were the repository's root; the links go afterwards."""
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    links = []
    for name in REPOSITORY_FOLDERS:
        link = folder / name
        if not link.exists():
            link.symlink_to(ROOT / name, target_is_directory=True)
            links.append(link)
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        yield folder
    finally:
        os.chdir(cwd)
        for link in links:
            link.unlink()


@contextlib.contextmanager
def running(out_dir, budget):
    """What a tutorial or a page runs inside: in `out_dir` (`in_folder`), at the budget
    ("tiny": `tiny_budget`), figures saved and never shown (the Agg backend unless one is
    set), and every figure closed afterwards."""
    saved_backend = os.environ.get("MPLBACKEND")
    os.environ.setdefault("MPLBACKEND", "Agg")
    caps = tiny_budget() if budget == "tiny" else contextlib.nullcontext()
    try:
        with in_folder(out_dir), caps:
            yield
    finally:
        if saved_backend is None:
            os.environ.pop("MPLBACKEND", None)
        import matplotlib.pyplot as plt

        plt.close("all")


def run_tutorial(path, out_dir, *, budget="docs") -> dict:
    """Run one tutorial section by section in `out_dir`; return its CPU and wall seconds.

    Writes OUT/<NAME>.txt per section (what it printed) and OUT/.done when it finished;
    the tutorial's own files and figures land in OUT too.
    Raises whatever the tutorial raises.
    """
    path = pathlib.Path(path).resolve()
    out_dir = pathlib.Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.txt"):
        old.unlink()
    (out_dir / ".done").unlink(missing_ok=True)
    namespace = {"__name__": "__main__", "__file__": str(path)}
    cpu, wall = time.process_time(), time.perf_counter()
    per_section = {}
    with running(out_dir, budget):
        for name, code in sections(path.read_text()):
            buffer = io.StringIO()
            started = time.process_time()
            with contextlib.redirect_stdout(buffer):
                exec(compile(code, str(path), "exec"), namespace)
            per_section[name] = round(time.process_time() - started, 2)
            if name != "_setup":
                (out_dir / f"{name}.txt").write_text(buffer.getvalue().rstrip() + "\n")
    seconds = {"cpu": time.process_time() - cpu, "wall": time.perf_counter() - wall,
               "sections_cpu": per_section}
    (out_dir / ".done").write_text(json.dumps(seconds) + "\n")
    return seconds


_FENCE = re.compile(r"^(?P<indent> *)```python[^\n]*\n(?P<body>.*?)^(?P=indent)```", re.M | re.S)
_INCLUDE = re.compile(r'^\s*--8<--\s*"(?P<path>[^":]+)(?::(?P<section>[\w-]+))?"\s*$')


def shown_code(page) -> list[str]:
    """The Python a reader sees on a docs page, block by block, in order: each
    ```python fence (also inside admonitions), with its `--8<-- "docs/tutorials/X.py:NAME"`
    includes replaced by that tutorial section's code."""
    page = pathlib.Path(page)
    blocks = []
    for fence in _FENCE.finditer(page.read_text()):
        lines = []
        for line in textwrap.dedent(fence.group("body")).splitlines():
            include = _INCLUDE.match(line)
            if include is None:
                lines.append(line)
                continue
            source = (ROOT / include.group("path")).read_text()
            if include.group("section"):
                found = dict(sections(source))
                if include.group("section") not in found:
                    raise ValueError(f"{page}: no section {include.group('section')!r} in "
                                     f"{include.group('path')}")
                # What the page shows: the lines up to the section's end marker.
                source = found[include.group("section")].lstrip("\n")
                source = _END_MARKER.split(source, maxsplit=1)[0]
            lines.append(source)
        blocks.append("\n".join(lines))
    return blocks


def run_page(page, out_dir, *, budget="tiny") -> dict:
    """Run a page's shown Python (`shown_code`) block by block in one fresh namespace, in
    `out_dir` (as `running`), at the given budget; return its CPU and wall seconds.
    Raises whatever a block raises, its traceback naming the page and the block."""
    page = pathlib.Path(page).resolve()
    namespace = {"__name__": "__main__"}
    cpu, wall = time.process_time(), time.perf_counter()
    with running(out_dir, budget), contextlib.redirect_stdout(io.StringIO()):
        for number, code in enumerate(shown_code(page), start=1):
            name = f"{page.relative_to(ROOT)} (python block {number})"
            exec(compile(code, name, "exec"), namespace)
    return {"cpu": time.process_time() - cpu, "wall": time.perf_counter() - wall}


# At the tiny budget compilation is nearly all the cost and the programs run for
# milliseconds: XLA's CPU backend without its expensive optimisation passes compiles
# them in about 0.6 of the time (measured: the Couette page, 24.9 against 15.6 CPU-s).
CHEAP_XLA_FLAGS = ("--xla_backend_optimization_level=0",
                   "--xla_llvm_disable_expensive_passes=true")


def cheap_compilation():
    """Add CHEAP_XLA_FLAGS to XLA_FLAGS; effective only before JAX starts its backend
    (the command line calls it first thing)."""
    flags = os.environ.get("XLA_FLAGS", "").split()
    flags += [f for f in CHEAP_XLA_FLAGS if f.split("=")[0] not in
              {g.split("=")[0] for g in flags}]
    os.environ["XLA_FLAGS"] = " ".join(flags)


def absolute_cache_folder():
    """Make a relative JAX_COMPILATION_CACHE_DIR absolute (from the folder the runner was
    started in), before JAX reads it. JAX resolves it where each program is first
    cached, and the tutorials run in folders of their own: `build/jax-cache` became one
    cache per tutorial (OUT/<tutorial>/build/jax-cache), which no other tutorial read
    and which a new OUT did not clear."""
    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if folder and not os.path.isabs(folder):
        os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(folder)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="tutorials to run (default: all)")
    parser.add_argument("--out", default="build/docs-tutorials", help="output folder")
    parser.add_argument("--budget", choices=["docs", "tiny"], default="docs")
    parser.add_argument("--keep-going", action="store_true",
                        help="run the other tutorials after one fails (exit 1 at the end)")
    parser.add_argument("--page", type=pathlib.Path,
                        help="instead: run this docs page's shown Python (run_page) in --out")
    args = parser.parse_args(argv)
    if args.budget == "tiny":
        cheap_compilation()
    absolute_cache_folder()
    if args.page is not None:
        seconds = run_page(args.page, args.out, budget=args.budget)
        print(f"[pages] {args.page}: {seconds['wall']:.1f} s wall, {seconds['cpu']:.1f} s "
              "CPU", file=sys.stderr, flush=True)
        return 0
    chosen = tutorials()
    if args.names:
        unknown = set(args.names) - {p.stem for p in chosen}
        if unknown:
            parser.error(f"no tutorial named {sorted(unknown)}")
        chosen = [p for p in chosen if p.stem in args.names]
    out = pathlib.Path(args.out).resolve()
    record = out / "timings.json"  # kept across runs of some tutorials
    timings = json.loads(record.read_text()) if record.is_file() else {}
    failed = []
    for path in chosen:
        print(f"[tutorials] {path.stem} ...", file=sys.stderr, flush=True)
        try:
            timings[path.stem] = run_tutorial(path, out / path.stem, budget=args.budget)
        except Exception:
            if not args.keep_going:
                raise
            traceback.print_exc()
            failed.append(path.stem)
            continue
        print(f"[tutorials] {path.stem}: {timings[path.stem]['wall']:.1f} s wall, "
              f"{timings[path.stem]['cpu']:.1f} s CPU", file=sys.stderr, flush=True)
        record.write_text(json.dumps(timings, indent=2) + "\n")
    if failed:
        print(f"[tutorials] FAILED: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
