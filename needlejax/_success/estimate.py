"""P(success) of an insertion under uncertainty (`docs/uncertainty.md`): every sampled needle
rolled out as the polyline of `STEPS_PER_CM` RK4 steps per cm of insertion, and judged by
the first thing that happens along it, in one jitted `vmap` over the samples, streamed in
chunks of whole blocks sharded over devices (as the sweeps are, `_batches.py`).

    estimate = nj.p_success(psi, needle, controls, entry, t0, workspace, noise, samples=10_000)
    estimate.p_success, estimate.ci, estimate.failures

A sample's outcome is a pure function of the seed and its index, so the estimate is the
same on any number of devices and in chunks of any size.
"""

import math
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P
from jaxtyping import Array, Float, Int

from .._batches import BLOCK, device_mesh, padded_rows
from .._calls import Call, call_directly
from .._custom_types import ScalarLike, State, TissueMap
from .._errors import InputError, concrete, positive_integer
from .._geometry import check_workspace_kind
from .._memory_maps import check_memory_maps
from .._needle.base import AbstractNeedle
from .._results import Status
from .._rollout import RK4, FixedStep
from .._rollout.fixed import fixed_step
from .._rollout.rollout import checked_entry
from .._tissue import as_map
from .._uncertainty import Noise, perturb, sample_draws, wilson_interval

OUTCOMES = ("success", "obstacle", "bounds", "singular_map", "missed")
"""A sample's outcome, by index: success, or its one failure reason."""

STEPS_PER_CM = 4
"""RK4 steps per cm of insertion: a chord strays under 1e-3 cm from the arc."""

CHUNK = 64 * BLOCK
"""Samples per compiled call at most: memory stays bounded however many are drawn."""

GOALS = ("along", "end")
"""The success criteria: meet the target on the way, or end in it."""

# Kinds of event along a polyline, in the order exact ties go; `_NONE`: nothing happened.
_SINGULAR, _BOUNDS, _OBSTACLE, _TARGET, _NONE = range(5)
_OUTCOME_OF_KIND = (OUTCOMES.index("singular_map"), OUTCOMES.index("bounds"), OUTCOMES.index("obstacle"), 0)


class NoiselessWarning(UserWarning):
    """`p_success` was given noise that is zero throughout: every sample is the nominal
    insertion, so the estimate is 0 or 1 whatever the sample count."""


def _noiseless(noise: Noise) -> bool:
    """Whether every standard deviation of `noise` is known now and zero."""
    values = [concrete(leaf) for leaf in jax.tree.leaves(noise)]
    return all(value is not None and not np.any(value) for value in values)


class SampledPaths(NamedTuple):
    """The polylines of the first `M` samples (for figures): `K + 1` points each, the points
    after a singular map repeating where it stopped."""

    t: Float[Array, "M K+1"]
    """Times, s."""
    canonical: Float[Array, "M K+1 d"]
    """Canonical tip positions, cm."""
    real: Float[Array, "M K+1 d"]
    """Real tip positions, cm, each through its sample's own map."""
    outcome: Int[Array, " M"]
    """Each one's outcome (an index into `OUTCOMES`)."""


class SuccessEstimate(NamedTuple):
    """What `p_success` measured."""

    p_success: float
    """The fraction of samples that succeeded."""
    ci: tuple[float, float]
    """Its Wilson 95 % interval."""
    samples: int
    """How many were drawn."""
    failures: dict[str, int]
    """How many failed for each reason (`obstacle`, `bounds`, `singular_map`, `missed`)."""
    outcome: Int[np.ndarray, " N"]
    """Each sample's outcome, an index into `OUTCOMES`."""
    final_distance: Float[np.ndarray, " N"]
    """Each sample's distance from its last point to the target's centre, cm (canonical)."""
    paths: SampledPaths | None
    """The first samples' polylines, when asked for."""


class _Problem(NamedTuple):
    """What every sample shares: the nominal insertion, its workspace, the noise, the key,
    and the schedule of steps."""

    psi: Any
    needle: Any
    controls: Any
    entry: Any
    t0: Any
    workspace: Any
    noise: Any
    key: Any
    min_determinant: Any
    schedule: Any


class _Event(NamedTuple):
    """The first event so far: where (chord index plus the fraction of that chord; `inf`
    none) and what (`_SINGULAR` … `_NONE`)."""

    position: Any
    kind: Any


def _earlier(event: _Event, position: Any, kind: int) -> _Event:
    """`event`, or the event `(position, kind)` when it comes first (an exact tie going to
    the lower kind)."""
    # (`inf == inf`: nothing happening is no event, whatever its kind.)
    first = (position < event.position) | ((position == event.position) & (kind < event.kind) & (position < jnp.inf))
    return _Event(jnp.where(first, position, event.position), jnp.where(first, kind, event.kind))


def _chord(event: _Event, workspace: Any, a: Any, b: Any, k: Any, along: bool, check_start: bool) -> _Event:
    """`event` after chord `k`, from `a` to `b` (a point, when they are one)."""
    crossings = workspace.crossings(a, b, check_start=check_start)
    event = _earlier(event, k + crossings.bounds, _BOUNDS)
    event = _earlier(event, k + crossings.obstacle, _OBSTACLE)
    return _earlier(event, k + crossings.target, _TARGET) if along else event


def _outcome(event: _Event, last: Any, workspace: Any, along: bool) -> Any:
    """The outcome of a polyline whose first event is `event` and whose last point is `last`."""
    nothing = OUTCOMES.index("missed")
    if not along:  # ended in the target, with nothing on the way
        nothing = jnp.where(workspace.target_contains(last), 0, nothing)
    return jnp.where(event.kind == _NONE, nothing, jnp.asarray(_OUTCOME_OF_KIND)[jnp.minimum(event.kind, 3)])


def _goal(where: str, goal: str) -> bool:
    if goal not in GOALS:
        raise InputError(f"{where}: goal", "'along' (meet the target on the way) or 'end' (end in it)", goal)
    return goal == "along"


def _dimension(where: str, workspace: Any, size: int, of: str) -> None:
    """Refuse a workspace that is not one, or of another dimension than the points."""
    dimension = check_workspace_kind(f"{where}: workspace", workspace).dimension
    if dimension != size:
        raise InputError(f"{where}: workspace", f"a workspace of {size}D points ({of})", f"a {dimension}D one")


def path_outcome(
    points: Float[Array, "K d"], workspace: Any, *, goal: str = "along", singular: Any = None
) -> Int[Array, ""]:
    """The outcome of one polyline, judged as a sampled needle's is (`docs/uncertainty.md`,
    "Success"): the first event along it decides, an exact tie going to a singular map, then
    the bounds, an obstacle, the target. No clearance: touching is not a collision.

    Args:
        points: the canonical tip positions, cm, shape `(K, d)` (`d` the workspace's).
        workspace: a `Workspace` or `SpatialWorkspace`.
        goal: `"along"` (success: the polyline meets the target before anything else
            happens) or `"end"` (its last point is in the target and nothing happened).
        singular: the index of the point where the map failed (the polyline ends there), or
            `None`.

    Returns:
        An index into `OUTCOMES`.

    Raises:
        InputError: for an unknown goal, or points that are not the workspace's dimension.
    """
    along = _goal("path_outcome", goal)
    points = jnp.asarray(points)
    if points.ndim != 2 or points.shape[0] < 1:
        raise InputError("path_outcome: points", "a polyline of shape (K, d)", f"shape {points.shape}")
    _dimension("path_outcome", workspace, points.shape[1], "the polyline's")
    dtype = jnp.result_type(points.dtype, float)
    count = points.shape[0] - 1
    stop = count if singular is None else jnp.clip(jnp.asarray(singular), 0, count)
    judge = _Events(along)  # the sampled needles' own judge
    event = judge.start(workspace, points[0], dtype, jnp.asarray(False))
    if singular is not None:
        event = _earlier(event, jnp.asarray(stop, dtype), _SINGULAR)

    def chord(event, k):
        after = judge.chord(event, workspace, points[k], points[k + 1], k.astype(dtype), k < stop, jnp.asarray(False))
        return after, None

    event, _ = jax.lax.scan(chord, event, jnp.arange(count))
    return judge.finish(event, workspace, points[stop]).astype(jnp.int32)


class Schedule(NamedTuple):
    """The RK4 steps of a sampled needle's polyline, one row per step, padded (so that
    insertions of similar lengths share a compilation):
    step `k` is step `step[k]` of segment `row[k]`, which takes `count[row[k]]` steps; a
    padding step has `step ≥ count` and is not taken."""

    row: Int[np.ndarray, " K"]
    """The segment of each step."""
    step: Int[np.ndarray, " K"]
    """Its place in the segment, from 0."""
    count: Int[np.ndarray, " S"]
    """Each segment's steps."""


def _bucket(steps: int) -> int:
    """`steps` rounded up to a multiple of 8, or of a sixteenth of its power of two: at most
    6 % more steps (each padding step costs a whole one), and insertions of similar lengths
    share a compilation."""
    unit = max(8, 1 << max(steps.bit_length() - 5, 0))
    return -(-steps // unit) * unit


def polyline_schedule(
    needle: AbstractNeedle, controls: Any, steps_per_cm: int = STEPS_PER_CM, *, length: int | None = None
) -> Schedule:
    """The RK4 steps of a sampled needle's polyline: `ceil(steps_per_cm · v · d)` for an
    inserting segment of `d` s, one for a pause or an empty segment (the map is checked at
    its stages; a roll still happens). From the nominal durations: every sample shares the
    schedule, and a perturbed segment takes the same steps, each of its own length.

    Args:
        needle: the needle (its speed `v`, cm/s, known now).
        controls: the nominal controls (durations known now).
        steps_per_cm: steps per cm of insertion.
        length: the schedule's rows, padding included (default: the steps rounded up a
            little, to share compilations); insertions of one row count and one `length`
            share a compilation (`robust_plan` evaluates its candidates so).

    Returns:
        The `Schedule`.

    Raises:
        InputError: for a traced speed or duration, or a `length` below the steps.
    """
    positive_integer("polyline_schedule: steps_per_cm", steps_per_cm)
    # Evaluated now even under a caller's `jit`: `inserting` is computed from known fields.
    with jax.ensure_compile_time_eval():
        speed, duration = concrete(needle.speed), concrete(controls.duration)
        inserting = concrete(controls.inserting)
    if speed is None or duration is None or inserting is None:
        raise InputError(
            "polyline_schedule", "a needle speed and durations known now (they fix the steps)", "traced values"
        )
    # Rounded first, so that 4 · 0.1 · 30 = 12.000000000000002 takes 12 steps, not 13.
    cm = np.round(steps_per_cm * float(speed) * np.asarray(duration, float), 9)
    count = np.where(inserting & (duration > 0), np.maximum(1, np.ceil(cm)), 1).astype(np.int32).reshape(-1)
    row = np.repeat(np.arange(count.size, dtype=np.int32), count)
    step = np.concatenate([np.arange(c, dtype=np.int32) for c in count])
    if length is None:
        length = _bucket(row.size)
    elif isinstance(length, bool) or not isinstance(length, int) or length < row.size:
        raise InputError("polyline_schedule: length", f"an integer of at least the steps ({row.size})", length)
    padding = length - row.size
    row = np.concatenate([row, np.full(padding, count.size - 1, np.int32)])
    step = np.concatenate([step, count[-1] + np.arange(padding, dtype=np.int32)])
    return Schedule(row, step, count)


class _Events(NamedTuple):
    """The judge of `p_success`: the first event along the polyline, then its outcome."""

    along: bool

    def start(self, workspace, point, dtype, singular):
        event = _Event(jnp.where(singular, 0.0, jnp.inf).astype(dtype), jnp.where(singular, _SINGULAR, _NONE))
        # The entry point itself (a chord of no length); every later chord starts where one ended.
        return _chord(event, workspace, point, point, jnp.zeros((), dtype), self.along, check_start=True)

    def chord(self, event, workspace, a, b, k, moving, failed):
        # A step the map spoils stops the polyline at its start: point k.
        event = _earlier(event, jnp.where(failed, k, jnp.inf), _SINGULAR)
        after = _chord(event, workspace, a, b, k, self.along, check_start=False)
        return jax.tree.map(lambda new, old: jnp.where(moving, new, old), after, event)

    def finish(self, event, workspace, last):
        return _outcome(event, last, workspace, self.along).astype(jnp.int8)


def _walk(problem: Any, index: Any, judge: Any, *, segments: int, tissue: tuple[str, ...], save: bool = False) -> Any:
    """Sample `index`'s polyline, judged while it is rolled out by `judge` (whose `start`,
    `chord` and `finish` see the entry point, each step's chord, and the last point): what
    `finish` gives and the distance from the last point to the target's centre, and with
    `save` the `(t, canonical, real)` points. The one rollout `p_success` and its smooth
    surrogate share."""
    psi, needle, controls, entry, t0, workspace, noise, key, min_determinant, schedule = problem
    draws = sample_draws(key, index, segments=segments, dimension=workspace.dimension, tissue=tissue)
    psi, needle, controls, entry, t0 = perturb(noise, draws, psi, needle, controls, entry, t0)
    dtype = entry.dtype
    starts = t0 + jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(controls.duration)[:-1]])
    method = RK4()

    status = jnp.where(needle.determinant(psi, entry, t0) > min_determinant, Status.ok, Status.singular_map)
    start = needle.position(entry)
    verdict = judge.start(workspace, start, dtype, status != Status.ok)

    def segment_at(row):
        """Segment `row`'s control, start time and step count."""
        return jax.tree.map(lambda leaf: leaf[row], controls), starts[row], schedule.count[row].astype(dtype)

    def step(carry, x):
        parts, s, status, verdict, segment = carry
        k, row, i = x
        running = status == Status.ok

        def begin(parts, _):
            # A segment's first step: its control, start time and step count, and the roll of
            # the bevel. An unbatched condition, so only this branch runs; the other steps
            # read the segment from the carry, not by gathering it again.
            segment = segment_at(row)
            q = jnp.stack(parts)
            q = jnp.where(running, needle.start_segment(psi, segment[0], q, s), q)
            return tuple(q), segment

        parts, segment = jax.lax.cond(i == 0, begin, lambda parts, segment: (parts, segment), parts, segment)
        control, clock, count = segment
        advance = fixed_step(needle, psi, control, method, clock, control.duration, count, min_determinant)
        y, s_next, status_next, moving = advance(parts, s, status, i)
        a, b = needle.position(jnp.stack(parts)), needle.position(jnp.stack(y))
        failed = running & (i < count) & ~moving  # (a padding step is no step)
        verdict = judge.chord(verdict, workspace, a, b, k, moving, failed)
        saved = (s_next, b, psi(b, s_next)) if save else None
        return (y, s_next, status_next, verdict, segment), saved

    xs = (jnp.arange(schedule.row.shape[0], dtype=dtype), schedule.row, schedule.step.astype(dtype))
    carry = (tuple(entry), jnp.asarray(t0, dtype), status, verdict, segment_at(0))
    (parts, _, _, verdict, _), saved = jax.lax.scan(step, carry, xs)
    last = needle.position(jnp.stack(parts))
    offset = last - workspace.target_center()
    result = (judge.finish(verdict, workspace, last), jnp.sqrt(jnp.sum(offset * offset)))
    if not save:
        return result
    t, canonical, real = saved
    points = (
        jnp.concatenate([t0[None], t]),
        jnp.concatenate([start[None], canonical]),
        jnp.concatenate([psi(start, t0)[None], real]),
    )
    return result, points


def sample_outcome(
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    entry_time: ScalarLike,
    workspace: Any,
    noise: Noise,
    index: Any,
    *,
    goal: str = "along",
    seed: int = 0,
    min_determinant: float = 1e-9,
    schedule: Schedule | None = None,
) -> tuple[Int[Array, ""], Float[Array, ""]]:
    """Sampled needle `index`'s outcome and final distance, exactly as `p_success` judges it:
    the per-sample judge, to put under your own `jax.jit` and `jax.vmap` (over `index`, the
    seed, the map's parameters).

        judge = jax.jit(jax.vmap(lambda i: nj.sample_outcome(psi, needle, c, q0, t0, space, noise, i)))
        judge(jnp.arange(1000))  # == nj.p_success(..., samples=1000).outcome

    Args:
        psi: the tissue map.
        needle: the needle (planar or 3D).
        controls: the nominal controls (durations known now, or a `schedule` given).
        entry: the nominal canonical entry state.
        entry_time: s.
        workspace: the bounds, obstacles and target.
        noise: the standard deviations.
        index: the sample's index (an integer, traced or not).
        goal: `"along"` or `"end"` (`path_outcome`).
        seed: the draws' seed, as `p_success`'s.
        min_determinant: the `det J` at which the map counts as singular.
        schedule: the steps (default `polyline_schedule(needle, controls)`).

    Returns:
        `(outcome, final_distance)`: an index into `OUTCOMES`, and the distance from the last
        point to the target's centre, cm (canonical).

    Raises:
        InputError: for what `p_success` refuses.
    """
    where = "sample_outcome"
    along = _goal(where, goal)
    problem = _problem(
        where, psi, needle, controls, entry, entry_time, workspace, noise, seed, min_determinant, schedule
    )
    return _walk(problem, jnp.asarray(index), _Events(along), **_sampling(problem))


@eqx.filter_jit
def _blocks(problem, indices, *, along, **statics):
    """`_walk` over `(blocks, BLOCK)` sample indices: every device its whole blocks."""
    return jax.vmap(jax.vmap(lambda i: _walk(problem, i, _Events(along), **statics)))(indices)


def _problem(
    where, psi, needle, controls, entry, entry_time, workspace, noise, seed, min_determinant, schedule=None
) -> _Problem:
    """What every sample shares, after refusing by name what cannot be sampled (with the
    noise known, what `perturb` refuses too): `p_success`'s and its surrogate's."""
    entry = checked_entry(where, psi, needle, controls, entry, entry_time, FixedStep())
    _dimension(where, workspace, jax.eval_shape(needle.position, entry).shape[0], "the needle tip's")
    if not isinstance(noise, Noise):
        raise InputError(f"{where}: noise", "a Noise (standard deviations)", type(noise).__name__)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise InputError(f"{where}: seed", "an integer", seed)
    rows = jnp.shape(controls.duration)[0]
    if schedule is not None and jnp.shape(schedule.count) != (rows,):
        raise InputError(f"{where}: schedule", f"a Schedule of the controls' {rows} rows", jnp.shape(schedule.count))
    dtype = entry.dtype
    problem = _Problem(
        as_map(psi), needle, jax.tree.map(lambda leaf: jnp.asarray(leaf, dtype), controls), entry,
        jnp.asarray(entry_time, dtype), workspace.trimmed(), noise, jax.random.key(seed),
        jnp.asarray(min_determinant, dtype),
        jax.tree.map(jnp.asarray, polyline_schedule(needle, controls) if schedule is None else schedule),
    )  # fmt: skip

    def sample():  # traced, not run: what `perturb` refuses it refuses while tracing
        draws = sample_draws(problem.key, 0, dimension=workspace.dimension, **_sampling(problem))
        perturb(noise, draws, psi, needle, controls, entry, entry_time)

    jax.eval_shape(sample)  # (run eagerly, each of its ~40 operations compiled apart: ~2 s)
    return problem


def _sampling(problem: _Problem) -> dict:
    """The draws' static sizes: one draw a control row (more than the inserting segments: a
    row count, not a plan's segment count, decides the compilation) and the named fields."""
    return dict(segments=int(jnp.shape(problem.controls.duration)[0]), tissue=tuple(problem.noise.tissue_sd))


def p_success(
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    entry_time: ScalarLike,
    workspace: Any,
    noise: Noise,
    *,
    goal: str = "along",
    samples: int = 10_000,
    seed: int = 0,
    paths: int = 0,
    devices: int | None = None,
    min_determinant: float = 1e-9,
    schedule: Schedule | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    call: Call = call_directly,
) -> SuccessEstimate:
    """The probability that an insertion succeeds under `noise`, from `samples` sampled
    needles (`docs/uncertainty.md`), in 2D or 3D.

    Each sample perturbs the insertion (`perturb`, draws `sample_draws(key(seed), i)`), rolls
    it out by RK4 on `polyline_schedule`'s steps, and is judged along the polyline of the
    step ends in canonical space, exactly as `path_outcome` judges a polyline, while it is
    rolled out: no path is kept, so memory stays bounded. The samples run in chunks of at
    most `CHUNK`, whole blocks of `BLOCK` on each device; one compilation serves them all.

    Args:
        psi: the tissue map.
        needle: the needle (planar or 3D).
        controls: the nominal controls.
        entry: the nominal canonical entry state.
        entry_time: s.
        workspace: the bounds, obstacles and target (`Workspace`, `SpatialWorkspace`).
        noise: the standard deviations.
        goal: `"along"` or `"end"` (`path_outcome`).
        samples: how many needles.
        seed: the draws' seed (`jax.random.key(seed)`).
        paths: how many of the first samples' polylines to return too.
        devices: how many devices to shard over (default all).
        min_determinant: the `det J` at which the map counts as singular.
        schedule: the steps (default `polyline_schedule(needle, controls)`); one of
            another `length` lets insertions of one row count share a compilation.
        on_progress: called as `on_progress(done, samples)` after each chunk.
        call: how each chunk's jitted call is made, `call(function, *args, **kwargs)`
            (default: `function(*args, **kwargs)`); the command passes one that compiles
            ahead, reads executables from its disk cache and times the compilation.

    Returns:
        The `SuccessEstimate`.

    Raises:
        InputError: for input the rollouts refuse, a workspace of another dimension, an
            unknown goal, a count that is not a positive integer, or noise `perturb` refuses.
    """
    where = "p_success"
    along = _goal(where, goal)
    positive_integer(f"{where}: samples", samples, maximum=2**31)
    if isinstance(paths, bool) or not isinstance(paths, int) or not 0 <= paths <= samples:
        raise InputError(f"{where}: paths", f"an integer from 0 to samples ({samples})", paths)
    problem = _problem(
        where, psi, needle, controls, entry, entry_time, workspace, noise, seed, min_determinant, schedule
    )
    statics = dict(along=along, **_sampling(problem))
    dtype = problem.entry.dtype

    mesh = device_mesh(devices)
    sharding = NamedSharding(mesh, P("batch"))
    unit = BLOCK * mesh.devices.size
    # As few chunks as CHUNK allows, of equal whole units: the last one is not mostly padding.
    chunks = -(-samples // max(unit, CHUNK // unit * unit))
    rows = padded_rows(-(-samples // chunks), BLOCK, mesh.devices.size)

    def indices(start, count):
        chosen = np.minimum(np.arange(start, start + count), samples - 1)  # padding repeats the last
        return jax.device_put(chosen.reshape(-1, BLOCK), sharding)

    check_memory_maps()
    if _noiseless(noise):
        warnings.warn(
            f"{where}: the noise is zero throughout, so all {samples} samples are the nominal insertion and the "
            "estimate is 0 or 1; give Noise(...) some standard deviations",
            NoiselessWarning, stacklevel=2,
        )  # fmt: skip
    outcome, distance = np.empty(samples, np.int8), np.empty(samples, dtype)
    # A Python loop over the chunks: Ctrl-C in a notebook stops it between two.
    for start in range(0, samples, rows):
        count = min(rows, samples - start)
        chunk_outcome, chunk_distance = call(_blocks, problem, indices(start, rows), save=False, **statics)
        outcome[start : start + count] = np.asarray(chunk_outcome).reshape(-1)[:count]
        distance[start : start + count] = np.asarray(chunk_distance).reshape(-1)[:count]
        if on_progress is not None:
            on_progress(start + count, samples)

    kept = None
    if paths:
        # The first samples again, saving their points: the same steps, the same outcomes.
        chosen = jnp.arange(math.ceil(paths / BLOCK) * BLOCK).reshape(-1, BLOCK) % samples
        (path_outcome_, _), (t, canonical, real) = call(_blocks, problem, chosen, save=True, **statics)
        points = 1 + int(np.sum(problem.schedule.count))  # the padding steps cut off
        flat = [np.asarray(a).reshape(-1, *a.shape[2:])[:paths, :points] for a in (t, canonical, real)]
        flat.append(np.asarray(path_outcome_).reshape(-1)[:paths])
        kept = SampledPaths(*flat[:3], outcome=flat[3].astype(np.int32))
    counts = np.bincount(outcome, minlength=len(OUTCOMES))
    lo, hi = wilson_interval(int(counts[0]), samples)
    return SuccessEstimate(
        p_success=float(counts[0] / samples), ci=(float(lo), float(hi)), samples=samples,
        failures={name: int(counts[i]) for i, name in enumerate(OUTCOMES) if i},
        outcome=outcome, final_distance=distance, paths=kept,
    )  # fmt: skip
