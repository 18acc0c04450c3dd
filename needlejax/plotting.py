"""Figures of rollouts and plans (matplotlib). Nothing else in needlejax imports this at module
level, so the core runs without matplotlib's import time; the backend is the caller's (the
command line picks Agg)."""

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .geometry import FAR
from .trajectory import Trajectory


def _pauses(trajectory: Trajectory) -> list[tuple[float, float]]:
    """The bevel-rotation pauses (bevel-0 segments) of a trajectory, as time intervals, s."""
    t, bevel = np.asarray(trajectory.t), np.asarray(trajectory.bevel)
    paused = (bevel == 0) & np.asarray(trajectory.valid)
    intervals = []
    for start in np.flatnonzero(paused & ~np.roll(paused, 1)):
        stop = start + int(np.argmin(paused[start:])) if not paused[start:].all() else len(paused)
        intervals.append((float(t[max(start - 1, 0)]), float(t[stop - 1])))
    return intervals


def _shade_pauses(ax, intervals, label=True) -> None:
    for i, (start, stop) in enumerate(intervals):
        ax.axvspan(start, stop, color="0.85", zorder=0, label="bevel rotation (pause)" if label and i == 0 else None)


def _mark_ends(ax, xy):
    ax.plot(xy[0, 0], xy[0, 1], "kx", markersize=9, label="entry")
    ax.plot(xy[-1, 0], xy[-1, 1], "ko", markerfacecolor="none", markersize=9, label="tip")


def tip_trace(trajectory: Trajectory) -> Figure:
    """The tip trace in canonical and real space, side by side (thesis figs 3.11, 3.16).

    Args:
        trajectory: a `Trajectory` from `simulate`.

    Returns:
        The `Figure`.
    """
    valid = np.asarray(trajectory.valid)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, name, q in zip(axes, ("canonical", "real"), (trajectory.canonical, trajectory.real)):
        xy = np.asarray(q)[valid, :2]
        ax.plot(xy[:, 0], xy[:, 1], ".", markersize=2)
        _mark_ends(ax, xy)
        ax.set(title=f"tip trace, {name} space", xlabel="x (cm)", ylabel="y (cm)", aspect="equal")
        ax.legend(loc="best")
    fig.tight_layout()
    return fig


def angle_and_curvature(trajectory: Trajectory) -> Figure:
    """Tip angle and tip-trace curvature against time in both spaces (thesis figs 3.6, 3.9,
    3.10, 3.12, 3.13, 3.21, 3.22).

    Args:
        trajectory: a `Trajectory` from `simulate`.

    Returns:
        The `Figure`.
    """
    valid = np.asarray(trajectory.valid)
    t = np.asarray(trajectory.t)[valid]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    top.plot(t, np.asarray(trajectory.canonical)[valid, 2], label="canonical θ_c")
    top.plot(t, np.asarray(trajectory.real)[valid, 2], "--", label="real θ_r")
    top.set(ylabel="tip angle (rad)")
    pauses = _pauses(trajectory)
    _shade_pauses(top, pauses)
    top.legend()
    bottom.plot(t, np.asarray(trajectory.canonical_curvature)[valid], label="canonical")
    bottom.plot(t, np.asarray(trajectory.real_curvature)[valid], "--", label="real")
    bottom.set(xlabel="time (s)", ylabel="tip-trace curvature (1/cm)")
    _shade_pauses(bottom, pauses, label=False)
    bottom.legend()
    fig.tight_layout()
    return fig


def needle_body(trajectory: Trajectory) -> Figure:
    """The needle at the final time: its body in canonical and real space, and its curvature
    along the body (thesis figs 3.5, 3.14, 3.20, 3.23).

    Args:
        trajectory: a `Trajectory` from `simulate`.

    Returns:
        The `Figure`.
    """
    valid = np.asarray(trajectory.valid)
    body = np.asarray(trajectory.body)[valid]
    canonical = np.asarray(trajectory.canonical)[valid, :2]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, name, xy in zip(axes[:2], ("canonical", "real"), (canonical, body)):
        ax.plot(xy[:, 0], xy[:, 1], "k-", linewidth=2)
        _mark_ends(ax, xy)
        ax.set(
            title=f"needle body at t = {float(trajectory.t[-1]):.3g} s, {name} space",
            xlabel="x (cm)",
            ylabel="y (cm)",
            aspect="equal",
        )
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(body, axis=0).T))])
    axes[2].plot(arc, np.asarray(trajectory.body_curvature)[valid])
    axes[2].set(title="curvature along the body", xlabel="arc length from entry (cm)", ylabel="curvature (1/cm)")
    fig.tight_layout()
    return fig


def insertion_length(trajectory: Trajectory, speed: float) -> Figure:
    """`L(t)`, the length the driver must have pushed, and the compensation `L − v (t − t0)`.

    Args:
        trajectory: a `Trajectory` from `simulate`.
        speed: the insertion speed `v`, cm/s.

    Returns:
        The `Figure`.
    """
    valid = np.asarray(trajectory.valid)
    t = np.asarray(trajectory.t)[valid]
    length = np.asarray(trajectory.insertion_length)[valid]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    top.plot(t, length)
    top.set(ylabel="insertion length L (cm)")
    # While paused the driver pushes nothing in, but still follows the tissue.
    inserted = np.concatenate([[0.0], np.cumsum(np.diff(t) * (np.asarray(trajectory.bevel)[valid][1:] != 0))])
    bottom.plot(t, length - speed * inserted)
    bottom.set(xlabel="time (s)", ylabel="L − v · (time inserting) (cm)")
    pauses = _pauses(trajectory)
    _shade_pauses(top, pauses)
    _shade_pauses(bottom, pauses, label=False)
    if pauses:
        top.legend()
    fig.tight_layout()
    return fig


def save_simulation(trajectory: Trajectory, speed: float, directory: str | Path) -> list[Path]:
    """Write every figure of a rollout as PNG.

    Args:
        trajectory: a `Trajectory` from `simulate`.
        speed: the insertion speed `v`, cm/s.
        directory: where to write; created if missing.

    Returns:
        The paths written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in (
        ("tip_trace", tip_trace(trajectory)),
        ("angle_curvature", angle_and_curvature(trajectory)),
        ("needle_body", needle_body(trajectory)),
        ("insertion_length", insertion_length(trajectory, speed)),
    ):
        path = directory / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


# --- plans --------------------------------------------------------------------------------


def _draw_workspace(ax, space, psi=None, t=0.0):
    """Bounds, obstacles and target; mapped to real space at `t` when `psi` is given."""
    from .geometry import real_outline

    def outline(vertices):
        vertices = np.asarray(vertices)
        ring = vertices[: np.nonzero(np.any(vertices != vertices[0], axis=1))[0].max() + 1]
        return np.asarray(real_outline(psi, ring, t)) if psi is not None else np.vstack([ring, ring[:1]])

    xmin, ymin, xmax, ymax = np.asarray(space.bounds)
    bounds = [[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]]
    edge = outline(bounds)
    ax.plot(edge[:, 0], edge[:, 1], color="0.5", linewidth=0.8)
    for vertices in np.asarray(space.obstacles.vertices):
        if np.all(np.abs(vertices) < FAR):  # padding polygons sit far away
            ring = outline(vertices)
            ax.fill(ring[:, 0], ring[:, 1], color="0.35", alpha=0.8)
    ring = outline(np.asarray(space.target.vertices[0]))
    ax.plot(ring[:, 0], ring[:, 1], "g--", linewidth=1.5)
    center = ring[:-1].mean(axis=0)
    ax.plot(*center, "g+", markersize=10)


def tree_figure(plan, problem, config) -> Figure:
    """The tree in canonical space, each edge drawn as the arc the needle follows (the
    planner's own propagation), and the plan highlighted (thesis figs 4.1, 4.3, 4.5–4.7,
    4.9, 4.10).

    Args:
        plan: the `Plan` from `needlejax.plan`.
        problem: its `PlanningProblem`.
        config: its `PlannerConfig` (the propagation steps).

    Returns:
        The matplotlib `Figure`.
    """
    from .plans import edge_paths

    tree = plan.tree
    count = int(tree.count)
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw_workspace(ax, problem.workspace)
    if count > 1:
        arcs = np.asarray(edge_paths(tree, problem, steps=config.steps).position)
        for arc in arcs[1:count]:
            ax.plot(arc[:, 0], arc[:, 1], color="tab:red", linewidth=0.5, alpha=0.6)
        for node in np.asarray(plan.nodes)[1:]:
            if node > 0:
                ax.plot(arcs[node][:, 0], arcs[node][:, 1], color="tab:blue", linewidth=2.5)
    x, y, angle = np.asarray(tree.canonical[0])[:3]
    ax.plot(x, y, "bo")
    ax.plot([x, x + 3 * np.cos(angle)], [y, y + 3 * np.sin(angle)], "k--", linewidth=1)
    status = f"found, reach time {float(plan.reach_time):g} s" if bool(plan.found) else "not found"
    ax.set(
        title=f"RRT in canonical space: {count} nodes, {int(tree.drawn)} samples; {status}",
        xlabel="x_c (cm)",
        ylabel="y_c (cm)",
        aspect="equal",
    )
    return fig


def _tissue_grid(space, count=9):
    xmin, ymin, xmax, ymax = np.asarray(space.bounds)
    gx, gy = np.meshgrid(np.linspace(xmin, xmax, count), np.linspace(ymin, ymax, count))
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def _snapshot(ax, path, psi, space, t, grid, pauses=()):
    import jax
    import jax.numpy as jnp

    from .rollout import needle_body

    crosses = np.asarray(jax.vmap(lambda p: psi(p, t))(jnp.asarray(grid)))
    ax.plot(crosses[:, 0], crosses[:, 1], "x", color="tab:blue", markersize=4, alpha=0.6)
    _draw_workspace(ax, space, psi, t)
    if path is not None:
        body, inserted = needle_body(psi, path, t)
        body = np.asarray(body)[np.asarray(inserted)]
        ax.plot(body[:, 0], body[:, 1], "k-", linewidth=2)
        ax.plot(body[-1, 0], body[-1, 1], "ko", markerfacecolor="none")
        ax.plot(body[0, 0], body[0, 1], "bo", markersize=4)
    pausing = any(start <= t <= stop for start, stop in pauses)
    ax.set(title=f"t = {t:g} s" + (" (bevel rotation)" if pausing else ""), aspect="equal")


def snapshots_figure(path, psi, space, times, pauses=()) -> Figure:
    """Real-space snapshots (thesis figs 4.2, 4.4, 4.8, 4.11): the tissue as a moving grid of
    crosses, obstacles and target moving with it, the needle body inserted so far.

    Args:
        path: the plan's `TipPath` (or `None`: the tissue alone).
        psi: the tissue map.
        space: the workspace (canonical).
        times: snapshot times, s.
        pauses: bevel-rotation pauses as `(start, end)` times, s; their snapshots say so.

    Returns:
        The `Figure`.
    """
    grid = _tissue_grid(space)
    columns = min(3, len(times))
    rows = -(-len(times) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5 * columns, 5 * rows), squeeze=False)
    for ax, t in zip(axes.ravel(), times):
        _snapshot(ax, path, psi, space, float(t), grid, pauses)
    used = axes.ravel()[: len(times)]
    x_limits = [ax.get_xlim() for ax in used]
    y_limits = [ax.get_ylim() for ax in used]
    for ax in used:  # one frame for all: the tissue's motion shows
        ax.set_xlim(min(a for a, _ in x_limits), max(b for _, b in x_limits))
        ax.set_ylim(min(a for a, _ in y_limits), max(b for _, b in y_limits))
    for ax in axes.ravel()[len(times) :]:
        ax.axis("off")
    fig.tight_layout()
    return fig


def _pause_intervals(segments, t0: float) -> list[tuple[float, float]]:
    """The pauses (bevel-0 rows) of `(bevel, duration)` rows from `t0`, as time intervals, s."""
    pauses, clock = [], t0
    for bevel, duration in segments:
        if bevel == 0:
            pauses.append((clock, clock + duration))
        clock += duration
    return pauses


def save_motion(path, psi, space, t0: float, end: float, pauses, directory, *, period: float = 12.0) -> list[Path]:
    """Write `snapshots.png` (every `period` s from `t0` to `end`, the thesis's 0, 12, 24, 36,
    48 s…) and `insertion.gif` of a path moving with the tissue.

    Args:
        path: the insertion's `TipPath` (or `None`: the tissue alone).
        psi: the tissue map.
        space: the workspace (canonical).
        t0: the entry time, s.
        end: the last time shown, s.
        pauses: bevel-rotation pauses as `(start, end)` times, s.
        directory: where to write; created if missing.
        period: time between snapshots, s.

    Returns:
        The paths written.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    times = list(np.arange(t0, end, period)) + [end]
    fig = snapshots_figure(path, psi, space, times, pauses)
    fig.savefig(directory / "snapshots.png", dpi=90)
    plt.close(fig)

    grid = _tissue_grid(space)
    fig, ax = plt.subplots(figsize=(6, 6))
    limits = None

    def frame(t):
        nonlocal limits
        ax.clear()
        _snapshot(ax, path, psi, space, float(t), grid, pauses)
        if limits is None:
            limits = (ax.get_xlim(), ax.get_ylim())
        ax.set_xlim(*limits[0])
        ax.set_ylim(*limits[1])

    frames = np.linspace(t0, end, max(2, int((end - t0) / 2.0) + 1))
    animation = FuncAnimation(fig, frame, frames=frames)
    animation.save(directory / "insertion.gif", writer=PillowWriter(fps=8), dpi=60)
    plt.close(fig)
    return [directory / "snapshots.png", directory / "insertion.gif"]


def save_plan(plan, problem, config, directory, *, period: float = 12.0) -> list[Path]:
    """Write `tree.png`, `snapshots.png` (every `period` s from the entry to the reach time,
    the thesis's 0, 12, 24, 36, 48 s…) and `insertion.gif` into `directory`.

    Args:
        plan: the `Plan` from `needlejax.plan`.
        problem: its `PlanningProblem`.
        config: its `PlannerConfig`.
        directory: where to write; created if missing.
        period: time between snapshots, s.

    Returns:
        The paths written.
    """
    from .plans import plan_path

    t0 = float(problem.entry_time)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    fig = tree_figure(plan, problem, config)
    fig.savefig(directory / "tree.png", dpi=110)
    plt.close(fig)
    path, end = None, t0 + 4 * period
    if bool(plan.found):
        path = plan_path(plan, problem, steps=config.steps)
        end = float(plan.reach_time)
    pauses = _pause_intervals(plan.segments(), t0)
    motion = save_motion(path, problem.tissue, problem.workspace, t0, end, pauses, directory, period=period)
    return [directory / "tree.png", *motion]


# --- the entry optimiser ----------------------------------------------------------------------


def objective_figure(history) -> Figure:
    """The objective at each optimiser step of the returned start (log scale).

    Args:
        history: the objective per step, cm².

    Returns:
        The `Figure`.
    """
    history = np.asarray(history)
    fig, ax = plt.subplots(figsize=(6, 4))
    positive = np.where(history > 0, history, np.nan)
    ax.semilogy(np.arange(len(history)), positive, color="tab:blue")
    ax.set(
        title="objective of the returned start",
        xlabel="optimiser step",
        ylabel="distance² to target centre + penalties (cm²)",
    )
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig


def landscape_figure(landscape: dict, chosen: dict) -> Figure:
    """The final tip's distance to the target centre against the entry angle (and, when the
    entry time is free, against both), everything else as returned; infeasible entries
    (leaving the bounds or within the margin of an obstacle) greyed.

    Args:
        landscape: `OptimizeRun.landscape()`.
        chosen: the returned entry, `{"angle": rad, "time": s}`.

    Returns:
        The `Figure`.
    """
    angle, distance, feasible = landscape["angle"], landscape["distance"], landscape["feasible"]
    grid = "distance_grid" in landscape
    fig, axes = plt.subplots(1, 2 if grid else 1, figsize=(12 if grid else 7, 4.5), squeeze=False)
    ax = axes[0, 0]
    ax.plot(angle, distance, color="0.7", linewidth=1, label="infeasible")
    ax.plot(angle, np.where(feasible, distance, np.nan), color="tab:blue", linewidth=2, label="feasible")
    ax.axvline(chosen["angle"], color="tab:red", linestyle="--", label=f"chosen {chosen['angle']:.3f} rad")
    ax.set(
        title=f"entry time {chosen['time']:g} s",
        xlabel="entry angle (rad)",
        ylabel="final distance to target centre (cm)",
        yscale="log",
    )
    ax.legend(loc="best")
    if grid:
        ax = axes[0, 1]
        times = landscape["time"]
        shown = np.where(landscape["feasible_grid"], np.log10(np.maximum(landscape["distance_grid"], 1e-6)), np.nan)
        extent = (angle[0], angle[-1], times[0], times[-1])
        ax.imshow(np.zeros_like(shown), extent=extent, origin="lower", aspect="auto", cmap="Greys", vmin=-1, vmax=4)
        image = ax.imshow(shown, extent=extent, origin="lower", aspect="auto", cmap="viridis")
        fig.colorbar(image, ax=ax, label="log10 final distance (cm); grey: infeasible")
        ax.plot(chosen["angle"], chosen["time"], "r*", markersize=14, label="chosen")
        ax.set(title="against entry angle and entry time", xlabel="entry angle (rad)", ylabel="entry time (s)")
        ax.legend(loc="best")
    fig.tight_layout()
    return fig


def save_optimization(run, directory) -> list[Path]:
    """Write `objective.png`, `landscape.png`, and the returned insertion's `snapshots.png`
    and `insertion.gif` (mode `"plan"`: also the chosen candidate's `tree.png`).

    Args:
        run: an `OptimizeRun`.
        directory: where to write; created if missing.

    Returns:
        The paths written.
    """
    from .geometry import Workspace
    from .rollout import FixedStep, simulate_path

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    if len(run.history):
        fig = objective_figure(run.history)
        fig.savefig(directory / "objective.png", dpi=100)
        plt.close(fig)
        written.append(directory / "objective.png")
    if run.plan is not None:
        fig = tree_figure(run.plan, run.problem, run.config)
        fig.savefig(directory / "tree.png", dpi=110)
        plt.close(fig)
        written.append(directory / "tree.png")
    if run.insertion is None:
        return written
    fig = landscape_figure(run.landscape(), run.result["entry"])
    fig.savefig(directory / "landscape.png", dpi=100)
    plt.close(fig)
    written.append(directory / "landscape.png")
    insertion, psi = run.insertion, run.scenario.tissue_map()
    needle = run.problem.needle if run.problem is not None else run.scenario.problem()[1]
    path = simulate_path(psi, needle, insertion.controls, insertion.entry, insertion.entry_time, solver=FixedStep(16))
    space = run.space
    if np.any(np.abs(np.asarray(space.bounds)) >= FAR):  # unbounded: frame the path and the target
        points = np.vstack([np.asarray(path.position), np.asarray(space.target.vertices[0])])
        low, high = points.min(axis=0), points.max(axis=0)
        pad = 0.1 * (high - low).max() + 1.0
        space = Workspace(np.asarray([*(low - pad), *(high + pad)]), space.obstacles, space.target)
    t0 = float(insertion.entry_time)
    rows = zip(np.asarray(insertion.controls.bevel), np.asarray(insertion.controls.duration), strict=True)
    pauses = _pause_intervals([(b, d) for b, d in rows if d > 0], t0)
    end = float(run.result["reach_time"])
    return written + save_motion(path, psi, space, t0, end, pauses, directory)
