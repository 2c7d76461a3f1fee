"""Run the tutorials (docs/tutorials/*.py) and record what each of their sections prints.

A tutorial is a plain Python script that a reader can run as it is
(`python docs/tutorials/own_data.py`). Comment lines `# --8<-- [start:NAME]` and
`# --8<-- [end:NAME]` mark the sections the pages show: pymdownx.snippets includes a
section's code by name (`--8<-- "docs/tutorials/own_data.py:fit"`), and this runner
executes the script piece by piece, in one namespace, and writes what each piece
printed to OUT/<tutorial>/<NAME>.txt, where the page includes it as the output below
the code. Code between an end marker and the next start marker belongs to the section
before it. The figures a tutorial saves go to the folder named by
NGF_CALIB_TUTORIAL_OUT (OUT/<tutorial>/), and the budget is NGF_CALIB_TUTORIAL_BUDGET:
"docs" (the default: the numbers the pages show) or "tiny" (tests/test_docs.py: the
same code in seconds, numbers meaningless).

`make docs` runs every tutorial in one process (a design compiled by one tutorial is
reused by the next), then builds the site. A tutorial that raises stops the run with
its traceback: a broken example never reaches the site.

    python docs/run_tutorials.py --out build/docs-tutorials [--budget tiny] [NAME ...]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import pathlib
import re
import sys
import time
import traceback

TUTORIALS = pathlib.Path(__file__).resolve().parent / "tutorials"
ROOT = TUTORIALS.parent.parent
# The order the pages are read in; a tutorial missing here runs after these.
ORDER = ("forward", "own_data", "diagnostics", "joint", "transient", "noise_slip_walls",
         "pinn_route", "particle_data", "couette", "incline", "design")

_MARKER = re.compile(r"^\s*#\s*--8<--\s*\[(start|end):([\w-]+)\]\s*$")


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


def run_tutorial(path, out_dir, *, budget="docs") -> dict:
    """Run one tutorial section by section; return its CPU and wall seconds.

    Writes OUT/<NAME>.txt per section (what it printed) and OUT/.done when it finished.
    Raises whatever the tutorial raises.
    """
    path = pathlib.Path(path)
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.txt"):
        old.unlink()
    (out_dir / ".done").unlink(missing_ok=True)
    saved = {k: os.environ.get(k) for k in ("NGF_CALIB_TUTORIAL_OUT",
                                            "NGF_CALIB_TUTORIAL_BUDGET", "MPLBACKEND")}
    os.environ["NGF_CALIB_TUTORIAL_OUT"] = str(out_dir)
    os.environ["NGF_CALIB_TUTORIAL_BUDGET"] = budget
    os.environ.setdefault("MPLBACKEND", "Agg")  # figures are saved, never shown
    namespace = {"__name__": "__main__", "__file__": str(path)}
    cpu, wall = time.process_time(), time.perf_counter()
    per_section = {}
    cwd = os.getcwd()
    try:
        os.chdir(ROOT)  # tutorials read the repository's files (examples/...) from here
        for name, code in sections(path.read_text()):
            buffer = io.StringIO()
            started = time.process_time()
            with contextlib.redirect_stdout(buffer):
                exec(compile(code, str(path), "exec"), namespace)
            per_section[name] = round(time.process_time() - started, 2)
            if name != "_setup":
                (out_dir / f"{name}.txt").write_text(buffer.getvalue().rstrip() + "\n")
    finally:
        os.chdir(cwd)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        import matplotlib.pyplot as plt

        plt.close("all")
    seconds = {"cpu": time.process_time() - cpu, "wall": time.perf_counter() - wall,
               "sections_cpu": per_section}
    (out_dir / ".done").write_text(json.dumps(seconds) + "\n")
    return seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="tutorials to run (default: all)")
    parser.add_argument("--out", default="build/docs-tutorials", help="output folder")
    parser.add_argument("--budget", choices=["docs", "tiny"], default="docs")
    parser.add_argument("--keep-going", action="store_true",
                        help="run the other tutorials after one fails (exit 1 at the end)")
    args = parser.parse_args(argv)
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
