"""The time-aware RRT of the thesis (Algorithm 1), its frontier extended in batches, on
fixed-capacity node arrays inside one jitted `lax.while_loop`.

The planning problem is split as OMPL splits it: `propagate` (a segment of the motion model
from a state and time), `segment_feasible` (the validity of the whole segment), the goal test
(`in_target` on the segment's end) — and a planner that only sees those. model.md's
"Planning" section fixes every choice made here: the sample budget, what "expanded" means,
goal nodes as leaves, the batched frontier, the stop reasons and ties.
"""

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._custom_types import Configuration, ScalarLike, TissueMap
from .geometry import Workspace, in_bounds, in_target, inside, path_clearance, path_feasible, target_distance
from .kinematics import Needle
from .rollout import Adaptive, Controls, FixedStep, TipPath, simulate_path
from .rollout import controls as make_controls

RUNNING, BUDGET, EXHAUSTED, FIRST_SOLUTION, CAPACITY = range(5)
STOP_NAMES = ("running", "budget", "exhausted", "first_solution", "capacity")
"""`Tree.stop` codes by index; interface.md's `stop` is the name."""


class PlannerConfig(NamedTuple):
    """The planner's static settings (hashable: one compilation per distinct config)."""

    iterations: int = 400
    """The sample budget `n` (the thesis's number of iterations)."""
    batch: int = 1
    """Samples per frontier step; 1 is the thesis's serial algorithm. On a 2-core CPU the
    serial tree is the fastest per sample (`benchmarks/plan.py`): a step's cost grows with
    its children, and samples that pick the same node are spent without effect. Larger
    batches pay off where a step's fixed cost dominates (accelerators)."""
    stop: str = "budget"
    """`"budget"` grows the tree to the budget; `"first_solution"` ends at the first goal node."""
    steps: int = 4
    """RK4 steps per segment; every step end is checked, and the chords between them. A chord
    of length `c` strays at most `c²κ_c/8` from the arc (κ_c the canonical curvature, here
    below 0.07 1/cm): for the thesis's 4 cm segments in 4 steps, < 0.01 cm, inside the
    default clearance of 0.05 cm. 4 steps plan ~1.7× faster than 8 (`benchmarks/plan.py`)."""
    capacity: int | None = None
    """Node capacity; default `2·iterations + 1`, which never fills."""
    candidates: int = 16
    """Rejection-sampling tries per sample for a point outside the obstacles (or inside a
    polygonal target); the last try is kept if all fail."""

    @property
    def nodes(self) -> int:
        return self.capacity if self.capacity is not None else 2 * self.iterations + 1


class Tree(NamedTuple):
    """A grown tree and how growing it ended. Arrays have the capacity's length; the first
    `count` entries are nodes (node 0 is the entry)."""

    canonical: Float[Array, "C 3"]
    time: Float[Array, " C"]
    """When each node is reached, s (absolute: entry time + depth·segment_time)."""
    parent: Int[Array, " C"]
    """Parent index (-1 for the root)."""
    bevel: Float[Array, " C"]
    """Bevel of the segment that led to the node (0 for the root)."""
    expanded: Bool[Array, " C"]
    goal: Bool[Array, " C"]
    count: Int[Array, ""]
    samples: Float[Array, "n 2"]
    """The whole sample sequence (drawn up front from the seed; independent of `batch`)."""
    drawn: Int[Array, ""]
    """Samples drawn when growing stopped (interface.md's `iterations`)."""
    stop: Int[Array, ""]
    best: Int[Array, ""]
    """The goal node reached earliest (ties: lower index), or -1."""
    closest: Float[Array, ""]
    """Least distance (cm) from any node's tip to the target."""


def propagate(
    psi: TissueMap, needle: Needle, q: Configuration, t: ScalarLike, bevel: ScalarLike, duration: ScalarLike, steps: int
) -> TipPath:
    """One segment of the motion model from canonical `q` at time `t` (s): OMPL's state
    propagator, built from the rollout as `ODESolver::getStatePropagator` is from an ODE."""
    ctrl = Controls(jnp.reshape(bevel, (1,)).astype(q.dtype), jnp.reshape(duration, (1,)).astype(q.dtype))
    return simulate_path(psi, needle, ctrl, q, t, solver=FixedStep(steps))


def segment_feasible(path: TipPath, space: Workspace, clearance: ScalarLike):
    """A segment is valid when the rollout finished (no singular map) and its whole path is
    inside the bounds and `clearance` (cm) from every obstacle."""
    return (path.status == 0) & path_feasible(path.canonical[:, :2], space, clearance)


def _uniform_in(key, lower, upper, shape):
    return lower + (upper - lower) * jax.random.uniform(key, shape + (2,), dtype=lower.dtype)


def draw_samples(key, n: int, space: Workspace, goal_bias: ScalarLike, candidates: int = 32) -> Float[Array, "n 2"]:
    """`n` samples: with probability `goal_bias` uniform over the target, else uniform over
    the bounds outside the obstacles (rejection sampling, `candidates` tries each)."""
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


def grow(
    psi: TissueMap,
    needle: Needle,
    entry: Configuration,
    t0: ScalarLike,
    space: Workspace,
    segment_time: ScalarLike,
    goal_bias: ScalarLike,
    clearance: ScalarLike,
    key,
    config: PlannerConfig = PlannerConfig(),
    on_step: Callable | None = None,
) -> Tree:
    """Grow the tree of Algorithm 1 from canonical `entry` at time `t0` (s). Pure and
    jittable; `plan_tree` is the jitted entry point for built-in or module maps. `on_step`,
    if given, is called on the host with `(samples drawn, nodes)` after every step through
    `jax.debug.callback` (a progress bar; it costs a host round trip per step).

    Each step draws `batch` samples; each picks its nearest node (Euclidean, canonical
    position) among those neither expanded nor in the target; a sample whose pick an earlier
    sample of the step already took is spent without effect; both children of every picked
    node (bevel +1, then −1) are rolled out in one vmapped call for `segment_time` seconds,
    checked in one vectorised test, and the feasible ones appended in sample order.
    """
    entry = jnp.asarray(entry)
    dtype = entry.dtype
    n, batch, capacity = config.iterations, config.batch, config.nodes
    samples = draw_samples(key, n, space, goal_bias, config.candidates)
    t0 = jnp.asarray(t0, dtype)
    root_goal = in_target(entry[:2], space.target)
    tree = Tree(
        canonical=jnp.zeros((capacity, 3), dtype).at[0].set(entry),
        time=jnp.zeros(capacity, dtype).at[0].set(t0),
        parent=jnp.full(capacity, -1, jnp.int32),
        bevel=jnp.zeros(capacity, dtype),
        expanded=jnp.zeros(capacity, bool),
        goal=jnp.zeros(capacity, bool).at[0].set(root_goal),
        count=jnp.int32(1),
        samples=samples,
        drawn=jnp.int32(0),
        stop=jnp.where(root_goal & (config.stop == "first_solution"), FIRST_SOLUTION, RUNNING).astype(jnp.int32),
        best=jnp.int32(-1),
        closest=jnp.asarray(jnp.inf, dtype),
    )
    nodes = jnp.arange(capacity)
    bevels = jnp.array([1.0, -1.0], dtype)

    def step(tree):
        expandable = (nodes < tree.count) & ~tree.expanded & ~tree.goal
        exhausted = ~jnp.any(expandable)
        index = tree.drawn + jnp.arange(batch)
        active = (index < n) & ~exhausted
        points = samples[jnp.minimum(index, n - 1)]
        distance2 = jnp.sum((points[:, None, :] - tree.canonical[None, :, :2]) ** 2, axis=-1)
        pick = jnp.argmin(jnp.where(expandable[None, :], distance2, jnp.inf), axis=1)  # ties: lower index
        earlier = jnp.tril(pick[:, None] == pick[None, :], k=-1)
        effective = active & ~jnp.any(earlier & active[None, :], axis=1)

        parents = jnp.repeat(pick, 2)
        child_bevel = jnp.tile(bevels, batch)
        paths = jax.vmap(lambda q, t, s: propagate(psi, needle, q, t, s, segment_time, config.steps))(
            tree.canonical[parents], tree.time[parents], child_bevel
        )
        feasible = jnp.repeat(effective, 2) & jax.vmap(lambda p: segment_feasible(p, space, clearance))(paths)
        ends = paths.canonical[:, -1]
        slot = tree.count + jnp.cumsum(feasible) - 1
        added = jnp.sum(feasible)
        full = tree.count + added > capacity
        slot = jnp.where(feasible & ~full, slot, capacity)  # out of range: dropped

        def put(array, values):
            return array.at[slot].set(values, mode="drop")

        goal_child = jax.vmap(lambda p: in_target(p, space.target))(ends[:, :2])
        grown = tree._replace(
            canonical=put(tree.canonical, ends),
            time=put(tree.time, tree.time[parents] + segment_time),
            parent=put(tree.parent, parents.astype(jnp.int32)),
            bevel=put(tree.bevel, child_bevel),
            goal=put(tree.goal, goal_child),
            expanded=tree.expanded.at[jnp.where(effective & ~full, pick, capacity)].set(True, mode="drop"),
            count=jnp.where(full, tree.count, tree.count + added).astype(jnp.int32),
            drawn=jnp.where(exhausted | full, tree.drawn, jnp.minimum(tree.drawn + batch, n)).astype(jnp.int32),
        )
        found = jnp.any(feasible & goal_child) & ~full
        stop = jnp.select(
            [exhausted, full, found & (config.stop == "first_solution")],
            [EXHAUSTED, CAPACITY, FIRST_SOLUTION],
            RUNNING,
        ).astype(jnp.int32)
        grown = grown._replace(stop=stop)
        if on_step is not None:
            jax.debug.callback(on_step, grown.drawn, grown.count, ordered=True)
        return grown

    tree = jax.lax.while_loop(lambda tr: (tr.stop == RUNNING) & (tr.drawn < n), step, tree)
    tree = tree._replace(stop=jnp.where(tree.stop == RUNNING, BUDGET, tree.stop).astype(jnp.int32))
    is_node = nodes < tree.count
    arrival = jnp.where(is_node & tree.goal, tree.time, jnp.inf)
    best = jnp.where(jnp.any(is_node & tree.goal), jnp.argmin(arrival), -1)
    closest = jnp.min(
        jnp.where(is_node, jax.vmap(lambda q: target_distance(q[:2], space.target))(tree.canonical), jnp.inf)
    )
    return tree._replace(best=best.astype(jnp.int32), closest=closest)


@functools.partial(jax.jit, static_argnames=("factory", "config", "on_step"))
def plan_tree(
    factory: Callable[..., TissueMap],
    map_parameters: dict,
    needle: Needle,
    entry: Configuration,
    t0: ScalarLike,
    space: Workspace,
    segment_time: ScalarLike,
    goal_bias: ScalarLike,
    clearance: ScalarLike,
    seed,
    config: PlannerConfig = PlannerConfig(),
    on_step: Callable | None = None,
) -> Tree:
    """`grow`, jitted, with the map given as a factory and its parameters: another scenario
    with the same map factory, config and padded sizes reuses the compilation."""
    psi = factory(**map_parameters)
    return grow(
        psi, needle, entry, t0, space, segment_time, goal_bias, clearance, jax.random.key(seed), config, on_step
    )


class Plan(NamedTuple):
    """The shortest feasible path of a tree, as controls to run from the entry."""

    found: bool
    controls: list[tuple[int, float]]
    """`(bevel, duration s)`, consecutive equal bevels merged."""
    reach_time: float | None
    final_canonical: np.ndarray | None
    nodes: list[int]
    """Node indices from the entry to the goal."""


def extract_plan(tree: Tree, segment_time: float) -> Plan:
    """Walk back from the best goal node (on the host: a handful of nodes)."""
    best = int(tree.best)
    if best < 0:
        return Plan(False, [], None, None, [])
    parent, bevel = np.asarray(tree.parent), np.asarray(tree.bevel)
    chain = [best]
    while parent[chain[-1]] >= 0:
        chain.append(int(parent[chain[-1]]))
    chain.reverse()
    controls: list[tuple[int, float]] = []
    for node in chain[1:]:
        s = int(bevel[node])
        if controls and controls[-1][0] == s:
            controls[-1] = (s, controls[-1][1] + float(segment_time))
        else:
            controls.append((s, float(segment_time)))
    return Plan(True, controls, float(tree.time[best]), np.asarray(tree.canonical[best]), chain)


class PlanCheck(NamedTuple):
    """A plan re-simulated from the entry with the accurate solver."""

    inside_bounds: bool
    clearance: float
    """Least distance (cm) between the path (all saves and chords) and any obstacle."""
    in_target: bool
    """Whether the tip is in the target at the plan's end."""
    final_canonical: np.ndarray
    status: int

    @property
    def ok(self) -> bool:
        return self.status == 0 and self.inside_bounds and self.clearance > 0 and self.in_target


def check_plan(psi: TissueMap, needle: Needle, entry, t0: float, controls, space: Workspace, solver=None) -> PlanCheck:
    """Run `controls` from `entry` at `t0` with the adaptive solver and test the whole path
    against the bounds, the obstacles and the target."""
    path = jax.jit(
        lambda: simulate_path(psi, needle, make_controls(controls), jnp.asarray(entry), t0, solver=solver or Adaptive())
    )()
    points = path.canonical[:, :2]
    return PlanCheck(
        inside_bounds=bool(jnp.all(in_bounds(points, space.bounds))),
        clearance=float(path_clearance(points, space.obstacles)),
        in_target=bool(in_target(points[-1], space.target)),
        final_canonical=np.asarray(path.canonical[-1]),
        status=int(path.status),
    )
