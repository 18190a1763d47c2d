"""Imports sit at module level (issue 13 s.1); a function-local import is an optional or heavy lazy import and
says why in a comment: on its own line(s), or on the line just above the run of import statements it opens.
Scanned with ast over every module of the package."""
from __future__ import annotations

import ast
import io
import tokenize
from pathlib import Path

import pytest

import fluidgan

ROOT = Path(fluidgan.__file__).parent
MODULES = sorted(p.relative_to(ROOT).as_posix() for p in ROOT.rglob("*.py"))


def comment_lines(source: str) -> set[int]:
    return {tok.start[0] for tok in tokenize.generate_tokens(io.StringIO(source).readline)
            if tok.type == tokenize.COMMENT}


def unexplained_local_imports(source: str) -> list[str]:
    """'line: statement' of every import inside a function with no reason comment."""
    comments, lines, out = comment_lines(source), source.splitlines(), []
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            for field in ("body", "orelse", "finalbody", "handlers"):
                block = getattr(node, field, None)
                if not isinstance(block, list):
                    continue
                reason = False  # the comment above the current run of imports
                previous_import = False
                for stmt in block:
                    if not isinstance(stmt, (ast.Import, ast.ImportFrom)):
                        previous_import = False
                        continue
                    above = stmt.lineno - 1 in comments and lines[stmt.lineno - 2].lstrip().startswith("#")
                    reason = above or (reason and previous_import)
                    own = any(k in comments for k in range(stmt.lineno, stmt.end_lineno + 1))
                    if not (own or reason):
                        out.append(f"{stmt.lineno}: {ast.unparse(stmt)}")
                    previous_import = True
    return out


def test_the_scan_covers_the_package():
    """Every subpackage is globbed, __init__ and __main__ files included."""
    assert {"__init__.py", "pretrained.py", "data/cache.py", "models/common.py", "render/__main__.py",
            "sim/solver.py", "benchmarks/render_legacy.py"} <= set(MODULES)


def test_the_scan_finds_what_it_should():
    src = ("def f():\n    import a\n    # lazy: heavy\n    import b\n\n    import c\n    x = 1\n"
           "    import d  # optional\n    if x:\n        import e\n")
    assert unexplained_local_imports(src) == ["2: import a", "10: import e"]


@pytest.mark.parametrize("name", MODULES)
def test_no_unexplained_function_local_import(name):
    assert unexplained_local_imports((ROOT / name).read_text()) == []
