"""The time-aware RRT of the thesis (Algorithm 1), its frontier extended in batches, on
fixed-capacity node arrays inside one jitted `lax.while_loop`.

The planning problem is split as OMPL splits it, and each piece is an argument of `plan`
with today's as its default: `propagate` (a segment of the motion model from a state and
time), `valid` (the validity of a whole segment), `goal` (whether, and where first, a
segment reaches the target). The planner itself sees only those. `docs/model.md` ("The
planner") fixes every choice made here: the sample budget, what "expanded" means, goal
nodes as leaves, the batched frontier, the stop reasons and ties.

A `PlanningProblem` is a pytree, so `jax.vmap(lambda p: plan(p, config=c))` plans many
problems (entry angles, entry times, map parameters, seeds) in one call.
"""

import dataclasses
import enum
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._custom_types import ScalarLike, State, TissueMap
from .geometry import Workspace, in_bounds, in_target, inside, path_clearance, path_feasible, target_distance
from .kinematics import AbstractNeedle
from .rollout import Adaptive, Controls, Solver, Status, TipPath, simulate_path
from .rollout import propagate as propagate_segment
from .tissue import as_map


class Stop(enum.IntEnum):
    """Why growing a tree ended (`Tree.stop`); the names are the command line's `stop`."""

    running = 0
    """Still growing (never in a returned tree)."""
    budget = 1
    """All `iterations` samples were drawn."""
    exhausted = 2
    """No node was left to expand: the tree cannot grow."""
    first_solution = 3
    """A goal node was added and `PlannerConfig.stop` is `"first_solution"`."""
    capacity = 4
    """The node arrays were full."""


STOP_RULES = ("budget", "first_solution")
"""The values `PlannerConfig.stop` accepts."""
GOAL_TESTS = ("end",)
"""The values `PlannerConfig.goal` accepts: `"end"` is the thesis's test on node ends."""


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """The planner's static settings: hashable, one compilation per distinct config.

    Args:
        iterations: the sample budget `n` (the thesis's number of iterations).
        batch: samples per frontier step; 1 is the thesis's serial algorithm. On a 2-core
            CPU the serial tree is the fastest per sample (`benchmarks/plan.py`).
        stop: `"budget"` grows the tree to the budget; `"first_solution"` ends at the first
            goal node.
        goal: the built-in goal test when `plan` is given none: `"end"` (the thesis's test
            on the segment's end).
        steps: RK4 steps per segment; every step end is checked, and the chords between
            them. A chord of length `c` strays at most `c²κ_c/8` from the arc (κ_c the
            canonical curvature, here below 0.07 1/cm): for the thesis's 4 cm segments in 4
            steps, < 0.01 cm, inside the default clearance of 0.05 cm.
        capacity: node capacity; default `2·iterations + 1`, which never fills.
        candidates: rejection-sampling tries per sample for a point outside the obstacles
            (or inside a polygonal target); the last try is kept if all fail.

    Raises:
        ValueError: for an unknown `stop` or `goal`, or a non-positive count.
    """

    iterations: int = 400
    batch: int = 1
    stop: str = "budget"
    goal: str = "end"
    steps: int = 4
    capacity: int | None = None
    candidates: int = 16

    def __post_init__(self):
        if self.stop not in STOP_RULES:
            raise ValueError(f"PlannerConfig.stop: expected one of {', '.join(STOP_RULES)}, got {self.stop!r}")
        if self.goal not in GOAL_TESTS:
            raise ValueError(f"PlannerConfig.goal: expected one of {', '.join(GOAL_TESTS)}, got {self.goal!r}")
        for name in ("iterations", "batch", "steps", "candidates"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"PlannerConfig.{name}: expected a positive integer, got {value!r}")
        if self.capacity is not None and (not isinstance(self.capacity, int) or self.capacity < 1):
            raise ValueError(f"PlannerConfig.capacity: expected a positive integer or None, got {self.capacity!r}")

    @property
    def nodes(self) -> int:
        """The node capacity in effect."""
        return self.capacity if self.capacity is not None else 2 * self.iterations + 1


def _as_key(seed):
    seed = jnp.asarray(seed)
    return seed if jax.dtypes.issubdtype(seed.dtype, jax.dtypes.prng_key) else jax.random.key(seed)


def _as_times(times):
    return jnp.atleast_1d(jnp.asarray(times))


class PlanningProblem(eqx.Module):
    """One planning problem, as a pytree of arrays: `jax.vmap` plans many at once.

    Args:
        tissue: the tissue map (a Module map, or a plain `psi(p, t)`, wrapped in a
            `FunctionMap`).
        needle: the motion model and its parameters (`Needle`).
        entry: canonical state at the entry (planar: `(x_c, y_c, θ_c)`, cm, cm, rad).
        workspace: bounds, obstacles and target, in canonical space.
        entry_time: when the needle enters, s (the tissue's phase).
        segment_times: the durations a child segment may take, s, shape `(D,)`.
        goal_bias: probability that a sample is drawn inside the target.
        clearance: distance kept from every obstacle, cm.
        key: a JAX PRNG key, or an integer seed.
    """

    tissue: TissueMap = eqx.field(converter=as_map)
    """The tissue map."""
    needle: AbstractNeedle
    """The motion model."""
    entry: Array = eqx.field(converter=jnp.asarray)
    """Canonical state at the entry."""
    workspace: Workspace
    """Bounds, obstacles and target."""
    entry_time: Array = eqx.field(converter=jnp.asarray, default=0.0)
    """Entry time, s."""
    segment_times: Array = eqx.field(converter=_as_times, default=4.0)
    """Child segment durations, s, shape `(D,)`."""
    goal_bias: Array = eqx.field(converter=jnp.asarray, default=0.1)
    """Probability of a sample in the target."""
    clearance: Array = eqx.field(converter=jnp.asarray, default=0.05)
    """Distance kept from obstacles, cm."""
    key: Array = eqx.field(converter=_as_key, default=0)
    """The PRNG key that draws the samples."""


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
    """Bevel of the segment that led to the node (0 for the root)."""
    expanded: Bool[Array, " C"]
    """Whether the node's children were rolled out."""
    goal: Bool[Array, " C"]
    """Whether the node is a goal node (a leaf)."""
    count: Int[Array, ""]
    """Nodes in the tree."""
    samples: Float[Array, "n 2"]
    """The whole sample sequence (drawn from the key; independent of `batch`)."""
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
    controls: Float[Array, "C 2"]
    """`(bevel, duration s)` rows, consecutive equal bevels merged; durations are differences
    of node times."""
    count: Int[Array, ""]
    """Rows of `controls` in use."""
    reach_time: Float[Array, ""]
    """When the tip reaches the target, s (absolute), NaN when not found."""
    final_canonical: Float[Array, " n"]
    """The goal node's canonical state, NaN when not found."""
    nodes: Int[Array, " C"]
    """Node indices from the entry to the goal, then -1."""
    tree: Tree
    """The tree the plan was taken from."""

    def segments(self) -> list[tuple[int, float]]:
        """The plan's `(bevel, duration s)` pairs as Python numbers (one unbatched plan).

        Returns:
            `count` pairs; empty when nothing was found.
        """
        rows = np.asarray(self.controls)[: int(self.count)]
        return [(int(bevel), float(duration)) for bevel, duration in rows]

    def controls_used(self) -> Controls:
        """`Controls` of the rows in use (one unbatched plan), to roll out or verify.

        Returns:
            `Controls` of length `count`.
        """
        rows = self.controls[: int(self.count)]
        return Controls(rows[:, 0], rows[:, 1])


# --- the pieces ---------------------------------------------------------------------------


def segment_valid(path: TipPath, problem: PlanningProblem) -> Bool[Array, ""]:
    """The default validity test: the rollout finished (no singular map) and its whole path,
    every saved point and the chords between them, is inside the bounds and `clearance` (cm)
    from every obstacle.

    Args:
        path: a segment's `TipPath`.
        problem: the planning problem (its `workspace` and `clearance`).

    Returns:
        Whether the segment is valid.
    """
    return (path.status == Status.ok) & path_feasible(path.position, problem.workspace, problem.clearance)


def goal_at_end(path: TipPath, problem: PlanningProblem) -> tuple[Bool[Array, ""], Int[Array, ""]]:
    """The thesis's goal test: the segment's end lies in the target.

    Args:
        path: a segment's `TipPath`.
        problem: the planning problem (its `workspace.target`).

    Returns:
        `(hit, index)`: whether the end is in the target, and the index of the point the
        child node is made from (the last).
    """
    last = path.t.shape[0] - 1
    return in_target(path.position[last], problem.workspace.target), jnp.int32(last)


_GOALS = {"end": goal_at_end}


def draw_samples(key, n: int, space: Workspace, goal_bias: ScalarLike, candidates: int = 32) -> Float[Array, "n 2"]:
    """`n` samples: with probability `goal_bias` uniform over the target, else uniform over
    the bounds outside the obstacles (rejection sampling, `candidates` tries each).

    Args:
        key: a JAX PRNG key.
        n: samples.
        space: the workspace.
        goal_bias: probability of a sample in the target.
        candidates: tries per sample.

    Returns:
        The samples, cm.
    """
    bias_key, free_key, goal_key = jax.random.split(key, 3)
    bounds = space.bounds
    free = _uniform_in(free_key, bounds[:2], bounds[2:], (n, candidates))
    blocked = jax.vmap(jax.vmap(lambda p: jnp.any(inside(p, space.obstacles))))(free)
    target = space.target.vertices[0]
    goal = _uniform_in(goal_key, jnp.min(target, axis=0), jnp.max(target, axis=0), (n, candidates))
    outside_goal = ~jax.vmap(jax.vmap(lambda p: in_target(p, space.target)))(goal)

    def first(points, rejected):
        index = jnp.where(jnp.all(rejected), candidates - 1, jnp.argmin(rejected))
        return points[index]

    free_pick = jax.vmap(first)(free, blocked)
    goal_pick = jax.vmap(first)(goal, outside_goal)
    towards_goal = jax.random.uniform(bias_key, (n,), dtype=bounds.dtype) < goal_bias
    return jnp.where(towards_goal[:, None], goal_pick, free_pick)


def _uniform_in(key, lower, upper, shape):
    return lower + (upper - lower) * jax.random.uniform(key, shape + (2,), dtype=lower.dtype)


def children(segment_times: Float[Array, " D"]) -> Controls:
    """The controls every expansion rolls out: `(+1, d₁ … d_D)` then `(−1, d₁ … d_D)`.

    Args:
        segment_times: the durations, s.

    Returns:
        `Controls` of length `2·D`.
    """
    bevel = jnp.repeat(jnp.array([1.0, -1.0], segment_times.dtype), segment_times.shape[0])
    return Controls(bevel, jnp.tile(segment_times, 2))


def _cut(path: TipPath, index) -> TipPath:
    """The path up to and including point `index`, later points repeating it."""
    keep = jnp.arange(path.t.shape[0]) <= index
    return path._replace(
        t=jnp.where(keep, path.t, path.t[index]),
        canonical=jnp.where(keep[:, None], path.canonical, path.canonical[index]),
        position=jnp.where(keep[:, None], path.position, path.position[index]),
    )


# --- the planner --------------------------------------------------------------------------


@eqx.filter_jit
def plan(
    problem: PlanningProblem,
    *,
    config: PlannerConfig = PlannerConfig(),
    on_step: Callable | None = None,
    propagate: Callable[..., TipPath] = propagate_segment,
    valid: Callable[[TipPath, PlanningProblem], Any] = segment_valid,
    goal: Callable[[TipPath, PlanningProblem], Any] | None = None,
) -> Plan:
    """Grow the tree of Algorithm 1 from the problem's entry and take its best plan. Pure and
    jitted; `jax.vmap` it over problems.

    Each step draws `batch` samples; each picks its nearest node (Euclidean, canonical
    position) among those neither expanded nor in the target; a sample whose pick an earlier
    sample of the step already took is spent without effect; every child of every picked
    node (`children(segment_times)`) is rolled out in one vmapped call, checked in one
    vectorised test, and the valid ones appended in sample order. A child whose segment
    reaches the target is a goal node, and a leaf.

    Args:
        problem: the `PlanningProblem`.
        config: the static settings (`PlannerConfig`).
        on_step: called on the host with `(samples drawn, nodes)` after every step through
            `jax.debug.callback` (a progress bar; it costs a host round trip per step).
        propagate: `propagate(psi, needle, control, q, t, *, steps) -> TipPath`, one segment.
        valid: `valid(path, problem) -> bool`, whether a segment may join the tree.
        goal: `goal(path, problem) -> (hit, index)`, whether a segment reaches the target and
            the point the child is made from; by default the test `config.goal` names.

    Returns:
        The `Plan`, with its `Tree`.
    """
    goal = goal or _GOALS[config.goal]
    psi, needle = problem.tissue, problem.needle
    space = problem.workspace
    entry = jnp.asarray(problem.entry)
    dtype = entry.dtype
    n, batch, capacity = config.iterations, config.batch, config.nodes
    samples = draw_samples(problem.key, n, space, problem.goal_bias, config.candidates)
    options = children(problem.segment_times.astype(dtype))
    width = options.bevel.shape[0]  # children per expansion
    root_goal = in_target(needle.position(entry), space.target)
    tree = Tree(
        canonical=jnp.zeros((capacity,) + entry.shape, dtype).at[0].set(entry),
        time=jnp.zeros(capacity, dtype).at[0].set(jnp.asarray(problem.entry_time, dtype)),
        parent=jnp.full(capacity, -1, jnp.int32),
        bevel=jnp.zeros(capacity, dtype),
        expanded=jnp.zeros(capacity, bool),
        goal=jnp.zeros(capacity, bool).at[0].set(root_goal),
        count=jnp.int32(1),
        samples=samples,
        drawn=jnp.int32(0),
        stop=jnp.where(root_goal & (config.stop == "first_solution"), Stop.first_solution, Stop.running).astype(
            jnp.int32
        ),
        best=jnp.int32(-1),
        closest=jnp.asarray(jnp.inf, dtype),
    )
    nodes = jnp.arange(capacity)

    def step(tree):
        expandable = (nodes < tree.count) & ~tree.expanded & ~tree.goal
        exhausted = ~jnp.any(expandable)
        index = tree.drawn + jnp.arange(batch)
        active = (index < n) & ~exhausted
        points = samples[jnp.minimum(index, n - 1)]
        positions = jax.vmap(needle.position)(tree.canonical)
        distance2 = jnp.sum((points[:, None, :] - positions[None, :, :]) ** 2, axis=-1)
        pick = jnp.argmin(jnp.where(expandable[None, :], distance2, jnp.inf), axis=1)  # ties: lower index
        earlier = jnp.tril(pick[:, None] == pick[None, :], k=-1)
        effective = active & ~jnp.any(earlier & active[None, :], axis=1)

        parents = jnp.repeat(pick, width)
        child = jax.tree.map(lambda c: jnp.tile(c, batch), options)
        paths = jax.vmap(lambda q, t, c: propagate(psi, needle, c, q, t, steps=config.steps))(
            tree.canonical[parents], tree.time[parents], child
        )
        hit, first = jax.vmap(lambda p: goal(p, problem))(paths)
        last = paths.t.shape[1] - 1
        cut = jnp.where(hit, first, last)
        paths = jax.vmap(_cut)(paths, cut)
        feasible = jnp.repeat(effective, width) & jax.vmap(lambda p: valid(p, problem))(paths)
        rows = jnp.arange(parents.shape[0])
        slot = tree.count + jnp.cumsum(feasible) - 1
        added = jnp.sum(feasible)
        full = tree.count + added > capacity
        slot = jnp.where(feasible & ~full, slot, capacity)  # out of range: dropped

        def put(array, values):
            return array.at[slot].set(values, mode="drop")

        grown = tree._replace(
            canonical=put(tree.canonical, paths.canonical[rows, cut]),
            time=put(tree.time, paths.t[rows, cut]),
            parent=put(tree.parent, parents.astype(jnp.int32)),
            bevel=put(tree.bevel, child.bevel),
            goal=put(tree.goal, hit),
            expanded=tree.expanded.at[jnp.where(effective & ~full, pick, capacity)].set(True, mode="drop"),
            count=jnp.where(full, tree.count, tree.count + added).astype(jnp.int32),
            drawn=jnp.where(exhausted | full, tree.drawn, jnp.minimum(tree.drawn + batch, n)).astype(jnp.int32),
        )
        found = jnp.any(feasible & hit) & ~full
        stop = jnp.select(
            [exhausted, full, found & (config.stop == "first_solution")],
            [Stop.exhausted, Stop.capacity, Stop.first_solution],
            Stop.running,
        ).astype(jnp.int32)
        grown = grown._replace(stop=stop)
        if on_step is not None:
            jax.debug.callback(on_step, grown.drawn, grown.count, ordered=True)
        return grown

    tree = jax.lax.while_loop(lambda tr: (tr.stop == Stop.running) & (tr.drawn < n), step, tree)
    tree = tree._replace(stop=jnp.where(tree.stop == Stop.running, Stop.budget, tree.stop).astype(jnp.int32))
    is_node = nodes < tree.count
    arrival = jnp.where(is_node & tree.goal, tree.time, jnp.inf)
    best = jnp.where(jnp.any(is_node & tree.goal), jnp.argmin(arrival), -1)
    distances = jax.vmap(lambda q: target_distance(needle.position(q), space.target))(tree.canonical)
    closest = jnp.min(jnp.where(is_node, distances, jnp.inf))
    return _extract(tree._replace(best=best.astype(jnp.int32), closest=closest))


def _extract(tree: Tree) -> Plan:
    """Walk back from the best goal node and merge equal consecutive bevels, in jit."""
    capacity = tree.time.shape[0]

    def walk(carry):
        chain, node, depth = carry
        return chain.at[depth].set(node), tree.parent[node], depth + 1

    chain, _, depth = jax.lax.while_loop(
        lambda carry: carry[1] >= 0, walk, (jnp.full(capacity, -1, jnp.int32), tree.best, jnp.int32(0))
    )
    position = jnp.arange(capacity)
    ordered = jnp.where(position < depth, chain[jnp.clip(depth - 1 - position, 0, capacity - 1)], -1)
    # Edge i (1 ≤ i < depth) leads from ordered[i - 1] to ordered[i].
    edge = (position >= 1) & (position < depth)
    node, before = jnp.maximum(ordered, 0), jnp.maximum(jnp.roll(ordered, 1), 0)
    bevel = tree.bevel[node]
    starts_run = edge & ((position == 1) | (bevel != jnp.roll(bevel, 1)))
    run = jnp.where(edge, jnp.cumsum(starts_run) - 1, capacity)  # out of range: dropped
    count = jnp.sum(starts_run).astype(jnp.int32)
    start = jnp.full(capacity, jnp.inf, tree.time.dtype).at[run].min(tree.time[before], mode="drop")
    end = jnp.full(capacity, -jnp.inf, tree.time.dtype).at[run].max(tree.time[node], mode="drop")
    used = position < count
    controls = jnp.stack(
        [
            jnp.zeros(capacity, tree.bevel.dtype).at[run].set(bevel, mode="drop"),
            jnp.where(used, end - start, 0.0),
        ],
        axis=1,
    )
    found = tree.best >= 0
    goal = jnp.maximum(tree.best, 0)
    return Plan(
        found=found,
        controls=controls,
        count=count,
        reach_time=jnp.where(found, tree.time[goal], jnp.nan),
        final_canonical=jnp.where(found, tree.canonical[goal], jnp.nan),
        nodes=ordered.astype(jnp.int32),
        tree=tree,
    )


# --- paths of a tree --------------------------------------------------------------------------


@eqx.filter_jit
def edge_paths(
    tree: Tree, problem: PlanningProblem, *, steps: int = 4, propagate: Callable[..., TipPath] = propagate_segment
) -> TipPath:
    """The segment that led to each node, propagated again as the planner propagated it (the
    tree stores no paths). The root's, and those of unused slots, have zero duration.

    Args:
        tree: a grown `Tree`.
        problem: its `PlanningProblem`.
        steps: the planner's steps per segment (`PlannerConfig.steps`).
        propagate: the planner's propagator.

    Returns:
        A `TipPath` whose leaves have a leading axis of the tree's capacity.
    """
    parent = jnp.maximum(tree.parent, 0)
    duration = jnp.where(tree.parent >= 0, tree.time - tree.time[parent], 0.0)
    return jax.vmap(lambda q, t, c: propagate(problem.tissue, problem.needle, c, q, t, steps=steps))(
        tree.canonical[parent], tree.time[parent], Controls(tree.bevel, duration)
    )


@eqx.filter_jit
def plan_path(plan: Plan, problem: PlanningProblem, *, steps: int = 4) -> TipPath:
    """The plan's path from the entry to the goal, edge after edge, as the planner saw it.

    Args:
        plan: a `Plan`.
        problem: its `PlanningProblem`.
        steps: the planner's steps per segment (`PlannerConfig.steps`).

    Returns:
        One `TipPath`; points of unused edges are `valid = False`.
    """
    edges = edge_paths(plan.tree, problem, steps=steps)
    nodes = plan.nodes[1:]
    picked = jax.tree.map(lambda leaf: leaf[jnp.maximum(nodes, 0)], edges)
    flat = jax.tree.map(lambda leaf: leaf.reshape((-1,) + leaf.shape[2:]), picked)
    used = jnp.repeat(nodes > 0, steps + 1)
    return flat._replace(valid=flat.valid & used, status=jnp.max(picked.status))


# --- verification ---------------------------------------------------------------------------


class PlanCheck(NamedTuple):
    """A plan re-simulated from the entry, tested against the workspace."""

    inside_bounds: Bool[Array, ""]
    """Whether every saved point is inside the bounds."""
    clearance: Float[Array, ""]
    """Least distance (cm) between the path (all saves and chords) and any obstacle."""
    in_target: Bool[Array, ""]
    """Whether the tip is in the target at the plan's end."""
    final_canonical: State
    """The canonical state at the plan's end."""
    status: Int[Array, ""]
    """The rollout's `Status` value."""

    @property
    def ok(self) -> Bool[Array, ""]:
        """The rollout finished, inside the bounds, clear of every obstacle, in the target."""
        return (self.status == Status.ok) & self.inside_bounds & (self.clearance > 0) & self.in_target


@eqx.filter_jit
def check_plan(
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    t0: ScalarLike,
    space: Workspace,
    *,
    solver: Solver = Adaptive(),
) -> PlanCheck:
    """Run `controls` from `entry` at `t0` with the accurate solver and test the whole path
    against the bounds, the obstacles and the target.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        controls: the plan's controls (`Plan.controls_used()`).
        entry: canonical state at `t0`.
        t0: entry time, s.
        space: the workspace.
        solver: the rollout's solver (`Adaptive()`).

    Returns:
        The `PlanCheck`.
    """
    path = simulate_path(psi, needle, controls, entry, t0, solver=solver)
    points = path.position
    return PlanCheck(
        inside_bounds=jnp.all(in_bounds(points, space.bounds)),
        clearance=path_clearance(points, space.obstacles),
        in_target=in_target(points[-1], space.target),
        final_canonical=path.canonical[-1],
        status=path.status,
    )
