"""Static checks on the tree: no test imports conftest (shared helpers live in tests/helpers.py),
and every exception class ctrljax defines is raised somewhere (no dead error types)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _trees(folder):
    return {p: ast.parse(p.read_text()) for p in sorted((ROOT / folder).rglob("*.py"))}


def test_no_test_imports_conftest():
    for path, tree in _trees("tests").items():
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.split(".")[-1] == "conftest" for n in names), f"{path.name}:{node.lineno} imports conftest"


def test_every_exception_class_is_raised():
    trees = _trees("ctrljax")
    defined = {
        node.name: path.name
        for path, tree in trees.items()
        for node in ast.walk(tree)
        if isinstance(node, ast.ClassDef)
        and any(isinstance(b, ast.Name) and (b.id.endswith("Error") or b.id.endswith("Exception")) for b in node.bases)
    }
    raised = set()
    for tree in trees.values():
        for node in ast.walk(tree):
            if isinstance(node, ast.Raise) and node.exc is not None:
                exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
                if isinstance(exc, ast.Name):
                    raised.add(exc.id)
    assert defined, "no exception classes found: the check is not looking at the package"
    never = {name: where for name, where in defined.items() if name not in raised}
    assert not never, f"exception classes defined but never raised: {never}"
