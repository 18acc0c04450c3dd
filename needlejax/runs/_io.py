"""What every runner shares: the error a run raises, compiling once and timing it apart
(`_compiled.py`, re-exported), writing files atomically (`_files.py`, re-exported), and the
JSON the results are made of."""

import json
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import equinox as eqx
import numpy as np

from ._compiled import compiled as compiled
from ._compiled import ready as ready
from ._files import write_atomically as write_atomically
from ._interrupts import interruptible as interruptible


class RunError(ValueError):
    """A run that cannot give a result: a one-line message and the status the command prints
    (`"error"` for bad input, `"singular_map"` for a map that folds)."""

    def __init__(self, message: str, status: str = "error"):
        super().__init__(message)
        self.status = status
        """`"error"` or `"singular_map"`."""


def floats(array) -> list[float]:
    """An array's values, flattened, as Python floats: what the JSON results hold.

    Args:
        array: any array-like.

    Returns:
        The values.
    """
    return [float(x) for x in np.asarray(array).reshape(-1)]


def frame(state, canonical: bool = False) -> dict[str, list[float]]:
    """A 3D configuration as printed: position, tangent and bevel; a canonical bevel is made
    unit and perpendicular to the tangent (its other parts are gauge).

    Args:
        state: a 3D state, 9 numbers `(p, t, b)`.
        canonical: whether it is canonical (normalise its tangent and bevel).

    Returns:
        `{"position", "tangent", "bevel"}`, each three floats.
    """
    state = np.asarray(state)
    position, tangent, bevel = state[:3], state[3:6], state[6:9]
    if canonical:
        tangent = tangent / np.linalg.norm(tangent)
        bevel = bevel - (bevel @ tangent) * tangent
        bevel = bevel / np.linalg.norm(bevel)
    return {"position": floats(position), "tangent": floats(tangent), "bevel": floats(bevel)}


def timed_compile(function: Callable, *args, compiler_options: dict | None = None, **kwargs) -> tuple[Callable, float]:
    """Compile `function` for these arguments, every time (nothing is kept).

    Args:
        function: a function of arrays, not yet jitted.
        *args: its arguments.
        compiler_options: XLA's options for this program (`None`: XLA's default).
        **kwargs: its keyword arguments.

    Returns:
        `(executable, compile_seconds)`.
    """
    start = time.perf_counter()
    compiled = interruptible(eqx.filter_jit(function).lower(*args, **kwargs).compile, compiler_options)
    return compiled, time.perf_counter() - start


def write_json(path: Path, result: Mapping) -> None:
    """`result` as indented JSON at `path`, written atomically.

    Args:
        path: the file.
        result: what to write.
    """
    write_atomically(path, lambda p: p.write_text(json.dumps(result, indent=2)))


def save_result(directory: str | Path, figures: Callable[[Path], list[Path]], name: str, result: Mapping) -> list[Path]:
    """What every run's `save` does: its figures, then its result as `name`.

    Args:
        directory: where to write.
        figures: `figures(directory)` writes the run's figures and returns their paths.
        name: the result's file name.
        result: the run's result.

    Returns:
        The paths written.
    """
    directory = Path(directory)
    written = figures(directory)
    write_json(directory / name, result)
    return [*written, directory / name]
