"""MkDocs hooks: the files the pages show from outside docs/, API links, figure links.

* The tutorials' outputs (figures, recorded text), which docs/run_tutorials.py writes to
  build/docs-tutorials/<tutorial>/ before the build, appear as tutorials/<tutorial>/...
  beside the scripts themselves (docs/tutorials/*.py, copied as downloads).
* The committed figures of the studies and benchmarks (studies/results/**/*.png,
  benchmarks/results/**/*.png) appear under the same paths, so the studies README's own
  relative image links work when docs/studies/index.md includes it.

A tutorial without a finished output folder stops the build: run `make docs` (which
runs the tutorials first), never a site with holes in it.

* Every `calib.NAME` (or `pinn.NAME`) in inline code on a guide page becomes a link to
  its API entry (mkdocs-autorefs resolves the identifier), so a guide's names lead to
  their reference: the longest dotted prefix that an API page documents (`::: NAME`) is
  the target, so `calib.MAP(num_draws=200)` links to `calib.MAP`. Code blocks, existing
  links and the API pages themselves are left alone.
* Every figure becomes a link to its own file: a click shows a wide figure (design
  rankings, trace plots) at full size.
"""

from __future__ import annotations

import pathlib
import re
import sys

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from api_links import documented_names, link_api_names  # noqa: E402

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


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri.startswith("reference/api/"):
        return markdown
    return link_api_names(markdown, documented_names())


# An <img> not already inside a link (Material renders Markdown images as bare <img>).
_BARE_IMAGE = re.compile(r'(<a\b[^>]*>\s*)?(<img\b[^>]*\bsrc="([^"]+)"[^>]*>)')


def on_page_content(html, page, config, files):
    def wrap(match):
        if match.group(1):  # already a link: leave it
            return match.group(0)
        src = match.group(3)
        if src.startswith(("http:", "https:", "data:")) or not src.endswith(".png"):
            return match.group(0)
        return f'<a class="figure-link" href="{src}">{match.group(2)}</a>'
    return _BARE_IMAGE.sub(wrap, html)
