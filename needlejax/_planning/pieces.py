"""What the planner sees besides the problem's arrays (OMPL's split): the propagator, the
validity of a segment, the goal test, the sampler and a progress callback, each an argument
of `plan` with the library's as its default.
"""

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Int

from .._custom_types import ScalarLike, State, TissueMap
from .._needle.base import AbstractNeedle
from .._results import Status, TipPath
from .._rollout import propagate as propagate_segment
from .config import PlannerConfig
from .problem import PlanningProblem
from .sampling import Sampler, sample_block


class Propagator(Protocol):
    """The planner's propagator: one segment of the motion model, OMPL's `StatePropagator`.
    `rollout.propagate` is the library's; a custom one takes the same arguments."""

    def __call__(
        self, psi: TissueMap, needle: AbstractNeedle, control: Any, q: State, t: ScalarLike, *, steps: int, count: Any
    ) -> TipPath:
        """Roll out one segment from canonical `q` at time `t`.

        Args:
            psi: the tissue map.
            needle: the motion model.
            control: one segment's control, scalar leaves (`AbstractNeedle.side_control`).
            q: canonical state at `t`.
            t: the segment's start, s (after any bevel-rotation pause).
            steps: the path's fixed step count (static): it holds `steps + 1` points.
            count: the steps actually taken over the segment's duration, at most `steps`:
                the Python int `steps` when the problem has one segment time, a traced int32
                scalar (`ceil(steps·d/min d)`) when it has several. The last `steps - count`
                points repeat the end, `valid = False`.

        Returns:
            The segment's `TipPath`, `steps + 1` points from `(q, t)`.
        """
        ...


Validity = Callable[[TipPath, PlanningProblem], Any]
"""`valid(path, problem) -> bool`: whether a segment may join the tree."""


GoalTest = Callable[[TipPath, PlanningProblem], tuple[Any, Any]]
"""`goal(path, problem) -> (hit, index)`, with a boolean `truncates` attribute (`goal_test`)."""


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
    return (path.status == Status.ok) & problem.workspace.feasible(path.position, problem.clearance)


def goal_test(*, truncates: bool) -> Callable[[GoalTest], GoalTest]:
    """Mark a function `goal(path, problem) -> (hit, index)` as a goal test, saying whether
    the planner cuts a segment that hits at `index` (`truncates=True`: the child is made
    from point `index` and its segment ends there) or keeps the whole segment
    (`truncates=False`: the child is made from point `index` all the same, but feasibility
    is checked on the whole path). The planner reads the function's `truncates` attribute,
    which this sets; a callable object may carry the attribute itself.

    Args:
        truncates: whether a hit cuts the segment at its index.

    Returns:
        A decorator that sets `truncates` on the function and returns it.
    """
    if not isinstance(truncates, bool):
        raise TypeError(f"goal_test: truncates must be True or False, got {truncates!r}")

    def mark(goal: GoalTest) -> GoalTest:
        goal.truncates = truncates
        return goal

    return mark


def truncates(goal: GoalTest) -> bool:
    """Whether a goal test cuts a segment at its hit (its `truncates` attribute).

    Args:
        goal: the goal test.

    Returns:
        The attribute.

    Raises:
        TypeError: when the goal test does not say (decorate it with `goal_test`).
    """
    flag = getattr(goal, "truncates", None)
    if not isinstance(flag, bool):
        raise TypeError(
            f"goal: {goal!r} does not say whether a hit cuts its segment; mark it with "
            '@needlejax.planning.goal_test(truncates=True) (cut at the hit, as goal = "along") or '
            'truncates=False (keep the whole segment, as goal = "end"), or give it a boolean `truncates` attribute'
        )
    return flag


@goal_test(truncates=False)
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
    return problem.workspace.target_contains(path.position[last]), jnp.int32(last)


@goal_test(truncates=True)
def goal_along(path: TipPath, problem: PlanningProblem) -> tuple[Bool[Array, ""], Int[Array, ""]]:
    """The goal test along a segment: its first step end inside the target (only step ends
    count, not points on the chords). The planner cuts the segment there.

    Args:
        path: a segment's `TipPath`.
        problem: the planning problem (its `workspace.target`).

    Returns:
        `(hit, index)`: whether a step end lies in the target, and the first that does (the
        last point when none does).
    """
    hits = jax.vmap(problem.workspace.target_contains)(path.position) & path.valid
    last = path.t.shape[0] - 1
    return jnp.any(hits), jnp.where(jnp.any(hits), jnp.argmax(hits), last).astype(jnp.int32)


_GOALS = {"along": goal_along, "end": goal_at_end}


class Pieces(NamedTuple):
    """What the planner sees besides the problem's arrays, by name (OMPL's split): the
    propagator, the validity test, the goal test and a progress callback."""

    propagate: Propagator = propagate_segment
    """One segment of the motion model (`Propagator`)."""
    valid: Validity = segment_valid
    """Whether a segment may join the tree."""
    goal: GoalTest | None = None
    """The goal test (default: the one `PlannerConfig.goal` names)."""
    on_step: Callable[[Any, Any], None] | None = None
    """`(samples drawn, nodes)` on the host after every step, or `None`."""
    sample: "Sampler | None" = None
    """The samples, a block at a time (`Sampler`; default `sample_block`)."""

    def resolved(self, config: PlannerConfig) -> "Pieces":
        """The pieces with the defaults filled in, and the goal test's `truncates` checked.

        Args:
            config: the planner's settings (`goal` names the default goal test).

        Returns:
            The `Pieces`, every one set.
        """
        goal = _GOALS[config.goal] if self.goal is None else self.goal
        truncates(goal)
        return self._replace(goal=goal, sample=sample_block if self.sample is None else self.sample)
