"""The time-aware RRT of the thesis (Algorithm 1), its frontier extended in batches, on
fixed-capacity node arrays inside one jitted loop (`growth.py`), and the plan of its tree
(`tree.py`).

The planner sees only the pieces of `pieces.py` (`Pieces`), each an argument of `plan` with
the library's as its default: `propagate`, `valid`, `goal`, `sample`; of the needle, only its
motion model and its control set (`AbstractNeedle.sides`, `side_control`, `continues`); of
the workspace, only what every `AbstractWorkspace` answers. So one loop plans in the plane
and in 3D, and around any kind of workspace. `docs/model.md` ("The planner") fixes every
choice made here: the sample budget, what "expanded" means, goal nodes as leaves, the
batched frontier, the stop reasons and ties; `docs/model3d.md` ("Planning in 3D") what
changes in 3D. On a CPU a vmapped planner grows its trees in turn (`_in_turn`).

A `PlanningProblem` is a pytree, so `jax.vmap(lambda p: plan(p, config=c))` plans many
problems (entry angles, entry times, map parameters, seeds) in one call.
"""

from collections.abc import Callable

import equinox as eqx
import jax

from .._calls import Call, call_directly
from .._memory_maps import check_memory_maps
from .._rollout import propagate as propagate_segment
from .._tracing import traced
from .config import PlannerConfig, Stop, with_max_steps
from .growth import _advance, _begin, _finish, _fits, _widen
from .pieces import GoalTest, Pieces, Propagator, Validity, segment_valid
from .problem import PlanningProblem, expansion
from .sampling import Sampler
from .tree import Plan


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counts traces, for the tests
def grow(
    problem: PlanningProblem,
    *,
    config: PlannerConfig = PlannerConfig(),
    capacity: int | None = None,
    on_step: Callable | None = None,
    propagate: Propagator = propagate_segment,
    valid: Validity = segment_valid,
    goal: GoalTest | None = None,
    sample: Sampler | None = None,
) -> "Plan":
    """`plan` at a fixed node capacity: pure, jitted, one compilation per capacity.

    Args:
        problem: the `PlanningProblem`.
        config: the static settings (with `max_steps` for several segment times).
        capacity: node capacity (default `config.nodes(D, sides)`); a tree that fills stops with
            `Stop.capacity`.
        on_step: `(samples drawn, nodes)` on the host after every step (`jax.debug.callback`).
        propagate: one segment (`planning.Propagator`).
        valid: `valid(path, problem) -> bool`, whether a segment may join the tree.
        goal: `goal(path, problem) -> (hit, index)` with a `truncates` attribute
            (`goal_test`); by default the test `config.goal` names.
        sample: the samples, a block at a time (`planning.Sampler`; default `sample_block`).

    Returns:
        The `Plan`, with its `Tree`.
    """
    dynamic, static = eqx.partition(problem, eqx.is_array)
    capacity = capacity or config.nodes(*expansion(problem, config))
    _fits(problem, config, capacity)
    pieces = Pieces(propagate=propagate, valid=valid, goal=goal, on_step=on_step, sample=sample).resolved(config)

    def run(dynamic, lockstep):
        problem = eqx.combine(dynamic, static)
        state = _begin(problem, config, capacity)
        return _finish(_advance(state, problem, config, capacity, pieces, lockstep=lockstep), problem, capacity)

    return _in_turn(run)(dynamic)


def _lockstep() -> bool:
    """Whether a vmapped planner grows its trees in lockstep (on an accelerator) rather than
    in turn (on a CPU)."""
    return jax.default_backend() != "cpu"


def _in_turn(run: Callable) -> Callable:
    """`run(dynamic, lockstep)` of one pytree of arrays, as a function of `dynamic` whose
    `vmap` on a CPU runs the problems one after another in one loop (`lax.map`), and
    elsewhere in lockstep (`run(..., lockstep=True)` vmapped).

    On XLA's CPU runtime a single tree's kernels are small and run one after another at
    little cost each; in lockstep the same step's kernels are K times larger and run as a
    dataflow graph over the thread pool, whose scheduling costs more than the arithmetic
    it batches: 8 trees in lockstep cost 1.2-1.4x as much as 8 calls, in turn 0.7x
    (`docs/planner.md`, "Speed"). An accelerator wants the lockstep batch."""
    batched = jax.custom_batching.custom_vmap(lambda dynamic: run(dynamic, False))

    @batched.def_vmap
    def rule(axis_size, in_batched, dynamic):
        (in_batched,) = in_batched  # one flag per leaf of the one argument
        if _lockstep():
            in_axes = (jax.tree.map(lambda b: 0 if b else None, in_batched),)
            out = jax.vmap(lambda d: run(d, lockstep=True), in_axes=in_axes)(dynamic)
        else:
            leaves, treedef = jax.tree.flatten(dynamic)
            flags = jax.tree.leaves(in_batched)

            def one(rows):
                rows = iter(rows)
                return batched(jax.tree.unflatten(treedef, [next(rows) if f else x for x, f in zip(leaves, flags)]))

            out = jax.lax.map(one, [x for x, f in zip(leaves, flags) if f])
        return out, jax.tree.map(lambda _: True, out)

    return batched


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)
def first_run(problem, config, capacity, pieces):
    """The whole run at the first capacity in one call, and the loop's state to resume from
    should the arrays have filled."""
    state = _advance(_begin(problem, config, capacity), problem, config, capacity, pieces)
    return state, _finish(state, problem, capacity)


_widen_jit = eqx.filter_jit(eqx.debug.assert_max_traces(_widen, max_traces=None))


_advance_jit = eqx.filter_jit(eqx.debug.assert_max_traces(_advance, max_traces=None))


_finish_jit = eqx.filter_jit(eqx.debug.assert_max_traces(_finish, max_traces=None))


def plan(
    problem: PlanningProblem,
    *,
    config: PlannerConfig = PlannerConfig(),
    on_step: Callable | None = None,
    propagate: Propagator = propagate_segment,
    valid: Validity = segment_valid,
    goal: GoalTest | None = None,
    sample: Sampler | None = None,
) -> "Plan":
    """Grow the tree of Algorithm 1 from the problem's entry and take its best plan. Pure:
    `jax.jit` and `jax.vmap` it over problems.

    Each step draws `batch` samples; each picks its nearest node (Euclidean, canonical
    position) among those neither expanded nor in the target; a sample whose pick an earlier
    sample of the step already took is spent without effect; every child of every picked
    node (`children(segment_times)`) is rolled out in one vmapped call, checked in one
    vectorised test, and the valid ones appended in sample order. A child whose segment
    reaches the target is a goal node, and a leaf.

    The cost follows the samples drawn and the nodes made, not `iterations`: samples are
    drawn a chunk at a time inside the loop, and (called from Python, with
    `config.capacity = None`) the node capacity starts small and doubles when it fills, the
    loop continuing where it stopped.

    Args:
        problem: the `PlanningProblem`.
        config: the static settings (`PlannerConfig`).
        on_step: called on the host with `(samples drawn, nodes)` after every step through
            `jax.debug.callback` (a progress bar; it costs a host round trip per step).
        propagate: `propagate(psi, needle, control, q, t, *, steps, count) -> TipPath`, one
            segment (`planning.Propagator` states the contract).
        valid: `valid(path, problem) -> bool`, whether a segment may join the tree.
        goal: `goal(path, problem) -> (hit, index)`, whether a segment reaches the target and
            the point the child is made from, with a boolean `truncates` attribute saying
            whether the segment is cut there (`goal_test`); by default the test
            `config.goal` names.
        sample: `sample(problem, block, *, candidates) -> points`, the samples a block at a
            time, sample `i` a pure function of the key and `i` (`planning.Sampler`); by
            default `sample_block`.

    Returns:
        The `Plan`, with its `Tree`.
    """
    pieces = Pieces(propagate=propagate, valid=valid, goal=goal, on_step=on_step, sample=sample).resolved(config)
    config = with_max_steps(config, problem.segment_times)
    check_memory_maps()
    if traced(problem):  # inside jit or vmap, or a jit closing over the problem: fixed shapes
        return grow(problem, config=config, capacity=config.nodes(*expansion(problem, config)), **pieces._asdict())
    return growing(problem, config, pieces)


def growing(problem: PlanningProblem, config: PlannerConfig, pieces: Pieces, call: Call = call_directly) -> "Plan":
    """`plan` from Python with a growing capacity: the run at the first capacity, and while
    the arrays fill, the same loop continued in twice the room.

    Args:
        problem: the `PlanningProblem`, concrete.
        config: the settings, with `max_steps` (`with_max_steps`).
        pieces: the resolved `Pieces`.
        call: `call(function, *args, **kwargs)` runs each jitted piece (`grow` at a capacity
            that cannot fill; else `first_run` at the first capacity, then `_widen_jit`,
            `_advance_jit` and `_finish_jit` at each larger one); the command passes one
            that compiles each apart, to time the planning alone.

    Returns:
        The `Plan`.
    """
    shape = expansion(problem, config)
    capacity = config.first_capacity(*shape)
    if capacity == config.nodes(*shape):
        # A fixed capacity, or a budget whose every node fits the first: it never grows, so
        # it skips the resumable run's extra output (1.6x faster at 400 samples).
        return call(grow, problem, config=config, capacity=capacity, **pieces._asdict())
    _fits(problem, config, capacity)
    state, result = call(first_run, problem, config, capacity, pieces)
    while int(state.stop) == Stop.capacity and capacity < config.nodes(*shape):
        capacity = min(2 * capacity, config.nodes(*shape))
        _fits(problem, config, capacity)
        state = call(_widen_jit, state, problem, config, capacity)
        state = call(_advance_jit, state, problem, config, capacity, pieces, aligned=False)
        result = call(_finish_jit, state, problem, capacity)
    return result
