"""Every code block a reader sees on the docs site runs when pasted.

For each page with Python on it, the blocks it shows (its ```python fences, also inside
admonitions, with the tutorial sections they include) run in order in a fresh Python
process, in an empty folder that links the repository's examples/ and tests/ folders
as a reader's clone would have them (docs/run_tutorials.py: `shown_code`, `run_page`).
The budget is the tiny one: the same calls with their costs capped from outside the
shown code (2 NUTS chains of 30 draws, 200 Laplace draws, few PINN steps, few SBC sets),
so a NameError, a moved argument or a missing file fails here, while the numbers mean
nothing. One test per page, so the pages spread over the workers; about 4 CPU-minutes
in all on the shared 2-core machine, most of it compilation.
"""

import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs"))

import run_tutorials  # noqa: E402

PAGES = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").rglob("*.md")
               if run_tutorials.shown_code(p))


def test_the_pages_with_code_are_found():
    assert "docs/getting-started.md" in PAGES and "docs/how-to/own-data.md" in PAGES
    assert len(PAGES) >= 15


@pytest.fixture(scope="session")
def compilation_cache(tmp_path_factory):
    """One JAX compilation cache for every page's process (pages that fit the same kind
    of experiment, as the front page, Getting started and Calibrate your own data do,
    compile it once); the suite's own processes keep theirs off."""
    return tmp_path_factory.getbasetemp().parent / "pages-jax-cache"


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES)
def test_every_block_a_reader_sees_runs_when_pasted(page, tmp_path, compilation_cache):
    run = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "run_tutorials.py"), "--page", page,
         "--budget", "tiny", "--out", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
        env={**os.environ, "MPLBACKEND": "Agg",
             "JAX_COMPILATION_CACHE_DIR": str(compilation_cache)})
    assert run.returncode == 0, run.stderr[-3000:]


def test_shown_code_reads_fences_includes_and_admonitions(tmp_path, monkeypatch):
    script = tmp_path / "tutorial.py"
    script.write_text("import math\n"
                      "# --8<-- [start:first]\n"
                      "x = 2\n"
                      "# --8<-- [end:first]\n"
                      "# --8<-- [start:second]\n"
                      "print(x * 21)\n"
                      "# --8<-- [end:second]\n")
    monkeypatch.setattr(run_tutorials, "ROOT", tmp_path)
    page = tmp_path / "page.md"
    page.write_text(textwrap.dedent('''\
        Text, and a shell block that is not Python:

        ```bash
        make docs
        ```

        ```python
        --8<-- "tutorial.py:first"
        ```

        ??? example "Inside an admonition"

            ```python
            y = x + 1
            ```

        ```python title="with options"
        --8<-- "tutorial.py:second"
        print(y)
        ```
        '''))
    blocks = run_tutorials.shown_code(page)
    lines = [[line for line in b.splitlines() if line.strip()] for b in blocks]
    assert lines == [["x = 2"], ["y = x + 1"], ["print(x * 21)", "print(y)"]]
    # A block that uses a name no shown block defines fails, naming the page and block.
    page.write_text("```python\nprint(z)\n```\n")
    with pytest.raises(NameError) as info:
        run_tutorials.run_page(page, tmp_path / "out")
    assert "page.md (python block 1)" in str(info.traceback[-1].path)
    page.write_text('```python\n--8<-- "tutorial.py:third"\n```\n')
    with pytest.raises(ValueError, match="no section 'third'"):
        run_tutorials.shown_code(page)


def test_the_tiny_budget_caps_costs_and_restores_calib():
    import calib

    original = calib.fit
    with run_tutorials.tiny_budget():
        assert calib.fit is not original
        method = run_tutorials._tiny_method(calib.NUTS(num_samples=5000))
        assert isinstance(method, calib.NUTS) and (method.num_samples, method.num_chains) == (
            30, 2)
        assert run_tutorials._tiny_method(calib.MAP(num_draws=4000)).num_draws == 200
        staged = run_tutorials._tiny_method(calib.MAP(start=calib.PINN()))
        assert staged.start.adam_steps == 20 and staged.start.lbfgs_steps == 20
        assert run_tutorials._tiny_method("nuts").num_warmup == 30
        assert run_tutorials._tiny_method("pinn").lbfgs_steps == 20  # as calib reads it
        assert run_tutorials._tiny_method("map").num_draws == 200
    assert calib.fit is original


def test_the_tiny_budget_compiles_cheaply_without_dropping_a_users_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2 "
                                    "--xla_backend_optimization_level=2")
    run_tutorials.cheap_compilation()
    flags = os.environ["XLA_FLAGS"].split()
    assert "--xla_force_host_platform_device_count=2" in flags
    assert "--xla_backend_optimization_level=2" in flags  # the user's choice stands
    assert "--xla_llvm_disable_expensive_passes=true" in flags
    assert sum(f.startswith("--xla_backend_optimization_level") for f in flags) == 1
