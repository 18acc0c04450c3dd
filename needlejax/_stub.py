"""A package's public names, listed once in its `__init__.pyi` as `from .x import y as y`
lines, which its `__init__.py` loads on first use (PEP 562) and which type checkers and the
docs read as its interface. Standard library only: the command line reads `runs`' list
before JAX is imported."""

import ast
from pathlib import Path


def read_stub(path: str | Path) -> dict[str, tuple[str, str]]:
    """`name -> (module, attribute)` from the `from .x import y as y` lines of a stub.

    Args:
        path: the `__init__.pyi`.

    Returns:
        The table, in the stub's order.
    """
    table = {}
    for node in ast.parse(Path(path).read_text()).body:
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                table[alias.asname or alias.name] = ("." * node.level + (node.module or ""), alias.name)
    return table
