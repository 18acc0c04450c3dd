"""The one exception for bad input, and the checks that raise it (a leaf module).

`InputError` names the argument, what was expected and what came; the command line turns it
into its one line and exit status 2. The checks look at concrete values only: under
`jax.jit`, `jax.vmap` or `jax.grad` a traced value passes, and the rollouts report what goes
wrong there as a status (`Status.nonfinite`).
"""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

_NOTHING = object()


class InputError(ValueError):
    """Bad input: `str(error)` is one line naming the argument, what was expected and what came.

    Args:
        argument: where, as the user wrote it (`"PlannerConfig.batch"`, `"simulate: entry"`).
        expected: what would have been accepted.
        got: what came (left out when it says nothing more).
    """

    def __init__(self, argument: str, expected: str, got: Any = _NOTHING):
        shown = "" if got is _NOTHING else f", got {_short(got)}"
        super().__init__(f"{argument}: expected {expected}{shown}")
        self.argument = argument
        """Where the bad value was."""
        self.expected = expected
        """What would have been accepted."""


def _short(value: Any) -> str:
    if isinstance(value, str):
        text = value
    elif isinstance(value, np.ndarray | jax.Array):
        text = np.array2string(np.asarray(value), threshold=6)
    else:
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def concrete(value: Any) -> np.ndarray | None:
    """`value` as a NumPy array when it is known now, `None` when it is traced.

    Args:
        value: an array, a number, or a tracer.

    Returns:
        The array, or `None`.
    """
    if isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value)
    except (TypeError, jax.errors.TracerArrayConversionError):
        return None


def as_numbers(argument: str, convert: Callable[[Any], Any] = jnp.asarray) -> Callable[[Any], Any]:
    """A field converter: `convert(value)`, refusing by name what JAX cannot read as numbers
    (a string, a dict, an object), where JAX's own `TypeError` names no argument.

    Args:
        argument: where, for the message (`"Needle.curvature"`).
        convert: the conversion (default `jnp.asarray`).

    Returns:
        The converter.
    """

    def converter(value: Any) -> Any:
        if isinstance(value, str | bytes):
            raise InputError(argument, "numbers", repr(value))
        try:
            return convert(value)
        except TypeError:
            raise InputError(argument, "numbers", value) from None

    return converter


def available_memory() -> int | None:
    """Bytes of memory the machine can still give (Linux `MemAvailable`), or `None` unknown.

    Returns:
        The bytes, or `None`.
    """
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        import os

        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def fits_in_memory(argument: str, needed: float) -> None:
    """Refuse settings whose arrays would not fit, before they are allocated.

    Args:
        argument: the settings that decide the size, for the message.
        needed: the bytes their arrays take (an estimate from their shapes).

    Raises:
        InputError: "needs N GB, M GB available".
    """
    available = available_memory()
    if available is not None and needed > available:
        raise InputError(
            argument,
            f"settings that fit in memory: they need {needed / 1e9:.1f} GB, {available / 1e9:.1f} GB available",
        )


def positive_integer(argument: str, value: Any, *, maximum: int = 2**31 - 1) -> int:
    """`value` when it is an integer in `[1, maximum]` (a count that fits an `int32`).

    Args:
        argument: where, for the message.
        value: the count.
        maximum: the largest accepted.

    Returns:
        The count.

    Raises:
        InputError: otherwise.
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 1 <= value <= maximum:
        raise InputError(argument, f"a positive integer up to {maximum:,}", value)
    return int(value)


def finite(argument: str, value: Any, *, positive: bool = False, nonnegative: bool = False) -> None:
    """Refuse a concrete `value` that is not finite (or not positive / not negative).

    Args:
        argument: where, for the message.
        value: numbers, or a traced value (passed).
        positive: every number must be > 0.
        nonnegative: every number must be >= 0.

    Raises:
        InputError: on a concrete bad value.
    """
    array = concrete(value)
    if array is None:
        return
    if not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(array):
        raise InputError(argument, "real numbers", value)
    if not np.all(np.isfinite(array)):
        raise InputError(argument, "finite numbers", value)
    if positive and not np.all(array > 0):
        raise InputError(argument, "positive numbers", value)
    if nonnegative and not np.all(array >= 0):
        raise InputError(argument, "numbers >= 0", value)
