"""A planning problem as OMPL splits it: the problem itself (a pytree), the planner's static
settings, and the pieces a planner sees — the samples, the children an expansion rolls out,
the validity of a segment and the goal test. `docs/model.md` ("The planner") fixes their
semantics.
"""

import dataclasses
import enum
import math
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._custom_types import ScalarLike, State, TissueMap
from .._errors import InputError, concrete, finite, positive_integer
from .._geometry import Workspace
from .._geometry3d import SpatialWorkspace
from .._needle.base import AbstractNeedle
from .._results import Status, TipPath
from .._rollout import propagate as propagate_segment
from .._shapes import shape_of
from .._tissue import as_map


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
        entry: canonical state at the entry (planar: `(x_c, y_c, θ_c)`, cm, cm, rad; 3D:
            `spatial.entry_state(p, t, b)`).
        workspace: bounds, obstacles and target, in canonical space: a `Workspace` of
            polygons in the plane, a `SpatialWorkspace` of spheres, capsules and a target
            ball in 3D.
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
    workspace: Workspace | SpatialWorkspace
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

    def __check_init__(self):
        if not isinstance(self.needle, AbstractNeedle):
            raise InputError("PlanningProblem.needle", "an AbstractNeedle (Needle(curvature, speed))", self.needle)
        if not isinstance(self.workspace, (Workspace, SpatialWorkspace)):
            raise InputError(
                "PlanningProblem.workspace",
                "a Workspace (needlejax.workspace(...)) or a SpatialWorkspace (needlejax.spatial_workspace(...))",
                type(self.workspace).__name__,
            )
        finite("PlanningProblem.entry", self.entry)
        finite("PlanningProblem.entry_time", self.entry_time)
        finite("PlanningProblem.segment_times", self.segment_times, positive=True)
        finite("PlanningProblem.clearance", self.clearance, nonnegative=True)
        bias = concrete(self.goal_bias)
        if bias is not None and not np.all((bias >= 0) & (bias <= 1)):  # NaN fails both
            raise InputError("PlanningProblem.goal_bias", "a probability in [0, 1]", bias)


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


def check_dimensions(problem: PlanningProblem) -> int:
    """The dimension the problem plans in: the needle's tip's, which the workspace must share.
    Called at trace time by the planner (shapes are static).

    Args:
        problem: the planning problem.

    Returns:
        The dimension of the tip's canonical position.

    Raises:
        ValueError: naming the argument whose shape does not fit.
    """
    entry = jnp.asarray(problem.entry)
    if entry.ndim != 1:
        raise ValueError(f"PlanningProblem: entry has shape {entry.shape}: expected one canonical state, shape (n,)")
    position = jax.eval_shape(problem.needle.position, entry)
    if len(position.shape) != 1:
        raise ValueError(
            f"PlanningProblem: the needle's position of the entry has shape {position.shape}: expected (d,)"
        )
    size = position.shape[0]
    space = problem.workspace
    if space.dimension != size or shape_of(space.bounds) != (2 * size,):
        raise ValueError(
            f"PlanningProblem: the {type(problem.needle).__name__}'s tip is {size}-dimensional (entry of shape "
            f"{entry.shape}), but the workspace is a {type(space).__name__} of {space.dimension}-dimensional points: "
            f"workspace.bounds has shape {shape_of(space.bounds)}, expected a "
            f"{'SpatialWorkspace' if size == 3 else 'Workspace'} with bounds of shape ({2 * size},)"
        )
    return size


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
            '@needlejax.goal_test(truncates=True) (cut at the hit, as goal = "along") or '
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


SAMPLE_BLOCK = 16
"""Samples are drawn this many at a time, one key per block: sample `i` is a pure function of
the problem's key and `i`, whatever the batch, the capacity, or when it is drawn."""


def _mix(x):
    """MurmurHash3's 32-bit finaliser: a bijection of uint32 that scrambles every bit."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def _uniform_words(key, block, count: int) -> Float[Array, " count"]:
    """`count` uniform float32 numbers in [0, 1) for one block of samples: a counter-mode
    hash of the key's words, the block number and the position. Unlike `jax.random`, whose
    threefry rounds run as a loop of small kernels on XLA's CPU runtime, it is one fused
    elementwise computation; its 24-bit resolution is ~1e-6 cm on a 40 cm workspace, far
    below anything the planner resolves."""
    seed = jnp.uint32(0x9E3779B9)
    for word in jax.random.key_data(key).reshape(-1):
        seed = _mix(seed ^ word.astype(jnp.uint32))
    base = _mix(seed ^ _mix(jnp.asarray(block).astype(jnp.uint32) + jnp.uint32(0x632BE5AB)))
    bits = _mix(base + jnp.arange(count, dtype=jnp.uint32) * jnp.uint32(0x9E3779B9))
    return (bits >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)


def sample_block(problem: PlanningProblem, block, *, candidates: int = 16) -> Float[Array, "16 d"]:
    """Samples `16·block … 16·block + 15`: each, with probability `goal_bias`, uniform over the
    target's bounding box inside the target, else uniform over the bounds outside the
    obstacles, by rejection (`candidates` tries; the last is kept if all fail).

    Args:
        problem: the planning problem (its `key`, `workspace` and `goal_bias`).
        block: the block's number (0, 1, …).
        candidates: rejection-sampling tries per sample.

    Returns:
        The block's samples, cm, in the problem's dimension `d`.
    """
    size = check_dimensions(problem)
    space = problem.workspace
    dtype = space.bounds.dtype
    words = _uniform_words(problem.key, block, SAMPLE_BLOCK * (1 + size * candidates))
    towards_goal = words[:SAMPLE_BLOCK] < problem.goal_bias
    unit = words[SAMPLE_BLOCK:].reshape(SAMPLE_BLOCK, candidates, size).astype(dtype)
    goal_lower, goal_upper = space.target_box()
    lower = jnp.where(towards_goal[:, None], goal_lower, space.bounds[:size])[:, None, :]
    upper = jnp.where(towards_goal[:, None], goal_upper, space.bounds[size:])[:, None, :]
    points = lower + (upper - lower) * unit
    blocked = jax.vmap(jax.vmap(space.blocks))(points)
    outside_goal = ~jax.vmap(jax.vmap(space.target_contains))(points)
    rejected = jnp.where(towards_goal[:, None], outside_goal, blocked)
    index = jnp.where(jnp.all(rejected, axis=1), candidates - 1, jnp.argmin(rejected, axis=1))
    return points[jnp.arange(SAMPLE_BLOCK), index]


class Sampler(Protocol):
    """The planner's sampler: block `block` of `SAMPLE_BLOCK` samples, a pure function of the
    problem (its key) and the block's number, so that sample `i` is the same whenever it is
    drawn. `sample_block` is the library's; a custom one (another distribution, or another
    planner's samples, as a test feeds the 2D planner's to the 3D one) takes the same
    arguments."""

    def __call__(self, problem: PlanningProblem, block: Any, *, candidates: int) -> Float[Array, "16 d"]:
        """One block of samples.

        Args:
            problem: the planning problem (its key, workspace and goal bias).
            block: the block's number (a traced int32 scalar).
            candidates: rejection-sampling tries per sample (`PlannerConfig.candidates`).

        Returns:
            Samples `SAMPLE_BLOCK·block …`, cm, shape `(SAMPLE_BLOCK, d)` (`d` the tip's
            dimension).
        """
        ...


def samples(
    problem: PlanningProblem, count: int, *, candidates: int = 16, sample: "Sampler | None" = None
) -> Float[Array, "count d"]:
    """The first `count` samples of a problem, as the planner draws them.

    Args:
        problem: the planning problem.
        count: how many.
        candidates: rejection-sampling tries per sample (`PlannerConfig.candidates`).
        sample: the sampler (default `sample_block`).

    Returns:
        The samples, cm, shape `(count, d)`.
    """
    sample = sample_block if sample is None else sample
    blocks = -(-count // SAMPLE_BLOCK)
    drawn = jax.vmap(lambda b: sample(problem, b, candidates=candidates))(jnp.arange(blocks))
    return drawn.reshape(blocks * SAMPLE_BLOCK, -1)[:count]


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


def expansion(problem: PlanningProblem, config: PlannerConfig) -> tuple[int, int]:
    """`(segment times, sides)` of the problem's expansions: `config.nodes(*expansion(...))`
    is its largest tree.

    Args:
        problem: the planning problem.
        config: the planner's settings (`rolls`).

    Returns:
        Two Python ints.
    """
    return problem.segment_times.shape[0], len(_side_duties(problem.needle.sides(config.rolls), config.duties))


class Children(NamedTuple):
    """The children every expansion rolls out, one row a child (`children`)."""

    side: Float[Array, " M"]
    """Each child's side (`AbstractNeedle.sides`: planar, the bevel; 3D, the roll, rad)."""
    duty: Float[Array, " M"]
    """Each child's duty cycle (`PlannerConfig.duties`; 1: straight, no rotation pause)."""
    control: Any
    """Each child's control (`AbstractNeedle.side_control`), leaves of shape `(M,)`."""
    segment: Int[Array, " M"]
    """Which of the problem's segment times each child takes."""


def _side_duties(sides: np.ndarray, duties: tuple[float, ...]) -> list[tuple[float, float]]:
    """The `(side, duty)` pairs of an expansion, side then duty: a duty of 1 is straight
    whatever the side, so it is on the first side alone."""
    return [(side, duty) for k, side in enumerate(sides) for duty in duties if duty < 1 or k == 0]


def children(
    needle: AbstractNeedle,
    segment_times: Float[Array, " D"],
    rolls: int | None = None,
    duties: tuple[float, ...] = (0.0,),
) -> Children:
    """The children every expansion rolls out: every (side, duty, segment time) triple, in
    that nesting order (planar, one duty: `(+1, d₁ … d_D)` then `(−1, d₁ … d_D)`; 3D: `(φ₀,
    d₁ … d_D)`, `(φ₁, d₁ … d_D)`, …). A duty of 1 takes the first side alone.

    Args:
        needle: the motion model (its sides and their controls).
        segment_times: the durations, s.
        rolls: `PlannerConfig.rolls`.
        duties: `PlannerConfig.duties`; with the default `(0.0,)` the controls carry no
            duty (the planner without duty cycling, exactly).

    Returns:
        The `Children`, `len(side, duty pairs)·D` of them.
    """
    pairs = np.asarray(_side_duties(needle.sides(rolls), duties), dtype=float)
    durations = segment_times.shape[0]
    side, duty = (jnp.repeat(jnp.asarray(column, segment_times.dtype), durations) for column in pairs.T)
    segment = jnp.tile(jnp.arange(durations, dtype=jnp.int32), pairs.shape[0])
    duration = jnp.tile(segment_times, pairs.shape[0])
    control = needle.side_control(side, duration, None if duties == (0.0,) else duty)
    return Children(side, duty, control, segment)
