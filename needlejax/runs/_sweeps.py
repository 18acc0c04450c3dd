"""Sweeps: a grid of one scenario's scalars rolled out (`simulate --sweep`) or planned
(`plan --sweep`) in fixed blocks sharded over devices (`_batches.py`), with the
results the command prints.

    from needlejax import runs, scenario
    run = runs.sweep_scenario(scenario.load("scenarios/periodic_bevel.toml"), ["entry.angle=-1:1:1000"])
    run.result                    # what `simulate --sweep ... --json` prints
    plans = runs.plan_sweep_scenario(scenario.load("scenarios/plan_single_obstacle.toml"),
                                       ["planner.seed=0:63:64"])
    plans.result["found"]         # how many of the 64 seeds found a plan

A row's results do not depend on how many devices ran the grid, nor on the rows beside it.
"""

import dataclasses
import math
import shutil
import tempfile
import time
import weakref
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .._batches import BLOCK, Blocked, device_mesh, padded_rows
from .._errors import available_memory
from .._planning import longest_child_steps, plan
from .._results import Status
from .._rollout import simulate_endpoint
from ..scenario import Scenario
from ._io import RunError, floats, interruptible, ready, save_result, write_atomically
from ._plan import PlanSummary, plan_json, verify

SWEEP_ROWS_PRINTED = 10_000
"""Above this many rows a sweep's JSON holds no rows; `save` writes them to `sweep.npz`."""
SWEEP_CHUNK = 128 * 1024
"""Rows rolled out per call of a large sweep (a multiple of `batches.BLOCK`): what bounds
its memory. The rows go to disk as they come when there are more than `SWEEP_ROWS_PRINTED`."""
PLAN_BLOCK = 8
"""Problems per block of a plan sweep: a plan costs milliseconds, so a small grid is padded
to few of them."""
PLAN_CHUNK = 512
"""Problems planned per call of a plan sweep (a multiple of `PLAN_BLOCK`): each keeps its
plan's control rows until the call returns."""
VERIFY_TRIES = 16
"""How many of the earliest plans a plan sweep re-simulates, in order, for one that verifies."""


def parse_sweep(scenario: Scenario, text: str, *, planning: bool = False) -> tuple[str, np.ndarray]:
    """One `--sweep KEY=START:STOP:N`: the key and its grid (`numpy.linspace`, ends included).

    Args:
        scenario: the scenario whose scalar is swept.
        text: `KEY=START:STOP:N`.
        planning: the key is a planner's scalar (`Scenario.planning_parameters`), not a
            rollout's; `planner.seed` takes whole numbers only.

    Returns:
        `(key, values)`.

    Raises:
        RunError: for a malformed sweep; `ScenarioError` for an unknown key.
    """
    key, sep, spec = text.partition("=")
    parts = spec.split(":")
    if not sep or len(parts) != 3:
        raise RunError(f"--sweep {text}: expected KEY=START:STOP:N")
    scenario.check_parameter(key, planning=planning)
    try:
        start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise RunError(f"--sweep {text}: START and STOP must be numbers and N an integer") from None
    if count < 1 or not (math.isfinite(start) and math.isfinite(stop)):
        raise RunError(f"--sweep {text}: N must be positive and START, STOP finite")
    available = available_memory()  # the grid's own array first: N = 10^11 values are 800 GB
    if available is not None and 8.0 * count > available:
        raise RunError(
            f"--sweep {text}: N = {count:,} values need {8 * count / 1e9:,.1f} GB of memory, "
            f"{available / 1e9:,.1f} GB available"
        )
    values = np.linspace(start, stop, count)
    if key == "planner.seed":
        if not np.all(values == np.round(values)) or min(start, stop) < 0 or max(start, stop) >= 2**31:
            raise RunError(f"--sweep {text}: seeds are whole numbers in [0, 2^31) (say planner.seed=0:63:64)")
        values = values.astype(np.int64)
    return key, values


@dataclasses.dataclass(frozen=True)
class _Grid:
    """The row-major product grid of several sweeps, taken a slice of rows at a time."""

    axes: list[tuple[str, np.ndarray]]

    @classmethod
    def parse(cls, scenario: Scenario, sweeps: Iterable[str], *, planning: bool = False) -> "_Grid":
        axes = [parse_sweep(scenario, text, planning=planning) for text in sweeps]
        keys = [key for key, _ in axes]
        if len(set(keys)) != len(keys):
            raise RunError("--sweep: each KEY may be swept once")
        return cls(axes)

    @property
    def keys(self) -> list[str]:
        return [key for key, _ in self.axes]

    @property
    def n(self) -> int:
        return math.prod(len(values) for _, values in self.axes)

    def rows(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """Rows `start:stop`, by key."""
        index = np.unravel_index(np.arange(start, stop), tuple(len(v) for _, v in self.axes))
        return {key: values[i] for (key, values), i in zip(self.axes, index, strict=True)}


def _padded(batch: dict[str, np.ndarray], rows: int) -> dict[str, np.ndarray]:
    """`batch` made `rows` long by repeating its last row: every call of a sweep has the same
    shape, so it compiles once."""
    return {key: np.concatenate([v, np.repeat(v[-1:], rows - len(v))]) for key, v in batch.items()}


def _mesh(devices: int | None):
    try:
        return device_mesh(devices)
    except ValueError as error:
        raise RunError(f"--devices {devices}: {error}") from None


def _compile(blocked: Blocked, example) -> tuple[Callable, float]:
    tick = time.perf_counter()
    executable = interruptible(blocked.compiled_function.lower(example).compile)
    return executable, time.perf_counter() - tick


# --- simulate --sweep -----------------------------------------------------------------------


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
        A large sweep's row files are copied into it as they are, and its status names
        written a chunk at a time: its memory stays bounded.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """
        path = Path(directory) / "sweep.npz"
        if self.spool is None:
            arrays = {"real": self.real, "canonical": self.canonical, "status": _status_names(self.status)}
            write_atomically(path, lambda p: np.savez(p, **arrays, **self.columns))
            return [path]

        def write(p):
            with zipfile.ZipFile(p, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
                for file in sorted(self.spool.glob("*.npy")):
                    if file.name != "codes.npy":
                        archive.write(file, arcname=file.name)
                with archive.open("status.npy", "w", force_zip64=True) as handle:
                    names = _status_names(self.status[:1])
                    header = {"descr": np.lib.format.dtype_to_descr(names.dtype), "fortran_order": False,
                              "shape": (len(self.status),)}  # fmt: skip
                    np.lib.format.write_array_header_2_0(handle, header)
                    for start in range(0, len(self.status), SWEEP_CHUNK):
                        handle.write(_status_names(self.status[start : start + SWEEP_CHUNK]).tobytes())

        write_atomically(path, write)
        return [path]


def _status_names(codes) -> np.ndarray:
    width = max(len(status.name) for status in Status)
    return np.asarray([status.name for status in Status], dtype=f"<U{width}")[np.asarray(codes)]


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
    blocks sharded over `devices` (`batches.Blocked`): the rows' results are the same, bit
    for bit, on any device count. A large grid runs `chunk` rows a call, its rows spooled to
    disk, so its memory does not grow with its size.

    Args:
        scenario: a loaded scenario with `[needle]`, `[tissue]`, `[entry]`, `[insertion]`.
        sweeps: `KEY=START:STOP:N` strings; several form the row-major product grid.
        devices: how many devices to shard over (default all, in every process).
        chunk: rows per call of a large sweep, a multiple of `batches.BLOCK`.

    Returns:
        The `SweepRun`; its `result["seconds"]` excludes compilation.

    Raises:
        RunError: for a malformed or repeated sweep, or more devices than there are.
    """
    scenario.require("needle", "tissue", "entry", "insertion")
    grid = _Grid.parse(scenario, sweeps)
    if chunk % BLOCK:
        raise RunError(f"a sweep's chunk must be a multiple of {BLOCK} rows, got {chunk}")
    mesh, keys, n = _mesh(devices), grid.keys, grid.n
    solver = scenario.solver(batch=True)
    base = scenario.parameters()

    def one(row):
        psi, needle, controls, entry, t0 = scenario.problem({**base, **row}, varying=keys)
        end = simulate_endpoint(psi, needle, controls, entry, t0, solver=solver)
        return end.real, end.canonical, end.status

    blocked = Blocked(one, mesh)
    # Every call has the same rows (a short last chunk is padded): one compilation.
    rows = min(chunk, padded_rows(n, BLOCK, mesh.devices.size))
    executable, compile_seconds = _compile(blocked, blocked.prepare(_padded(grid.rows(0, min(rows, n)), rows)))
    folder = Path(tempfile.mkdtemp(prefix="needlejax-sweep-")) if n > SWEEP_ROWS_PRINTED else None
    try:
        return _sweep_rows(grid, keys, n, rows, blocked, executable, compile_seconds, mesh, one, folder)
    except BaseException:  # Ctrl-C or an error: no spool folder outlives the sweep
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
        raise


def _sweep_rows(grid, keys, n, rows, blocked, executable, compile_seconds, mesh, one, folder) -> "SweepRun":
    """The chunks of a sweep, spooled to `folder` when they are many."""
    width = jax.eval_shape(one, {key: jax.ShapeDtypeStruct((), float) for key in keys})[0].shape[-1]
    shapes = {"real": ((width,), float), "canonical": ((width,), float), "codes": ((), np.int8)}
    rows_out = _Rows(n, {**shapes, **{key: ((), values.dtype) for key, values in grid.axes}}, folder)
    counts = np.zeros(len(Status), np.int64)
    low, high = np.full(width, np.inf), np.full(width, -np.inf)
    seconds, first_bad = 0.0, None
    for start in range(0, n, rows):
        stop = min(start + rows, n)
        batch = grid.rows(start, stop)
        prepared = blocked.prepare(_padded(batch, rows))
        tick = time.perf_counter()
        r, c, status = (np.asarray(a) for a in blocked.finish(ready(executable(prepared)), stop - start))
        seconds += time.perf_counter() - tick
        rows_out.write(start, {"real": r, "canonical": c, "codes": status, **batch})
        counts += np.bincount(status, minlength=len(Status))
        ok = status == Status.ok
        if ok.any():
            low, high = np.minimum(low, r[ok].min(axis=0)), np.maximum(high, r[ok].max(axis=0))
        if first_bad is None and not ok.all():  # docs/cli.md: the first row's status that is not ok
            first_bad = Status(int(status[np.argmin(ok)])).name
    arrays = rows_out.finish()
    real, canonical, codes = arrays["real"], arrays["canonical"], arrays["codes"]
    small = n <= SWEEP_ROWS_PRINTED
    result = {
        # ok only when every row is; otherwise the first row's that is not (docs/cli.md)
        "status": "ok" if first_bad is None else first_bad,
        "n": n,
        "devices": int(mesh.devices.size),
        "compile_seconds": compile_seconds,
        "seconds": seconds,
        "real": np.asarray(real).tolist() if small else None,
        "statuses": _status_names(codes).tolist() if small else None,
        "status_counts": {status.name: int(counts[status]) for status in Status if counts[status]},
        "summary": {
            "real_min": floats(low) if counts[Status.ok] else None,
            "real_max": floats(high) if counts[Status.ok] else None,
        },
    }
    run = SweepRun({key: arrays[key] for key in keys}, real, canonical, codes, result, folder)
    if folder is not None:  # the row files live as long as the run
        weakref.finalize(run, shutil.rmtree, folder, ignore_errors=True)
    return run


# --- plan --sweep ---------------------------------------------------------------------------


@dataclasses.dataclass
class PlanSweepRun:
    """A grid of one planning scenario's scalars, every point planned in batches."""

    columns: dict[str, np.ndarray]
    """The swept values per row, by key (the row-major product grid, flattened)."""
    found: np.ndarray
    """Whether each row's planner found a plan, `(n,)`."""
    reach_time: np.ndarray
    """Each row's reach time, s (absolute; NaN where nothing was found), `(n,)`."""
    result: dict
    """What `plan --sweep ... --json` prints."""

    def save(self, directory: str | Path) -> list[Path]:
        """Write `plan_sweep.npz` (the swept values, `found`, `reach_time` per row),
        `plan_sweep.png` (success and reach time against each swept value) and
        `plan_sweep.json`.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """

        def write(folder: Path) -> list[Path]:
            folder.mkdir(parents=True, exist_ok=True)
            arrays = {**self.columns, "found": self.found, "reach_time": self.reach_time}
            path = folder / "plan_sweep.npz"
            write_atomically(path, lambda p: np.savez(p, **arrays))
            from ..plotting import save_figures, sweep_success_figure  # on first use: matplotlib

            figure = sweep_success_figure(self.columns, self.found, self.reach_time)
            return [path, *save_figures({"plan_sweep": figure}, folder)]

        return save_result(directory, write, "plan_sweep.json", self.result)


def _max_steps(scenario: Scenario, grid: _Grid, config) -> int | None:
    """The steps of the longest child over the whole grid (`PlannerConfig.max_steps`): the
    paths' length is fixed at compile time, the segment times traced."""
    settings = scenario.planner_settings()
    times = np.asarray(settings["segment_times"], float)
    if len(times) == 1:
        return config.max_steps
    low, high = np.full(len(times), np.inf), np.full(len(times), -np.inf)
    for index, base in enumerate(times):
        values = dict(grid.axes).get(f"planner.segment_times.{index}", np.asarray([base]))
        low[index], high[index] = values.min(), values.max()
    if low.min() <= 0:
        raise RunError("--sweep: segment times must stay positive")
    return max(longest_child_steps(config.steps, low.min(), high.max()), config.max_steps or 0)


def plan_sweep_scenario(
    scenario: Scenario, sweeps: Iterable[str], *, devices: int | None = None, chunk: int = PLAN_CHUNK
) -> PlanSweepRun:
    """Plan every point of the product grid of `--sweep` specifications (`plan --sweep`), in
    fixed blocks of `PLAN_BLOCK` problems sharded over `devices`: each row's plan is the
    same on any device count. The earliest-reaching plan is re-simulated accurately, then
    the next, until one verifies: that is `result["best"]`.

    Args:
        scenario: a loaded planning scenario.
        sweeps: `KEY=START:STOP:N` strings over `Scenario.planning_parameters()` (the entry,
            the needle, the tissue, `planner.seed`, ...); several form the product grid.
        devices: how many devices to shard over (default all, in every process).
        chunk: problems per call, a multiple of `PLAN_BLOCK`.

    Returns:
        The `PlanSweepRun`; `result["seconds"]` excludes compilation and verification.

    Raises:
        RunError: for a malformed or repeated sweep, or more devices than there are.
    """
    scenario.require_planning()
    grid = _Grid.parse(scenario, sweeps, planning=True)
    if chunk % PLAN_BLOCK:
        raise RunError(f"a plan sweep's chunk must be a multiple of {PLAN_BLOCK} problems, got {chunk}")
    mesh, n = _mesh(devices), grid.n
    config = scenario.planner_config()
    config = dataclasses.replace(config, max_steps=_max_steps(scenario, grid, config))

    def one(row):
        return PlanSummary.of(plan(scenario.planning_problem(row), config=config))

    blocked = Blocked(one, mesh, block=PLAN_BLOCK, per_device=True)
    rows = min(chunk, padded_rows(n, PLAN_BLOCK, mesh.devices.size))
    executable, compile_seconds = _compile(blocked, blocked.prepare(_padded(grid.rows(0, min(rows, n)), rows)))
    found, reach_time = np.zeros(n, bool), np.full(n, np.nan)
    candidates: list[tuple[float, int, PlanSummary]] = []  # the earliest plans so far, to verify
    seconds = 0.0
    for start in range(0, n, rows):
        stop = min(start + rows, n)
        tick = time.perf_counter()
        summary = blocked.finish(
            ready(executable(blocked.prepare(_padded(grid.rows(start, stop), rows)))), stop - start
        )
        seconds += time.perf_counter() - tick
        found[start:stop], reach_time[start:stop] = summary.found, np.where(summary.found, summary.reach_time, np.nan)
        earliest = np.argsort(np.where(summary.found, summary.reach_time, np.inf), kind="stable")[:VERIFY_TRIES]
        for i in earliest[summary.found[earliest]]:
            row = PlanSummary(*(field[i] for field in summary))
            candidates.append((float(summary.reach_time[i]), start + int(i), row))
        candidates = sorted(candidates, key=lambda c: c[:2])[:VERIFY_TRIES]  # ties: the lower row
    best = None
    for _, row, summary in candidates:
        values = {key: column[0] for key, column in grid.rows(row, row + 1).items()}
        candidate = plan_json(summary, scenario.dimension)
        verify(scenario.planning_problem(values), summary, candidate)
        if candidate["verified"]:
            best = {**candidate, "values": {key: value.item() for key, value in values.items()}}
            break
    reached = reach_time[found]
    quantiles = {str(q): float(np.quantile(reached, q)) for q in (0.1, 0.5, 0.9)} if found.any() else None
    result = {
        "status": "ok",
        "n": n,
        "devices": int(mesh.devices.size),
        "found": int(found.sum()),
        "reach_time_quantiles": quantiles,
        "best": best,
        "compile_seconds": compile_seconds,
        "seconds": seconds,
    }
    return PlanSweepRun(grid.rows(0, n), found, reach_time, result)
