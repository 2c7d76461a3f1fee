"""MkDocs hook: bring the files the pages show from outside docs/ into the site.

* The tutorials' outputs (figures, recorded text), which docs/run_tutorials.py writes to
  build/docs-tutorials/<tutorial>/ before the build, appear as tutorials/<tutorial>/...
  beside the scripts themselves (docs/tutorials/*.py, copied as downloads).
* The committed figures of the studies and benchmarks (studies/results/**/*.png,
  benchmarks/results/**/*.png) appear under the same paths, so the studies README's own
  relative image links work when docs/studies/index.md includes it.

A tutorial without a finished output folder stops the build: run `make docs` (which
runs the tutorials first), never a site with holes in it.
"""

from __future__ import annotations

import pathlib

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

ROOT = pathlib.Path(__file__).resolve().parent.parent
TUTORIAL_OUT = ROOT / "build" / "docs-tutorials"
RESULTS = ("studies/results", "benchmarks/results")


def on_files(files, config):
    for script in sorted((ROOT / "docs" / "tutorials").glob("*.py")):
        if script.stem.startswith("_"):
            continue
        out = TUTORIAL_OUT / script.stem
        if not (out / ".done").is_file():
            raise PluginError(f"tutorial {script.stem}: no finished outputs in {out}; run "
                              "`make docs` (it runs docs/run_tutorials.py first)")
        for path in sorted(out.rglob("*.png")):
            uri = f"tutorials/{script.stem}/{path.relative_to(out).as_posix()}"
            files.append(File.generated(config, uri, abs_src_path=str(path)))
    for folder in RESULTS:
        for path in sorted((ROOT / folder).rglob("*.png")):
            uri = path.relative_to(ROOT).as_posix()
            files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files
