"""Values XLA-CPU computes once, not once per kernel that reads them.

XLA-CPU's fusion copies cheap element-wise work (a sine, a cosine, products and sums) into
every kernel that reads its result: a value read by ten kernels is computed ten times. It
removes `optimization_barrier`s before it fuses, so a barrier alone does not stop that. What
does is a concatenation that the simplifier, which runs before the barriers go, may not fold
into the slices that read it: kept, the concatenation is a kernel of its own, and its readers
read its result (`benchmarks/check.py`'s gradient rows; `docs/benchmarks.md`). In the
`"plain"` layout (`_layout.py`) both marks are the identity.
"""

import jax
import jax.numpy as jnp

from ._layout import layout
from ._tissue import components


def materialized(*values):
    """`values` (scalars or same-shaped arrays), unchanged, computed in one kernel of their
    own: the kernels that read them read the result."""
    if layout() == "plain":
        return values
    return components(jax.lax.optimization_barrier(jnp.stack(values)))


def tangents_materialized(stacked):
    """`stacked` (a stack that its reader splits with `components`), unchanged; its tangents
    pass a barrier, so that forward mode computes the stack's tangent once and reverse mode
    its cotangent, the barrier's transpose. The plain evaluation's program is unchanged.

    Args:
        stacked: an array.

    Returns:
        `stacked`.
    """
    return stacked if layout() == "plain" else _tangents_materialized(stacked)


@jax.custom_jvp
def _tangents_materialized(stacked):
    return stacked


@_tangents_materialized.defjvp
def _tangents_materialized_jvp(primals, tangents):
    return primals[0], jax.lax.optimization_barrier(tangents[0])
