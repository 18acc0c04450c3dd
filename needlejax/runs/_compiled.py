"""Compiling once and timing it apart: an executable kept per function, argument shapes,
shardings and static values, so that the first call's compilation can be reported on its
own and a second call of the same shapes compiles nothing."""

import collections
import contextlib
import gc
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import equinox as eqx
import jax

from .._memory_maps import memory_maps
from ._executables import executable_key, load_or_compile, stored
from ._interrupts import interruptible


def ready(value: Any) -> Any:
    """`jax.block_until_ready(value)`, interruptible by Ctrl-C (`interruptible`).

    Args:
        value: a pytree of arrays.

    Returns:
        `value`, computed.
    """
    return interruptible(jax.block_until_ready, value)


KEPT = 512
"""Executables `compiled` keeps alive at most, the least recently used dropped first."""
CLEAR_AT = 30_000
"""Memory maps past which `compiled` drops every executable, ours and JAX's
(`jax.clear_caches`), before compiling another: XLA maps three to eight regions for each live
executable and Linux allows 65,530 (`needlejax/_memory_maps.py`); the library warns at
40,000."""
_EXECUTABLES: collections.OrderedDict = collections.OrderedDict()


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
    return _compiled(function, args, kwargs, None)


def compiled_aside(function: Callable, *args, **kwargs) -> Future:
    """`compiled` in a thread of its own, returning once `function` is traced: its XLA
    compilation, which leaves Python free, then runs beside what the caller traces next. Two
    traces at once share Python's lock and each takes about twice as long (a cold 3D aim's
    solve: 8.2-8.4 s against 4.2-5.4 s).

    Args:
        function: as for `compiled`.
        *args: its arguments.
        **kwargs: its keyword arguments.

    Returns:
        A future of `compiled`'s `(executable, compile_seconds)`.
    """
    future, traced = Future(), threading.Event()

    def run():
        try:
            future.set_result(_compiled(function, args, kwargs, traced))
        except BaseException as error:  # the caller's `result()` raises it
            future.set_exception(error)
        finally:
            traced.set()  # also when read from the disk, or failed: nothing was traced

    threading.Thread(target=run, name=f"compiling {getattr(function, '__name__', 'a function')}", daemon=True).start()
    traced.wait()
    return future


class CompiledCalls:
    """A library function's `call`: runs each jitted piece through `compiled`, adding up the
    seconds spent compiling (the planner's capacities as its tree grows, `p_success`'s one
    chunk shape) apart from those spent running, and waits for each interruptibly (`ready`:
    a planner's loop then reads its stop reason at once)."""

    def __init__(self):
        self.compile_seconds = 0.0
        self.run_seconds = 0.0  # in the compiled calls themselves, waited for

    def __call__(self, function: Callable, *args, **kwargs) -> Any:
        """`function(*args, **kwargs)`, compiled ahead (and timed) the first time.

        Args:
            function: an `eqx.filter_jit` function, defined once.
            *args: its arguments.
            **kwargs: its keyword arguments.

        Returns:
            What it returns, computed.
        """
        executable, seconds = compiled(function, *args, **kwargs)
        self.compile_seconds += seconds
        start = time.perf_counter()
        value = ready(executable(*args, **kwargs))
        self.run_seconds += time.perf_counter() - start
        return value


def _compiled(function, args, kwargs, traced: threading.Event | None):
    """`compiled`; `traced` is set once the function is lowered, before XLA compiles it."""
    # The keywords as sorted pairs: a dict, even an empty one, cannot be hashed into the key.
    dynamic, static = eqx.partition((args, tuple(sorted(kwargs.items()))), eqx.is_array)
    leaves, treedef = jax.tree.flatten(dynamic)
    # A sharded argument compiles to another executable than the same shape on one device.
    shapes = tuple((x.shape, x.dtype, getattr(x, "weak_type", False), _sharding(x)) for x in leaves)
    key = (function, treedef, shapes, static)
    try:
        executable = _EXECUTABLES.get(key)
    except TypeError:  # a static argument that cannot be hashed: kept by its disk key, if any
        key = executable_key(function, args, kwargs)
        executable = _EXECUTABLES.get(key)
    if executable is not None:
        _EXECUTABLES.move_to_end(key)
        return executable, 0.0
    maps = memory_maps()
    if maps is not None and maps > CLEAR_AT:
        forget_compiled()

    def compile_lowered(lowered: jax.stages.Lowered, options: dict | None = None) -> jax.stages.Compiled:
        if traced is not None:
            traced.set()
        return interruptible(lowered.compile, options)

    start = time.perf_counter()
    # From the disk when the command keeps executables there (`_executables`), else compiled.
    disk = key if isinstance(key, str) else executable_key(function, args, kwargs)
    if traced is not None and disk is not None and stored(disk):
        traced.set()  # read, not traced: nothing to keep the caller waiting for
    with _COLLECTOR.paused():
        if disk is not None:
            executable = load_or_compile(function, args, kwargs, compile_lowered, disk)
        else:
            executable = compile_lowered(function.lower(*args, **kwargs))
    seconds = time.perf_counter() - start
    if key is not None:
        _EXECUTABLES[key] = executable
        while len(_EXECUTABLES) > KEPT:
            _EXECUTABLES.popitem(last=False)
    return executable, seconds


class _Collector:
    """Python's cyclic garbage collector, off while any thread's `compiled` runs and back on
    (if it was) when the last ends. A trace makes millions of short-lived objects, which
    their reference counts free; the collector's passes over them were a fifth of a 3D
    aim's 3.5 s trace (`docs/benchmarks.md`)."""

    def __init__(self):
        self.lock, self.running, self.was_enabled = threading.Lock(), 0, False

    @contextlib.contextmanager
    def paused(self):
        with self.lock:
            if self.running == 0:
                self.was_enabled = gc.isenabled()
                gc.disable()
            self.running += 1
        try:
            yield
        finally:
            with self.lock:
                self.running -= 1
                if self.running == 0 and self.was_enabled:
                    gc.enable()


_COLLECTOR = _Collector()


def _sharding(x: Any) -> Any:
    """A committed JAX array's sharding (a NumPy array's is the default device's)."""
    return x.sharding if isinstance(x, jax.Array) and x.committed else None


def forget_compiled() -> None:
    """Drop every executable `compiled` keeps, and JAX's own (`jax.clear_caches`): what a
    long-lived process that compiles thousands of them (a test worker) calls to give their
    memory back."""
    _EXECUTABLES.clear()
    jax.clear_caches()
