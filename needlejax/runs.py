"""What the command line does, as library functions a notebook can call: simulate, sweep and
plan a scenario, compiled and timed, with exactly the results the command prints.

    from needlejax import runs, scenario
    run = runs.plan_scenario(scenario.load("scenarios/plan_single_obstacle.toml"))
    run.result            # what `needlejax plan ... --json` prints
    run.plan, run.check   # the arrays behind it
    run.save("out/")      # what `--out out/` writes

Each function compiles once per shape: another scenario of the same sizes reuses the
compilation (and, under the command line, the persistent compilation cache).
"""

import dataclasses
import json
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .planning import PlannerConfig, PlanningProblem, Stop
from .plans import PlanCheck, check_plan
from .rollout import Adaptive, Controls, Endpoint, FixedStep, Status, simulate, simulate_endpoint, simulate_path
from .rrt import Plan, grow, plan
from .scenario import Scenario
from .trajectory import Trajectory, insertion_length
from .trajectory3d import Trajectory3

VERIFY_SOLVER = FixedStep(1024)
"""The accurate re-simulation of a plan: RK4, 1,024 steps a segment. It compiles in a fraction
of the adaptive solve's time and stays within 1e-6 cm of it (`benchmarks/cli.py` prints
the error)."""
VERIFY_BUCKET = 8
"""Plans are verified padded to a multiple of this many segments: one compilation serves
them all."""


class RunError(ValueError):
    """A run that cannot give a result: a one-line message and the status the command prints
    (`"error"` for bad input, `"singular_map"` for a map that folds)."""

    def __init__(self, message: str, status: str = "error"):
        super().__init__(message)
        self.status = status
        """`"error"` or `"singular_map"`."""


def _floats(array) -> list[float]:
    return [float(x) for x in np.asarray(array).reshape(-1)]


def _timed_compile(function: Callable, *args, **kwargs):
    """Compile `function` for these arguments; returns the compiled callable and seconds."""
    start = time.perf_counter()
    compiled = eqx.filter_jit(function).lower(*args, **kwargs).compile()
    return compiled, time.perf_counter() - start


_EXECUTABLES: dict = {}


def compiled(function: Callable, *args, **kwargs) -> tuple[Callable, float]:
    """`function` (an `eqx.filter_jit` function) compiled for these arguments' shapes, and the
    seconds it took; kept, so that a second call with arguments of the same shapes and static
    values reuses it (0 s), as a jitted call would, while the first is timed apart.

    Args:
        function: an `eqx.filter_jit`-wrapped function, defined once (its identity is part of
            the key).
        *args: its arguments.
        **kwargs: its keyword arguments.

    Returns:
        `(executable, compile_seconds)`; call the executable with the same arguments.
    """
    dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
    leaves, treedef = jax.tree.flatten(dynamic)
    key = (function, treedef, tuple((x.shape, x.dtype, getattr(x, "weak_type", False)) for x in leaves), static)
    try:
        executable = _EXECUTABLES.get(key)
    except TypeError:  # a static argument that cannot be hashed: compile every time
        key, executable = None, None
    if executable is not None:
        return executable, 0.0
    start = time.perf_counter()
    executable = function.lower(*args, **kwargs).compile()
    seconds = time.perf_counter() - start
    if key is not None:
        _EXECUTABLES[key] = executable
    return executable, seconds


def write_atomically(path: Path, write: Callable[[Path], Any]) -> None:
    """Write a file under a temporary name beside it, then rename: never half a file.

    Args:
        path: the file to write.
        write: `write(temporary_path)` writes the content.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(handle)
    try:
        write(Path(temporary))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp's 0600 would outlive the rename
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _write_json(path: Path, result: Mapping) -> None:
    write_atomically(path, lambda p: p.write_text(json.dumps(result, indent=2)))


def _save(directory: str | Path, figures: Callable[[Path], list[Path]], name: str, result: Mapping) -> list[Path]:
    """What every run's `save` does: its figures, then its result as `name`; the paths."""
    directory = Path(directory)
    written = figures(directory)
    _write_json(directory / name, result)
    return [*written, directory / name]


# --- simulate -------------------------------------------------------------------------------


def _end_and_length(psi, needle, controls, entry, t0, solver):
    path = simulate_path(psi, needle, controls, entry, t0, solver=solver)
    end = Endpoint(path.t[-1], path.canonical[-1], needle.to_real(psi, path.canonical[-1], path.t[-1]), path.status)
    return end, insertion_length(psi, needle, path, path.t[-1])


@dataclasses.dataclass
class SimulationRun:
    """One scenario rolled out: what `needlejax simulate` prints, and the arrays behind it."""

    scenario: Scenario
    """The scenario."""
    endpoint: Endpoint
    """Where the rollout ended."""
    result: dict
    """What `simulate --json` prints."""
    compile_seconds: float
    """Compiling the rollout, s."""

    def trajectory(self) -> Trajectory | Trajectory3:
        """The whole `Trajectory` (computed on demand: the figures need it, the result not).

        Returns:
            The scenario's `Trajectory` (`Trajectory3` in 3D), with the scenario's solver.
        """
        psi, needle, controls, entry, t0 = self.scenario.problem()
        solver = self.scenario.solver()
        return eqx.filter_jit(lambda: simulate(psi, needle, controls, entry, t0, solver=solver))()

    def save(self, directory: str | Path) -> list[Path]:
        """Write the figures and `result.json`, as `--out` does.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """
        speed = float(self.scenario.data["needle"]["speed"])
        if self.scenario.dimension == 3:
            from .plotting3d import save_simulation3

            psi, curvature = self.scenario.tissue_map(), float(self.scenario.data["needle"]["curvature"])

            def figures(folder):
                return save_simulation3(self.trajectory(), psi, folder, curvature=curvature)

            return _save(directory, figures, "result.json", self.result)
        from .plotting import save_simulation

        return _save(directory, lambda d: save_simulation(self.trajectory(), speed, d), "result.json", self.result)


def simulate_scenario(scenario: Scenario, *, grad: Sequence[str] = ()) -> SimulationRun:
    """Roll out a scenario's `[insertion]` with its `[solver]` (adaptive by default).

    Args:
        scenario: a loaded scenario with `[needle]`, `[tissue]`, `[entry]`, `[insertion]`.
        grad: scenario scalars (`"entry.angle"`, `"tissue.amplitude"`, ...) to differentiate
            the final configurations by, in forward mode.

    Returns:
        The `SimulationRun`.

    Raises:
        ScenarioError: for a missing section or an unknown `grad` key.
        RunError: with status `"singular_map"` when the map folds on the path.
    """
    scenario.require("needle", "tissue", "entry", "insertion")
    for key in grad:
        scenario.check_parameter(key)
    solver = scenario.solver()
    base = {key: jnp.asarray(value) for key, value in scenario.parameters().items()}

    def run(values):
        return _end_and_length(*scenario.problem(values), solver)

    compiled, compile_seconds = _timed_compile(run, base)
    end, length = compiled(base)
    status = Status(int(end.status)).name
    t_end = float(end.t)
    if status == "singular_map":
        point = ", ".join(f"{x:.6g}" for x in _floats(end.canonical[: scenario.dimension]))
        raise RunError(
            f"{scenario.source}: tissue: the map is singular or orientation-reversing (det J <= 0) "
            f"at t = {t_end:.6g} s, canonical point ({point})",
            status="singular_map",
        )
    three = scenario.dimension == 3
    result = {
        "status": status,
        "t": t_end,
        "canonical": _frame(end.canonical, canonical=True) if three else _floats(end.canonical),
        "real": _frame(end.real) if three else _floats(end.real),
        "insertion_length": float(length),
    }
    if grad:
        # Forward mode: a few named scalars in, six or nine numbers out; it compiles in about
        # half the time of reverse mode through the solver's loop.
        forward = solver
        if isinstance(solver, Adaptive):
            forward = dataclasses.replace(solver, adjoint=diffrax.ForwardMode())

        def ends(selected):
            psi, needle, controls, entry, t0 = scenario.problem({**base, **selected}, varying=grad)
            end = simulate_endpoint(psi, needle, controls, entry, t0, solver=forward)
            if three:  # docs/cli.md: the real position and tangent
                return {"real": {"position": end.real[:3], "tangent": end.real[3:6]}}
            return {"real": end.real, "canonical": end.canonical}

        jacobian = eqx.filter_jit(jax.jacfwd(ends))({key: base[key] for key in grad})
        floats = jax.tree.map(_floats, jacobian)
        result["grad"] = {key: {space: _pick(floats[space], key) for space in floats} for key in grad}
    return SimulationRun(scenario, end, result, compile_seconds)


def _pick(derivatives, key):
    """`key`'s derivatives out of a result's `{part: {key: values}}` or `{key: values}`."""
    return derivatives[key] if key in derivatives else {part: values[key] for part, values in derivatives.items()}


def _frame(state, canonical: bool = False) -> dict[str, list[float]]:
    """A 3D configuration as printed: position, tangent and bevel; a canonical bevel is made
    unit and perpendicular to the tangent (its other parts are gauge)."""
    state = np.asarray(state)
    position, tangent, bevel = state[:3], state[3:6], state[6:9]
    if canonical:
        tangent = tangent / np.linalg.norm(tangent)
        bevel = bevel - (bevel @ tangent) * tangent
        bevel = bevel / np.linalg.norm(bevel)
    return {"position": _floats(position), "tangent": _floats(tangent), "bevel": _floats(bevel)}


# --- plan -----------------------------------------------------------------------------------


def _padded(rows: np.ndarray, count: int) -> Controls:
    """A plan's `(bevel, duration)` rows as `Controls`, padded with zero-length segments to a
    multiple of `VERIFY_BUCKET` (on the host: no small compilations)."""
    size = max(VERIFY_BUCKET, -(-count // VERIFY_BUCKET) * VERIFY_BUCKET)
    padded = np.zeros((size, 2), rows.dtype)
    padded[:count] = rows[:count]
    return Controls(jnp.asarray(padded[:, 0]), jnp.asarray(padded[:, 1]))


class PlanSummary(NamedTuple):
    """What a plan's JSON says, without its tree: the rows of a plan sweep (`jax.vmap` over
    problems gives one of these with a leading axis)."""

    found: Bool[Array, ""]
    """Whether a goal node exists."""
    stop: Int[Array, ""]
    """Why growing the tree ended (a `Stop` value)."""
    controls: Float[Array, "2C 2"]
    """The plan's `(bevel, duration s)` rows (`Plan.controls`)."""
    count: Int[Array, ""]
    """Rows of `controls` in use."""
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
            planned.found, tree.stop, planned.controls, planned.count, planned.reach_time, planned.final_canonical,
            tree.drawn, tree.count, tree.closest,
        )  # fmt: skip


def plan_json(summary: PlanSummary) -> dict:
    """`plan --json`'s fields of one plan (docs/cli.md), `final_real` still `None`.

    Args:
        summary: one plan's `PlanSummary` (no leading axis).

    Returns:
        The fields, as JSON-ready Python values.
    """
    found = bool(summary.found)
    rows = np.asarray(summary.controls)[: int(summary.count)]
    return {
        "status": "found" if found else "not_found",
        "stop": Stop(int(summary.stop)).name,
        "controls": [[int(bevel), float(duration)] for bevel, duration in rows],
        "reach_time": float(summary.reach_time) if found else None,
        "iterations": int(summary.drawn),
        "nodes": int(summary.nodes),
        "final_canonical": _floats(summary.final_canonical) if found else None,
        "final_real": None,
        "closest": float(summary.closest),
    }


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
    result["final_real"] = _floats(_final_real(problem.needle, problem.tissue, *final))
    controls = _padded(np.asarray(summary.controls), int(summary.count))
    check = check_plan(
        problem.tissue, problem.needle, controls, problem.entry, problem.entry_time, problem.workspace,
        solver=VERIFY_SOLVER,
    )  # fmt: skip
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

    def save(self, directory: str | Path) -> list[Path]:
        """Write `tree.png`, `snapshots.png`, `insertion.gif` and `plan.json`, as `--out` does.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """
        from .plotting import save_plan

        return _save(directory, lambda d: save_plan(self.plan, self.problem, self.config, d), "plan.json", self.result)


def _one_step(problem: PlanningProblem) -> PlanningProblem:
    """The problem with its bounds shrunk to the entry's tip: every child leaves them, so the
    tree ends after one step. Run once on a fresh executable, it pays the first call's setup
    (about a millisecond on a 2-core CPU: buffers, the runtime's per-executable state), which
    `plan_seconds` then leaves out, as the library's later calls do."""
    tip = problem.needle.position(jnp.asarray(problem.entry))
    return eqx.tree_at(
        lambda p: p.workspace.bounds, problem, jnp.concatenate([tip, tip]).astype(problem.workspace.bounds.dtype)
    )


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
        on_phase: called with `"compile"`, `"plan"` and `"verify"` as each begins.

    Returns:
        The `PlanRun`; `result["compile_seconds"]` and `result["plan_seconds"]` time the
        planner's compilation and its run.
    """
    phase = on_phase or (lambda name: None)
    problem = scenario.planning_problem()
    config = scenario.planner_config()
    phase("compile")
    start = time.perf_counter()
    # The planner at its first capacity, compiled and timed apart and then called as it is
    # (a call through `plan` would look the executable up again: 0.8 s when it comes from
    # the persistent cache). A tree that outgrows it is planned again by `plan`, which
    # grows the capacity (and compiles again, inside plan_seconds).
    durations = problem.segment_times.shape[0]
    capacity = config.first_capacity(durations)
    executable, compile_seconds = compiled(grow, problem, config=config, capacity=capacity, on_step=on_step)
    # A fresh executable's first call, on a one-step tree; a kept one has run before. (With
    # a progress bar there is none: it would move the bar.)
    if on_step is None and compile_seconds > 0:
        start = time.perf_counter()
        jax.block_until_ready(executable(_one_step(problem), config=config, capacity=capacity, on_step=None))
        compile_seconds += time.perf_counter() - start
    phase("plan")
    start = time.perf_counter()
    planned = jax.block_until_ready(executable(problem, config=config, capacity=capacity, on_step=on_step))
    if int(planned.tree.stop) == Stop.capacity and config.capacity is None and capacity < config.nodes(durations):
        planned = jax.block_until_ready(plan(problem, config=config, on_step=on_step))
    plan_seconds = time.perf_counter() - start
    summary = PlanSummary.of(planned)
    result = plan_json(summary)
    result.update(compile_seconds=compile_seconds, plan_seconds=plan_seconds)
    check = None
    if bool(planned.found):
        phase("verify")
        check = verify(problem, summary, result)
    elif reason := _singular_reason(problem, planned.tree):
        result["reason"] = reason
    return PlanRun(problem, config, planned, check, result)


def _singular_reason(problem: PlanningProblem, tree) -> str | None:
    """Where the map folds in the region and time the planner explored, if it does: the
    children that met it failed, which is why nothing was found."""
    horizon = float(np.max(np.asarray(tree.time)[: int(tree.count)])) + float(np.max(np.asarray(problem.segment_times)))
    t, x, y, det = (float(v) for v in _least_determinant(problem, horizon))
    if det > 1e-9:
        return None
    return f"singular_map at t = {t:.4g} s, canonical point ({x:.4g}, {y:.4g}): the children that reach it fail"


@eqx.filter_jit
def _least_determinant(problem, horizon):
    from .tissue import determinant

    xmin, ymin, xmax, ymax = problem.workspace.bounds
    gx, gy = jnp.meshgrid(jnp.linspace(xmin, xmax, 24), jnp.linspace(ymin, ymax, 24))
    points = jnp.stack([gx.ravel(), gy.ravel()], axis=1)
    times = problem.entry_time + jnp.linspace(0.0, 1.0, 97) * (horizon - problem.entry_time)
    dets = jax.vmap(lambda t: jax.vmap(lambda p: determinant(problem.tissue, p, t))(points))(times)
    first = jnp.argmax(jnp.any(dets <= 1e-9, axis=1))  # the first time it folds (0 if never)
    j = jnp.argmin(dets[first])
    return times[first], points[j, 0], points[j, 1], jnp.min(dets)


@eqx.filter_jit
def _final_real(needle, psi, canonical, t):
    return needle.to_real(psi, canonical, t)
