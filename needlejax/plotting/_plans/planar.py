"""Figures of a planar plan: the tree in canonical space, and the plan in real space
(snapshots and an animation)."""

from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from ..._geometry import FAR, Workspace
from .._common import duty_legend, duty_style, sampled_field
from .._scene import pause_intervals, save_motion


def _ring(vertices) -> np.ndarray:
    """A padded polygon's own vertices (the padding repeats the first)."""
    vertices = np.asarray(vertices)
    return vertices[: np.nonzero(np.any(vertices != vertices[0], axis=1))[0].max() + 1]


def _draw_workspace(ax, space):
    """Bounds, obstacles and target, in canonical space (the tree's): the polygons of a
    `Workspace`, the zero contours of any other kind's `signed_distance` and `target_depth`."""
    if not isinstance(space, Workspace):
        _draw_level_sets(ax, space)
        return

    def outline(vertices):
        ring = _ring(vertices)
        return np.vstack([ring, ring[:1]])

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


def _draw_level_sets(ax, space):
    """A planar workspace of a kind the figures do not know, from the fields every workspace
    answers: its obstacles where `signed_distance < 0`, its target's outline where
    `target_depth = 0`."""
    xmin, ymin, xmax, ymax = np.asarray(space.bounds)
    ax.plot([xmin, xmax, xmax, xmin, xmin], [ymin, ymin, ymax, ymax, ymin], color="0.5", linewidth=0.8)
    (x, y), distance = sampled_field(space, space.signed_distance)
    if np.any(distance < 0):
        ax.contourf(x, y, distance.T, levels=[-np.inf, 0.0], colors=["0.35"], alpha=0.8)
    _, depth = sampled_field(space, jax.vmap(space.target_depth))
    if np.any(depth > 0) and np.any(depth < 0):
        ax.contour(x, y, depth.T, levels=[0.0], colors=["g"], linestyles="--", linewidths=1.5)
    ax.plot(*np.asarray(space.target_center()), "g+", markersize=10)


def tree_figure(plan, problem, edges) -> Figure:
    """The tree in canonical space, each edge drawn as the arc the needle follows (the
    planner's own propagation), and the plan highlighted (thesis figs 4.1, 4.3, 4.5–4.7,
    4.9, 4.10).

    Args:
        plan: the `Plan` from `needlejax.plan`.
        problem: its `PlanningProblem`.
        edges: the tree's edges, `needlejax.planning.edge_paths(plan.tree, problem, config=config)`.

    Returns:
        The matplotlib `Figure`.
    """
    tree = plan.tree
    count = int(tree.count)
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw_workspace(ax, problem.workspace)
    duty = np.asarray(tree.duty)
    if count > 1:
        arcs = np.asarray(edges.position)
        for node, arc in enumerate(arcs[1:count], start=1):
            style = duty_style(duty[node])
            ax.plot(arc[:, 0], arc[:, 1], color="tab:red", linewidth=0.5, alpha=0.6, linestyle=style)
        for node in np.asarray(plan.nodes)[1:]:
            if node > 0:
                style = duty_style(duty[node])
                ax.plot(arcs[node][:, 0], arcs[node][:, 1], color="tab:blue", linewidth=2.5, linestyle=style)
        handles = duty_legend(duty[1:count], color="0.3")
        if handles:  # duty-cycled edges are dashed, straight ones dotted
            ax.legend(handles=handles, loc="best", fontsize=8)
    x, y, angle = np.asarray(tree.canonical[0])[:3]
    ax.plot(x, y, "bo")
    ax.plot([x, x + 3 * np.cos(angle)], [y, y + 3 * np.sin(angle)], "r--", linewidth=1.5)
    status = f"found, reach time {float(plan.reach_time):g} s" if bool(plan.found) else "not found"
    ax.set(
        title=f"RRT in canonical space: {count} nodes, {int(tree.drawn)} samples; {status}",
        xlabel="x_c (cm)",
        ylabel="y_c (cm)",
        aspect="equal",
    )
    return fig


def save_plan(plan, problem, edges, path, directory, *, period: float = 12.0, prefix: str = "") -> list[Path]:
    """Write `tree.png`, `snapshots.png` (every `period` s from the entry to the reach time,
    the thesis's 0, 12, 24, 36, 48 s…) and `insertion.gif` into `directory`.

    Args:
        plan: the `Plan` from `needlejax.plan`.
        problem: its `PlanningProblem`.
        edges: the tree's edges (`needlejax.planning.edge_paths`).
        path: the plan's path (`needlejax.planning.plan_path`), or `None` when none was found.
        directory: where to write; created if missing.
        period: time between snapshots, s.
        prefix: put before every file name.

    Returns:
        The paths written.
    """
    t0 = float(problem.entry_time)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tree = directory / f"{prefix}tree.png"
    fig = tree_figure(plan, problem, edges)
    fig.savefig(tree, dpi=110)
    plt.close(fig)
    end = float(plan.reach_time) if bool(plan.found) else t0 + 4 * period
    pauses = pause_intervals(plan.segments(), t0)
    space, entry = problem.workspace, problem.entry
    motion = save_motion(
        path, problem.tissue, space, t0, end, pauses, directory, period=period, entry=entry, prefix=prefix
    )
    return [tree, *motion]
