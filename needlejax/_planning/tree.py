"""A grown tree (`Tree`) and the plan taken from it (`Plan`): the path from the entry to the
goal reached earliest, its segments merged where they continue one another.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._errors import InputError


class Tree(NamedTuple):
    """A grown tree and how growing it ended. Arrays have the capacity's length `C`; the
    first `count` entries are nodes (node 0 is the entry)."""

    canonical: Float[Array, "C n"]
    """Each node's canonical state."""
    time: Float[Array, " C"]
    """When each node is reached, s (absolute: entry time + the durations on its branch)."""
    parent: Int[Array, " C"]
    """Parent index (-1 for the root)."""
    side: Float[Array, " C"]
    """The side of the segment that led to the node (0 for the root), one of the needle's
    `AbstractNeedle.sides`: the planar needle's bevel ±1, the 3D needle's roll φ (rad)."""
    pause: Float[Array, " C"]
    """The bevel-rotation pause (s) before that segment (`AbstractNeedle.rotation_pause`)."""
    duty: Float[Array, " C"]
    """The duty cycle of that segment (`PlannerConfig.duties`; 0 for the root)."""
    segment: Int[Array, " C"]
    """Which of the problem's `segment_times` that segment took (0 for the root)."""
    cut: Int[Array, " C"]
    """The point of that segment's path the node was made from: the last, or where a
    truncating goal test hit (0 for the root). With `segment`, what replay needs to
    propagate the segment again exactly (`plans.edge_paths`)."""
    expanded: Bool[Array, " C"]
    """Whether the node's children were rolled out."""
    goal: Bool[Array, " C"]
    """Whether the node is a goal node (a leaf)."""
    count: Int[Array, ""]
    """Nodes in the tree."""
    drawn: Int[Array, ""]
    """Samples drawn when growing stopped (the command line's `iterations`)."""
    stop: Int[Array, ""]
    """A `Stop` value."""
    best: Int[Array, ""]
    """The goal node reached earliest (ties: lower index), or -1."""
    closest: Float[Array, ""]
    """Least distance (cm) from any node's tip to the target."""


class Plan(NamedTuple):
    """The shortest feasible path of a tree, as fixed-size arrays (jit- and vmap-friendly).

    `controls[:count]` run from the entry reach the target at `reach_time`; the rows after
    `count` are zero (a zero-length segment changes nothing), so `controls` can be rolled out
    as it is.
    """

    found: Bool[Array, ""]
    """Whether a goal node exists."""
    controls: Float[Array, "2C 2"]
    """`(side, duration s)` rows (the side: one of `AbstractNeedle.sides`), segments
    that continue one another merged (`AbstractNeedle.continues`), each bevel-rotation pause
    a row `(0, pause)` before the segment that needed it; durations are differences of node
    times."""
    count: Int[Array, ""]
    """Rows of `controls` in use."""
    pause: Bool[Array, " 2C"]
    """Which rows of `controls` are bevel-rotation pauses."""
    duty: Float[Array, " 2C"]
    """Each row's duty cycle (0 on the pause rows); segments merge only at equal duty."""
    reach_time: Float[Array, ""]
    """When the tip reaches the target, s (absolute), NaN when not found."""
    final_canonical: Float[Array, " n"]
    """The goal node's canonical state, NaN when not found."""
    nodes: Int[Array, " C"]
    """Node indices from the entry to the goal, then -1."""
    tree: Tree
    """The tree the plan was taken from."""

    def segments(self) -> list:
        """The plan's `(side, duration s)` rows in use, as Python floats: the side one of the
        needle's `sides` (the planar bevel ±1, the 3D roll in rad), 0 on a pause row (which
        rows are pauses is `pause`; each row's duty cycle is `duty`).

        Returns:
            `count` pairs, empty when nothing was found; for a vmapped plan, one such list
            per problem (nested as the batch axes are).
        """
        return _segment_rows(np.asarray(self.controls), np.asarray(self.count))

    def controls_used(self, needle: Any, *, rows: int | None = None) -> Any:
        """The controls of the rows in use (one unbatched plan), to roll out or verify.

        Args:
            needle: the problem's needle (`AbstractNeedle.plan_controls` builds them).
            rows: pad with zero-length segments (which change nothing) to this many rows, so
                that plans of different lengths share a compilation; default `count`.

        Returns:
            Controls of length `count` (or `rows`), pauses included.

        Raises:
            InputError: for `rows` below `count`.
        """
        return branch_controls(self, needle, rows=rows)


def _segment_rows(controls: np.ndarray, count: np.ndarray) -> list:
    """`Plan.segments` of plans batched over the leading axes of `count`."""
    if count.ndim:
        return [_segment_rows(c, n) for c, n in zip(controls, count, strict=True)]
    return [(float(side), float(duration)) for side, duration in controls[: int(count)]]


def branch_controls(plan: Any, needle: Any, *, rows: int | None = None) -> Any:
    """`Plan.controls_used` of anything with a plan's `controls`, `count`, `pause` and `duty`
    (a `Plan`, or the command's summary of one), built on the host.

    Args:
        plan: one unbatched plan (or its summary).
        needle: the problem's needle (`AbstractNeedle.plan_controls`).
        rows: pad with zero-length segments to this many rows; default `count`.

    Returns:
        The controls.

    Raises:
        InputError: for `rows` below `count`.
    """
    count = int(plan.count)
    size = count if rows is None else rows
    if isinstance(size, bool) or not isinstance(size, int) or size < count:
        raise InputError("Plan.controls_used: rows", f"an integer of at least the plan's rows ({count})", rows)
    table = np.zeros((size, 4))
    table[:count, :2] = np.asarray(plan.controls)[:count]
    table[:count, 2], table[:count, 3] = np.asarray(plan.pause)[:count], np.asarray(plan.duty)[:count]
    dtype = jnp.asarray(plan.controls).dtype
    side, duration, pause, duty = (jnp.asarray(column, dtype) for column in table.T)
    return needle.plan_controls(side, duration, pause > 0, duty)


def _extract(tree: Tree, needle: Any) -> Plan:
    """Walk back from the best goal node, then forward along the path merging the segments
    that continue one another (`needle.continues`: equal bevels in the plane, no roll in 3D),
    in jit. Both loops read and write a row at a time, which XLA's CPU
    runtime compiles as one function each (no cumulative sums or scatters over the whole
    capacity, which cost more than the walk)."""
    capacity = tree.time.shape[0]
    dtype = tree.time.dtype

    def walk(carry):
        chain, node, depth = carry
        return jax.lax.dynamic_update_index_in_dim(chain, node, depth, 0), tree.parent[node], depth + 1

    chain, _, depth = jax.lax.while_loop(
        lambda carry: carry[1] >= 0, walk, (jnp.full(capacity, -1, jnp.int32), tree.best, jnp.int32(0))
    )
    position = jnp.arange(capacity)
    ordered = jnp.where(position < depth, chain[jnp.clip(depth - 1 - position, 0, capacity - 1)], -1)

    def merge(carry):
        # Edge i leads from ordered[i - 1] to ordered[i]. A segment that does not continue
        # the run before (another side, or another duty) starts one: its rotation pause a
        # row (0, pause, 1, 0) first, then the run's own row (side, duration, 0, duty),
        # rewritten as the run grows (duration = its last node's time - its start - the pause).
        i, controls, rows, run_row, start, pause, side = carry
        node, before = ordered[i], ordered[i - 1]
        duty = tree.duty[node]
        fresh = (i == 1) | ~needle.continues(side, tree.side[node]) | (duty != controls[run_row, 3])
        paused = fresh & (tree.pause[node] > 0)
        zero = jnp.zeros((), dtype)
        pause_row = jnp.where(paused, jnp.stack([zero, tree.pause[node], jnp.ones((), dtype), zero]), controls[rows])
        controls = jax.lax.dynamic_update_index_in_dim(controls, pause_row, rows, 0)
        rows = rows + paused
        run_row = jnp.where(fresh, rows, run_row)
        rows = rows + fresh
        start = jnp.where(fresh, tree.time[before], start)
        pause = jnp.where(fresh, tree.pause[node], pause)
        side = jnp.where(fresh, tree.side[node], side)  # the run's: a 3D run rolls at its start only
        row = jnp.stack([side, tree.time[node] - start - pause, zero, duty])
        controls = jax.lax.dynamic_update_index_in_dim(controls, row, run_row, 0)
        return i + 1, controls, rows, run_row, start, pause, side

    zero = jnp.zeros((), dtype)
    _, controls, count, *_ = jax.lax.while_loop(
        lambda carry: carry[0] < depth,
        merge,
        (jnp.int32(1), jnp.zeros((2 * capacity, 4), dtype), jnp.int32(0), jnp.int32(0), zero, zero, zero),
    )
    found = tree.best >= 0
    goal = jnp.maximum(tree.best, 0)
    return Plan(
        found=found,
        controls=controls[:, :2],
        count=count,
        pause=controls[:, 2] > 0,
        duty=controls[:, 3],
        reach_time=jnp.where(found, tree.time[goal], jnp.nan),
        final_canonical=jnp.where(found, tree.canonical[goal], jnp.nan),
        nodes=ordered.astype(jnp.int32),
        tree=tree,
    )
