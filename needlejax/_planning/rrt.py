"""The time-aware RRT of the thesis (Algorithm 1), its frontier extended in batches, on
fixed-capacity node arrays inside one jitted loop.

The planner sees only the pieces of `problem.py` (`Pieces`), each an argument of `plan` with
the library's as its default: `propagate`, `valid`, `goal`, `sample`; of the needle, only its
motion model and its control set (`AbstractNeedle.sides`, `side_control`, `continues`); of
the workspace, only what `Workspace` and `SpatialWorkspace` both answer. So one loop plans
in the plane and in 3D. `docs/model.md` ("The planner") fixes every choice made here: the
sample budget, what "expanded" means, goal nodes as leaves, the batched frontier, the stop
reasons and ties; `docs/model3d.md` ("Planning in 3D") what changes in 3D.

What makes a step cheap on XLA's CPU runtime, where every kernel launch costs about as much
as the arithmetic of a small one (`docs/planner.md`, "Speed"): the nodes and the frontier
live in one array, so a step reads one row and writes a block of rows and the picked row,
with its bookkeeping in a branch on small arrays; the nearest node is searched over the
frontier columns in rows of `LANES`; the rollouts run in a branch of their own; and the
loop runs in chunks of `CHUNK` steps, so the samples of a chunk are drawn in one vectorised
call and the loop's stop test is paid once a chunk, not once a step. On a CPU a vmapped
planner grows its trees in turn (`_in_turn`).

A `PlanningProblem` is a pytree, so `jax.vmap(lambda p: plan(p, config=c))` plans many
problems (entry angles, entry times, map parameters, seeds) in one call.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._errors import InputError, fits_in_memory
from .._needle.planar import Controls
from .._rollout import propagate as propagate_segment
from .problem import (
    SAMPLE_BLOCK,
    GoalTest,
    Pieces,
    PlannerConfig,
    PlanningProblem,
    Propagator,
    Sampler,
    Stop,
    Validity,
    check_dimensions,
    child_steps,
    children,
    expansion,
    path_steps,
    segment_valid,
    truncates,
    with_max_steps,
)

CHUNK = 16
"""Steps per iteration of the outer loop (a stopped tree wastes at most this many masked steps)."""
LANES = 32
"""The nearest-node search runs over rows of this many nodes. XLA's CPU backend vectorises
a minimum over short rows; one argmin over all the nodes is a serial loop, about 4× slower
at 801 nodes."""


class Tree(NamedTuple):
    """A grown tree and how growing it ended. Arrays have the capacity's length `C`; the
    first `count` entries are nodes (node 0 is the entry)."""

    canonical: Float[Array, "C n"]
    """Each node's canonical state."""
    time: Float[Array, " C"]
    """When each node is reached, s (absolute: entry time + the durations on its branch)."""
    parent: Int[Array, " C"]
    """Parent index (-1 for the root)."""
    bevel: Float[Array, " C"]
    """The side of the segment that led to the node (0 for the root): its bevel ±1 in the
    plane, its roll φ (rad) in 3D (`AbstractNeedle.sides`)."""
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
    """`(side, duration s)` rows (the side: the bevel in the plane, the roll in 3D), segments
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

    def segments(self) -> list[tuple[int, float]]:
        """The plan's `(bevel, duration s)` pairs as Python numbers (one unbatched planar
        plan; a pause is bevel 0; each row's duty cycle is `duty`).

        Returns:
            `count` pairs; empty when nothing was found.
        """
        rows = np.asarray(self.controls)[: int(self.count)]
        return [(int(bevel), float(duration)) for bevel, duration in rows]

    def controls_used(self, needle: Any = None, *, rows: int | None = None) -> Any:
        """The controls of the rows in use (one unbatched plan), to roll out or verify.

        Args:
            needle: the problem's needle (`AbstractNeedle.plan_controls` builds them);
                default: the planar needle's `Controls(bevel, duration)`.
            rows: pad with zero-length segments (which change nothing) to this many rows, so
                that plans of different lengths share a compilation; default `count`.

        Returns:
            Controls of length `count` (or `rows`), pauses included.

        Raises:
            InputError: for `rows` below `count`.
        """
        return branch_controls(self, needle, rows=rows)


def branch_controls(plan: Any, needle: Any = None, *, rows: int | None = None) -> Any:
    """`Plan.controls_used` of anything with a plan's `controls`, `count`, `pause` and `duty`
    (a `Plan`, or the command's summary of one), built on the host.

    Args:
        plan: one unbatched plan (or its summary).
        needle: the problem's needle; default: the planar `Controls(bevel, duration)`.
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
    if needle is None:
        return Controls(side, duration, duty)
    return needle.plan_controls(side, duration, pause > 0, duty)


class _Columns(NamedTuple):
    """Where each node field sits in the node array (one row a node)."""

    state: slice
    position: slice
    time: int
    parent: int
    bevel: int
    pause: int
    expanded: int
    goal: int
    segment: int
    cut: int
    duty: int
    reach: slice
    """The frontier: the canonical position of a node a sample may pick (neither expanded
    nor a goal), +inf for every other row."""
    width: int

    @classmethod
    def of(cls, n: int, d: int) -> "_Columns":
        base = n + d
        return cls(slice(0, n), slice(n, base), *range(base, base + 9), slice(base + 9, base + 9 + d), base + 9 + d)


def _running_count(flags: Bool[Array, " m"]) -> Int[Array, " m"]:
    """`cumsum(flags)`, written out for the few children of a step (a cumulative sum is a
    kernel of its own on XLA's CPU runtime; a handful of adds fuse with their neighbours)."""
    if flags.shape[0] > 32:
        return jnp.cumsum(flags)
    counts, total = [], jnp.int32(0)
    for flag in flags:
        total = total + flag.astype(jnp.int32)
        counts.append(total)
    return jnp.stack(counts)


def _nearest_parts(points: Float[Array, "b d"], frontier: Float[Array, "d P"]):
    """Each point's nearest frontier node (ties: the lower index), searched in rows of `LANES`:
    each row's least squared distance, the first row holding the least, the place in it.
    Returns `(row, lane)`: the node is `row·LANES + lane`."""
    offset = points[:, 0, None] - frontier[0]
    distance2 = offset * offset
    for i in range(1, points.shape[1]):  # written out: a reduction over d is a library call
        offset = points[:, i, None] - frontier[i]
        distance2 = distance2 + offset * offset
    distance2 = distance2.reshape(points.shape[0], -1, LANES)
    row = jnp.argmin(jnp.min(distance2, axis=2), axis=1)
    lane = jnp.argmin(jnp.take_along_axis(distance2, row[:, None, None], axis=1)[:, 0], axis=1)
    return row, lane


def _marked(picked, pick, marked, columns: _Columns) -> Float[Array, "b F"]:
    """The picked rows with `expanded` set and the node taken off the frontier, for each
    node a `marked` sample took (a node two samples picked is marked if either took it).
    One select over the rows' columns (an indexed update would be two kernels and a copy)."""
    taken = jnp.any((pick[:, None] == pick[None, :]) & marked[None, :], axis=1)[:, None]
    column = jnp.arange(picked.shape[1])
    reach = (column >= columns.reach.start) & (column < columns.reach.stop)
    return jnp.where(taken & (column == columns.expanded), 1.0, jnp.where(taken & reach, jnp.inf, picked))


def _nothing(fn):
    """A function returning zeros shaped as `fn`'s results (the skipped branch of a cond)."""
    return lambda *args: jax.tree.map(lambda leaf: jnp.zeros(leaf.shape, leaf.dtype), jax.eval_shape(fn, *args))


class _Growth(NamedTuple):
    """The loop's state: the node array and four counters."""

    nodes: Float[Array, "R F"]
    """The capacity's `C` rows, then room for one step's block, in whole rows of `LANES`; the
    rows from `count` on are free (zeros, off the frontier)."""
    count: Int[Array, ""]
    drawn: Int[Array, ""]
    stop: Int[Array, ""]
    unexpanded: Int[Array, ""]
    """Nodes neither expanded nor goals: none left means the tree is exhausted."""


class _Tally(NamedTuple):
    """Where each of the inner loop's integers sits in its one array."""

    step: int = 0
    """The step within the chunk."""
    running: int = 1
    at: int = 2
    """Where the last step wrote its block (the count before it)."""
    count: int = 3
    """`count, drawn, stop, unexpanded` from here on, as in `_Growth`."""
    drawn: int = 4
    stop: int = 5


_TALLY = _Tally()


def _layout(problem: PlanningProblem) -> _Columns:
    """The node array's columns for the problem's state and tip, whose dimensions it checks."""
    return _Columns.of(jnp.shape(problem.entry)[0], check_dimensions(problem))


def _step_children(problem: PlanningProblem, config: PlannerConfig) -> int:
    """The most nodes one step adds."""
    durations, sides = expansion(problem, config)
    return config.batch * sides * durations


def _rows(capacity: int, step_children: int) -> int:
    """The node array's rows for `capacity` nodes: room for one step's block past them, in
    whole rows of `LANES`."""
    return -(-(capacity + step_children) // LANES) * LANES


def _begin(problem: PlanningProblem, config: PlannerConfig, capacity: int) -> _Growth:
    """A tree holding the entry alone, in a node array for `capacity` nodes."""
    entry = jnp.asarray(problem.entry)
    dtype = entry.dtype
    columns = _layout(problem)
    root_position = problem.needle.position(entry)
    root_goal = problem.workspace.target_contains(root_position)
    root = jnp.concatenate(
        [
            entry,
            root_position,
            jnp.stack([problem.entry_time, -1.0, 0.0, 0.0, 0.0, root_goal, 0.0, 0.0, 0.0]).astype(dtype),
            jnp.where(root_goal, jnp.inf, root_position),
        ]
    )
    nodes = (
        jnp.zeros((_rows(capacity, _step_children(problem, config)), columns.width), dtype)
        .at[:, columns.reach]
        .set(jnp.inf)
    )
    nodes = nodes.at[0].set(root)
    stop = jnp.where(root_goal & (config.stop == "first_solution"), Stop.first_solution, Stop.running)
    return _Growth(nodes, jnp.int32(1), jnp.int32(0), stop.astype(jnp.int32), (~root_goal).astype(jnp.int32))


def _widen(state: _Growth, problem: PlanningProblem, config: PlannerConfig, capacity: int) -> _Growth:
    """The same tree in a node array for `capacity` nodes, growing again (the step that found
    the array full changed nothing, so it runs again as if nothing had happened)."""
    columns = _layout(problem)
    old = state.nodes
    rows = _rows(capacity, _step_children(problem, config))
    nodes = jnp.zeros((rows, old.shape[1]), old.dtype).at[:, columns.reach].set(jnp.inf).at[: old.shape[0]].set(old)
    return state._replace(nodes=nodes, stop=jnp.int32(Stop.running))


def _advance(
    state: _Growth,
    problem: PlanningProblem,
    config: PlannerConfig,
    capacity: int,
    pieces: Pieces,
    aligned=True,
    lockstep=False,
) -> _Growth:
    """Grow until the budget, exhaustion, the first solution, or `capacity` nodes, with the
    resolved `pieces`. `aligned` (static) promises that `state.drawn` is a multiple of
    `CHUNK·batch`, as it is from the start; a loop resumed after growing its arrays may be
    anywhere. `lockstep` (static): the loop is to be vmapped in lockstep."""
    propagate, valid, goal_test = pieces.propagate, pieces.valid, pieces.goal
    on_step, sample = pieces.on_step, pieces.sample
    cuts = truncates(goal_test)
    psi, needle = problem.tissue, problem.needle
    dtype = state.nodes.dtype
    n, batch = config.iterations, config.batch
    segment_times = problem.segment_times.astype(dtype)
    durations = segment_times.shape[0]
    options = children(needle, segment_times, config.rolls, config.duties)
    width = options.side.shape[0]  # children per expansion
    length = path_steps(config, durations)
    # Per child, as `options`: its step count (a Python int for one segment time, as the
    # propagator's contract says).
    counts = child_steps(segment_times, config)[options.segment]
    columns = _layout(problem)
    end_width = columns.time + 1  # a child's end: state, position, time

    def expand(rows):
        """The children of node rows: their ends, pauses, whether each is valid, whether it
        hits, and the point each is made from."""

        def one(q, t, previous, control, duty, count):
            # Turning the bevel takes a pause: the tip holds its state, the tissue moves on. A
            # straight (duty 1) child turns nothing.
            before = needle.side_control(previous, jnp.zeros_like(previous))
            pause = jnp.where(duty < 1, needle.rotation_pause(before, control), 0.0).astype(dtype)
            path = propagate(psi, needle, control, q, t + pause, steps=length, count=count if durations > 1 else length)
            hit, first = goal_test(path, problem)
            cut = jnp.where(hit, first, path.t.shape[0] - 1)
            if cuts:
                path = path.truncated(cut)
            end = jnp.concatenate([path.canonical[cut], path.position[cut], path.t[cut][None]])
            return end, pause, valid(path, problem), hit, cut

        every = jax.vmap(one, in_axes=(None, None, None, 0, 0, 0))  # children of one node
        return jax.vmap(every, in_axes=(0, 0, 0, None, None, None))(
            rows[:, columns.state], rows[:, columns.time], rows[:, columns.bevel], options.control, options.duty, counts
        )

    m = batch * width  # the most nodes one step adds
    bevel = jnp.tile(options.side, batch)
    child_duty = jnp.tile(options.duty, batch)
    child_segment = jnp.tile(options.segment, batch).astype(dtype)

    def free_rows():
        """Rows past the last node: zeros, off the frontier (made where they are used: a
        constant passed into a branch is a copy kernel)."""
        return jnp.zeros((m, columns.width), dtype).at[:, columns.reach].set(jnp.inf)

    def is_running(stop, drawn):
        return (stop == Stop.running) & (drawn < n)

    def grow_step(picked, pick, counters):
        """One step on small arrays (the picked rows): the `m` rows to write from row `count`
        on (the new nodes in order, then free rows), the picked rows to write back, and the
        new counters."""
        count, drawn, stop, unexpanded = counters
        running = is_running(stop, drawn)
        exhausted = unexpanded == 0  # counted, not reduced from the frontier
        active = running & ~exhausted & (drawn + jnp.arange(batch) < n)
        if batch == 1:
            effective = active
        else:  # a pick an earlier active sample of the step took is spent without effect
            earlier = jnp.tril(pick[:, None] == pick[None, :], k=-1)
            effective = active & ~jnp.any(earlier & active[None, :], axis=1)
        # An exhausted tree skips the rollouts (under vmap, a select).
        child_end, pause, child_ok, hit, cut = jax.lax.cond(jnp.any(effective), expand, _nothing(expand), picked)
        child_end, pause, hit = child_end.reshape(-1, end_width), pause.reshape(-1), hit.reshape(-1)
        feasible = jnp.repeat(effective, width) & child_ok.reshape(-1)
        order = _running_count(feasible)
        added = order[-1]
        full = count + added > capacity
        grown = feasible & ~full
        reach = jnp.where(hit[:, None], jnp.inf, child_end[:, columns.position])
        flags = [
            jnp.repeat(pick, width).astype(dtype), bevel, pause, jnp.zeros_like(bevel), hit.astype(dtype),
            child_segment, cut.reshape(-1).astype(dtype), child_duty,
        ]  # fmt: skip
        new = jnp.concatenate([child_end, jnp.stack(flags, axis=1), reach], axis=1)
        match = grown[None, :] & (order[None, :] - 1 == jnp.arange(m)[:, None])  # row r: the r-th new node
        block = jnp.where(jnp.any(match, axis=1)[:, None], new[jnp.argmax(match, axis=1)], free_rows())
        marked = effective & ~full  # the picks that count as expanded
        picked = _marked(picked, pick, marked, columns)
        stepped = running & ~exhausted & ~full
        change = _running_count(grown & ~hit)[-1] - _running_count(marked)[-1]
        found = jnp.any(grown & hit)
        stop = jnp.where(
            running,
            jnp.select(
                [exhausted, full, found & (config.stop == "first_solution")],
                [Stop.exhausted, Stop.capacity, Stop.first_solution],
                Stop.running,
            ),
            stop,
        )
        count = jnp.where(stepped, count + added, count)
        unexpanded = jnp.where(stepped, unexpanded + change, unexpanded)
        drawn = jnp.where(stepped, jnp.minimum(drawn + batch, n), drawn)
        if on_step is not None:
            jax.debug.callback(lambda d, c, r: on_step(d, c) if r else None, drawn, count, stepped, ordered=True)
        return block, picked, tuple(c.astype(jnp.int32) for c in (count, drawn, stop, unexpanded))

    def step(point, nodes, tally):
        # Only the node array's reads and writes out here, eight kernels, which XLA's CPU
        # runtime then runs one after another (`docs/planner.md`, "Speed"); the rest of the
        # step runs in a branch on small arrays, skipped once the tree has stopped. The rows
        # from `count` on are free (zeros, off the frontier) and the array has `m` rows past
        # the capacity, so a step writes its block at `count` without reading it first. The
        # loop's integers are one array (`_TALLY`): each loose scalar would be a copy here.
        row, lane = _nearest_parts(point, nodes[:, columns.reach].T)
        pick = row * LANES + lane
        picked = nodes[pick]

        # The branches take `row` and `lane`, not `pick`: an operand computed out here would
        # be a kernel of its own.
        def grown(picked, row, lane, tally):
            counters = tuple(tally[_TALLY.count :])
            block, picked, after = grow_step(picked, (row * LANES + lane).astype(jnp.int32), counters)
            running = is_running(after[2], after[1])
            return block, picked, jnp.stack([tally[_TALLY.step] + 1, running, tally[_TALLY.count], *after])

        def idle(picked, row, lane, tally):
            slot = jnp.arange(tally.shape[0])  # step + 1, at = count: one select, not two updates
            tally = jnp.where(slot == _TALLY.at, tally[_TALLY.count], tally + (slot == _TALLY.step))
            return free_rows(), picked, tally

        if lockstep:  # under vmap a cond runs both branches; `grown` alone is a no-op once stopped
            block, picked, tally = grown(picked, row, lane, tally)
        else:
            block, picked, tally = jax.lax.cond(tally[_TALLY.running] > 0, grown, idle, picked, row, lane, tally)
        nodes = jax.lax.dynamic_update_slice_in_dim(nodes, block, tally[_TALLY.at], 0)
        for b in range(batch):
            nodes = jax.lax.dynamic_update_slice_in_dim(nodes, picked[b, None], pick[b], 0)
        return nodes, tally

    def chunk(carry):
        # Aligned, a chunk of CHUNK steps starts at a multiple of CHUNK·batch samples: whole
        # blocks. Otherwise one block more, and the chunk's window cut out of them.
        nodes, tally = carry
        drawn = tally[_TALLY.drawn]
        count = CHUNK * batch
        blocks = count // SAMPLE_BLOCK + (0 if aligned else 1)
        points = jax.vmap(lambda b: sample(problem, b, candidates=config.candidates))(
            drawn // SAMPLE_BLOCK + jnp.arange(blocks)
        ).reshape(blocks * SAMPLE_BLOCK, -1)
        if not aligned:
            points = jax.lax.dynamic_slice_in_dim(points, drawn % SAMPLE_BLOCK, count)
        slot = jnp.arange(tally.shape[0])  # step 0, running (the loop runs while it does): one kernel
        tally = jnp.where(slot == _TALLY.step, 0, jnp.where(slot == _TALLY.running, 1, tally))
        points = points.reshape(CHUNK, batch, -1)
        if lockstep:
            # Under vmap the loop's test is one for the batch: a count the tally carries would
            # be batched, and the loop would select the whole node array every step.
            return jax.lax.scan(lambda c, point: (step(point, *c), None), (nodes, tally), points)[0]

        def next_step(carry):
            points, nodes, tally = carry
            return points, *step(points[tally[_TALLY.step]], nodes, tally)

        _, nodes, tally = jax.lax.while_loop(lambda c: c[2][_TALLY.step] < CHUNK, next_step, (points, nodes, tally))
        return nodes, tally

    def running(carry):
        return is_running(carry[1][_TALLY.stop], carry[1][_TALLY.drawn])

    tally = jnp.stack([0, 1, state.count, state.count, state.drawn, state.stop, state.unexpanded]).astype(jnp.int32)
    nodes, tally = jax.lax.while_loop(running, chunk, (state.nodes, tally))
    return _Growth(nodes, *tally[_TALLY.count :])


def _finish(state: _Growth, problem: PlanningProblem, capacity: int) -> "Plan":
    """The `Tree` of a finished loop, and its best plan."""
    columns = _layout(problem)
    nodes, count = state.nodes[:capacity], state.count
    is_node = jnp.arange(nodes.shape[0]) < count
    is_goal = is_node & (nodes[:, columns.goal] > 0)
    time = nodes[:, columns.time]
    best = jnp.where(jnp.any(is_goal), jnp.argmin(jnp.where(is_goal, time, jnp.inf)), -1).astype(jnp.int32)
    # Only goal nodes lie in the target: elsewhere the distance is to its boundary. Squared
    # distances, one square root of their least.
    gap2 = jax.vmap(problem.workspace.target_gap2)(nodes[:, columns.position])
    closest = jnp.where(jnp.any(is_goal), 0.0, jnp.sqrt(jnp.min(jnp.where(is_node, gap2, jnp.inf))))
    tree = Tree(
        canonical=nodes[:, columns.state],
        time=time,
        parent=nodes[:, columns.parent].astype(jnp.int32),
        bevel=nodes[:, columns.bevel],
        pause=nodes[:, columns.pause],
        duty=nodes[:, columns.duty],
        segment=nodes[:, columns.segment].astype(jnp.int32),
        cut=nodes[:, columns.cut].astype(jnp.int32),
        expanded=nodes[:, columns.expanded] > 0,
        goal=nodes[:, columns.goal] > 0,
        count=count,
        drawn=state.drawn,
        stop=jnp.where(state.stop == Stop.running, Stop.budget, state.stop).astype(jnp.int32),
        best=best,
        closest=closest,
    )
    return _extract(tree, problem.needle)


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counts traces, for the tests
def grow(
    problem: PlanningProblem,
    *,
    config: PlannerConfig = PlannerConfig(),
    capacity: int | None = None,
    on_step: Callable | None = None,
    propagate: Propagator = propagate_segment,
    valid: Validity = segment_valid,
    goal: GoalTest | None = None,
    sample: Sampler | None = None,
) -> "Plan":
    """`plan` at a fixed node capacity: pure, jitted, one compilation per capacity.

    Args:
        problem: the `PlanningProblem`.
        config: the static settings (with `max_steps` for several segment times).
        capacity: node capacity (default `config.nodes(D, sides)`); a tree that fills stops with
            `Stop.capacity`.
        on_step: `(samples drawn, nodes)` on the host after every step (`jax.debug.callback`).
        propagate: one segment (`planning.Propagator`).
        valid: `valid(path, problem) -> bool`, whether a segment may join the tree.
        goal: `goal(path, problem) -> (hit, index)` with a `truncates` attribute
            (`goal_test`); by default the test `config.goal` names.
        sample: the samples, a block at a time (`planning.Sampler`; default `sample_block`).

    Returns:
        The `Plan`, with its `Tree`.
    """
    dynamic, static = eqx.partition(problem, eqx.is_array)
    capacity = capacity or config.nodes(*expansion(problem, config))
    _fits(problem, config, capacity)
    pieces = Pieces(propagate=propagate, valid=valid, goal=goal, on_step=on_step, sample=sample).resolved(config)

    def run(dynamic, lockstep):
        problem = eqx.combine(dynamic, static)
        state = _begin(problem, config, capacity)
        return _finish(_advance(state, problem, config, capacity, pieces, lockstep=lockstep), problem, capacity)

    return _in_turn(run)(dynamic)


def _lockstep() -> bool:
    """Whether a vmapped planner grows its trees in lockstep (on an accelerator) rather than
    in turn (on a CPU)."""
    return jax.default_backend() != "cpu"


def _in_turn(run: Callable) -> Callable:
    """`run(dynamic, lockstep)` of one pytree of arrays, as a function of `dynamic` whose
    `vmap` on a CPU runs the problems one after another in one loop (`lax.map`), and
    elsewhere in lockstep (`run(..., lockstep=True)` vmapped).

    On XLA's CPU runtime a single tree's kernels are small and run one after another at
    little cost each; in lockstep the same step's kernels are K times larger and run as a
    dataflow graph over the thread pool, whose scheduling costs more than the arithmetic
    it batches: 8 trees in lockstep cost 1.2-1.4x as much as 8 calls, in turn 0.7x
    (`docs/planner.md`, "Speed"). An accelerator wants the lockstep batch."""
    batched = jax.custom_batching.custom_vmap(lambda dynamic: run(dynamic, False))

    @batched.def_vmap
    def rule(axis_size, in_batched, dynamic):
        (in_batched,) = in_batched  # one flag per leaf of the one argument
        if _lockstep():
            in_axes = (jax.tree.map(lambda b: 0 if b else None, in_batched),)
            out = jax.vmap(lambda d: run(d, lockstep=True), in_axes=in_axes)(dynamic)
        else:
            leaves, treedef = jax.tree.flatten(dynamic)
            flags = jax.tree.leaves(in_batched)

            def one(rows):
                rows = iter(rows)
                return batched(jax.tree.unflatten(treedef, [next(rows) if f else x for x, f in zip(leaves, flags)]))

            out = jax.lax.map(one, [x for x, f in zip(leaves, flags) if f])
        return out, jax.tree.map(lambda _: True, out)

    return batched


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)
def first_run(problem, config, capacity, pieces):
    """The whole run at the first capacity in one call, and the loop's state to resume from
    should the arrays have filled."""
    state = _advance(_begin(problem, config, capacity), problem, config, capacity, pieces)
    return state, _finish(state, problem, capacity)


_widen_jit = eqx.filter_jit(eqx.debug.assert_max_traces(_widen, max_traces=None))
_advance_jit = eqx.filter_jit(eqx.debug.assert_max_traces(_advance, max_traces=None))
_finish_jit = eqx.filter_jit(eqx.debug.assert_max_traces(_finish, max_traces=None))


def _traced(tree) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(tree))


def plan(
    problem: PlanningProblem,
    *,
    config: PlannerConfig = PlannerConfig(),
    on_step: Callable | None = None,
    propagate: Propagator = propagate_segment,
    valid: Validity = segment_valid,
    goal: GoalTest | None = None,
    sample: Sampler | None = None,
) -> "Plan":
    """Grow the tree of Algorithm 1 from the problem's entry and take its best plan. Pure:
    `jax.jit` and `jax.vmap` it over problems.

    Each step draws `batch` samples; each picks its nearest node (Euclidean, canonical
    position) among those neither expanded nor in the target; a sample whose pick an earlier
    sample of the step already took is spent without effect; every child of every picked
    node (`children(segment_times)`) is rolled out in one vmapped call, checked in one
    vectorised test, and the valid ones appended in sample order. A child whose segment
    reaches the target is a goal node, and a leaf.

    The cost follows the samples drawn and the nodes made, not `iterations`: samples are
    drawn a chunk at a time inside the loop, and (called from Python, with
    `config.capacity = None`) the node capacity starts small and doubles when it fills, the
    loop continuing where it stopped.

    Args:
        problem: the `PlanningProblem`.
        config: the static settings (`PlannerConfig`).
        on_step: called on the host with `(samples drawn, nodes)` after every step through
            `jax.debug.callback` (a progress bar; it costs a host round trip per step).
        propagate: `propagate(psi, needle, control, q, t, *, steps, count) -> TipPath`, one
            segment (`planning.Propagator` states the contract).
        valid: `valid(path, problem) -> bool`, whether a segment may join the tree.
        goal: `goal(path, problem) -> (hit, index)`, whether a segment reaches the target and
            the point the child is made from, with a boolean `truncates` attribute saying
            whether the segment is cut there (`goal_test`); by default the test
            `config.goal` names.
        sample: `sample(problem, block, *, candidates) -> points`, the samples a block at a
            time, sample `i` a pure function of the key and `i` (`planning.Sampler`); by
            default `sample_block`.

    Returns:
        The `Plan`, with its `Tree`.
    """
    pieces = Pieces(propagate=propagate, valid=valid, goal=goal, on_step=on_step, sample=sample).resolved(config)
    config = with_max_steps(config, problem.segment_times)
    if _traced(problem):  # inside jit or vmap: fixed shapes
        return grow(problem, config=config, capacity=config.nodes(*expansion(problem, config)), **pieces._asdict())
    return growing(problem, config, pieces)


def _call(function: Callable, *args, **kwargs) -> Any:
    return function(*args, **kwargs)


def growing(problem: PlanningProblem, config: PlannerConfig, pieces: Pieces, call: Callable = _call) -> "Plan":
    """`plan` from Python with a growing capacity: the run at the first capacity, and while
    the arrays fill, the same loop continued in twice the room.

    Args:
        problem: the `PlanningProblem`, concrete.
        config: the settings, with `max_steps` (`with_max_steps`).
        pieces: the resolved `Pieces`.
        call: `call(function, *args, **kwargs)` runs each jitted piece (`grow` at a capacity
            that cannot fill; else `first_run` at the first capacity, then `_widen_jit`,
            `_advance_jit` and `_finish_jit` at each larger one); the command passes one
            that compiles each apart, to time the planning alone.

    Returns:
        The `Plan`.
    """
    shape = expansion(problem, config)
    capacity = config.first_capacity(*shape)
    if capacity == config.nodes(*shape):
        # A fixed capacity, or a budget whose every node fits the first: it never grows, so
        # it skips the resumable run's extra output (1.6x faster at 400 samples).
        return call(grow, problem, config=config, capacity=capacity, **pieces._asdict())
    _fits(problem, config, capacity)
    state, result = call(first_run, problem, config, capacity, pieces)
    while int(state.stop) == Stop.capacity and capacity < config.nodes(*shape):
        capacity = min(2 * capacity, config.nodes(*shape))
        _fits(problem, config, capacity)
        state = call(_widen_jit, state, problem, config, capacity)
        state = call(_advance_jit, state, problem, config, capacity, pieces, aligned=False)
        result = call(_finish_jit, state, problem, capacity)
    return result


def _fits(problem: PlanningProblem, config: PlannerConfig, capacity: int) -> None:
    """Refuse a capacity or batch whose arrays would not fit in memory, before allocating:
    the node array at `capacity`, and one step's children with their paths (a few copies of
    each live at once)."""
    n = jnp.shape(problem.entry)[0]
    columns = _Columns.of(n, min(n, 3)).width
    steps = config.max_steps or config.steps
    children_bytes = _step_children(problem, config) * (steps + 1) * (n + 4) * 8 * 4
    fits_in_memory(
        "PlannerConfig.capacity and batch",
        _rows(capacity, _step_children(problem, config)) * columns * 8 * 3 + children_bytes,
    )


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
        fresh = (i == 1) | ~needle.continues(side, tree.bevel[node]) | (duty != controls[run_row, 3])
        paused = fresh & (tree.pause[node] > 0)
        zero = jnp.zeros((), dtype)
        pause_row = jnp.where(paused, jnp.stack([zero, tree.pause[node], jnp.ones((), dtype), zero]), controls[rows])
        controls = jax.lax.dynamic_update_index_in_dim(controls, pause_row, rows, 0)
        rows = rows + paused
        run_row = jnp.where(fresh, rows, run_row)
        rows = rows + fresh
        start = jnp.where(fresh, tree.time[before], start)
        pause = jnp.where(fresh, tree.pause[node], pause)
        side = jnp.where(fresh, tree.bevel[node], side)  # the run's: a 3D run rolls at its start only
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
