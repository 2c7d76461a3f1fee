"""Regenerate every study at one budget: `python studies/run_all.py --budget small
--out studies/results [--only table1 figures ...]`.

Each study runs in its own process and writes into its own subfolder of --out; a study
that fails is reported and the others still run. Separate processes matter: one process
compiling hundreds of programs exhausts the kernel's memory-map limit (LLVM "Unable to
allocate section memory"). The total wall time of each is printed and written to
run_all.md.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
if os.path.dirname(_HERE) not in sys.path:
    sys.path.insert(0, os.path.dirname(_HERE))

from studies import (  # noqa: E402
    _common,
    couette,
    dem,
    dem_gp,
    figures,
    incline,
    model_hierarchy,
    speed_accuracy,
    stability,
    table1,
)

# Cheapest first, so that a run cut short still leaves the quick studies behind.
STUDIES = {"model_hierarchy": model_hierarchy, "speed_accuracy": speed_accuracy,
           "stability": stability, "figures": figures, "table1": table1, "dem": dem,
           "dem_gp": dem_gp, "incline": incline,
           "couette": couette}
# Studies that write beside another's tables (their --out folder, by study name).
_FOLDER = {"dem_gp": "dem"}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", choices=_common.BUDGETS, default="small")
    p.add_argument("--out", default="studies/results")
    p.add_argument("--only", nargs="*", choices=list(STUDIES), default=None)
    args = p.parse_args(argv)
    rows = []
    for name in args.only or STUDIES:
        _common.say(f"run_all: {name} ({args.budget})")
        start = time.perf_counter()
        argv = ["--budget", args.budget, "--out",
                os.path.join(args.out, _FOLDER.get(name, name))]
        code = (f"import sys; sys.path.insert(0, {os.path.dirname(_HERE)!r}); "
                f"from studies import {name}; {name}.main({argv!r})")
        # One study's failure must not lose the others' results.
        done = subprocess.run([sys.executable, "-c", code], check=False)
        status = "ok" if done.returncode == 0 else f"failed (exit {done.returncode})"
        rows.append(dict(study=name, budget=args.budget,
                         seconds=time.perf_counter() - start, status=status))
        _common.write_table(args.out, "run_all", rows, title=f"run_all ({_common.machine()})")
    return rows


if __name__ == "__main__":
    main()
