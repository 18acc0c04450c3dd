"""A plan after planning: the segments of its tree propagated again as the planner
propagated them (the tree stores no paths), and the plan verified by an accurate
re-simulation.
"""

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._custom_types import ScalarLike, State, TissueMap
from .._geometry import AbstractWorkspace, in_bounds
from .._needle.base import AbstractNeedle
from .._results import Status, TipPath
from .._rollout import AbstractSolver, Adaptive, FixedStep, simulate_path
from .._rollout import propagate as propagate_segment
from .config import PlannerConfig, child_steps, path_steps, with_max_steps
from .pieces import Propagator
from .problem import PlanningProblem
from .tree import Plan, Tree

VERIFY_SOLVER = FixedStep(1024, stacked=True)
"""The accurate re-simulation of a plan: RK4, 1,024 steps a segment. It compiles in a fraction
of the adaptive solve's time and stays within 1e-6 cm of it (`benchmarks/cli.py` prints
the error). Its state stacked: it re-simulates a few plans or starts at a time."""
VERIFY_BUCKET = 8
"""Plans are verified padded to a multiple of this many segments: one compilation serves
them all."""


def edge_paths(
    tree: Tree,
    problem: PlanningProblem,
    *,
    config: PlannerConfig = PlannerConfig(),
    propagate: Propagator = propagate_segment,
) -> TipPath:
    """The segment that led to each node, propagated again as the planner propagated it (the
    tree stores no paths): from the parent's state at the end of any bevel-rotation pause,
    over the segment time the child took, in the same step counts, with the same
    propagator, and cut where the planner cut it. Each path's point `tree.cut` is the node
    itself (to rounding); later points repeat it, `valid = False`. The root's path, and
    those of unused slots, have zero duration.

    Args:
        tree: a grown `Tree`.
        problem: its `PlanningProblem`.
        config: the planner's settings the tree was grown with (`steps`, `max_steps`,
            `duties`).
        propagate: the planner's propagator (`planning.Propagator`).

    Returns:
        A `TipPath` whose leaves have a leading axis of the tree's capacity.
    """
    # max_steps from concrete segment times, as `plan` works it out: inside the jit they are traced.
    return _replayed_edges(tree, problem, with_max_steps(config, problem.segment_times), propagate)


@eqx.filter_jit
def _replayed_edges(tree: Tree, problem: PlanningProblem, config: PlannerConfig, propagate: Propagator) -> TipPath:
    segment_times = problem.segment_times.astype(tree.time.dtype)
    durations = segment_times.shape[0]
    length = path_steps(config, durations)
    counts = child_steps(segment_times, config)
    parent = jnp.maximum(tree.parent, 0)
    child = tree.parent >= 0
    start = tree.time[parent] + jnp.where(child, tree.pause, 0.0)  # after any bevel-rotation pause
    duration = jnp.where(child, segment_times[tree.segment], 0.0)

    def replay(q, t, control, count, cut):
        path = propagate(
            problem.tissue, problem.needle, control, q, t, steps=length, count=count if durations > 1 else length
        )
        return path.truncated(cut)

    return jax.vmap(replay)(
        tree.canonical[parent],
        start,
        problem.needle.side_control(tree.side, duration, tree.duty if config.duty_cycled else None),
        counts[tree.segment],
        jnp.where(child, tree.cut, 0),
    )


def plan_path(
    plan: Plan,
    problem: PlanningProblem,
    *,
    config: PlannerConfig = PlannerConfig(),
    propagate: Propagator = propagate_segment,
) -> TipPath:
    """The plan's path from the entry to the goal, edge after edge, as the planner saw it.

    Args:
        plan: a `Plan`.
        problem: its `PlanningProblem`.
        config: the planner's settings the plan was made with.
        propagate: the planner's propagator.

    Returns:
        One `TipPath`; points of unused edges, and those after a cut, are `valid = False`.
    """
    return _joined_edges(plan, edge_paths(plan.tree, problem, config=config, propagate=propagate))


@eqx.filter_jit
def _joined_edges(plan: Plan, edges: TipPath) -> TipPath:
    nodes = plan.nodes[1:]
    picked = jax.tree.map(lambda leaf: leaf[jnp.maximum(nodes, 0)], edges)
    flat = jax.tree.map(lambda leaf: leaf.reshape((-1,) + leaf.shape[2:]), picked)
    used = jnp.repeat(nodes > 0, edges.t.shape[1])
    return flat._replace(valid=flat.valid & used, status=jnp.max(picked.status))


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
    space: AbstractWorkspace,
    *,
    solver: AbstractSolver = Adaptive(),
) -> PlanCheck:
    """Run `controls` from `entry` at `t0` with the accurate solver and test the whole path
    against the bounds, the obstacles and the target (the workspace's own tests, every point
    and chord).

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        controls: the plan's controls (`Plan.controls_used(needle)`).
        entry: canonical state at `t0`.
        t0: entry time, s.
        space: the workspace, of the needle's dimension.
        solver: the rollout's solver (`Adaptive()`).

    Returns:
        The `PlanCheck`.
    """
    path = simulate_path(psi, needle, controls, entry, t0, solver=solver)
    points = path.position  # after an early stop, the stop state
    return PlanCheck(
        inside_bounds=jnp.all(in_bounds(points, space.bounds)),
        clearance=space.clearance(points),
        in_target=space.target_contains(points[-1]),
        final_canonical=path.canonical[-1],
        status=path.status,
    )
