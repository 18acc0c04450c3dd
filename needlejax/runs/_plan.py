"""Planning a scenario: the plan, its independent check, and the JSON the command prints."""

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._custom_types import ScalarLike, State, TissueMap
from .._needle.base import AbstractNeedle
from .._planning import (
    Pieces,
    Plan,
    PlannerConfig,
    PlanningProblem,
    Stop,
    branch_controls,
    expansion,
    growing,
    with_max_steps,
)
from .._planning.replay import VERIFY_BUCKET, VERIFY_SOLVER, PlanCheck, check_plan, edge_paths, plan_path
from .._planning.robust import RobustPlan, robust_plan
from .._results import TipPath
from .._rollout import FixedStep, simulate_path
from .._tissue import determinant
from ..scenario import Scenario
from ._compiled import CompiledCalls
from ._io import floats, frame, save_result

FIGURE_SOLVER = FixedStep(256)
"""The re-simulation the 3D figures draw: RK4, 256 steps a segment (it compiles in a
fraction of the adaptive solver's time, and a figure cannot tell them apart)."""


def _padded(summary: "PlanSummary", needle: AbstractNeedle) -> Any:
    """A plan's rows as the needle's controls, padded with zero-length segments to a
    multiple of `VERIFY_BUCKET` (no small compilations)."""
    size = max(VERIFY_BUCKET, -(-int(summary.count) // VERIFY_BUCKET) * VERIFY_BUCKET)
    return branch_controls(summary, needle, rows=size)


class PlanSummary(NamedTuple):
    """What a plan's JSON says, without its tree: the rows of a plan sweep (`jax.vmap` over
    problems gives one of these with a leading axis)."""

    found: Bool[Array, ""]
    """Whether a goal node exists."""
    stop: Int[Array, ""]
    """Why growing the tree ended (a `Stop` value)."""
    controls: Float[Array, "2C 2"]
    """The plan's `(side, duration s)` rows (`Plan.controls`)."""
    count: Int[Array, ""]
    """Rows of `controls` in use."""
    pause: Bool[Array, " 2C"]
    """Which rows are bevel-rotation pauses (`Plan.pause`)."""
    duty: Float[Array, " 2C"]
    """Each row's duty cycle (`Plan.duty`)."""
    reach_time: Float[Array, ""]
    """When the tip reaches the target, s (NaN when not found)."""
    final_canonical: Float[Array, " n"]
    """The goal node's canonical state (NaN when not found)."""
    drawn: Int[Array, ""]
    """Samples drawn."""
    nodes: Int[Array, ""]
    """Nodes in the tree."""
    closest: Float[Array, ""]
    """Least distance from any node's tip to the target, cm."""

    @classmethod
    def of(cls, planned: Plan) -> "PlanSummary":
        """The summary of a `Plan` (traced or not)."""
        tree = planned.tree
        return cls(
            planned.found, tree.stop, planned.controls, planned.count, planned.pause, planned.duty, planned.reach_time,
            planned.final_canonical, tree.drawn, tree.count, tree.closest,
        )  # fmt: skip


def plan_json(summary: PlanSummary, dimension: int = 2) -> dict:
    """`plan --json`'s fields of one plan (docs/cli.md), before `verify` fills in the real
    end (`final_real`, or `final.real` in 3D).

    A 3D plan gives `segments` in `[insertion]` form (`roll`, `duty`, `duration`; no pause
    rows: `simulate` puts them back from `needle.rotation_time`) in place of `controls`, and
    `final` with its `canonical` frame in place of `final_canonical`/`final_real`. A planar
    plan with any duty cycle other than 0 adds `duties`, one per `controls` row.

    Args:
        summary: one plan's `PlanSummary` (no leading axis).
        dimension: the problem's (`workspace.dimension`): 2 or 3.

    Returns:
        The fields, as JSON-ready Python values.
    """
    found = bool(summary.found)
    count = int(summary.count)
    rows, pause = np.asarray(summary.controls)[:count], np.asarray(summary.pause)[:count]
    duty = np.asarray(summary.duty)[:count]
    result = {"status": "found" if found else "not_found", "stop": Stop(int(summary.stop)).name}
    if dimension == 3:
        result["segments"] = [
            {"roll": float(roll), "duty": float(u), "duration": float(duration)}
            for (roll, duration), paused, u in zip(rows, pause, duty, strict=True)
            if not paused
        ]
    else:
        result["controls"] = [[int(bevel), float(duration)] for bevel, duration in rows]
        if np.any(duty != 0):
            result["duties"] = [float(u) for u in duty]
    result |= {
        "reach_time": float(summary.reach_time) if found else None,
        "iterations": int(summary.drawn),
        "nodes": int(summary.nodes),
    }
    if "segments" in result:
        final = {"canonical": frame(summary.final_canonical, canonical=True), "real": None} if found else None
        result["final"] = final
    else:
        result |= {"final_canonical": floats(summary.final_canonical) if found else None, "final_real": None}
    return result | {"closest": float(summary.closest)}


def verify(problem: PlanningProblem, summary: PlanSummary, result: dict) -> PlanCheck:
    """Re-simulate a found plan accurately (`VERIFY_SOLVER`) and fill `result`'s
    `final_real` and `verified`.

    Args:
        problem: the planning problem.
        summary: the plan (one, unbatched).
        result: the plan's JSON (`plan_json`), updated in place.

    Returns:
        The `PlanCheck`.
    """
    final = jnp.asarray(summary.final_canonical), jnp.asarray(summary.reach_time)
    real = final_real(problem.needle, problem.tissue, *final)
    if "final" in result:  # 3D
        result["final"]["real"] = frame(real)
    else:
        result["final_real"] = floats(real)
    check = check_plan(
        problem.tissue, problem.needle, _padded(summary, problem.needle), problem.entry, problem.entry_time,
        problem.workspace, solver=VERIFY_SOLVER,
    )  # fmt: skip
    if "final" in result:
        result["clearance"] = float(check.clearance)
    result["verified"] = bool(check.ok)
    return check


@dataclasses.dataclass
class PlanRun:
    """One scenario planned: what `needlejax plan` prints, and the arrays behind it."""

    problem: PlanningProblem
    """The planning problem."""
    config: PlannerConfig
    """Its static settings."""
    plan: Plan
    """The plan and its tree."""
    check: PlanCheck | None
    """The plan re-simulated accurately (`VERIFY_SOLVER`), when one was found."""
    result: dict
    """What `plan --json` prints."""
    robust: RobustPlan | None = None
    """The robust choice among the earliest goal nodes (a scenario with `[uncertainty]`
    whose tree found one); `plan` is its chosen branch."""

    def save(self, directory: str | Path) -> list[Path]:
        """Write `tree.png`, `snapshots.png`, `insertion.gif` and `plan.json`, as `--out` does.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """

        def draw(folder):
            from .. import plotting  # on first use: plotting imports matplotlib

            # The planar figures draw the planner's own path, the 3D ones the accurate re-simulation.
            path = self.resimulated() if self.problem.workspace.dimension == 3 else self.path()
            return plotting.save_plan(self.plan, self.problem, self.edges(), path, folder)

        return save_result(directory, draw, "plan.json", self.result)

    def resimulated(self) -> TipPath | None:
        """The plan re-simulated (`simulate_path`, `FIGURE_SOLVER`): the 3D figures' needle
        body and traces; `None` when nothing was found.

        Returns:
            The `TipPath`, or `None`.
        """
        if not bool(self.plan.found):
            return None
        problem = self.problem
        controls = self.plan.controls_used(problem.needle)
        return eqx.filter_jit(simulate_path)(
            problem.tissue, problem.needle, controls, problem.entry, problem.entry_time, solver=FIGURE_SOLVER
        )

    def edges(self) -> TipPath:
        """Every edge of the tree, replayed as the planner grew it (`needlejax.planning.edge_paths`).

        Returns:
            The edges' `TipPath`s, one row a node.
        """
        return edge_paths(self.plan.tree, self.problem, config=self.config)

    def path(self) -> TipPath | None:
        """The plan's path from the entry to the goal (`needlejax.planning.plan_path`), or `None` when
        nothing was found.

        Returns:
            The path.
        """
        return plan_path(self.plan, self.problem, config=self.config) if bool(self.plan.found) else None


def _one_step(problem: PlanningProblem) -> PlanningProblem:
    """The problem with its bounds shrunk to the entry's tip: every child leaves them, so the
    tree ends after one step. Run before the timed plan, it compiles the first executable and
    pays its first call's setup (about a millisecond on a 2-core CPU: buffers, the runtime's
    per-executable state), which `plan_seconds` then leaves out, as the library's later
    calls do."""
    tip = problem.needle.position(jnp.asarray(problem.entry))
    return eqx.tree_at(
        lambda p: p.workspace.bounds, problem, jnp.concatenate([tip, tip]).astype(problem.workspace.bounds.dtype)
    )


FULL_CAPACITY = 4096
"""The command plans a budget of up to this many nodes at its full capacity from the start.
The nearest-node search runs over the whole capacity, so a larger array costs each step
more; up to this size that costs less than growing into it (the complex-obstacle scenario,
2,001 nodes: 10 ms against 14 ms, `benchmarks/plan.py`)."""


def plan_scenario(
    scenario: Scenario,
    *,
    on_step: Callable | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> PlanRun:
    """Plan a scenario (`[workspace]`, `[target]`, `[planner]`) and verify the plan.

    Args:
        scenario: a loaded scenario.
        on_step: the planner's progress callback, `(samples drawn, nodes)` per step.
        on_phase: called with `"compile"`, `"plan"`, `"robust"` (with `[uncertainty]`) and
            `"verify"` as each begins.

    Returns:
        The `PlanRun`; `result["compile_seconds"]` and `result["plan_seconds"]` time the
        planner's compilation and its run. With `[uncertainty]`, the plan is the most
        probable branch among the earliest goal nodes (`robust_plan`), and `result` adds
        its `p_success`, `ci` and `candidates_evaluated`.
    """
    phase = on_phase or (lambda name: None)
    problem = scenario.planning_problem()
    config = scenario.planner_config()
    phase("compile")
    # The planner compiled and timed apart. A budget of up to FULL_CAPACITY nodes gets them
    # all at once: one executable, which never fills. A larger one grows as `plan`'s does,
    # each larger capacity compiled when first needed, its compilation counted as
    # compilation, not planning.
    config = with_max_steps(config, problem.segment_times)
    most = config.nodes(*expansion(problem, config))
    if config.capacity is None and most <= FULL_CAPACITY:
        config = dataclasses.replace(config, capacity=most)
    pieces = Pieces(on_step=on_step).resolved(config)
    calls = CompiledCalls()
    start = time.perf_counter()
    # A fresh executable's first call, on a one-step tree, pays its setup (with a progress
    # bar there is none: it would move the bar).
    if on_step is None:
        growing(_one_step(problem), config, pieces, calls)
    warm_up = time.perf_counter() - start
    phase("plan")
    compiling = calls.compile_seconds
    start = time.perf_counter()
    planned = growing(problem, config, pieces, calls)  # each piece waited for by `calls`
    plan_seconds = time.perf_counter() - start - (calls.compile_seconds - compiling)
    compile_seconds = warm_up + calls.compile_seconds - compiling
    robust, chosen = None, {}
    if "uncertainty" in scenario.data:  # the robust choice among the earliest goal nodes
        chosen = {"p_success": None, "ci": None, "candidates_evaluated": 0}
        if bool(planned.found):
            phase("robust")
            settings = scenario.uncertainty_settings()
            robust = robust_plan(
                planned, problem, scenario.noise(), candidates=settings["candidates"], goal=config.goal,
                samples=settings["samples"], seed=settings["seed"],
            )  # fmt: skip
            planned = robust.plan
            chosen = {
                "p_success": robust.estimate.p_success,
                "ci": list(robust.estimate.ci),
                "candidates_evaluated": int(robust.nodes.size),
            }
    summary = PlanSummary.of(planned)
    result = plan_json(summary, problem.workspace.dimension)
    result.update(compile_seconds=compile_seconds, plan_seconds=plan_seconds, **chosen)
    check = None
    if bool(planned.found):
        phase("verify")
        check = verify(problem, summary, result)
    elif reason := _singular_reason(problem, planned.tree):
        result["reason"] = reason
    return PlanRun(problem, config, planned, check, result, robust)


def _singular_reason(problem: PlanningProblem, tree) -> str | None:
    """Where the map folds in the region and time the planner explored, if it does: the
    children that met it failed, which is why nothing was found."""
    horizon = float(np.max(np.asarray(tree.time)[: int(tree.count)])) + float(np.max(np.asarray(problem.segment_times)))
    t, point, det = _least_determinant(problem, horizon)
    if float(det) > 1e-9:
        return None
    where = ", ".join(f"{float(v):.4g}" for v in point)
    return f"singular_map at t = {float(t):.4g} s, canonical point ({where}): the children that reach it fail"


@eqx.filter_jit
def _least_determinant(problem, horizon):
    """The least `det J` on a grid over the bounds (24 points an axis in the plane, 10 in 3D)
    and 97 times up to `horizon`: when the map first folds, and where."""
    size = problem.workspace.dimension
    bounds = problem.workspace.bounds
    axes = [jnp.linspace(bounds[i], bounds[size + i], 24 if size == 2 else 10) for i in range(size)]
    points = jnp.stack([axis.ravel() for axis in jnp.meshgrid(*axes)], axis=1)
    times = problem.entry_time + jnp.linspace(0.0, 1.0, 97) * (horizon - problem.entry_time)
    dets = jax.vmap(lambda t: jax.vmap(lambda p: determinant(problem.tissue, p, t))(points))(times)
    first = jnp.argmax(jnp.any(dets <= 1e-9, axis=1))  # the first time it folds (0 if never)
    j = jnp.argmin(dets[first])
    return times[first], points[j], jnp.min(dets)


@eqx.filter_jit
def final_real(needle: AbstractNeedle, psi: TissueMap, canonical: State, t: ScalarLike) -> State:
    """The real configuration of a canonical state, compiled once per needle and map type.

    Args:
        needle: the motion model.
        psi: the tissue map.
        canonical: canonical state.
        t: time, s.

    Returns:
        The real configuration.
    """
    return needle.to_real(psi, canonical, t)
