"""Rollouts: a motion model integrated under piecewise-constant controls, segment after
segment, by any `AbstractSolver`: `Adaptive` (the accurate path) or `FixedStep` (the fast
path for large batches).

Everything here is generic in the motion model (`AbstractNeedle`) and in the solver: the
state's layout, its real configuration and its tip position are the model's, a segment's
integration is the solver's. Write one trajectory, batch with `jax.vmap`. Inside jit
nothing raises: a `Status` says ok / singular map / max steps.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import ScalarLike, State, TissueMap
from .._errors import InputError, finite
from .._first_call import first_call_jit
from .._layout import barrier
from .._memory_maps import check_memory_maps
from .._needle.base import AbstractNeedle
from .._results import Endpoint, Status, TipPath
from .._tissue import components
from .adaptive import Adaptive
from .base import AbstractSolver, determinant_margin
from .fixed import RK4, AbstractFixedMethod, FixedStep, fixed_step


def as_dtype(leaf: Any, dtype: Any) -> Any:
    """A leaf as an array, in `dtype` when it is a float (integers and booleans as they are).

    Args:
        leaf: a control's leaf.
        dtype: the state's float dtype.

    Returns:
        The array.
    """
    leaf = jnp.asarray(leaf)
    return leaf.astype(dtype) if jnp.issubdtype(leaf.dtype, jnp.floating) else leaf


def checked_entry(
    where: str, psi: TissueMap, needle: AbstractNeedle, controls: Any, entry: Any, t0: Any, solver: AbstractSolver
) -> State:
    """The entry as a float state, after refusing what cannot be rolled out, by name.

    Refused: a needle, solver or map of the wrong kind, controls the needle cannot run, an
    entry of the wrong shape or not finite, a map that does not return a point of the tip's
    dimension.

    Args:
        where: the function checking, for the message.
        psi: the tissue map.
        needle: the motion model.
        controls: the control sequence.
        entry: the canonical entry state.
        t0: the entry time, s.
        solver: the solver.

    Returns:
        The entry as a float array.

    Raises:
        InputError: naming the argument.
    """
    if not isinstance(needle, AbstractNeedle):
        raise InputError(f"{where}: needle", "an AbstractNeedle (Needle(curvature, speed))", type(needle).__name__)
    if not isinstance(solver, AbstractSolver):
        raise InputError(f"{where}: solver", "an AbstractSolver (FixedStep() or Adaptive())", type(solver).__name__)
    if not callable(psi):
        raise InputError(f"{where}: psi", "a tissue map psi(p, t)", type(psi).__name__)
    needle.check_controls(controls, where)
    entry = needle.check_state(entry, where)
    finite(f"{where}: t0", t0)
    point = jax.ShapeDtypeStruct(jax.eval_shape(needle.position, entry).shape, entry.dtype)
    try:
        shape = jax.eval_shape(psi, point, jax.ShapeDtypeStruct((), entry.dtype)).shape
    except Exception as error:  # whatever a user's map raises on a point of this shape
        raise InputError(
            f"{where}: psi", f"a map of points of shape {point.shape}", f"{type(error).__name__}: {error}"
        ) from None
    if shape != point.shape:
        raise InputError(f"{where}: psi", f"a map returning a point of shape {point.shape}", f"shape {shape}")
    return entry


def _rollout(psi, needle, controls, entry, t0, solver, min_determinant, save):
    """Integrate segment after segment (a `lax.scan`, so segment count costs no compile)."""
    entry = jnp.asarray(entry)
    dtype = entry.dtype
    t0 = jnp.asarray(t0, dtype=dtype)
    controls = jax.tree.map(lambda leaf: as_dtype(leaf, dtype), controls)
    margin = determinant_margin(needle, psi, min_determinant)

    def segment(carry, control):
        # `clock`: when the segment starts on the schedule, the time of a trajectory still running.
        q, t, status, clock = carry
        # After an early stop the remaining segments run for no time and change nothing.
        running = status == Status.ok
        start = jnp.where(running, needle.start_segment(psi, control, q, t), q)
        q_next, t_next, segment_status, saved = solver.segment(
            needle, psi, control, start, t, clock, status, min_determinant, save
        )
        q, t = jnp.where(running, q_next, q), jnp.where(running, t_next, t)
        status = jnp.where(running, segment_status, status)
        if save:
            ts, ys, ok = saved
            saved = (ts, ys, ok & running)
        return (q, t, status, clock + control.duration), saved

    entry_status = jnp.where(margin(t0, entry) > 0, Status.ok, Status.singular_map).astype(jnp.int32)
    carry = (entry, t0, entry_status, t0)
    if jnp.shape(controls.duration)[0] == 1:
        # One segment is not scanned: around diffrax's while loop, XLA's algebraic simplifier
        # loops on a scan of one iteration (and logs "stuck in a circular simplification").
        (q, t, status, _), saved = segment(carry, jax.tree.map(lambda leaf: leaf[0], controls))
        saved = jax.tree.map(lambda leaf: leaf[None], saved)
    else:
        (q, t, status, _), saved = jax.lax.scan(segment, carry, controls)
    # A NaN from the map or a traced input ends as `nonfinite`: never as ok, nor as a fold.
    spoiled = ~jnp.all(jnp.isfinite(q)) | ~jnp.isfinite(needle.determinant(psi, q, t))
    return q, t, jnp.where(spoiled, Status.nonfinite, status).astype(jnp.int32), saved


# The public rollouts check their input here, in Python, then run compiled: jitted inside as
# diffrax's `diffeqsolve` is, so that a second call with new values of the same shapes reuses
# the executable (inside a user's own `jit` or `vmap` they are inlined as any function). The
# trace counters let the tests assert exactly that.


@first_call_jit
@eqx.debug.assert_max_traces(max_traces=None)
def _endpoint(psi, needle, controls, entry, t0, solver, min_determinant):
    q, t, status, _ = _rollout(psi, needle, controls, entry, t0, solver, min_determinant, False)
    return Endpoint(t, q, needle.to_real(psi, q, t), status)


def _path(psi, needle, controls, entry, t0, solver, min_determinant):
    controls = jax.tree.map(lambda leaf: as_dtype(leaf, entry.dtype), controls)
    q_end, t_end, status, (ts, ys, ok) = _rollout(psi, needle, controls, entry, t0, solver, min_determinant, True)
    t = jnp.concatenate([jnp.asarray(t0, entry.dtype)[None], ts.reshape(-1)])
    canonical = jnp.concatenate([entry[None], ys.reshape(-1, entry.shape[-1])])
    control = jax.tree.map(lambda c: jnp.concatenate([c[:1], jnp.repeat(c, solver.saves)]), controls)
    valid = jnp.concatenate([jnp.ones(1, bool), ok.reshape(-1)])
    t = jnp.where(valid, t, t_end)
    canonical = jnp.where(valid[:, None], canonical, q_end)
    return TipPath(t, canonical, jax.vmap(needle.position)(canonical), control, valid, status)


_compiled_path = first_call_jit(eqx.debug.assert_max_traces(_path, max_traces=None))


@first_call_jit
@eqx.debug.assert_max_traces(max_traces=None)
def _trajectory(psi, needle, controls, entry, t0, solver, min_determinant):
    return needle.trajectory(psi, _path(psi, needle, controls, entry, t0, solver, min_determinant))


def _run(compiled, where, psi, needle, controls, entry, t0, solver, min_determinant):
    """`compiled` on the checked arguments, every number an array (a Python float would be a
    static argument: a new value, a new compilation)."""
    entry = checked_entry(where, psi, needle, controls, entry, t0, solver)
    finite(f"{where}: min_determinant", min_determinant)
    check_memory_maps()
    t0, min_determinant = jnp.asarray(t0, entry.dtype), jnp.asarray(min_determinant, entry.dtype)
    try:
        return compiled(psi, needle, controls, entry, t0, solver, min_determinant)
    except Exception as error:
        clearer = solver.explain(error)  # raised as the compiled rollout is traced or differentiated
        if clearer is None:
            raise
        raise clearer from error


def simulate_endpoint(
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    t0: ScalarLike = 0.0,
    *,
    solver: AbstractSolver = FixedStep(),
    min_determinant: float = 1e-9,
) -> Endpoint:
    """Roll out `controls` from canonical `entry` at time `t0` and return only the end.

    The batch workhorse: `jax.vmap` it over entries, controls or parameters.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters (`Needle`).
        controls: piecewise-constant controls (`Controls`), leaves of shape `(segments,)`.
        entry: canonical state at `t0` (planar: `(x_c, y_c, θ_c)`, cm, cm, rad).
        t0: entry time, s.
        solver: `FixedStep()` (default: the fast path) or `Adaptive()`.
        min_determinant: the `det J` (≈ 0: singular or orientation-reversing) at which the
            rollout ends with `Status.singular_map`, at that time and place.

    Returns:
        The `Endpoint`.
    """
    return _run(_endpoint, "simulate_endpoint", psi, needle, controls, entry, t0, solver, min_determinant)


def simulate_path(
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    t0: ScalarLike = 0.0,
    *,
    solver: AbstractSolver = FixedStep(),
    min_determinant: float = 1e-9,
) -> TipPath:
    """Roll out `controls`, keeping every saved state (each fixed step, or `saves` per
    segment) but computing nothing more.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        controls: piecewise-constant controls, leaves of shape `(segments,)`.
        entry: canonical state at `t0`.
        t0: entry time, s.
        solver: `FixedStep()` (default) or `Adaptive()`.
        min_determinant: the `det J` that ends the rollout as `Status.singular_map`.

    Returns:
        The `TipPath`, `1 + segments × saves` points.
    """
    return _run(_compiled_path, "simulate_path", psi, needle, controls, entry, t0, solver, min_determinant)


def simulate(
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    t0: ScalarLike = 0.0,
    *,
    solver: AbstractSolver = Adaptive(),
    min_determinant: float = 1e-9,
) -> Any:
    """Roll out `controls` from canonical `entry` at time `t0`: the whole trajectory.

    For the planar `Needle`, a `Trajectory`: both spaces at every saved time, insertion
    length, tip-trace curvatures and the body at the end. `O(m²)` work for the insertion
    length, so batch `simulate_endpoint` when only ends are needed.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        controls: piecewise-constant controls, leaves of shape `(segments,)`.
        entry: canonical state at `t0`.
        t0: entry time, s.
        solver: `Adaptive()` (default: the accurate path) or `FixedStep()`.
        min_determinant: the `det J` that ends the rollout as `Status.singular_map`.

    Returns:
        The model's trajectory (`needle.trajectory`).
    """
    return _run(_trajectory, "simulate", psi, needle, controls, entry, t0, solver, min_determinant)


def propagate(
    psi: TissueMap,
    needle: AbstractNeedle,
    control: Any,
    q: State,
    t: ScalarLike,
    *,
    steps: int = 4,
    count: Any = None,
    method: AbstractFixedMethod = RK4(),
    min_determinant: float = 1e-9,
) -> TipPath:
    """One segment of the motion model from canonical `q` at time `t`: OMPL's state
    propagator, built from the rollout as `ODESolver::getStatePropagator` is from an ODE.
    It equals `simulate_path` with `FixedStep(steps, method)` on this one segment, to rounding:
    it traces the model's rate in the layout for a few states at a time (`_layout.py`).

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        control: one segment's control with scalar leaves (the needle's control type).
        q: canonical state at `t`.
        t: time, s.
        steps: fixed steps over the segment: the path's length (static).
        count: steps actually taken, at most `steps` (may be traced); the path then holds
            `steps + 1` points, the last `steps - count` repeating the end (`valid = False`).
            Default `steps`.
        method: the fixed-step method.
        min_determinant: the `det J` that ends the rollout as `Status.singular_map`.

    Returns:
        The segment's `TipPath`, `steps + 1` points.
    """
    q = jnp.asarray(q)
    dtype = q.dtype
    t = jnp.asarray(t, dtype)
    control = jax.tree.map(lambda leaf: as_dtype(leaf, dtype), control)
    count = steps if count is None else count
    advance = fixed_step(needle, psi, control, method, t, control.duration, count, min_determinant)

    n = q.shape[0]

    def step(carry, i):
        # The carry is one array (time, state, status): each loop-carried value is a copy, a
        # kernel of its own, every step on XLA's CPU runtime. The rows are saved column by
        # column (time, each state component, flag): one (steps, children, n + 2) array
        # passes 512 bytes at three 3D steps for two children, and XLA's CPU runtime then
        # schedules the kernels around the loop as a graph, several times slower for kernels
        # this small (`docs/planner.md`, "Speed").
        y, s, status, moving = advance(carry[1 : n + 1], carry[0], carry[n + 1].astype(jnp.int32), i)
        return jnp.concatenate([s[None], y, status.astype(dtype)[None]]), (s, *components(y), moving.astype(dtype))

    # One segment of few steps for a handful of children: an (n,) carry is cheaper here
    # than the component carry of the batch rollouts (fewer kernels a step).
    status = jnp.where(needle.determinant(psi, q, t) > min_determinant, Status.ok, Status.singular_map)
    start = jnp.where(status == Status.ok, needle.start_segment(psi, control, q, t), q)
    last, saved = jax.lax.scan(
        step, jnp.concatenate([t[None], start, status.astype(dtype)[None]]), jnp.arange(steps, dtype=dtype)
    )
    end, t_end, status = last[1 : n + 1], last[0], last[n + 1].astype(jnp.int32)
    ts, moving = saved[0], saved[-1] > 0
    status = jnp.where(
        (status == Status.ok) & (needle.determinant(psi, end, t_end) <= min_determinant), Status.singular_map, status
    ).astype(jnp.int32)
    valid = jnp.concatenate([jnp.ones(1, bool), moving])

    def column(first, rest, last):
        return jnp.where(valid, jnp.concatenate([first[None], rest]), last)

    times = column(t, ts, t_end)
    # The columns laid side by side by selects, which fuse into whatever reads a row: a stack
    # of nine is a kernel of its own, its (children, steps + 1, 9) buffer past 512 bytes. The
    # positions, which the feasibility tests read point by point, are an array of their own.
    columns = [column(a, b, c) for a, b, c in zip(components(q), saved[1:-1], components(end), strict=True)]
    which = jnp.arange(n)
    canonical = columns[-1][:, None]
    for k in range(n - 2, -1, -1):
        canonical = jnp.where(which == k, columns[k][:, None], canonical)
    points = jax.tree.map(lambda c: jnp.full(steps + 1, c), control)
    position = barrier(jax.vmap(needle.position)(canonical))
    return TipPath(times, canonical, position, points, valid, status)
