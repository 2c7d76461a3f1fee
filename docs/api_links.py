"""Links from `calib.NAME` in inline code to that name's API entry (mkdocs-autorefs).

Used by docs/hooks.py on the guides' Markdown and by docs/griffe_units.py on the
docstrings the API pages render: `calib.MAP(num_draws=200)` becomes
[`calib.MAP(num_draws=200)`][calib.MAP], the target being the longest dotted prefix
that an API page documents (`::: calib.MAP`). Fenced code blocks, existing links and
names without an entry (private modules) are left as they are.
"""

from __future__ import annotations

import pathlib
import re

API_PAGES = pathlib.Path(__file__).resolve().parent / "reference" / "api"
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


