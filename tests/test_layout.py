"""Layout rules of the code that a test can check cheaply (the source's syntax tree, no JAX).

Issue 14: no function under mjxgp/ is longer than about 80 lines unless its docstring says why.
The reason follows the marker ``Long:`` in the docstring, e.g. ``Long: one template of the whole
generated file, which reads best whole.``"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "mjxgp"
MAX_LINES = 80  # def line to last line, docstring and comments included
MARKER = "Long:"


def _functions() -> list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    """(file relative to the repository, function) of every def under mjxgp/, nested included."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        rel = str(path.relative_to(PACKAGE.parent))
        out += [
            (rel, n)
            for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)
        ]
    return out


def _reason(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> str:
    """The words after the marker in the function's docstring ("" if none)."""
    doc = ast.get_docstring(fn) or ""
    return doc.partition(MARKER)[2].strip() if MARKER in doc else ""


def test_no_long_function_without_a_reason() -> None:
    long = []
    for rel, fn in _functions():
        n = fn.end_lineno - fn.lineno + 1
        if n > MAX_LINES and len(_reason(fn).split()) < 3:  # a reason, not just the marker
            long.append(f"{rel}:{fn.lineno} {fn.name}: {n} lines")
    assert not long, (
        f"longer than {MAX_LINES} lines; cut into named parts, or say why after "
        f"'{MARKER}' in the docstring:\n  " + "\n  ".join(long)
    )


def test_the_rule_sees_long_functions() -> None:
    """The checker counts what it should: the longest function is found, and a marked one
    passes only with its reason."""
    sizes = {(rel, fn.name): fn.end_lineno - fn.lineno + 1 for rel, fn in _functions()}
    assert max(sizes.values()) > MAX_LINES  # the code templates, marked
    src = 'def f():\n    """Long: a reason given here."""\n' + "    x = 1\n" * 90
    fn = ast.parse(src).body[0]
    assert _reason(fn) == "a reason given here."
    assert _reason(ast.parse("def g():\n    'no marker'\n").body[0]) == ""
