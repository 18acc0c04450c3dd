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
import math
import os
import shutil
import tempfile
import time
import weakref
import zipfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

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
SWEEP_ROWS_PRINTED = 10_000
"""Above this many rows a sweep's JSON holds no rows; `save` writes them to `sweep.npz`."""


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
            if three:  # interface.md: the real position and tangent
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


# --- sweep ----------------------------------------------------------------------------------


def parse_sweep(scenario: Scenario, text: str) -> tuple[str, np.ndarray]:
    """One `--sweep KEY=START:STOP:N`: the key and its grid (`numpy.linspace`, ends included).

    Args:
        scenario: the scenario whose scalar is swept.
        text: `KEY=START:STOP:N`.

    Returns:
        `(key, values)`.

    Raises:
        RunError: for a malformed sweep; `ScenarioError` for an unknown key.
    """
    key, sep, spec = text.partition("=")
    parts = spec.split(":")
    if not sep or len(parts) != 3:
        raise RunError(f"--sweep {text}: expected KEY=START:STOP:N")
    scenario.check_parameter(key)
    try:
        start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise RunError(f"--sweep {text}: START and STOP must be numbers and N an integer") from None
    if count < 1 or not (math.isfinite(start) and math.isfinite(stop)):
        raise RunError(f"--sweep {text}: N must be positive and START, STOP finite")
    return key, np.linspace(start, stop, count)


SWEEP_CHUNK = 128 * 1024
"""Rows rolled out per call of a large sweep (a multiple of `batches.BLOCK`): what bounds
its memory. The rows go to disk as they come when there are more than `SWEEP_ROWS_PRINTED`."""


@dataclasses.dataclass
class SweepRun:
    """A grid of one scenario's scalars rolled out in batches on the fast path."""

    columns: dict[str, np.ndarray]
    """The swept values per row, by key (the row-major product grid, flattened)."""
    real: np.ndarray
    """Final real configurations, `(n, 3)` (`(n, 9)` in 3D); a read-only memory map of a
    file on disk for a large sweep."""
    canonical: np.ndarray
    """Final canonical states, `(n, 3)` (`(n, 9)` in 3D)."""
    status: np.ndarray
    """`Status` values per row."""
    result: dict
    """What `simulate --sweep ... --json` prints."""
    spool: Path | None = None
    """The folder of a large sweep's row files (`real.npy`, ...), else `None`."""

    def save(self, directory: str | Path) -> list[Path]:
        """Write `sweep.npz` (`real`, `canonical`, the swept values, a per-row `status` name).
        A large sweep's row files are copied into it as they are, in chunks: its memory
        stays bounded.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """
        path = Path(directory) / "sweep.npz"
        if self.spool is not None:

            def write(p):
                with zipfile.ZipFile(p, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
                    for file in sorted(self.spool.glob("*.npy")):
                        archive.write(file, arcname=file.name)

            write_atomically(path, write)
            return [path]
        arrays = {"real": self.real, "canonical": self.canonical, "status": _status_names(self.status), **self.columns}
        write_atomically(path, lambda p: np.savez(p, **arrays))
        return [path]


def _status_names(codes) -> np.ndarray:
    return np.asarray([status.name for status in Status])[np.asarray(codes)]


class _Rows:
    """A sweep's per-row arrays, filled chunk by chunk in row order: in memory, or appended to
    `.npy` files in a folder (plain writes, no memory map: the pages do not stay resident)."""

    def __init__(self, n: int, shapes: dict[str, tuple[tuple, Any]], folder: Path | None):
        self.folder, self.files, self.arrays = folder, {}, {}
        self.dtypes = {name: np.dtype(dtype) for name, (_, dtype) in shapes.items()}
        for name, (shape, dtype) in shapes.items():
            if folder is None:
                self.arrays[name] = np.empty((n, *shape), dtype)
                continue
            handle = open(folder / f"{name}.npy", "wb")  # noqa: SIM115 - closed in finish
            header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
                      "shape": (n, *shape)}  # fmt: skip
            np.lib.format.write_array_header_2_0(handle, header)
            self.files[name] = handle

    def write(self, start: int, values: dict[str, np.ndarray]) -> None:
        for name, value in values.items():
            if self.folder is None:
                self.arrays[name][start : start + len(value)] = value
            else:
                self.files[name].write(np.ascontiguousarray(value, dtype=self.dtypes[name]).tobytes())

    def finish(self) -> dict[str, np.ndarray]:
        for handle in self.files.values():
            handle.close()
        if self.folder is None:
            return self.arrays
        return {name: np.load(self.folder / f"{name}.npy", mmap_mode="r") for name in self.files}


def sweep_scenario(
    scenario: Scenario, sweeps: Iterable[str], *, devices: int | None = None, chunk: int = SWEEP_CHUNK
) -> SweepRun:
    """Roll out the product grid of `--sweep` specifications on the fast path, in fixed
    blocks sharded over `devices` (`batches.blocked`): the rows' results are the same, bit
    for bit, on any device count. A large grid runs `chunk` rows a call, its rows spooled to
    disk, so its memory does not grow with its size.

    Args:
        scenario: a loaded scenario with `[needle]`, `[tissue]`, `[entry]`, `[insertion]`.
        sweeps: `KEY=START:STOP:N` strings; several form the row-major product grid.
        devices: how many devices to shard over (default all).
        chunk: rows per call of a large sweep, a multiple of `batches.BLOCK`.

    Returns:
        The `SweepRun`; its `result["seconds"]` excludes compilation.

    Raises:
        RunError: for a malformed or repeated sweep, or more devices than there are.
    """
    from .batches import BLOCK, Blocked, device_mesh, padded_rows

    scenario.require("needle", "tissue", "entry", "insertion")
    axes = [parse_sweep(scenario, text) for text in sweeps]
    keys = [key for key, _ in axes]
    if len(set(keys)) != len(keys):
        raise RunError("--sweep: each KEY may be swept once")
    if chunk % BLOCK:
        raise RunError(f"a sweep's chunk must be a multiple of {BLOCK} rows, got {chunk}")
    try:
        mesh = device_mesh(devices)
    except ValueError as error:
        raise RunError(f"--devices {devices}: {error}") from None
    shape = tuple(len(values) for _, values in axes)
    n = math.prod(shape)
    solver = scenario.solver(batch=True)
    base = scenario.parameters()

    def one(row):
        psi, needle, controls, entry, t0 = scenario.problem({**base, **row}, varying=keys)
        end = simulate_endpoint(psi, needle, controls, entry, t0, solver=solver)
        return end.real, end.canonical, end.status

    blocked = Blocked(one, mesh)
    # Every call has the same rows (a short last chunk is padded): one compilation.
    rows = min(chunk, padded_rows(n, BLOCK, mesh.devices.size))

    def blocks(start):
        stop = min(start + rows, n)
        index = np.unravel_index(np.arange(start, stop), shape)
        batch = {key: values[i] for (key, values), i in zip(axes, index, strict=True)}
        padded = {key: np.concatenate([v, np.repeat(v[-1:], rows - len(v))]) for key, v in batch.items()}
        return stop, batch, blocked.prepare(padded)

    _, _, example = blocks(0)
    tick = time.perf_counter()
    executable = blocked.compiled_function.lower(example).compile()
    compile_seconds = time.perf_counter() - tick
    folder = Path(tempfile.mkdtemp(prefix="needlejax-sweep-")) if n > SWEEP_ROWS_PRINTED else None
    width = jax.eval_shape(one, {key: jax.ShapeDtypeStruct((), float) for key in keys})[0].shape[-1]
    name_width = max(len(status.name) for status in Status)
    shapes = {"real": ((width,), float), "canonical": ((width,), float), "status": ((), f"<U{name_width}")}
    rows_out = _Rows(n, {**shapes, "codes": ((), np.int8), **{key: ((), float) for key in keys}}, folder)
    counts = np.zeros(len(Status), np.int64)
    low, high = np.full(width, np.inf), np.full(width, -np.inf)
    seconds, first_bad = 0.0, None
    for start in range(0, n, rows):
        stop, batch, prepared = blocks(start)
        tick = time.perf_counter()
        r, c, status = (np.asarray(a) for a in blocked.finish(executable(prepared), stop - start))
        seconds += time.perf_counter() - tick
        rows_out.write(start, {"real": r, "canonical": c, "status": _status_names(status), "codes": status, **batch})
        counts += np.bincount(status, minlength=len(Status))
        ok = status == Status.ok
        if ok.any():
            low, high = np.minimum(low, r[ok].min(axis=0)), np.maximum(high, r[ok].max(axis=0))
        if first_bad is None and not ok.all():  # interface.md: the first row's status that is not ok
            first_bad = Status(int(status[np.argmin(ok)])).name
    arrays = rows_out.finish()
    if folder is not None:
        (folder / "codes.npy").unlink()  # the archive holds the names; the run keeps a map of them
    real, canonical, codes = arrays["real"], arrays["canonical"], arrays["codes"]
    status_counts = {status.name: int(counts[status]) for status in Status if counts[status]}
    small = n <= SWEEP_ROWS_PRINTED
    names = [Status(int(code)).name for code in codes] if small else None
    result = {
        # ok only when every row is; otherwise the first row's that is not (interface.md)
        "status": "ok" if first_bad is None else first_bad,
        "n": n,
        "devices": int(mesh.devices.size),
        "compile_seconds": compile_seconds,
        "seconds": seconds,
        "real": np.asarray(real).tolist() if small else None,
        "statuses": names,
        "status_counts": status_counts,
        "summary": {
            "real_min": _floats(low) if counts[Status.ok] else None,
            "real_max": _floats(high) if counts[Status.ok] else None,
        },
    }
    run = SweepRun({key: arrays[key] for key in keys}, real, canonical, codes, result, folder)
    if folder is not None:  # the row files live as long as the run
        weakref.finalize(run, shutil.rmtree, folder, ignore_errors=True)
    return run


# --- plan -----------------------------------------------------------------------------------


def _padded(rows: np.ndarray, count: int) -> Controls:
    """A plan's `(bevel, duration)` rows as `Controls`, padded with zero-length segments to a
    multiple of `VERIFY_BUCKET` (on the host: no small compilations)."""
    size = max(VERIFY_BUCKET, -(-count // VERIFY_BUCKET) * VERIFY_BUCKET)
    padded = np.zeros((size, 2), rows.dtype)
    padded[:count] = rows[:count]
    return Controls(jnp.asarray(padded[:, 0]), jnp.asarray(padded[:, 1]))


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
    phase("plan")
    start = time.perf_counter()
    planned = jax.block_until_ready(executable(problem, config=config, capacity=capacity, on_step=on_step))
    if int(planned.tree.stop) == Stop.capacity and config.capacity is None and capacity < config.nodes(durations):
        planned = jax.block_until_ready(plan(problem, config=config, on_step=on_step))
    plan_seconds = time.perf_counter() - start
    tree, found = planned.tree, bool(planned.found)
    result = {
        "status": "found" if found else "not_found",
        "stop": Stop(int(tree.stop)).name,
        "controls": [[bevel, duration] for bevel, duration in planned.segments()],
        "reach_time": float(planned.reach_time) if found else None,
        "iterations": int(tree.drawn),
        "nodes": int(tree.count),
        "final_canonical": _floats(planned.final_canonical) if found else None,
        "final_real": None,
        "closest": float(tree.closest),
        "compile_seconds": compile_seconds,
        "plan_seconds": plan_seconds,
    }
    check = None
    if not found:
        reason = _singular_reason(problem, tree)
        if reason:
            result["reason"] = reason
    if found:
        phase("verify")
        final_real = _final_real(problem.needle, problem.tissue, planned.final_canonical, planned.reach_time)
        result["final_real"] = _floats(final_real)
        controls = _padded(np.asarray(planned.controls), int(planned.count))
        check = check_plan(
            problem.tissue, problem.needle, controls, problem.entry, problem.entry_time, problem.workspace,
            solver=VERIFY_SOLVER,
        )  # fmt: skip
        result["verified"] = bool(check.ok)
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
