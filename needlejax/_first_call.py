"""One needle's rollout, compiled for its first call.

XLA-CPU compiles with its fusion emitters by default. Its elemental emitters compile a
solver's program faster: the 3D `simulate` program in 3.95 s against 6.08 s, the 2D one in
1.76 s against 2.38 s, and for one needle they run as fast (8.7 ms against 9.5 ms in 3D).
Over many needles they run 1.2-2.3x slower, an optimizer's starts included
(`docs/benchmarks.md`, "Compile options").

So one needle's rollout called at the top level on a CPU (`simulate` in a notebook) is
compiled with the elemental emitters. Anything else keeps XLA's default:
- a call under the user's `jit`, `grad` or `vmap` (JAX takes compiler options only on a
  top-level `jit`, and that program is the user's);
- the batch rollouts, the planner, P(success), the optimizer.

This is a per-program compiler option, not a JAX setting: importing or calling needlejax
changes none.
"""

import functools
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax

from ._tracing import traced

COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
"""XLA's options for a program `first_call_jit` compiles at the top level on a CPU."""


def compiler_options() -> dict | None:
    """`COMPILER_OPTIONS` on a CPU, else `None` (XLA's default): for a program of one needle
    compiled ahead of time (`jax.stages.Lowered.compile`), as the command compiles its own.

    Returns:
        The options to compile with.
    """
    return COMPILER_OPTIONS if jax.default_backend() == "cpu" else None


def at_top_level(args: Any) -> bool:
    """Whether a call with these arguments runs outside every JAX transformation, on a CPU:
    no argument is a tracer, and no `jit` is tracing around the call (one that closes over
    the arguments passes none of them as tracers).

    Args:
        args: the call's arguments, a pytree.

    Returns:
        Whether `first_call_jit` may compile the call with `COMPILER_OPTIONS`.
    """
    return compiler_options() is not None and not traced(args)


class _Static(eqx.Module):
    value: Any = eqx.field(static=True)


def first_call_jit(function: Callable) -> Callable:
    """`eqx.filter_jit(function)`, except that a call at the top level on a CPU
    (`at_top_level`) compiles with `COMPILER_OPTIONS`.

    Arrays are traced and every other leaf is static, as `eqx.filter_jit` does. Each path
    keeps its own executables, so neither recompiles the other's.

    Args:
        function: the program of one needle's rollout, positional arguments only.

    Returns:
        The jitted function. `.plain` is the `eqx.filter_jit` path, which takes every call
        that is not at the top level.
    """
    plain = eqx.filter_jit(function)

    def run(static, dynamic):
        treedef, leaves = static
        out = function(*eqx.combine(dynamic, jax.tree.unflatten(treedef, leaves)))
        arrays, rest = eqx.partition(out, eqx.is_array)
        return arrays, _Static(rest)  # what is not an array leaves in the output's structure

    run.__name__ = run.__qualname__ = getattr(function, "__name__", "rollout")  # the module's name in JAX's log
    quick = jax.jit(run, static_argnums=0, compiler_options=COMPILER_OPTIONS)

    def call(*args):
        if not at_top_level(args):
            return plain(*args)
        dynamic, static = eqx.partition(args, eqx.is_array)
        leaves, treedef = jax.tree.flatten(static)
        arrays, rest = quick((treedef, tuple(leaves)), dynamic)
        return eqx.combine(arrays, rest.value)

    functools.update_wrapper(call, function)  # `__wrapped__`: `eqx.debug.get_num_traces` finds its count
    call.plain = plain
    return call
