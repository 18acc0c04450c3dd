"""Robust plan selection (`docs/uncertainty.md`, "Robust choices"): of a tree's earliest goal
nodes, the branch most likely to succeed under the noise, every branch judged on the same
sampled needles.

    choice = nj.robust_plan(planned, problem, noise, goal=config.goal, samples=10_000)
    choice.plan, choice.estimate.p_success, choice.p_success  # the chosen, and every candidate's

The earliest plan of a tree (`Tree.best`) stops where it first meets the target; under any
noise its needles graze the target's edge, and often an obstacle's. A later goal node on
another branch can be much more likely to succeed.
"""

from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float, Int

from .._errors import InputError, positive_integer
from .._success import SuccessEstimate, p_success, polyline_schedule
from .._uncertainty import Noise
from .problem import PlanningProblem
from .tree import Plan, Tree, _extract

CANDIDATES = 16
"""Goal nodes evaluated by default: the earliest this many."""

ROW_BUCKET = 8
"""Candidates' controls are padded to a multiple of this many rows (and their schedules to
one length), so that one compilation judges them all."""


class RobustPlan(NamedTuple):
    """What `robust_plan` chose, and what it compared."""

    plan: Plan
    """The chosen branch, a `Plan` of the same tree (its `tree.best` the chosen goal node)."""
    estimate: SuccessEstimate
    """The chosen branch's P(success)."""
    nodes: Int[np.ndarray, " k"]
    """The goal nodes evaluated, the earliest reach first (ties: the lower index)."""
    p_success: Float[np.ndarray, " k"]
    """Each one's estimate, on the same draws."""
    ci: Float[np.ndarray, "k 2"]
    """Each one's Wilson 95 % interval."""
    chosen: int
    """The chosen one's place in `nodes`: the highest estimate, ties going to the earlier reach."""


def goal_candidates(tree: Tree, candidates: int = CANDIDATES) -> Int[np.ndarray, " k"]:
    """The tree's earliest goal nodes (one unbatched tree).

    Args:
        tree: a grown `Tree`.
        candidates: how many at most.

    Returns:
        Up to `candidates` node indices, by reach time (ties: the lower index); empty when no
        node reached the target.

    Raises:
        InputError: for a count that is not a positive integer.
    """
    positive_integer("goal_candidates: candidates", candidates)
    count = int(tree.count)
    goal = np.flatnonzero(np.asarray(tree.goal)[:count])
    order = np.argsort(np.asarray(tree.time)[goal], kind="stable")  # stable: ties keep the lower index
    return goal[order][:candidates].astype(np.int32)


@eqx.filter_jit
def _branch(tree: Tree, node: Any, needle: Any) -> Plan:
    """The plan that ends at goal node `node`."""
    return _extract(tree._replace(best=jnp.asarray(node, jnp.int32)), needle)


def robust_plan(
    planned: Plan,
    problem: PlanningProblem,
    noise: Noise,
    *,
    candidates: int = CANDIDATES,
    goal: str = "along",
    samples: int = 10_000,
    seed: int = 0,
    devices: int | None = None,
) -> RobustPlan:
    """The most probable plan among a tree's earliest goal nodes (`docs/uncertainty.md`):
    each branch's P(success) under `noise` (`p_success`, the same `seed`, so the same sampled
    needles), and the branch with the highest, ties going to the earlier reach. In 2D and 3D.

    Every candidate's controls are padded to one row count and its steps to one schedule
    length: one compilation judges them all.

    Args:
        planned: a found plan (one, unbatched: `plan`'s result).
        problem: its planning problem (map, needle, entry, entry time, workspace).
        noise: the standard deviations.
        candidates: how many of the earliest goal nodes to evaluate.
        goal: `"along"` or `"end"`, as the plan was grown (`PlannerConfig.goal`).
        samples: sampled needles per candidate.
        seed: the draws' seed.
        devices: how many devices to shard the samples over (default all).

    Returns:
        The `RobustPlan`.

    Raises:
        InputError: for a plan that found nothing, or input `p_success` refuses.
    """
    if jnp.ndim(planned.found) != 0:
        raise InputError("robust_plan: planned", "one plan (no leading axis)", f"found of shape {planned.found.shape}")
    if not bool(planned.found):
        raise InputError("robust_plan: planned", "a plan that reached the target", "one that found nothing")
    nodes = goal_candidates(planned.tree, candidates)
    needle = problem.needle
    branches = [_branch(planned.tree, node, needle) for node in nodes]
    most = max(int(branch.count) for branch in branches)
    rows = -(-most // ROW_BUCKET) * ROW_BUCKET
    controls = [branch.controls_used(needle, rows=rows) for branch in branches]
    length = max(polyline_schedule(needle, c).row.size for c in controls)
    estimates = [
        p_success(
            problem.tissue,
            needle,
            c,
            problem.entry,
            problem.entry_time,
            problem.workspace,
            noise,
            goal=goal,
            samples=samples,
            seed=seed,
            devices=devices,
            schedule=polyline_schedule(needle, c, length=length),
        )  # fmt: skip
        for c in controls
    ]
    p = np.array([estimate.p_success for estimate in estimates])
    chosen = int(np.argmax(p))  # the first of the highest: the earliest reach
    return RobustPlan(
        plan=branches[chosen], estimate=estimates[chosen], nodes=nodes, p_success=p,
        ci=np.array([estimate.ci for estimate in estimates]), chosen=chosen,
    )  # fmt: skip
