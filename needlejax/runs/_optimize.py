"""Choosing the entry: what `needlejax optimize` does, as a library function a notebook can
call and get the numbers the command prints.

    from needlejax import runs, scenario
    run = runs.optimize_scenario(scenario.load("scenarios/plan_two_obstacles_blocked.toml"))
    run.result            # what `needlejax optimize ... --json` prints
    run.save("out/")      # what `--out out/` writes

Mode `"plan"` plans from `starts` candidate entries in one vmapped call, keeps the verified
plan reached earliest and refines its entry and durations by gradients; mode `"aim"` runs
no planner and optimizes the `[insertion]` itself from `starts` multi-starts.
`docs/model.md` ("Choosing the entry") states both.
"""

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._geometry import FAR, SpatialWorkspace, Workspace, spatial_workspace, workspace
from .._needle import spatial
from .._needle._controls import duty_of
from .._needle.planar import Controls
from .._optimize import (
    LEAST_SQUARES,
    OPTIMIZE_SOLVER,
    UNBOUNDED,
    Freedom,
    Insertion,
    Objective,
    optimize_insertion,
)
from .._planned_insertion import candidate_entries, check_insertions, plan_insertion, plan_insertions
from .._planning import Plan, PlannerConfig, PlanningProblem
from .._planning.replay import edge_paths
from .._results import Status, TipPath
from .._robust_entry import robust_insertion
from .._rollout import FixedStep, simulate_path
from ..scenario import IgnoredKeyWarning, Scenario, ignored_optimize_keys
from ._compiled import CompiledCalls, compiled_aside
from ._io import compiled, floats, frame, ready, save_result
from ._plan import final_real

STACKED_STARTS = 16
"""Up to this many starts the optimizer carries each state stacked (`FixedStep(stacked=True)`).
For 16 starts of the 3D aim, its program is a third smaller: it compiles about 1 s faster,
is read 0.15 s faster and runs as fast. For 64 starts its solve runs 1.4-1.6x slower
(`docs/benchmarks.md`)."""


def optimize_solver(starts: int) -> FixedStep:
    """`OPTIMIZE_SOLVER` for a batch of `starts`, stacked for a few (`STACKED_STARTS`).

    Args:
        starts: how many starts the optimizer runs at once.

    Returns:
        The fixed-step solver.
    """
    return dataclasses.replace(OPTIMIZE_SOLVER, stacked=starts <= STACKED_STARTS)


ENTRY_VALUES = ("entry.angle", "entry.direction", "entry.time", "entry.along")
"""The free values that move the entry (the candidates of mode `"plan"`)."""
ROLL_VALUES = ("entry.roll", "insertion.rolls")
"""The free values that turn a 3D plan's rolls: mode `"plan"` refines them, the planner's
rolls their start."""


@dataclasses.dataclass
class OptimizeRun:
    """One scenario optimized: what `needlejax optimize` prints, and the arrays behind it."""

    scenario: Scenario
    """The scenario."""
    insertion: Insertion | None
    """The returned insertion (controls padded with zero-length rows), or `None`."""
    history: np.ndarray
    """The objective at each optimizer step of the returned start, cm²; with `objective =
    "robust"`, P̃ at each step of the robust ascent (`robust`)."""
    freedom: Freedom
    """The free values and their ranges."""
    objective: Objective
    """What was minimised."""
    space: Workspace | SpatialWorkspace
    """The workspace the result was verified in."""
    result: dict
    """What `optimize --json` prints."""
    plan: Plan | None = None
    """Mode `"plan"`: the chosen candidate's plan and tree."""
    problem: PlanningProblem | None = None
    """Mode `"plan"`: the chosen candidate's planning problem."""
    config: PlannerConfig | None = None
    """Mode `"plan"`: the planner's settings."""

    @property
    def robust(self) -> bool:
        """Whether the result is the robust ascent's (`objective = "robust"`)."""
        return "smooth_p_success" in self.result

    def save(self, directory: str | Path) -> list[Path]:
        """Write `objective.png`, `landscape.png`, the chosen insertion's `snapshots.png` and
        `insertion.gif` (and, mode `"plan"`, the candidate's `tree.png`) and
        `optimize.json`, as `--out` does.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """

        def draw(folder):
            from ..plotting import save_optimization  # on first use: plotting imports matplotlib

            return save_optimization(self, self.path(), self.edges(), folder)

        return save_result(directory, draw, "optimize.json", self.result)

    def path(self) -> TipPath | None:
        """The returned insertion's `TipPath` on the fast path (16 RK4 steps a segment), or
        `None` when nothing was returned.

        Returns:
            The path, for the figures.
        """
        if self.insertion is None:
            return None
        insertion = self.insertion
        psi, needle = self.scenario.tissue_map(), self.scenario.needle()
        return simulate_path(
            psi, needle, insertion.controls, insertion.entry, insertion.entry_time, solver=FixedStep(16)
        )

    def edges(self) -> TipPath | None:
        """Mode `"plan"`: the chosen candidate tree's edges (`needlejax.planning.edge_paths`); else `None`.

        Returns:
            The edges, for the tree figure.
        """
        if self.plan is None:
            return None
        return edge_paths(self.plan.tree, self.problem, config=self.config)

    def landscape(self, count: int = 181) -> dict[str, np.ndarray]:
        """The final tip's distance to the target centre (cm) against the entry angle, and
        against the entry time when it is free, with everything else as returned: one
        batched sweep on the fast path.

        Args:
            count: grid points per swept value.

        Returns:
            `{"angle": (count,), "distance": (count,), "feasible": (count,)}`, and with the
            entry time free also `"time"` and the grids `"distance_grid"`, `"feasible_grid"`
            of shape `(count_time, count)`.
        """
        psi, needle = self.scenario.tissue_map(), self.scenario.needle()
        base = self.insertion
        angles = np.linspace(*np.asarray(self.freedom.angle_range), count)
        times = np.asarray([float(base.entry_time)])
        if "entry.time" in self.freedom.names:
            times = np.linspace(*np.asarray(self.freedom.time_range), max(count // 3, 2))
        distance, feasible = (np.asarray(a) for a in _landscape(psi, needle, base, self.objective, angles, times))
        out = {"angle": angles, "distance": distance[0], "feasible": feasible[0]}
        if len(times) > 1:
            index = int(np.argmin(np.abs(times - float(base.entry_time))))
            out |= {"time": times, "distance": distance[index], "feasible": feasible[index]}
            out |= {"distance_grid": distance, "feasible_grid": feasible}
        return out


@eqx.filter_jit
def _landscape(psi, needle, base, objective, angles, times):
    def one(angle, t):
        insertion = base._replace(entry=base.entry.at[2].set(angle), entry_time=t)
        path = simulate_path(psi, needle, insertion.controls, insertion.entry, t, solver=OPTIMIZE_SOLVER)
        distance = jnp.linalg.norm(path.position[-1] - objective.center)
        return distance, objective(path) - distance**2 <= 1e-12  # no penalty: feasible

    return jax.vmap(lambda t: jax.vmap(lambda a: one(a, t))(angles))(times)


def _optimizer(settings) -> dict:
    """The `[optimize]` optimizer by name, with the learning rate only a gradient optimizer
    uses (`lbfgs` chooses its steps by line search; a least-squares solver needs none)."""
    name = settings["optimizer"]
    if name in LEAST_SQUARES or name == "lbfgs":
        return {"optimizer": name, "learning_rate": None}
    rate = settings.get("learning_rate")
    return {"optimizer": name, "learning_rate": 0.01 if rate is None else float(rate)}


def _until(settings) -> str:
    """When mode "aim"'s starts end: by default, least squares stops them all at the first on
    the target (one answer is what the command returns; a 3D aim's solve 6.1 s → 1.7 s)."""
    if settings.get("until") is not None:
        return settings["until"]
    return "first" if settings["optimizer"] in LEAST_SQUARES else "all"


def _freedom(settings, names) -> Freedom:
    return Freedom.from_names(
        names, angle_range=settings["angle_range"], time_range=settings["time_range"],
        entry_edge=settings.get("entry_edge"), direction_cone=settings["direction_cone"],
    )  # fmt: skip


_optimize = eqx.filter_jit(optimize_insertion)


def _as_starts(tree, starts: int):
    """`tree` repeated along a leading axis of `starts`, as a batch of starts (NumPy views: no
    eager JAX operation, which would compile a program of its own)."""
    return jax.tree.map(lambda leaf: np.broadcast_to(leaf, (starts, *np.shape(leaf))), tree)


def _take(tree, index):
    return jax.tree.map(lambda leaf: leaf[index], tree)


def _rows(controls: Controls) -> list[list[float]]:
    bevel, duration = np.asarray(controls.bevel), np.asarray(controls.duration)
    return [[int(b), float(d)] for b, d in zip(bevel, duration, strict=True) if d > 0]


def _segments(controls: spatial.Controls) -> list[dict[str, float]]:
    """3D controls in `[insertion]` form: the inserting segments, rolls wrapped to (-π, π];
    the pauses before rolls are the needle's `rotation_time`'s, which `simulate` adds back."""
    columns = (controls.roll, controls.spin, controls.duration, controls.insert, duty_of(controls))
    return [
        {
            "roll": float(math.pi - (math.pi - r) % (2 * math.pi)),
            "spin": float(w),
            "duty": float(u),
            "duration": float(d),
        }
        for r, w, d, inserting, u in zip(*(np.asarray(a) for a in columns), strict=True)
        if inserting and d > 0
    ]


def _free_rolls(scenario: Scenario, free) -> list[str]:
    """The roll keys the free values vary: each gets its pause (`Scenario.problem`)."""
    count = len(scenario.data["insertion"]["segments"])
    first = ["insertion.segments.0.roll"] if "entry.roll" in free else []
    return first + ([f"insertion.segments.{i}.roll" for i in range(1, count)] if "insertion.rolls" in free else [])


def optimize_scenario(scenario: Scenario, *, on_phase: Callable[[str], None] | None = None) -> OptimizeRun:
    """Choose a scenario's entry (and durations) by `[optimize]`, and verify the result.

    Args:
        scenario: a loaded scenario: `[needle]`, `[tissue]`, `[entry]`, `[target]`, and
            `[workspace]` (mode `"plan"`) or `[insertion]` (mode `"aim"`).
        on_phase: called with `"compile"`, `"plan"`, `"optimize"`, `"verify"`, `"refine"`
            and `"robust"` (`objective = "robust"`) as each begins.

    Returns:
        The `OptimizeRun`; `result["compile_seconds"]` times the compilations, and
        `result["seconds"]` everything else.
    """
    phase = on_phase or (lambda name: None)
    settings = scenario.optimize_settings()
    for message in ignored_optimize_keys(scenario.data.get("optimize", {})):
        warnings.warn(message, IgnoredKeyWarning, stacklevel=2)
    if settings["mode"] == "aim":
        return _aim(scenario, settings, phase)
    return _plan_mode(scenario, settings, phase)


def _result(scenario, insertion, check, space, objective, mode, starts, found, history, seconds):
    psi, needle = scenario.tissue_map(), scenario.needle()
    final = np.asarray(check.final_canonical)
    reach = float(insertion.entry_time) + float(np.sum(insertion.controls.duration))
    table = scenario.data.get("workspace", {})
    has_obstacles = any(table.get(key) for key in ("obstacles", "spheres", "capsules"))
    size = scenario.dimension
    real = final_real(needle, psi, jnp.asarray(final), reach)
    result = {"status": "found" if bool(check.ok) else "not_found", "mode": mode}
    if size == 3:  # docs/optimizer.md: the 3D entry, [insertion]-form segments, final as 3D simulate
        start = frame(insertion.entry, canonical=True)
        entry = dict(zip("xyz", floats(insertion.entry[:3]), strict=True))
        result["entry"] = entry | {"direction": start["tangent"], "bevel": start["bevel"]}
        result |= {"segments": _segments(insertion.controls), "reach_time": reach}
        result["final"] = {"canonical": frame(final, canonical=True), "real": frame(real)}
    else:
        result["entry"] = dict(zip(("x", "y", "angle"), floats(insertion.entry), strict=True))
        result |= {"controls": _rows(insertion.controls), "reach_time": reach}
        duty = np.asarray(duty_of(insertion.controls))[np.asarray(insertion.controls.duration) > 0]
        if np.any(duty != 0):  # as `plan`'s: one duty per controls row
            result["duties"] = [float(u) for u in duty]
        result |= {"final_canonical": floats(final), "final_real": floats(real)}
    result["entry"]["time"] = float(insertion.entry_time)
    return result | {
        "target_distance": float(np.linalg.norm(final[:size] - np.asarray(objective.center))),
        "clearance": float(check.clearance) if has_obstacles else None,
        "verified": bool(check.ok),
        "candidates": starts,
        "candidates_found": found,
        "objective": floats(history),
        "compile_seconds": seconds[0],
        "seconds": seconds[1],
    }


def _obstacles(space):
    """What the objective keeps the path clear of: a built-in workspace's obstacles (their
    own smooth distance), or any other workspace itself (its `smooth_clearance`)."""
    return space.obstacles if isinstance(space, Workspace | SpatialWorkspace) else space


def _aim(scenario, settings, phase) -> OptimizeRun:
    scenario.require("needle", "tissue", "entry", "insertion", "target")
    three = scenario.dimension == 3
    psi, needle, controls, entry, t0 = scenario.problem(
        varying=_free_rolls(scenario, settings["free"]) if three else ()
    )
    base = Insertion(entry, jnp.asarray(t0, float), controls)
    center = jnp.asarray(scenario.target_center())
    if three:
        if "workspace" in scenario.data:
            space = scenario.workspace()
            objective = Objective(center=center, obstacles=_obstacles(space), bounds=space.bounds)
        else:  # the target ball alone
            space = spatial_workspace([-FAR] * 3 + [FAR] * 3, target=scenario.data["target"])
            objective = Objective(center=center)
    else:
        if "workspace" in scenario.data:
            space = scenario.workspace()
        else:
            space = workspace([UNBOUNDED[0], UNBOUNDED[1], UNBOUNDED[2], UNBOUNDED[3]], [], scenario.target_outline())
        objective = Objective(center=center, obstacles=_obstacles(space), bounds=space.bounds)
    freedom = _freedom(settings, settings["free"])
    key = jax.random.key(settings["seed"])
    options = {"starts": settings["starts"], "steps": settings["steps"], "until": _until(settings)}
    options |= _optimizer(settings)
    phase("compile")
    arguments = (psi, needle, base, objective, freedom)
    # Each start's insertion has the base's shapes. The verification is traced first, then
    # compiles while the solver is traced and compiled (XLA compiles each on one core): 2 s of
    # a cold 2D aim's 12. Traced at once, the two would share Python's lock.
    shaped = _as_starts(base, settings["starts"])
    start = time.perf_counter()
    verifying = compiled_aside(check_insertions, psi, needle, shaped, space)
    solver = optimize_solver(settings["starts"])
    executable, _ = compiled(_optimize, *arguments, key=key, solver=solver, **options)
    verified = verifying.result()[0]
    compile_seconds = time.perf_counter() - start
    phase("optimize")
    start = time.perf_counter()
    starts = ready(executable(*arguments, key=key, solver=solver, **options))
    phase("verify")
    checks = verified(psi, needle, starts.insertion, space)
    # On the host from here: an eager JAX operation compiles, or reads, a program of its own
    # (0.9 s of a cold 2D aim went to indexing and comparing the results).
    starts, checks = jax.device_get((starts, checks))
    ok = np.asarray(checks.ok) & np.asarray(starts.finite)
    size = scenario.dimension
    distance = np.linalg.norm(np.asarray(checks.final_canonical)[:, :size] - np.asarray(center), axis=1)
    # The verified start nearest the centre; with none verified, the lowest loss (reported not_found).
    best = int(np.argmin(np.where(ok, distance, np.inf))) if ok.any() else starts.best()
    insertion, check = _take(starts.insertion, best), _take(checks, best)
    iterations = int(starts.iterations[best])
    history = np.asarray(starts.history[best])[:iterations]
    robust, robust_compile = None, 0.0
    if settings["objective"] == "robust":
        robust, check, robust_compile = _robust(
            scenario, settings, psi, needle, insertion, freedom, space, phase, verified
        )
        insertion, history = robust.insertion, np.asarray(robust.history)
    seconds = _with_robust((compile_seconds, time.perf_counter() - start), robust_compile)
    result = _result(
        scenario, insertion, check, space, objective, "aim", settings["starts"], int(ok.sum()), history, seconds
    )
    result["iterations"] = iterations
    result["residual"] = float(np.sqrt(starts.value[best]))
    if robust is not None:
        result |= _robust_keys(robust)
    if not ok.any():
        result["reason"] = f"{_why_not(np.asarray(starts.finite), checks)}; closest: {result['target_distance']:.3g} cm"
    return OptimizeRun(scenario, insertion, history, freedom, objective, space, result)


def _robust(scenario, settings, psi, needle, nominal, freedom, space, phase, verified=None):
    """`objective = "robust"`: from the nominal optimum, the most probable insertion near it
    (`robust_insertion`, whose `insertion` it is), its accurate re-simulation (`check_plan`),
    and the seconds its compilations took. `verified`, aim's executable of `check_insertions`
    for its starts, re-simulates it as one of them: one for a single insertion would compile
    again (1-2 s)."""
    phase("robust")
    uncertainty = scenario.uncertainty_settings()
    # Goal "end" whatever [planner] says: the insertion optimize returns is pushed to its end,
    # and verified ending in the target; a path through the target and out is no success.
    given = {
        name: settings[f"robust_{name}"]
        for name in ("optimizer", "steps", "samples", "learning_rate")
        if settings.get(f"robust_{name}") is not None
    }  # the others: robust_insertion's defaults
    calls = CompiledCalls()
    robust = robust_insertion(
        psi, needle, nominal, freedom, space, scenario.noise(), goal="end", fresh_samples=uncertainty["samples"],
        seed=uncertainty["seed"], temperature=uncertainty["temperature"], call=calls, **given,
    )  # fmt: skip
    if verified is None:
        check = check_insertions(psi, needle, jax.tree.map(lambda leaf: leaf[None], robust.insertion), space)
    else:
        check = jax.device_get(verified(psi, needle, _as_starts(robust.insertion, settings["starts"]), space))
    check = _take(check, 0)
    return robust, check, calls.compile_seconds


def _with_robust(seconds, compiling):
    """`(compile, run)` seconds with the robust ascent's `compiling` seconds moved to the first."""
    return seconds[0] + compiling, seconds[1] - compiling


def _robust_keys(robust) -> dict:
    """The robust result's p̂ on fresh draws, next to the nominal optimum's on the same."""
    fresh, nominal = robust.fresh, robust.nominal_fresh
    return {
        "p_success": fresh.p_success, "ci": list(fresh.ci), "candidates_evaluated": 2,
        "nominal_p_success": nominal.p_success, "nominal_ci": list(nominal.ci), "smooth_p_success": float(robust.smooth),
    }  # fmt: skip


def _why_not(finite, checks) -> str:
    if not finite.any():
        return "every start diverged (a non-finite loss or gradient)"
    misses = []
    if not (np.asarray(checks.status) == Status.ok).any():
        misses.append("every start meets a singular map")
    if not np.asarray(checks.inside_bounds).any():
        misses.append("every start leaves the bounds")
    if not (np.asarray(checks.clearance) > 0).any():
        misses.append("every start meets an obstacle")
    if not np.asarray(checks.in_target).any():
        misses.append("no start ends in the target")
    return "; ".join(misses) or "no start is feasible, clear and in the target at once"


def _not_found(scenario, space, insertion, check, objective, plans, seconds) -> dict:
    """The result when no candidate gave a verified plan: the closest tree's entry, and
    `plan`'s not-found keys (docs/cli.md)."""
    found = np.asarray(plans.found)
    count = found.shape[0]
    result = _result(scenario, insertion, check, space, objective, "plan", count, 0, np.zeros(0), seconds)
    size = space.dimension
    ends = ("final",) if size == 3 else ("final_canonical", "final_real")
    result |= {"segments" if size == 3 else "controls": []}
    result |= dict.fromkeys(("reach_time", *ends, "target_distance", "clearance"))
    result["reason"] = (
        f"none of the {count} candidate entries gave a verified plan "
        f"(planned: {int(found.sum())}; the closest tree came {float(np.min(np.asarray(plans.tree.closest))):.3g} cm)"
    )
    return result


def _plan_mode(scenario, settings, phase) -> OptimizeRun:
    scenario.require_planning()
    problem, config = scenario.planning_problem(), scenario.planner_config()
    psi, needle, space = problem.tissue, problem.needle, problem.workspace
    # Twice the planner's clearance: the refined path, whose penalty lets it graze that
    # margin, still keeps the clearance itself.
    objective = Objective(
        center=scenario.target_center(), obstacles=_obstacles(space), bounds=space.bounds, margin=2 * problem.clearance
    )
    entry_names = [name for name in settings["free"] if name in ENTRY_VALUES]
    count = settings["starts"]
    draw = _freedom(settings, entry_names) if entry_names else None
    candidates = candidate_entries(problem, count, draw=draw, seed=settings["seed"])
    turns = [name for name in settings["free"] if name in (*ROLL_VALUES, "insertion.duties")]
    refine = _freedom(settings, [*entry_names, *turns, "insertion.durations"])

    phase("compile")
    calls = CompiledCalls()
    start = time.perf_counter()
    found = plan_insertion(
        problem, objective, refine, candidates, config=config, steps=settings["steps"], **_optimizer(settings),
        solver=optimize_solver(1), call=calls, on_phase=phase,
    )  # fmt: skip
    if found.insertion is None:
        seconds = (calls.compile_seconds, time.perf_counter() - start - calls.compile_seconds)
        insertion = _take(plan_insertions(needle, found.plans, candidates), found.best)
        result = _not_found(scenario, space, insertion, found.check, objective, found.plans, seconds)
        return OptimizeRun(scenario, None, np.zeros(0), refine, objective, space, result, config=config)
    insertion, check = found.insertion, found.check
    history = np.asarray(found.descent.history)[: int(found.descent.iterations)]
    robust, robust_compile = None, 0.0
    if settings["objective"] == "robust":
        robust, check, robust_compile = _robust(scenario, settings, psi, needle, insertion, refine, space, phase)
        insertion, history = robust.insertion, np.asarray(robust.history)
    seconds = _with_robust((calls.compile_seconds, time.perf_counter() - start - calls.compile_seconds), robust_compile)
    result = _result(
        scenario, insertion, check, space, objective, "plan", count, int(found.verified.sum()), history, seconds
    )
    result["refined"] = found.refined
    if robust is not None:
        result |= _robust_keys(robust)
    best = found.best
    chosen_problem = eqx.tree_at(
        lambda p: (p.entry, p.entry_time, p.key), problem, (candidates.entry[best], candidates.entry_time[best], candidates.key[best])
    )  # fmt: skip
    return OptimizeRun(
        scenario, insertion, history, refine, objective, space, result, _take(found.plans, best), chosen_problem, config
    )
