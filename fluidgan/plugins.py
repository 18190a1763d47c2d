"""List the installed scene generators (entry-point group ``fluidgan.generators``).

    python -m fluidgan.plugins              # table: name, entry point, distribution, summary
    python -m fluidgan.plugins dam_break    # the full docstring (parameter table) of one generator

A third-party package adds a scene by declaring, in its pyproject.toml,
``[project.entry-points."fluidgan.generators"] my_scene = "mypkg.scenes:MyScene"``.
"""
from __future__ import annotations

import argparse
import inspect
import sys

from rich.console import Console
from rich.table import Table

from fluidgan.data.generator import ENTRY_POINT_GROUP, UnknownGenerator, load_generator_class, registered_generators


def summary(cls) -> str:
    """First line of a class docstring ("" when it has none)."""
    doc = inspect.getdoc(cls) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def generator_table() -> Table:
    """A rich Table of every registered generator; a plugin that fails to import shows its error
    in the summary column instead of hiding the others."""
    table = Table(title=f"scene generators ({ENTRY_POINT_GROUP})")
    for col in ("name", "entry point", "distribution", "summary"):
        table.add_column(col, overflow="fold")
    for e in registered_generators():
        try:
            text = summary(load_generator_class(e.name))
        except Exception as err:  # report, do not hide, a broken plugin
            text = f"[red]failed to load: {type(err).__name__}: {err}[/red]"
        table.add_row(e.name, e.value, e.distribution, text)
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fluidgan.plugins", description=__doc__.splitlines()[0])
    parser.add_argument("name", nargs="?", help="show the full docstring of this generator")
    args = parser.parse_args(argv)
    console = Console(width=max(Console().width, 120))
    if args.name is None:
        try:
            console.print(generator_table())
        except ValueError as err:  # two distributions claim one name
            Console(stderr=True, width=console.width).print(f"[red]{err}[/red]", highlight=False)
            return 2
        return 0
    try:
        cls = load_generator_class(args.name)
    except UnknownGenerator as err:
        console.print(f"[red]{err}[/red]")
        return 2
    console.print(f"[bold]{args.name}[/bold]  ({cls.__module__}.{cls.__qualname__})\n")
    console.print(inspect.getdoc(cls) or "(no docstring)", markup=False, highlight=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
