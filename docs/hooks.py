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


API_PAGES = ROOT / "docs" / "reference" / "api"
_DOCUMENTED = re.compile(r"^::: ((?:calib|pinn)(?:\.\w+)*)\s*$", re.M)
# Inline code starting with a dotted calib/pinn name, not already the text of a link.
_NAME_IN_CODE = re.compile(r"(?<![\[`])`((?:calib|pinn)(?:\.\w+)+)([^`\n]*)`(?!\]|`)")
_FENCE = re.compile(r"^( *)(```|~~~).*?^\1\2[ \t]*$", re.M | re.S)


def documented_names() -> set[str]:
    """The identifiers the API pages document (`::: calib.fit`, ...)."""
    return {name for page in API_PAGES.glob("*.md")
            for name in _DOCUMENTED.findall(page.read_text())}


def link_api_names(markdown: str, names: set[str]) -> str:
    """`calib.X...` in inline code outside fenced blocks -> a link to the API entry of its
    longest documented prefix (`[`calib.X...`][calib.X]`); names without one unchanged."""
    def link(match):
        parts = match.group(1).split(".")
        for end in range(len(parts), 1, -1):
            target = ".".join(parts[:end])
            if target in names:
                return f"[{match.group(0)}][{target}]"
        return match.group(0)

    pieces, last = [], 0
    for fence in _FENCE.finditer(markdown):
        pieces.append(_NAME_IN_CODE.sub(link, markdown[last:fence.start()]))
        pieces.append(fence.group(0))
        last = fence.end()
    pieces.append(_NAME_IN_CODE.sub(link, markdown[last:]))
    return "".join(pieces)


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
