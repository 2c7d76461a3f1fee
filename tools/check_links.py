"""Check every link of a built static site: each href and src of every HTML page must
name a file of the site, and each #fragment an id (or a named anchor) of its page.

`mkdocs build --strict` already refuses Markdown links to missing pages; this checks
what it cannot see: the built HTML itself (theme links, generated API pages, images the
hook added, anchors of headings in other pages, links written as raw HTML). Links to
other sites (http:, https:, mailto:, ...) are counted, not fetched: the machines that
build the site have no network. Standard library only (html.parser).

    python tools/check_links.py site        # exit 1 and a list when a link is broken
"""

from __future__ import annotations

import argparse
import html.parser
import pathlib
import sys
import urllib.parse

_LINK_ATTRIBUTES = {"href", "src"}
# Elements whose href/src the browser fetches or follows (not <base>, <meta>, ...).
_LINK_TAGS = {"a", "img", "link", "script", "source", "iframe", "image", "use"}


class _Page(html.parser.HTMLParser):
    """The links and the ids of one HTML page."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.links: list[tuple[int, str]] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if value is None:
                continue
            if name == "id" or (tag == "a" and name == "name"):
                self.ids.add(value)
            elif name in _LINK_ATTRIBUTES and tag in _LINK_TAGS:
                self.links.append((self.getpos()[0], value))
            elif tag in ("image", "use") and name == "xlink:href":
                self.links.append((self.getpos()[0], value))


def _parse(path: pathlib.Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8", errors="replace"))
    return page


def check_site(site) -> tuple[list[str], dict]:
    """Return (broken links as "page:line: link (why)", counts)."""
    site = pathlib.Path(site).resolve()
    if not site.is_dir():
        raise FileNotFoundError(f"no built site at {site}")
    pages = sorted(site.rglob("*.html"))
    parsed = {p: _parse(p) for p in pages}
    broken, counts = [], {"pages": len(pages), "internal": 0, "external": 0, "anchors": 0}
    for page, content in parsed.items():
        where = page.relative_to(site).as_posix()
        for line, link in content.links:
            parts = urllib.parse.urlsplit(link)
            if parts.scheme or parts.netloc:
                if parts.scheme not in ("http", "https", "mailto", "data", "javascript"):
                    broken.append(f"{where}:{line}: {link} (unknown scheme)")
                counts["external"] += 1
                continue
            counts["internal"] += 1
            target = page
            if parts.path:
                path = urllib.parse.unquote(parts.path)
                target = (site / path.lstrip("/")) if path.startswith("/") else (
                    page.parent / path)
                target = target.resolve()
                if target.is_dir():
                    target = target / "index.html"
                if site not in target.parents and target != site:
                    broken.append(f"{where}:{line}: {link} (outside the site)")
                    continue
                if not target.is_file():
                    broken.append(f"{where}:{line}: {link} (no such file)")
                    continue
            fragment = urllib.parse.unquote(parts.fragment)
            if fragment and target.suffix == ".html":
                counts["anchors"] += 1
                ids = parsed[target].ids if target in parsed else _parse(target).ids
                if fragment not in ids:
                    broken.append(f"{where}:{line}: {link} (no id {fragment!r} in "
                                  f"{target.relative_to(site).as_posix()})")
    return broken, counts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("site", nargs="?", default="site", help="the built site (site/)")
    args = parser.parse_args(argv)
    broken, counts = check_site(args.site)
    print(f"check_links: {counts['pages']} pages, {counts['internal']} internal links "
          f"({counts['anchors']} with anchors), {counts['external']} external (not "
          f"fetched): {len(broken)} broken")
    for line in broken:
        print("  " + line)
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
