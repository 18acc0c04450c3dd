"""How a library function runs its jitted pieces: a `call(function, *args, **kwargs)` hook,
which by default calls the piece. The command passes its own (`runs/_compiled.py`), which
compiles each piece ahead, through its cache, and times it apart; nothing of that is the
library's."""

from collections.abc import Callable
from typing import Any

Call = Callable[..., Any]
"""`call(function, *args, **kwargs)`: runs `function` (a jitted piece) on its arguments."""


def call_directly(function: Callable, *args, **kwargs) -> Any:
    """The default `call`: `function(*args, **kwargs)`.

    Args:
        function: a jitted piece.
        *args: its arguments.
        **kwargs: its keyword arguments.

    Returns:
        What it returns.
    """
    return function(*args, **kwargs)
