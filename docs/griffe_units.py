"""Griffe extensions for the API pages: units in brackets, no private parameters, links.

The docstrings write units and ranges in square brackets, and sometimes one after the
other ("heights in [0, H] [m]"). Markdown reads `[0, H] [m]` as a reference-style link
to a target "m", which mkdocs-autorefs then reports as a missing cross-reference. Here a
bracket that follows a closing bracket (outside code spans) is escaped, so it renders as
written. Loaded by mkdocs.yml (mkdocstrings' `extensions` option); nothing else uses it.

`PublicSignatures` drops from the shown signatures the parameters a caller never
passes: names starting with an underscore (internal hooks) and the catch-all `**moved`
of `calib.fit`, which exists only to name the new place of an argument that moved.
`ApiLinks` links the `calib.NAME`s of the docstrings to their entries (api_links.py).
"""

from __future__ import annotations

import pathlib
import re
import sys

import griffe

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from api_links import documented_names, link_api_names  # noqa: E402

_PAIR = re.compile(r"\]( ?)\[")


def escape_bracket_pairs(text: str) -> str:
    """`] [` -> `] \\[` outside backtick code spans."""
    parts = text.split("`")
    parts[::2] = [_PAIR.sub(r"]\1\\[", p) for p in parts[::2]]  # even parts: not code
    return "`".join(parts)


class UnitBrackets(griffe.Extension):
    def on_object(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = escape_bracket_pairs(obj.docstring.value)


def _private(parameter) -> bool:
    return parameter.name.startswith("_") or (
        parameter.kind is griffe.ParameterKind.var_keyword and parameter.name == "moved")


class PublicSignatures(griffe.Extension):
    def on_object(self, *, obj, **kwargs) -> None:
        if obj.is_function:
            for parameter in [p for p in obj.parameters if _private(p)]:
                del obj.parameters[parameter.name]


class ApiLinks(griffe.Extension):
    """`calib.NAME` in a docstring's inline code links to its API entry (api_links)."""

    def __init__(self):
        super().__init__()
        self.names = documented_names()

    def on_object(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = link_api_names(obj.docstring.value, self.names)
