"""A planning problem as OMPL splits it: the problem itself (a pytree, so `jax.vmap` plans
many), and the children every expansion of its tree rolls out. `docs/model.md` ("The
planner") fixes their semantics.
"""

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._custom_types import TissueMap
from .._errors import InputError, as_numbers, concrete, finite
from .._geometry import AbstractWorkspace, check_workspace_kind, in_bounds
from .._needle.base import AbstractNeedle
from .._shapes import shape_of
from .._tissue import as_map
from .config import PlannerConfig


def _as_key(seed):
    seed = as_numbers("PlanningProblem.key")(seed)
    if jax.dtypes.issubdtype(seed.dtype, jax.dtypes.prng_key):
        return seed
    if not jnp.issubdtype(seed.dtype, jnp.integer):
        raise InputError("PlanningProblem.key", "a JAX PRNG key or an integer seed", seed)
    return jax.random.key(seed)


def _as_times(times):
    return jnp.atleast_1d(as_numbers("PlanningProblem.segment_times")(times))


class PlanningProblem(eqx.Module):
    """One planning problem, as a pytree of arrays: `jax.vmap` plans many at once.

    Args:
        tissue: the tissue map (a Module map, or a plain `psi(p, t)`, wrapped in a
            `FunctionMap`).
        needle: the motion model and its parameters (`Needle`).
        entry: canonical state at the entry (planar: `(x_c, y_c, θ_c)`, cm, cm, rad; 3D:
            `spatial.entry_state(p, t, b)`).
        workspace: bounds, obstacles and target, in canonical space (an
            `AbstractWorkspace` of the tip's dimension): a `Workspace` of polygons in the
            plane, a `SpatialWorkspace` of spheres, capsules and a target ball in 3D.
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
    entry: Array = eqx.field(converter=as_numbers("PlanningProblem.entry"))
    """Canonical state at the entry."""
    workspace: AbstractWorkspace
    """Bounds, obstacles and target."""
    entry_time: Array = eqx.field(converter=as_numbers("PlanningProblem.entry_time"), default=0.0)
    """Entry time, s."""
    segment_times: Array = eqx.field(converter=_as_times, default=4.0)
    """Child segment durations, s, shape `(D,)`."""
    goal_bias: Array = eqx.field(converter=as_numbers("PlanningProblem.goal_bias"), default=0.1)
    """Probability of a sample in the target."""
    clearance: Array = eqx.field(converter=as_numbers("PlanningProblem.clearance"), default=0.05)
    """Distance kept from obstacles, cm."""
    key: Array = eqx.field(converter=_as_key, default=0)
    """The PRNG key that draws the samples."""

    def __check_init__(self):
        if not isinstance(self.needle, AbstractNeedle):
            raise InputError("PlanningProblem.needle", "an AbstractNeedle (Needle(curvature, speed))", self.needle)
        check_workspace_kind("PlanningProblem.workspace", self.workspace)
        finite("PlanningProblem.entry", self.entry)
        finite("PlanningProblem.entry_time", self.entry_time)
        finite("PlanningProblem.segment_times", self.segment_times, positive=True)
        finite("PlanningProblem.clearance", self.clearance, nonnegative=True)
        bias = concrete(self.goal_bias)
        if bias is not None and not np.all((bias >= 0) & (bias <= 1)):  # NaN fails both
            raise InputError("PlanningProblem.goal_bias", "a probability in [0, 1]", bias)
        self._check_entry_point()

    def _check_entry_point(self):
        """Refuse a concrete entry whose point lies outside the bounds or inside an obstacle:
        no sample could grow from it (the planner would spend its whole budget to say
        `found = False`). Traced entries, and shapes the planner will refuse, pass."""
        entry, bounds = concrete(self.entry), concrete(self.workspace.bounds)
        if entry is None or bounds is None or entry.ndim != 1:
            return
        try:
            point = np.asarray(self.needle.position(jnp.asarray(entry)))
        except Exception:  # a state this needle cannot read: the planner says why
            return
        size = point.shape[0] if point.ndim == 1 else -1
        if size != self.workspace.dimension or bounds.shape != (2 * size,):
            return
        if not bool(in_bounds(point, bounds)):
            raise InputError("PlanningProblem.entry", f"an entry point inside the workspace's bounds {bounds}", point)
        if bool(self.workspace.blocks(jnp.asarray(point))):
            raise InputError("PlanningProblem.entry", "an entry point outside every obstacle", point)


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
            f"workspace.bounds has shape {shape_of(space.bounds)}, expected a workspace of {size}-dimensional points "
            f"with bounds of shape ({2 * size},)"
        )
    return size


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
