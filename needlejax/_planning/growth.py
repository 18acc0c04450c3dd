"""The growth of one tree on fixed-capacity node arrays: the node array's layout, the tree at
its entry, the loop that grows it in chunks of steps, and the tree it ends with.

What makes a step cheap on XLA's CPU runtime, where every kernel launch costs about as much
as the arithmetic of a small one (`docs/planner.md`, "Speed"): the nodes and the frontier
live in one array, so a step reads one row and writes a block of rows and the picked row,
with its bookkeeping in a branch on small arrays; the nearest node is searched over the
frontier columns in rows of `LANES`; the rollouts run in a branch of their own; and the
loop runs in chunks of `CHUNK` steps, so the samples of a chunk are drawn in one vectorised
call and the loop's stop test is paid once a chunk, not once a step.

A step is four named pieces, each a function of the `_Expansion` it runs with: `_expand`
(the children of the picked nodes), `_grow_step` (the new nodes and counters, on small
arrays), `_step` (the node array's reads and writes around it) and `_chunk` (`CHUNK` steps
and their samples).
"""

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._errors import fits_in_memory
from .config import PlannerConfig, Stop, child_steps, path_steps
from .pieces import Pieces, truncates
from .problem import Children, PlanningProblem, check_dimensions, children, expansion
from .sampling import SAMPLE_BLOCK
from .tree import Plan, Tree, _extract

CHUNK = 16
"""Steps per iteration of the outer loop (a stopped tree wastes at most this many masked steps)."""


LANES = 32
"""The nearest-node search runs over rows of this many nodes. XLA's CPU backend vectorises
a minimum over short rows; one argmin over all the nodes is a serial loop, about 4× slower
at 801 nodes."""


class _Columns(NamedTuple):
    """Where each node field sits in the node array (one row a node)."""

    state: slice
    position: slice
    time: int
    parent: int
    side: int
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


class _Expansion(NamedTuple):
    """What every step of one loop shares: its pieces, the children an expansion rolls out
    (one row a child) and the static sizes (Python ints)."""

    problem: PlanningProblem
    config: PlannerConfig
    capacity: int
    pieces: Pieces
    cuts: bool
    """Whether the goal test cuts a segment at its hit."""
    columns: _Columns
    options: Children
    counts: Any
    """Each child's step count (a Python int for one segment time)."""
    length: int
    """Every child's path: `length + 1` points."""
    durations: int
    width: int
    """Children per expansion."""
    m: int
    """The most nodes one step adds: `batch·width`."""
    side: Any
    duty: Any
    segment: Any
    """The step's children's sides, duty cycles and segment numbers, `(m,)`, in the node
    array's dtype."""


def _expansion(problem: PlanningProblem, config: PlannerConfig, capacity: int, pieces: Pieces, dtype) -> _Expansion:
    """The `_Expansion` of a loop over `problem` with the resolved `pieces`."""
    segment_times = problem.segment_times.astype(dtype)
    durations = segment_times.shape[0]
    options = children(problem.needle, segment_times, config.rolls, config.duties)
    width = options.side.shape[0]
    batch = config.batch
    return _Expansion(
        problem=problem, config=config, capacity=capacity, pieces=pieces, cuts=truncates(pieces.goal),
        columns=_layout(problem), options=options,
        # Per child, as `options`: a Python int for one segment time, as the propagator's contract says.
        counts=child_steps(segment_times, config)[options.segment], length=path_steps(config, durations),
        durations=durations, width=width, m=batch * width, side=jnp.tile(options.side, batch),
        duty=jnp.tile(options.duty, batch), segment=jnp.tile(options.segment, batch).astype(dtype),
    )  # fmt: skip


def _expand(x: _Expansion, rows):
    """The children of node rows: their ends, pauses, whether each is valid, whether it hits,
    and the point each is made from."""
    problem, pieces, columns = x.problem, x.pieces, x.columns
    psi, needle = problem.tissue, problem.needle
    dtype = rows.dtype

    def one(q, t, previous, control, duty, count):
        # Turning the bevel takes a pause: the tip holds its state, the tissue moves on. A
        # straight (duty 1) child turns nothing.
        before = needle.side_control(previous, jnp.zeros_like(previous))
        pause = jnp.where(duty < 1, needle.rotation_pause(before, control), 0.0).astype(dtype)
        count = count if x.durations > 1 else x.length
        path = pieces.propagate(psi, needle, control, q, t + pause, steps=x.length, count=count)
        hit, first = pieces.goal(path, problem)
        cut = jnp.where(hit, first, path.t.shape[0] - 1)
        if x.cuts:
            path = path.truncated(cut)
        end = jnp.concatenate([path.canonical[cut], path.position[cut], path.t[cut][None]])
        return end, pause, pieces.valid(path, problem), hit, cut

    every = jax.vmap(one, in_axes=(None, None, None, 0, 0, 0))  # children of one node
    return jax.vmap(every, in_axes=(0, 0, 0, None, None, None))(
        rows[:, columns.state], rows[:, columns.time], rows[:, columns.side], x.options.control, x.options.duty,
        x.counts,
    )  # fmt: skip


def _free_rows(x: _Expansion, dtype):
    """Rows past the last node: zeros, off the frontier (made where they are used: a
    constant passed into a branch is a copy kernel)."""
    return jnp.zeros((x.m, x.columns.width), dtype).at[:, x.columns.reach].set(jnp.inf)


def _is_running(x: _Expansion, stop, drawn):
    return (stop == Stop.running) & (drawn < x.config.iterations)


def _grow_step(x: _Expansion, picked, pick, counters):
    """One step on small arrays (the picked rows): the `m` rows to write from row `count` on
    (the new nodes in order, then free rows), the picked rows to write back, and the new
    counters."""
    columns, batch, width, m, dtype = x.columns, x.config.batch, x.width, x.m, picked.dtype
    count, drawn, stop, unexpanded = counters
    running = _is_running(x, stop, drawn)
    exhausted = unexpanded == 0  # counted, not reduced from the frontier
    active = running & ~exhausted & (drawn + jnp.arange(batch) < x.config.iterations)
    if batch == 1:
        effective = active
    else:  # a pick an earlier active sample of the step took is spent without effect
        earlier = jnp.tril(pick[:, None] == pick[None, :], k=-1)
        effective = active & ~jnp.any(earlier & active[None, :], axis=1)
    # An exhausted tree skips the rollouts (under vmap, a select).
    expand = functools.partial(_expand, x)
    child_end, pause, child_ok, hit, cut = jax.lax.cond(jnp.any(effective), expand, _nothing(expand), picked)
    child_end, pause, hit = child_end.reshape(-1, columns.time + 1), pause.reshape(-1), hit.reshape(-1)
    feasible = jnp.repeat(effective, width) & child_ok.reshape(-1)
    order = _running_count(feasible)
    added = order[-1]
    full = count + added > x.capacity
    grown = feasible & ~full
    reach = jnp.where(hit[:, None], jnp.inf, child_end[:, columns.position])
    flags = [
        jnp.repeat(pick, width).astype(dtype), x.side, pause, jnp.zeros_like(x.side), hit.astype(dtype),
        x.segment, cut.reshape(-1).astype(dtype), x.duty,
    ]  # fmt: skip
    new = jnp.concatenate([child_end, jnp.stack(flags, axis=1), reach], axis=1)
    match = grown[None, :] & (order[None, :] - 1 == jnp.arange(m)[:, None])  # row r: the r-th new node
    block = jnp.where(jnp.any(match, axis=1)[:, None], new[jnp.argmax(match, axis=1)], _free_rows(x, dtype))
    marked = effective & ~full  # the picks that count as expanded
    picked = _marked(picked, pick, marked, columns)
    stepped = running & ~exhausted & ~full
    change = _running_count(grown & ~hit)[-1] - _running_count(marked)[-1]
    found = jnp.any(grown & hit)
    stop = jnp.where(
        running,
        jnp.select(
            [exhausted, full, found & (x.config.stop == "first_solution")],
            [Stop.exhausted, Stop.capacity, Stop.first_solution],
            Stop.running,
        ),
        stop,
    )
    count = jnp.where(stepped, count + added, count)
    unexpanded = jnp.where(stepped, unexpanded + change, unexpanded)
    drawn = jnp.where(stepped, jnp.minimum(drawn + batch, x.config.iterations), drawn)
    on_step = x.pieces.on_step
    if on_step is not None:
        jax.debug.callback(lambda d, c, r: on_step(d, c) if r else None, drawn, count, stepped, ordered=True)
    return block, picked, tuple(c.astype(jnp.int32) for c in (count, drawn, stop, unexpanded))


def _step(x: _Expansion, lockstep: bool, point, nodes, tally):
    """One step: the nearest frontier node of each sample, the step on its rows, and the
    node array's writes."""
    # Only the node array's reads and writes out here, eight kernels, which XLA's CPU
    # runtime then runs one after another (`docs/planner.md`, "Speed"); the rest of the
    # step runs in a branch on small arrays, skipped once the tree has stopped. The rows
    # from `count` on are free (zeros, off the frontier) and the array has `m` rows past
    # the capacity, so a step writes its block at `count` without reading it first. The
    # loop's integers are one array (`_TALLY`): each loose scalar would be a copy here.
    row, lane = _nearest_parts(point, nodes[:, x.columns.reach].T)
    pick = row * LANES + lane
    picked = nodes[pick]

    # The branches take `row` and `lane`, not `pick`: an operand computed out here would
    # be a kernel of its own.
    def grown(picked, row, lane, tally):
        counters = tuple(tally[_TALLY.count :])
        block, picked, after = _grow_step(x, picked, (row * LANES + lane).astype(jnp.int32), counters)
        running = _is_running(x, after[2], after[1])
        return block, picked, jnp.stack([tally[_TALLY.step] + 1, running, tally[_TALLY.count], *after])

    def idle(picked, row, lane, tally):
        slot = jnp.arange(tally.shape[0])  # step + 1, at = count: one select, not two updates
        tally = jnp.where(slot == _TALLY.at, tally[_TALLY.count], tally + (slot == _TALLY.step))
        return _free_rows(x, picked.dtype), picked, tally

    if lockstep:  # under vmap a cond runs both branches; `grown` alone is a no-op once stopped
        block, picked, tally = grown(picked, row, lane, tally)
    else:
        block, picked, tally = jax.lax.cond(tally[_TALLY.running] > 0, grown, idle, picked, row, lane, tally)
    nodes = jax.lax.dynamic_update_slice_in_dim(nodes, block, tally[_TALLY.at], 0)
    for b in range(x.config.batch):
        nodes = jax.lax.dynamic_update_slice_in_dim(nodes, picked[b, None], pick[b], 0)
    return nodes, tally


def _chunk(x: _Expansion, aligned: bool, lockstep: bool, carry):
    """`CHUNK` steps, and the samples they take, drawn in one call."""
    # Aligned, a chunk of CHUNK steps starts at a multiple of CHUNK·batch samples: whole
    # blocks. Otherwise one block more, and the chunk's window cut out of them.
    nodes, tally = carry
    batch = x.config.batch
    drawn = tally[_TALLY.drawn]
    count = CHUNK * batch
    blocks = count // SAMPLE_BLOCK + (0 if aligned else 1)
    points = jax.vmap(lambda b: x.pieces.sample(x.problem, b, candidates=x.config.candidates))(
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
        return jax.lax.scan(lambda c, point: (_step(x, lockstep, point, *c), None), (nodes, tally), points)[0]

    def next_step(carry):
        points, nodes, tally = carry
        return points, *_step(x, lockstep, points[tally[_TALLY.step]], nodes, tally)

    _, nodes, tally = jax.lax.while_loop(lambda c: c[2][_TALLY.step] < CHUNK, next_step, (points, nodes, tally))
    return nodes, tally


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
    x = _expansion(problem, config, capacity, pieces, state.nodes.dtype)

    def running(carry):
        return _is_running(x, carry[1][_TALLY.stop], carry[1][_TALLY.drawn])

    tally = jnp.stack([0, 1, state.count, state.count, state.drawn, state.stop, state.unexpanded]).astype(jnp.int32)
    nodes, tally = jax.lax.while_loop(running, functools.partial(_chunk, x, aligned, lockstep), (state.nodes, tally))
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
    gap2 = jax.vmap(problem.workspace.target_gap_squared)(nodes[:, columns.position])
    closest = jnp.where(jnp.any(is_goal), 0.0, jnp.sqrt(jnp.min(jnp.where(is_node, gap2, jnp.inf))))
    tree = Tree(
        canonical=nodes[:, columns.state],
        time=time,
        parent=nodes[:, columns.parent].astype(jnp.int32),
        side=nodes[:, columns.side],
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
