"""Libraries imported where first used, not where named: a warm command reads its
executables from the disk and traces nothing, so it never needs diffrax, optimistix or
optax, whose imports take 0.45 s of a command's 2–3 s (`docs/cli.md`, "Speed")."""

import importlib
from typing import Any


class LazyModule:
    """A module, imported on its first attribute's use (`importlib.import_module`, which is
    a dictionary lookup once it has been imported)."""

    __slots__ = ("_name",)

    def __init__(self, name: str):
        object.__setattr__(self, "_name", name)

    def __getattr__(self, attribute: str) -> Any:
        return getattr(importlib.import_module(self._name), attribute)

    def __repr__(self) -> str:
        return f"<lazily imported {self._name!r}>"


def lazy(name: str) -> Any:
    """`name`'s module, imported when an attribute of it is first used.

    Args:
        name: an importable module's name, such as `"diffrax"`.

    Returns:
        A stand-in whose attributes are the module's.
    """
    return LazyModule(name)
