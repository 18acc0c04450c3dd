"""An entry chosen by planning, then refined (`docs/optimizer.md`, mode "plan"): plan from
each candidate entry at once, verify every plan by an accurate re-simulation, take the
verified plan that reaches the target first, refine it by least squares, and accept the
refinement only if it verifies, ends nearer the target's centre and keeps its clearance.

    candidates = nj.optimize.candidate_entries(problem, 16, draw=nj.Freedom(entry_angle=True), seed=0)
    found = nj.plan_insertion(problem, objective, refine, candidates, config=config)
    found.insertion, found.check, found.refined

The command's `optimize` runs exactly this for `mode = "plan"`.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._calls import Call, call_directly
from ._errors import InputError, positive_integer
from ._needle.base import AbstractNeedle
from ._optimize import Descent, Freedom, Insertion, Objective, descend_insertion
from ._planning import Plan, PlannerConfig, PlanningProblem, plan
from ._planning.replay import VERIFY_BUCKET, VERIFY_SOLVER, PlanCheck, check_plan
from ._rollout import RK4, AbstractSolver, FixedStep

REFINE_SOLVER = FixedStep(64, RK4(loop=True), stacked=True)
"""The rollout the refinement differentiates: RK4, 64 steps a segment, one start's state
stacked (as the command's optimizer's, `docs/optimizer.md`)."""


class Candidates(NamedTuple):
    """The candidate entries the planner starts from, one row each."""

    entry: Float[Array, "C n"]
    """Canonical entry states."""
    entry_time: Float[Array, " C"]
    """Entry times, s."""
    key: Any
    """Each candidate's planner key; candidate 0's is the problem's own."""


class PlannedInsertion(NamedTuple):
    """What `plan_insertion` found."""

    insertion: Insertion | None
    """The accepted insertion (the refined one, or the plan's own), `None` when no
    candidate gave a verified plan."""
    check: PlanCheck
    """Its accurate re-simulation; with none verified, the closest candidate's."""
    refined: bool
    """Whether the refinement was accepted."""
    descent: Descent | None
    """The refinement's descent (`None` when nothing was refined)."""
    best: int
    """The chosen candidate: the verified plan that reaches the target first, else the tree
    that came closest."""
    plans: Plan
    """Every candidate's plan (leading axis `C`)."""
    checks: PlanCheck
    """Every candidate's verification."""
    verified: Bool[np.ndarray, " C"]
    """Which candidates planned a path that verified."""


def candidate_entries(
    problem: PlanningProblem, count: int, *, draw: Freedom | None = None, seed: int = 0
) -> Candidates:
    """`count` candidate entries: drawn over `draw`'s free entry values within its ranges
    (`Freedom.draw`, key `seed`), or the problem's own entry for all when `draw` is `None`
    (the candidates then differ by their planner keys alone). Candidate 0's key is the
    problem's own, so with the problem's entry it plans what `plan(problem)` plans.

    Args:
        problem: the planning problem (its entry, entry time and key).
        count: how many candidates.
        draw: the entry values to draw (such as `Freedom(entry_angle=True, entry_time=True)`).
        seed: the draws' seed.

    Returns:
        The `Candidates`.

    Raises:
        InputError: for a count that is not a positive integer.
    """
    positive_integer("candidate_entries: count", count, maximum=2**20)
    one = problem.needle.plan_controls(jnp.zeros(1), jnp.zeros(1), jnp.zeros(1, bool))
    origin = Insertion(problem.entry, jnp.asarray(problem.entry_time, float), one)
    if draw is not None:
        z = draw.draw(jax.random.key(seed), origin, count)
        drawn = jax.vmap(lambda z: draw.apply(z, origin))(z)
        entries, times = drawn.entry, drawn.entry_time
    else:
        entries, times = jnp.tile(problem.entry, (count, 1)), jnp.full(count, origin.entry_time)
    keys = jax.vmap(lambda i: jax.random.fold_in(problem.key, i))(jnp.arange(count))
    return Candidates(entries, times, keys.at[0].set(problem.key))


@eqx.filter_jit
def check_insertions(
    psi: Any, needle: AbstractNeedle, insertions: Insertion, workspace: Any, solver: AbstractSolver = VERIFY_SOLVER
) -> PlanCheck:
    """Every insertion (leading axis) re-simulated accurately and checked (`check_plan`).

    Args:
        psi: the tissue map.
        needle: the needle.
        insertions: the insertions, stacked.
        workspace: the bounds, obstacles and target.
        solver: the re-simulation (default `VERIFY_SOLVER`).

    Returns:
        Their `PlanCheck`s, stacked.
    """
    return jax.vmap(lambda i: check_plan(psi, needle, i.controls, i.entry, i.entry_time, workspace, solver=solver))(
        insertions
    )


@eqx.filter_jit
def _plan_candidates(problem, entries, times, keys, config):
    def one(entry, t, key):
        return plan(eqx.tree_at(lambda p: (p.entry, p.entry_time, p.key), problem, (entry, t, key)), config=config)

    return jax.vmap(one)(entries, times, keys)


@eqx.filter_jit
def _refine(psi, needle, base, objective, freedom, steps, optimizer, learning_rate, solver):
    # By least squares, the penalties' residuals keep the path clear and inside.
    options = {"optimizer": optimizer, "learning_rate": learning_rate, "solver": solver}
    descent = descend_insertion(
        psi, needle, base, objective, freedom, freedom.unconstrained(base), steps=steps, **options
    )
    return freedom.apply(descent.z, base, needle), descent


def _take(tree, index):
    return jax.tree.map(lambda leaf: leaf[index], tree)


def plan_insertions(needle: AbstractNeedle, plans: Plan, candidates: Candidates) -> Insertion:
    """Every candidate's plan as an `Insertion`, its rows the needle's controls
    (`AbstractNeedle.plan_controls`) padded with zero-length rows to a multiple of
    `VERIFY_BUCKET` (on the host: one verification compiles for them all).

    Args:
        needle: the needle the plans were made for.
        plans: the plans, stacked (leading axis `C`).
        candidates: their entries and entry times.

    Returns:
        The insertions, stacked.
    """
    counts = np.asarray(plans.count)
    size = max(VERIFY_BUCKET, -(-int(counts.max()) // VERIFY_BUCKET) * VERIFY_BUCKET)
    rows, pause, duty = (np.array(a[:, :size]) for a in (plans.controls, plans.pause, plans.duty))
    unused = np.arange(size)[None, :] >= counts[:, None]
    rows[unused], pause[unused], duty[unused] = 0.0, False, 0.0
    controls = jax.vmap(needle.plan_controls)(*(jnp.asarray(a) for a in (rows[..., 0], rows[..., 1], pause, duty)))
    return Insertion(candidates.entry, candidates.entry_time, controls)


def plan_insertion(
    problem: PlanningProblem,
    objective: Objective,
    refine: Freedom,
    candidates: Candidates | None = None,
    *,
    config: PlannerConfig | None = None,
    steps: int = 200,
    optimizer: str = "levenberg_marquardt",
    learning_rate: float | None = None,
    solver: AbstractSolver = REFINE_SOLVER,
    call: Call = call_directly,
    on_phase: Callable[[str], None] | None = None,
) -> PlannedInsertion:
    """Plan from every candidate entry at once (one `vmap`ped `plan`), verify each plan by
    an accurate re-simulation (`check_insertions`), take the verified plan that reaches the
    target first, refine it over `refine`'s free values by `optimizer` on `objective`, and
    accept the refinement only if it verifies, ends nearer `objective.center` and keeps the
    clearance the planner asks (or the plan's own, if less). 2D or 3D.

    Args:
        problem: the planning problem (tissue, needle, workspace, clearance).
        objective: what the refinement minimises (its `center` is the target's).
        refine: the values the refinement frees, with their ranges.
        candidates: the entries to plan from (default: the problem's own, one candidate;
            `candidate_entries` draws more).
        config: the planner's settings (default `PlannerConfig()`).
        steps: the refinement's iteration limit.
        optimizer: the refinement's optimizer by name (`OPTIMIZERS`).
        learning_rate: a gradient optimizer's step size (`None` for least squares).
        solver: the rollout the refinement differentiates.
        call: how each jitted piece is run, `call(function, *args, **kwargs)` (default:
            `function(*args, **kwargs)`); the command passes one that compiles ahead and
            times it.
        on_phase: called with `"plan"`, `"verify"` and `"refine"` as each begins.

    Returns:
        The `PlannedInsertion`.

    Raises:
        InputError: for a problem or candidates of the wrong kind, or a bad step count.
    """
    where = "plan_insertion"
    if not isinstance(problem, PlanningProblem):
        raise InputError(f"{where}: problem", "a PlanningProblem", type(problem).__name__)
    if not isinstance(refine, Freedom):
        raise InputError(f"{where}: refine", "a Freedom (the values the refinement frees)", type(refine).__name__)
    positive_integer(f"{where}: steps", steps)
    candidates = candidate_entries(problem, 1) if candidates is None else candidates
    if not isinstance(candidates, Candidates):
        raise InputError(f"{where}: candidates", "Candidates (candidate_entries)", type(candidates).__name__)
    config = PlannerConfig() if config is None else config
    phase = on_phase or (lambda name: None)
    psi, needle, space = problem.tissue, problem.needle, problem.workspace

    phase("plan")
    plans = call(_plan_candidates, problem, *candidates, config)
    insertions = plan_insertions(needle, plans, candidates)
    phase("verify")
    checks = call(check_insertions, psi, needle, insertions, space)
    verified = np.asarray(plans.found) & np.asarray(checks.ok)
    if not verified.any():
        best = int(np.argmin(np.asarray(plans.tree.closest)))
        return PlannedInsertion(None, _take(checks, best), False, None, best, plans, checks, verified)
    best = int(np.argmin(np.where(verified, np.asarray(plans.reach_time), np.inf)))
    chosen, chosen_check = _take(insertions, best), _take(checks, best)

    phase("refine")
    refined, descent = call(_refine, psi, needle, chosen, objective, refine, steps, optimizer, learning_rate, solver)
    refined_check = _take(call(check_insertions, psi, needle, jax.tree.map(lambda leaf: leaf[None], refined), space), 0)
    size = space.dimension

    def distance(check):
        return float(np.linalg.norm(np.asarray(check.final_canonical)[:size] - np.asarray(objective.center)))

    keeps = float(refined_check.clearance) >= min(float(problem.clearance), float(chosen_check.clearance))
    improved = bool(refined_check.ok) and keeps and distance(refined_check) < distance(chosen_check)
    insertion, check = (refined, refined_check) if improved else (chosen, chosen_check)
    return PlannedInsertion(insertion, check, improved, descent, best, plans, checks, verified)
