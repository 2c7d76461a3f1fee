"""The house's rules that no linter in `make lint` states (the floors themselves are
import-linter's `layers` contract in pyproject.toml):

* no function-level import of calib's own modules: every dependency between floors is
  visible at the top of a file;
* no import of another module's private names (a leading underscore): what a floor
  offers the floors above is named without one.
"""

import ast
import pathlib

import calib

PACKAGE = pathlib.Path(calib.__file__).resolve().parent
def _own(node: ast.ImportFrom | ast.Import) -> bool:
    if isinstance(node, ast.ImportFrom):
        return node.level > 0 or (node.module or "").split(".")[0] == "calib"
    return any(alias.name.split(".")[0] == "calib" for alias in node.names)


def _imports(path):
    tree = ast.parse(path.read_text())
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom) and _own(node):
            yield node, id(node) in top or _under_type_checking(tree, node)


def _under_type_checking(tree, target) -> bool:
    for node in tree.body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            if any(child is target for child in ast.walk(node)):
                return True
    return False


def test_no_function_level_imports_of_calib():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node, at_top in _imports(path):
            if not at_top:
                found.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert not found, f"function-level imports of calib's modules: {found}"


def test_no_imports_of_private_names():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node, _ in _imports(path):
            if isinstance(node, ast.ImportFrom):
                private = [a.name for a in node.names if a.name.startswith("_")]
                if private:
                    found.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {private}")
    assert not found, f"imports of other modules' private names: {found}"


def test_the_checks_can_fail(tmp_path):
    """Both rules catch a file built to break them."""
    bad = tmp_path / "bad.py"
    bad.write_text("from ._forward.steady import _private\n\ndef f():\n"
                   "    from .._solve import solve\n    return solve\n")
    nodes = list(_imports(bad))
    assert [at_top for _, at_top in nodes] == [True, False]
    assert nodes[0][0].names[0].name.startswith("_")
