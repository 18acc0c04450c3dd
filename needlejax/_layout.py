"""The one switch for how a motion model's maths is laid out for the backend: the model
writes its equations once (`docs/extending.md`), and marks the values XLA should compute
once with `barrier` and `materialized` (`_materialize.py`); the rollout layer says, while it
traces a rate, which layout those marks take:

- `"many"` (the default): thousands of states at a time under `vmap` (the batch rollouts,
  `p_success`, the adaptive solver). Marked values are materialised: XLA-CPU's fusion would
  otherwise compute a map's sines and exponentials again in every kernel that reads them.
- `"few"`: a handful of states a step (`propagate`, the planner's children;
  `FixedStep(stacked=True)`), where each kernel's launch costs more than its arithmetic: a
  model may fuse more into one kernel (the 3D needle's derivatives in one nested jvp over a
  grid of directions, the planar needle's heading not materialised).
- `"plain"`: no marks at all, the equations as written (for a backend on which XLA-CPU's
  reasons do not hold, and to measure what the marks are worth).

The layout changes the program, never the numbers beyond rounding. It is read at trace time
only, so a rollout compiled in one layout keeps it.
"""

import contextlib
import contextvars
from collections.abc import Iterator

import jax

LAYOUTS = ("many", "few", "plain")
"""The layouts `laid_out` takes."""

_LAYOUT = contextvars.ContextVar("needlejax_layout", default="many")


def layout() -> str:
    """The layout the rate being traced is laid out for.

    Returns:
        `"many"`, `"few"` or `"plain"`.
    """
    return _LAYOUT.get()


@contextlib.contextmanager
def laid_out(kind: str) -> Iterator[None]:
    """Trace what runs inside in layout `kind`.

    Args:
        kind: one of `LAYOUTS`.

    Returns:
        A context manager: the layout holds while it is open.

    Raises:
        ValueError: for another value.
    """
    if kind not in LAYOUTS:
        raise ValueError(f"layout: expected one of {LAYOUTS}, got {kind!r}")
    token = _LAYOUT.set(kind)
    try:
        yield
    finally:
        _LAYOUT.reset(token)


def one_evaluation(psi) -> bool:
    """Whether a model should take all the derivatives of `psi` it needs at a point from one
    nested evaluation (vmapped over the directions), rather than one evaluation per
    derivative: in the `"few"` layout, and in `"many"` for a map marked `costly`. XLA does
    not merge the repeated evaluations inside a loop's body; for a map of a few sines that
    costs less than the kernels it saves (3D rollouts 1.5x faster with one per derivative),
    for a registered map's gather and blend it costs 3x (`benchmarks/registered.py`).

    Args:
        psi: the tissue map.

    Returns:
        True for one evaluation.
    """
    kind = layout()
    return kind == "few" or (kind == "many" and getattr(psi, "costly", False))


def barrier(values):
    """`values` (a pytree), unchanged, computed before anything that reads them: an
    `optimization_barrier`, except in the `"plain"` layout.

    Args:
        values: arrays, or a pytree of them.

    Returns:
        `values`.
    """
    return values if layout() == "plain" else jax.lax.optimization_barrier(values)
