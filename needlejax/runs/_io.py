"""What every runner shares: the error a run raises, compiling once and timing it apart,
writing files atomically, and the JSON the results are made of."""

import json
import os
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import numpy as np

from .._interrupts import interrupted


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


def timed_compile(function: Callable, *args, **kwargs) -> tuple[Callable, float]:
    """Compile `function` for these arguments, every time (nothing is kept).

    Args:
        function: a function of arrays, not yet jitted.
        *args: its arguments.
        **kwargs: its keyword arguments.

    Returns:
        `(executable, compile_seconds)`.
    """
    start = time.perf_counter()
    compiled = interruptible(eqx.filter_jit(function).lower(*args, **kwargs).compile)
    return compiled, time.perf_counter() - start


def interruptible(function: Callable, *args, **kwargs) -> Any:
    """`function(*args, **kwargs)` run on a worker thread while this one waits, so that Ctrl-C
    ends the wait at once. A compilation or a computation in XLA holds the calling thread
    until it returns, and Python handles a signal only between bytecodes: a plan of millions
    of samples noticed Ctrl-C seconds late, at its next return to Python. The abandoned work
    goes on in its thread, and the command ends the process without waiting for it
    (`cli.command`).

    Args:
        function: what to run.
        *args: its arguments.
        **kwargs: its keyword arguments.

    Returns:
        What it returns; what it raises is raised here.
    """
    done, outcome = threading.Event(), {}

    def work():
        try:
            outcome["value"] = function(*args, **kwargs)
        except BaseException as error:  # handed to the waiting thread
            outcome["error"] = error
        finally:
            done.set()

    threading.Thread(target=work, daemon=True).start()
    while not done.wait(0.05):
        if interrupted():
            raise KeyboardInterrupt
    if interrupted():
        raise KeyboardInterrupt
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


def ready(value: Any) -> Any:
    """`jax.block_until_ready(value)`, interruptible by Ctrl-C (`interruptible`).

    Args:
        value: a pytree of arrays.

    Returns:
        `value`, computed.
    """
    return interruptible(jax.block_until_ready, value)


_EXECUTABLES: dict = {}


def compiled(function: Callable, *args, **kwargs) -> tuple[Callable, float]:
    """`function` (an `eqx.filter_jit` function) compiled for these arguments' shapes, and the
    seconds it took; kept, so that a second call with arguments of the same shapes and static
    values reuses it (0 s), as a jitted call would, while the first is timed apart.

    Args:
        function: an `eqx.filter_jit`-wrapped function, defined once (its identity is part of
            the key).
        *args: its arguments.
        **kwargs: its keyword arguments.

    Returns:
        `(executable, compile_seconds)`; call the executable with the same arguments.
    """
    dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
    leaves, treedef = jax.tree.flatten(dynamic)
    key = (function, treedef, tuple((x.shape, x.dtype, getattr(x, "weak_type", False)) for x in leaves), static)
    try:
        executable = _EXECUTABLES.get(key)
    except TypeError:  # a static argument that cannot be hashed: compile every time
        key, executable = None, None
    if executable is not None:
        return executable, 0.0
    start = time.perf_counter()
    executable = interruptible(function.lower(*args, **kwargs).compile)
    seconds = time.perf_counter() - start
    if key is not None:
        _EXECUTABLES[key] = executable
    return executable, seconds


def write_atomically(path: Path, write: Callable[[Path], Any]) -> None:
    """Write a file under a temporary name beside it, then rename: never half a file.

    Args:
        path: the file to write.
        write: `write(temporary_path)` writes the content.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(handle)
    try:
        write(Path(temporary))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp's 0600 would outlive the rename
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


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
