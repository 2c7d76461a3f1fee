"""The docs site's examples and its link checker (numpyro's test_examples.py pattern).

Every tutorial in docs/tutorials/ runs here at the tiny budget (docs/run_tutorials.py's
`tiny_budget`: the same calls, few draws or training steps), through the runner the docs
build uses, so a broken example fails the suite (tests/test_pages.py runs what each page
shows, the same code as a reader pastes it). A fit's cost is its compilation (tens
of CPU-seconds per design on these machines), and CI (`make test`) already runs every
page's shown code (tests/test_pages.py), so these runs through the docs build's own
runner, which also check that every section's output and every figure a page shows is
written, are `full_studies` smoke runs (`make test-all`; `make docs` runs them all at
their real budgets). The pages' includes are checked
against the tutorials' sections without building the site, and the link checker
against a small site with known broken links.
"""

import json
import pathlib
import re
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs"))
sys.path.insert(0, str(ROOT / "tools"))

import api_links  # noqa: E402
import check_links  # noqa: E402
import griffe_units  # noqa: E402
import hooks  # noqa: E402
import run_tutorials  # noqa: E402

TUTORIALS = {p.stem: p for p in run_tutorials.tutorials()}
# One design between them (one shear scene, 20 heights, A only): the second compiles
# nothing. Measured on the shared 2-core machine: 57 + 11 CPU-seconds.
IN_CI = ("own_data", "diagnostics")


def _check_outputs(name, out):
    """Every section recorded, the run finished, and the figures its pages show exist."""
    assert (out / ".done").is_file(), name
    sections = [s for s, _ in run_tutorials.sections(TUTORIALS[name].read_text())
                if s != "_setup"]
    for section in sections:
        assert (out / f"{section}.txt").is_file(), (name, section)
    pages = "\n".join(p.read_text() for p in (ROOT / "docs").rglob("*.md"))
    for png in re.findall(rf"tutorials/{name}/([\w/.-]+\.png)", pages):
        path = out / png
        assert path.is_file() and path.stat().st_size > 1000, (name, png)


@pytest.mark.slow
@pytest.mark.full_studies
def test_tutorials_sharing_one_design(tmp_path):
    seconds = {}
    for name in IN_CI:
        seconds[name] = run_tutorials.run_tutorial(TUTORIALS[name], tmp_path / name,
                                                   budget="tiny")
        _check_outputs(name, tmp_path / name)
    # The tiny budget still fits: the recorded output holds the summary's row of A.
    assert re.search(r"^A\s", (tmp_path / "own_data" / "fit.txt").read_text(), re.M)
    assert "flagged: True" in (tmp_path / "diagnostics" / "misfit.txt").read_text()
    print(json.dumps(seconds))


@pytest.mark.slow
@pytest.mark.full_studies
@pytest.mark.parametrize("name", sorted(set(TUTORIALS) - set(IN_CI)))
def test_tutorial(name, tmp_path):
    run_tutorials.run_tutorial(TUTORIALS[name], tmp_path / name, budget="tiny")
    _check_outputs(name, tmp_path / name)


def test_pages_include_existing_sections():
    """Each `--8<-- "docs/tutorials/X.py:NAME"` of a page names a section of X, each
    recorded output `build/docs-tutorials/X/NAME.txt` one of X's sections, and each
    tutorial is on some page."""
    used = set()
    for page in (ROOT / "docs").rglob("*.md"):
        text = page.read_text()
        for script, section in re.findall(r'--8<-- "docs/tutorials/(\w+)\.py:([\w-]+)"', text):
            assert script in TUTORIALS, (page.name, script)
            names = {s for s, _ in run_tutorials.sections(TUTORIALS[script].read_text())}
            assert section in names, (page.name, script, section)
            used.add(script)
        for script, section in re.findall(r'--8<-- "build/docs-tutorials/(\w+)/([\w-]+)\.txt"',
                                          text):
            names = {s for s, _ in run_tutorials.sections(TUTORIALS[script].read_text())}
            assert section in names, (page.name, script, section)
    assert used == set(TUTORIALS)


def test_runner_records_sections_and_fails_on_a_broken_example(tmp_path):
    script = tmp_path / "toy.py"
    script.write_text("x = 2\n"
                      "# --8<-- [start:first]\n"
                      "print('x is', x)\n"
                      "# --8<-- [end:first]\n"
                      "# --8<-- [start:second]\n"
                      "print(x * 21)\n"
                      "# --8<-- [end:second]\n")
    run_tutorials.run_tutorial(script, tmp_path / "out")
    assert (tmp_path / "out" / "first.txt").read_text() == "x is 2\n"
    assert (tmp_path / "out" / "second.txt").read_text() == "42\n"
    broken = tmp_path / "broken.py"
    broken.write_text("# --8<-- [start:one]\nprint('fine')\n# --8<-- [end:one]\n"
                      "# --8<-- [start:two]\ncalib_fit_that_was_renamed()\n")
    with pytest.raises(NameError) as info:
        run_tutorials.run_tutorial(broken, tmp_path / "broken")
    # The traceback points at the script's own line, and the run is not marked done.
    assert info.traceback[-1].lineno + 1 == 5
    assert not (tmp_path / "broken" / ".done").exists()


def test_link_checker_reports_each_broken_link(tmp_path):
    site = tmp_path / "site"
    (site / "sub").mkdir(parents=True)
    (site / "img.png").write_bytes(b"png")
    (site / "b.html").write_text('<h2 id="here">B</h2><a name="old"></a>')
    (site / "sub" / "index.html").write_text("<p>index</p>")
    (site / "a.html").write_text(
        '<a href="b.html">ok</a> <a href="b.html#here">ok</a> <a href="b.html#old">ok</a>\n'
        '<a href="#top">self</a> <span id="top"></span> <a href="sub/">dir</a>\n'
        '<img src="img.png"> <a href="https://example.org/x">external</a>\n'
        '<a href="missing.html">bad</a>\n'
        '<a href="b.html#nowhere">bad anchor</a>\n'
        '<img src="figures/none.png">\n'
        '<a href="../outside.html">outside</a>\n')
    broken, counts = check_links.check_site(site)
    assert [b.split(": ", 1)[1] for b in broken] == [
        "missing.html (no such file)",
        "b.html#nowhere (no id 'nowhere' in b.html)",
        "figures/none.png (no such file)",
        "../outside.html (outside the site)",
    ]
    assert all(b.startswith("a.html:") for b in broken)
    assert counts["external"] == 1 and counts["pages"] == 3
    assert check_links.main([str(site)]) == 1


def test_calib_names_in_inline_code_link_to_their_api_entries():
    names = {"calib.fit", "calib.MAP", "calib.Fit"}
    text = ("Use `calib.fit(data)` with `calib.MAP(num_draws=3)`; `calib.Fit.summary` is a "
            "method; [`calib.fit`][calib.fit] is linked already; `calib._inference.priors` "
            "has no page; `fit.plot()` is no calib name.\n"
            "```python\nfit = calib.fit(data)  # `calib.fit` in a fence\n```\n")
    assert api_links.link_api_names(text, names) == (
        "Use [`calib.fit(data)`][calib.fit] with [`calib.MAP(num_draws=3)`][calib.MAP]; "
        "[`calib.Fit.summary`][calib.Fit] is a method; [`calib.fit`][calib.fit] is linked "
        "already; `calib._inference.priors` has no page; `fit.plot()` is no calib name.\n"
        "```python\nfit = calib.fit(data)  # `calib.fit` in a fence\n```\n")
    # The API pages' own entries are what it links to.
    assert {"calib.fit", "calib.Fit", "calib.Shear", "pinn.MLP"} <= api_links.documented_names()


def test_each_figure_links_to_its_own_file():
    html = ('<p><img alt="a" src="tutorials/x/design.png" /></p>'
            '<a href="how-to/design.html"><img src="thumb.png"></a>'
            '<img src="https://example.org/y.png"><img src="logo.svg">')
    assert hooks.on_page_content(html, None, None, None) == (
        '<p><a class="figure-link" href="tutorials/x/design.png"><img alt="a" '
        'src="tutorials/x/design.png" /></a></p>'
        '<a href="how-to/design.html"><img src="thumb.png"></a>'
        '<img src="https://example.org/y.png"><img src="logo.svg">')


def test_api_signatures_leave_out_private_parameters(tmp_path):
    import griffe

    (tmp_path / "toy.py").write_text("def fit(data, *, seed=0, _loo=None, **moved):\n"
                                     "    pass\n\n\n"
                                     "def plot(path, **options):\n    pass\n")
    module = griffe.load("toy", search_paths=[str(tmp_path)],
                         extensions=griffe.load_extensions(griffe_units.PublicSignatures))
    assert [p.name for p in module["fit"].parameters] == ["data", "seed"]
    assert [p.name for p in module["plot"].parameters] == ["path", "options"]


def test_a_relative_compilation_cache_folder_is_made_absolute(tmp_path, monkeypatch):
    """`make docs-quick` passes build/jax-cache, relative; the tutorials run in folders of
    their own, so the runner makes it absolute from where it started (an absolute one
    and none are left as they are)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "build/jax-cache")
    run_tutorials.absolute_cache_folder()
    assert run_tutorials.os.environ["JAX_COMPILATION_CACHE_DIR"] == str(
        tmp_path / "build" / "jax-cache")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/elsewhere/cache")
    run_tutorials.absolute_cache_folder()
    assert run_tutorials.os.environ["JAX_COMPILATION_CACHE_DIR"] == "/elsewhere/cache"
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    run_tutorials.absolute_cache_folder()
    assert "JAX_COMPILATION_CACHE_DIR" not in run_tutorials.os.environ
