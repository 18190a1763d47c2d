"""No function over MAX_LINES lines (issue 13): every def in fluidgan/ and datagen/, nested ones (a warp
kernel inside its factory) counted on their own and inside their parent, from the `def` line to the last
line of the body (decorators not counted). Scanned with ast; the allow-list below can only shrink."""
from __future__ import annotations

import ast
from pathlib import Path

import fluidgan

MAX_LINES = 80
REPO = Path(fluidgan.__file__).parent.parent
PACKAGES = ["fluidgan", "datagen"]

# "path::qualified name": functions allowed over MAX_LINES. An entry must still be over the limit
# (test_allow_list_only_shrinks), so a split function leaves the list with its split.
ALLOWED = {
    # frozen: the pre-grid implementation kept as it was for the speed comparison rows of
    # fluidgan/benchmarks/render.py (measure_speedup); splitting it would change what is compared
    "fluidgan/benchmarks/render_legacy.py::legacy_first_hit_exact",
    "fluidgan/benchmarks/render_legacy.py::legacy_trace_kernel",
    "fluidgan/benchmarks/render_legacy.py::legacy_trace_kernel.raytrace_kernel",
}


def function_lengths(source: str) -> dict[str, int]:
    """Qualified name ("outer.inner", "Class.method") -> lines from `def` to the end of the body."""
    out: dict[str, int] = {}

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = prefix + child.name
                if not isinstance(child, ast.ClassDef):
                    out[name] = child.end_lineno - child.lineno + 1
                visit(child, name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return out


def all_lengths() -> dict[str, int]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            for name, n in function_lengths(path.read_text()).items():
                out[f"{rel}::{name}"] = n
    return out


def test_line_count_against_hand_counted_source():
    src = ("import warp as wp\n"
           "@wp.func\n"                      # decorator: not counted
           "def outer(a: int):\n"            # 1
           "    '''doc'''\n"                 # 2
           "    def inner():\n"              # 3 (inner: 1)
           "        return 1\n"              # 4 (inner: 2)
           "\n"                              # 5
           "    return (a +\n"               # 6
           "            inner())\n"          # 7
           "class K:\n"
           "    async def m(self):\n"        # 1
           "        pass\n")                 # 2
    assert function_lengths(src) == {"outer": 7, "outer.inner": 2, "K.m": 2}


def test_no_function_over_the_limit():
    long = {k: n for k, n in all_lengths().items() if n > MAX_LINES and k not in ALLOWED}
    assert not long, f"functions over {MAX_LINES} lines (split them into named helpers): {long}"


def test_allow_list_only_shrinks():
    lengths = all_lengths()
    stale = sorted(k for k in ALLOWED if lengths.get(k, 0) <= MAX_LINES)
    assert not stale, f"no longer over {MAX_LINES} lines (or gone): remove from ALLOWED: {stale}"
