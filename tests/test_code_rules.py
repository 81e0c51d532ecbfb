"""Code rules checked on the ast of every tracker/**/*.py (issue 28).

- Every function is at most ``MAX_LINES`` lines, its decorators excluded and its docstring
  included (``end_lineno - lineno + 1``), except numba kernels: functions decorated with
  ``njit`` / ``jit`` (any decorator whose name contains "jit"), and the functions nested in them.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "tracker"
MODULES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)
MAX_LINES = 80
_FUNCS = (ast.FunctionDef, ast.AsyncFunctionDef)


def _decorator_name(dec: ast.expr) -> str:
    """``njit`` of ``@njit``, ``@njit(cache=True)``, ``@numba.njit(...)``; "" for anything else."""
    if isinstance(dec, ast.Call):
        dec = dec.func
    if isinstance(dec, ast.Attribute):
        return dec.attr
    if isinstance(dec, ast.Name):
        return dec.id
    return ""


def _is_kernel(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    return any("jit" in _decorator_name(d).lower() for d in fn.decorator_list)


def long_functions(tree: ast.AST, max_lines: int = MAX_LINES) -> list[tuple[str, int]]:
    """(qualified name, lines) of every function in ``tree`` longer than ``max_lines``, numba kernels
    (and what they nest) excepted."""
    out: list[tuple[str, int]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, _FUNCS):
                if _is_kernel(child):
                    continue
                name = prefix + child.name
                n = child.end_lineno - child.lineno + 1
                if n > max_lines:
                    out.append((name, n))
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(tree, "")
    return out


def _function(header: str, n_lines: int, indent: str = "") -> str:
    """Source of a function ``n_lines`` long (its ``def`` line included), indented by ``indent``."""
    body = "".join(f"{indent}    x{i} = {i}\n" for i in range(n_lines - 1))
    return f"{indent}{header}\n{body}"


def test_the_checker_exempts_numba_kernels_only():
    n = MAX_LINES + 1
    src = ("@njit(cache=True)\n" + _function("def kernel():", n)
           + "@numba.jit\n" + _function("def kernel2():", n)
           + _function("def plain():", n)
           + "class C:\n    @staticmethod\n" + _function("def method():", n, "    ")
           + _function("def short():", MAX_LINES))
    assert long_functions(ast.parse(src)) == [("plain", n), ("C.method", n)]


def test_every_function_outside_numba_kernels_is_at_most_80_lines():
    offenders = []
    for path in MODULES:
        rel = path.relative_to(ROOT).as_posix()
        for name, n in long_functions(ast.parse(path.read_text(encoding="utf-8"), filename=rel)):
            offenders.append(f"{rel}:{name} ({n} lines)")
    assert not offenders, (f"functions longer than {MAX_LINES} lines (split them into helpers, issue 28):\n"
                           + "\n".join(offenders))
