"""Figures of the entry optimizer: its history, the landscape it searched, the insertion it
chose."""

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .. import Workspace
from .._geometry import FAR
from . import spatial
from ._plans import tree_figure
from ._scene import pause_intervals, save_motion


def objective_figure(history, *, robust: bool = False) -> Figure:
    """The objective at each optimizer step of the returned start (log scale), or with
    `robust` the smooth P(success) P̃ at each step of the robust ascent (linear).

    Args:
        history: the objective per step, cm² (with `robust`: P̃, in [0, 1]).
        robust: whether `history` is the robust ascent's (`objective = "robust"`).

    Returns:
        The `Figure`.
    """
    history = np.asarray(history)
    fig, ax = plt.subplots(figsize=(6, 4))
    if robust:
        ax.plot(np.arange(len(history)), history, color="tab:green")
        ax.set(
            title="robust ascent from the nominal optimum",
            xlabel="optimizer step",
            ylabel="P̃, smooth P(success) on the optimized draws",
        )
    else:
        positive = np.where(history > 0, history, np.nan)
        ax.semilogy(np.arange(len(history)), positive, color="tab:blue")
        ax.set(
            title="objective of the returned start",
            xlabel="optimizer step (iterations)",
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
        title=f"entry time {chosen['time']:.1f} s",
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


def save_optimization(run, path, edges, directory) -> list[Path]:
    """Write `objective.png`, `landscape.png`, and the returned insertion's `snapshots.png`
    and `insertion.gif` (mode `"plan"`: also the chosen candidate's `tree.png`). A 3D
    scenario writes `objective.png`, the tree (mode `"plan"`) and the 3D rollout's figures
    (`spatial.save_simulation`) instead.

    Args:
        run: an `OptimizeRun`.
        path: the returned insertion's `TipPath` (or `None` when there is none).
        edges: mode `"plan"`: the candidate tree's edges (`needlejax.planning.edge_paths`); else `None`.
        directory: where to write; created if missing.

    Returns:
        The paths written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    if len(run.history):
        fig = objective_figure(run.history, robust=run.robust)
        fig.savefig(directory / "objective.png", dpi=100)
        plt.close(fig)
        written.append(directory / "objective.png")
    if run.plan is not None:
        fig = tree_figure(run.plan, run.problem, edges)
        fig.savefig(directory / "tree.png", dpi=110)
        plt.close(fig)
        written.append(directory / "tree.png")
    if run.insertion is None:
        return written
    if run.scenario.dimension == 3:  # the 3D rollout's own figures; the landscape is the planar angle's
        psi, needle = run.scenario.tissue_map(), run.scenario.needle()
        trajectory = needle.trajectory(psi, path)
        return written + spatial.save_simulation(trajectory, psi, needle, directory, space=run.space)
    fig = landscape_figure(run.landscape(), run.result["entry"])
    fig.savefig(directory / "landscape.png", dpi=100)
    plt.close(fig)
    written.append(directory / "landscape.png")
    insertion, psi = run.insertion, run.scenario.tissue_map()
    space = run.space
    if np.any(np.abs(np.asarray(space.bounds)) >= FAR):  # unbounded: frame the path and the target
        points = np.vstack([np.asarray(path.position), np.asarray(space.target.vertices[0])])
        low, high = points.min(axis=0), points.max(axis=0)
        pad = 0.1 * (high - low).max() + 1.0
        space = Workspace(np.asarray([*(low - pad), *(high + pad)]), space.obstacles, space.target)
    t0 = float(insertion.entry_time)
    rows = zip(np.asarray(insertion.controls.bevel), np.asarray(insertion.controls.duration), strict=True)
    pauses = pause_intervals([(b, d) for b, d in rows if d > 0], t0)
    end = float(run.result["reach_time"])
    return written + save_motion(path, psi, space, t0, end, pauses, directory, entry=insertion.entry)
