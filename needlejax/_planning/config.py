"""The planner's static settings (`PlannerConfig`, hashable: one compilation per distinct
config), why growing a tree ended (`Stop`), and the step counts the settings fix.
"""

import dataclasses
import enum
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._errors import InputError, positive_integer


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


GOAL_TESTS = ("along", "end")
"""The values `PlannerConfig.goal` accepts: `"along"` tests every step end of a segment (the
library's default), `"end"` only the segment's end (the thesis's test)."""


INITIAL_CAPACITY = 1024
"""Where a growing node capacity starts (`PlannerConfig.capacity = None`)."""


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """The planner's static settings: hashable, one compilation per distinct config.

    Args:
        iterations: the sample budget `n` (the thesis's number of iterations).
        batch: samples per frontier step; 1 is the thesis's serial algorithm. On a 2-core
            CPU the serial tree is the fastest per sample (`benchmarks/plan.py`).
        stop: `"budget"` grows the tree to the budget; `"first_solution"` ends at the first
            goal node.
        goal: the built-in goal test when `plan` is given none: `"along"` (a segment reaches
            the target at the first step end inside it, and is cut there) or `"end"` (the
            thesis's test on the segment's end).
        steps: RK4 steps for the shortest segment time; every step end is checked, and the
            chords between them. A chord of length `c` strays at most `c²κ_c/8` from the arc
            (κ_c the canonical curvature, here below 0.07 1/cm): for the thesis's 4 cm
            segments in 4 steps, < 0.01 cm, inside the default clearance of 0.05 cm. A child
            of duration `d` takes `ceil(steps·d/min d)` steps, so every chord is as short.
        max_steps: the steps of the longest segment time, `ceil(steps·max d/min d)`: with
            several segment times it fixes the paths' length at compile time (the durations
            themselves are traced). `plan` works it out from concrete segment times; inside
            `jax.jit` or `jax.vmap` give it. Default `steps` (one segment time).
        capacity: node capacity. `None` (the default) grows it: a call from Python starts
            at `min(2·iterations + 1, 1024)` and plans again with double the capacity
            whenever the arrays fill (the same samples give the same tree); inside
            `jax.jit` or `jax.vmap`, where shapes are fixed, it is `2·D·iterations + 1` (D
            segment times), which never fills. An integer fixes it (a tree that fills stops:
            `capacity`).
        candidates: rejection-sampling tries per sample for a point outside the obstacles
            (or inside the target); the last try is kept if all fail.
        rolls: children per expansion, one a side (`AbstractNeedle.sides`): the 3D needle
            rolls its bevel by `2πk/rolls` (default 4); the planar needle's two bevels are
            `rolls = 2` (its default). Each side takes every segment time.
        duties: the duty cycles the children take (`docs/model3d.md`, "Duty cycling"): each
            side takes every duty, each duty every segment time; a duty of 1 (straight) is
            one child a segment time, on the first side, with no rotation pause. The
            default `(0.0,)` is the full curvature alone: the planner without duty cycling.

    Raises:
        ValueError: for an unknown `stop` or `goal`, or a non-positive count.
    """

    iterations: int = 400
    batch: int = 1
    stop: str = "budget"
    goal: str = "along"
    steps: int = 4
    max_steps: int | None = None
    capacity: int | None = None
    candidates: int = 16
    rolls: int | None = None
    duties: tuple[float, ...] = (0.0,)

    def __post_init__(self):
        if self.stop not in STOP_RULES:
            raise InputError("PlannerConfig.stop", f"one of {', '.join(STOP_RULES)}", repr(self.stop))
        if self.goal not in GOAL_TESTS:
            raise InputError("PlannerConfig.goal", f"one of {', '.join(GOAL_TESTS)}", repr(self.goal))
        # Counts live in int32 arrays inside the loop: 2^31 samples would wrap to none.
        positive_integer("PlannerConfig.iterations", self.iterations, maximum=2**30)
        positive_integer("PlannerConfig.batch", self.batch, maximum=self.iterations)
        positive_integer("PlannerConfig.steps", self.steps, maximum=2**16)
        positive_integer("PlannerConfig.candidates", self.candidates, maximum=2**16)
        if self.max_steps is not None:
            if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < self.steps:
                raise InputError("PlannerConfig.max_steps", f"an integer >= steps ({self.steps})", self.max_steps)
            positive_integer("PlannerConfig.max_steps", self.max_steps, maximum=2**16)
        if self.capacity is not None:
            positive_integer("PlannerConfig.capacity", self.capacity, maximum=2**30)
        if self.rolls is not None:
            positive_integer("PlannerConfig.rolls", self.rolls, maximum=64)
        duties = tuple(self.duties) if isinstance(self.duties, list | tuple) else self.duties
        if (
            not isinstance(duties, tuple) or not duties or len(set(duties)) != len(duties)
            or not all(isinstance(u, (int, float)) and not isinstance(u, bool) and 0 <= u <= 1 for u in duties)
        ):  # fmt: skip
            raise InputError("PlannerConfig.duties", "a non-empty list of distinct duty cycles in [0, 1]", duties)
        object.__setattr__(self, "duties", tuple(float(u) for u in duties))

    @property
    def duty_cycled(self) -> bool:
        """Whether any child is duty-cycled (`duties` other than the default `(0.0,)`)."""
        return self.duties != (0.0,)

    def nodes(self, durations: int = 1, sides: int = 2) -> int:
        """The largest node capacity.

        Args:
            durations: how many segment times the problem has.
            sides: children per expansion and segment time (`AbstractNeedle.sides`).

        Returns:
            `capacity`, or `sides·durations·iterations + 1`, which never fills (every sample
            adds at most the `sides·durations` children of one node).
        """
        return self.capacity if self.capacity is not None else sides * durations * self.iterations + 1

    def first_capacity(self, durations: int = 1, sides: int = 2) -> int:
        """The capacity a call from Python starts with.

        Args:
            durations: how many segment times the problem has.
            sides: children per expansion and segment time.

        Returns:
            `capacity`, or `min(nodes(durations, sides), INITIAL_CAPACITY)`.
        """
        return self.capacity if self.capacity is not None else min(self.nodes(durations, sides), INITIAL_CAPACITY)


def child_steps(segment_times: Float[Array, " D"], config: PlannerConfig) -> Int[Array, " D"]:
    """Fixed steps per segment time: `ceil(steps·d/min d)`, at most `max_steps`.

    Args:
        segment_times: the durations, s.
        config: the planner's settings (`steps`, `max_steps`).

    Returns:
        One step count per duration.
    """
    ratio = segment_times / jnp.min(segment_times)
    # Ratios such as 8/4 are exact; a rounding of 2.0000000000000004 must not add a step.
    steps = jnp.ceil(config.steps * ratio - 1e-9).astype(jnp.int32)
    return jnp.minimum(steps, config.max_steps or config.steps)


def longest_child_steps(steps: int, shortest: float, longest: float) -> int:
    """The fixed steps of the longest child, `ceil(steps·longest/shortest)`: the length of
    every child's path when the segment times differ (`PlannerConfig.max_steps`).

    Args:
        steps: RK4 steps for the shortest segment time (`PlannerConfig.steps`).
        shortest: the shortest segment time, s.
        longest: the longest, s.

    Returns:
        The step count, at least `steps`.
    """
    # Ratios such as 8/4 are exact; a rounding of 2.0000000000000004 must not add a step.
    return max(steps, math.ceil(steps * longest / shortest - 1e-9))


def with_max_steps(config: PlannerConfig, segment_times: Any) -> PlannerConfig:
    """`config` with `max_steps` worked out from concrete segment times, `ceil(steps·max
    d/min d)`, when there are several and it is not given (under `jax.jit` or `jax.vmap` the
    times are traced: then it must be given).

    Args:
        config: the planner's settings.
        segment_times: the problem's segment times, s.

    Returns:
        The settings the planner and its replay run with.
    """
    if config.max_steps is not None or jnp.shape(segment_times)[-1:] in ((), (1,)):
        return config
    if isinstance(segment_times, jax.core.Tracer):
        return config
    times = np.asarray(segment_times)
    return dataclasses.replace(config, max_steps=longest_child_steps(config.steps, times.min(), times.max()))


def path_steps(config: PlannerConfig, durations: int) -> int:
    """The fixed steps of every child's path: `steps` for one segment time, `max_steps` for
    several (the shorter ones padded to it).

    Args:
        config: the planner's settings.
        durations: how many segment times the problem has.

    Returns:
        The step count (static).

    Raises:
        ValueError: for several segment times without `max_steps`.
    """
    if durations == 1:
        return config.steps
    if config.max_steps is None:
        raise ValueError(
            "several segment times: give PlannerConfig.max_steps = ceil(steps·max/min of them) "
            "(plan works it out from concrete segment times; under jit or vmap they are traced)"
        )
    return config.max_steps
