"""Whether values are being traced: the one test of "inside a JAX transformation" that the
library's Python-side choices share (a fixed-shape planner, a compile option)."""

from typing import Any

import jax


def traced(tree: Any) -> bool:
    """Whether a call given `tree` runs under a JAX transformation: a leaf is a tracer, or a
    `jit` is tracing around the call (one that closes over its arguments passes none of them
    as tracers, yet every value it computes is one).

    Args:
        tree: the call's arguments, a pytree.

    Returns:
        Whether anything computed now would be traced rather than known.
    """
    # At the top level `stop_gradient` hands a Python float back; under a `jit` it gives a tracer.
    if isinstance(jax.lax.stop_gradient(0.0), jax.core.Tracer):
        return True
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(tree))
