"""The package's own import rules, read from its source: no module imports another's private names.

(The layer order itself is import-linter's contract in pyproject.toml, run by .ci/run.)
"""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "flexmold_jax"


def _private_imports(path: Path, root: Path = PACKAGE.parent):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level > 0 or (node.module or "").startswith("flexmold_jax")):
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    yield f"{path.relative_to(root)}:{node.lineno}: {alias.name}"


def test_no_module_imports_another_modules_private_names():
    found = [hit for path in sorted(PACKAGE.rglob("*.py")) for hit in _private_imports(path)]
    assert found == []


def test_the_check_sees_a_private_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from .solve.linear import _cholmod\nfrom .mesh import Mesh\n")
    assert [h.split(": ")[1] for h in _private_imports(bad, tmp_path)] == ["_cholmod"]
