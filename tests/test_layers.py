"""Import direction (DESIGN.md): no library module imports an app, and fluidgan.data does not import
the generate app. Every import statement of every library module is read from its source (module
level and function-local alike), so a lazy import inside a function counts too."""
from __future__ import annotations

import ast
from pathlib import Path

import fluidgan

ROOT = Path(fluidgan.__file__).parent
APPS = {"fluidgan.generate", "fluidgan.train", "fluidgan.compare", "fluidgan.export", "fluidgan.simulate",
        "fluidgan.bench"}
# entry points and the suites the bench app runs: they sit above the library by design
ABOVE_LIBRARY = APPS | {"fluidgan.render.__main__", "fluidgan.plugins", "fluidgan.sweep"}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: Path) -> set[str]:
    """Absolute names of every module an `import` or `from ... import` in `path` names (a
    `from fluidgan import generate` counts as fluidgan.generate)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def library_modules() -> dict[str, Path]:
    mods = {module_name(p): p for p in ROOT.rglob("*.py")}
    return {n: p for n, p in mods.items()
            if n not in ABOVE_LIBRARY and not n.startswith("fluidgan.benchmarks")}


def test_library_modules_import_no_app():
    mods = library_modules()
    assert "fluidgan.data.source" in mods and "fluidgan.data.datamodule" in mods
    bad = {n: sorted(imported(p) & APPS) for n, p in mods.items() if imported(p) & APPS}
    assert not bad, f"library modules that import an app: {bad}"


def test_scanner_sees_function_local_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from fluidgan import generate\n    import fluidgan.train\n")
    assert {"fluidgan.generate", "fluidgan.train"} <= imported(f)


def test_generate_keeps_its_public_names():
    import fluidgan.data.fill as fill
    import fluidgan.data.source as source
    import fluidgan.generate as gen

    assert gen.SceneSource is source.SceneSource and gen.PairFactory is source.PairFactory
    assert gen.fill_cache is fill.fill_cache and gen.sample_keys is source.sample_keys
    assert gen.shard_range is source.shard_range and gen.cache_config is source.cache_config
