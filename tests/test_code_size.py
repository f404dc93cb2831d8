"""Small functions: no function body in the package over 80 lines, and no public function with
more than 10 parameters (a config object reads better there)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "sb3_egonav"
MAX_LINES = 80
MAX_PARAMS = 10


def _functions():
    for path in sorted(ROOT.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                yield path.relative_to(ROOT.parent), node


def _body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    body = node.body
    doc = isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant)
    first = body[1] if doc and len(body) > 1 else body[0]
    return node.end_lineno - first.lineno + 1


def test_functions_are_short() -> None:
    long = [f"{p}:{n.lineno} {n.name} ({_body_lines(n)} lines)" for p, n in _functions() if _body_lines(n) > MAX_LINES]
    assert not long, f"functions over {MAX_LINES} lines:\n" + "\n".join(long)


def test_public_functions_take_few_parameters() -> None:
    many = []
    for p, n in _functions():
        args = [a.arg for a in n.args.posonlyargs + n.args.args + n.args.kwonlyargs if a.arg not in ("self", "cls")]
        if not n.name.startswith("_") and len(args) > MAX_PARAMS:
            many.append(f"{p}:{n.lineno} {n.name} ({len(args)} parameters)")
    assert not many, f"public functions with more than {MAX_PARAMS} parameters:\n" + "\n".join(many)
