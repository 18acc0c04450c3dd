"""Figures of a 3D plan (mplot3d, equal aspect, in the style of `plotting.spatial`): the tree
in canonical space, the plan in both spaces, snapshots in real space and an animation, with
the obstacles and the target where the tissue has moved them."""

from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from ... import needle_body
from .._common import axes_3d, duty_legend, duty_style, save_figures, write_gif
from ..spatial import _equal_aspect, _scene, _valid, tip_trace

_body = eqx.filter_jit(needle_body)  # one compilation for every snapshot and frame


class _Trace(NamedTuple):
    """A re-simulated plan as `tip_trace` reads it: times, tip positions in both spaces,
    and each point's control (its duty cycle draws the line style)."""

    t: np.ndarray
    position: np.ndarray
    real_position: np.ndarray
    valid: np.ndarray
    control: Any


@eqx.filter_jit
def _real_positions(psi, position, t):
    return jax.vmap(psi)(position, t)


def _trace(path, psi) -> _Trace:
    real = _real_positions(psi, path.position, path.t)
    return _Trace(*(np.asarray(a) for a in (path.t, path.position, real, path.valid)), path.control)


def _box_edges(bounds, density: int = 12) -> np.ndarray:
    """The box's twelve edges, `(12, density, 3)` points."""
    low, high = np.asarray(bounds[:3]), np.asarray(bounds[3:])
    corners = np.array([[(high if (k >> i) & 1 else low)[i] for i in range(3)] for k in range(8)])
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    s = np.linspace(0.0, 1.0, density)[:, None]
    return np.stack([corners[a] + s * (corners[b] - corners[a]) for a, b in pairs])


def _moved(psi, points: np.ndarray, times) -> np.ndarray:
    """`psi(p, t)` of every point at every time: `(len(times),) + points.shape`."""
    flat = jnp.asarray(points.reshape(-1, 3))
    moved = jax.vmap(lambda t: jax.vmap(lambda p: psi(p, t))(flat))(jnp.asarray(times, dtype=flat.dtype))
    return np.asarray(moved).reshape((len(times),) + points.shape)


def _moving_scene(psi, space, times):
    """The workspace's target and obstacles (`spatial._scene`), and their wireframes and the
    box's edges in real space at each time: `(scene, grids, boxes)`."""
    scene = _scene(space)
    grids = [_moved(psi, grid, times) for grid, _, _ in scene]
    return scene, grids, _moved(psi, _box_edges(np.asarray(space.bounds)), times)


def _draw_scene(ax, scene, grids, box=None) -> list:
    """Wireframes of the target and obstacles (`grids`, one per `scene` item) and the box's
    edges; returns the artists."""
    artists, labelled = [], set()
    for (_, colour, label), grid in zip(scene, grids, strict=True):
        name = None if label in labelled else label
        labelled.add(label)
        width = 1.0 if grid.shape[0] == 1 else 0.4  # a contour line (one row) heavier than a mesh
        artists.append(
            ax.plot_wireframe(*np.moveaxis(grid, -1, 0), color=colour, linewidth=width, alpha=0.6, label=name)
        )
    if box is not None:
        for k, edge in enumerate(box):
            artists += ax.plot(*edge.T, color="0.6", linewidth=0.6, label="bounds" if k == 0 else None)
    return artists


def tree_figure(plan, problem, edges) -> Figure:
    """The tree in canonical space, each edge the arc the planner propagated, the plan
    highlighted, with the box, the obstacles and the target ball.

    Args:
        plan: the `Plan` from `needlejax.plan` on a 3D problem.
        problem: its `PlanningProblem`.
        edges: the tree's edges (`needlejax.planning.edge_paths`).

    Returns:
        The figure.
    """
    tree = plan.tree
    count = int(tree.count)
    scene = _scene(problem.workspace)
    box = _box_edges(np.asarray(problem.workspace.bounds))
    fig = plt.figure(figsize=(7.5, 7))
    ax = axes_3d(fig)
    _draw_scene(ax, scene, [grid for grid, _, _ in scene], box)
    arcs = np.asarray(edges.position)
    duty = np.asarray(tree.duty)
    styles = np.array([duty_style(u) for u in duty[:count]])
    for style in dict.fromkeys(styles[1:]):  # one line a style, the arcs apart by NaN gaps:
        # thousands of 3D lines take seconds to draw
        picked = arcs[1:count][styles[1:] == style]
        gaps = np.full((picked.shape[0], 1, 3), np.nan)
        joined = np.concatenate([picked, gaps], axis=1).reshape(-1, 3)
        label = "tree" if style == "-" or "-" not in styles[1:] else None
        ax.plot(*joined.T, color="tab:red", linewidth=0.4, alpha=0.5, linestyle=style, label=label)
    path_nodes = [n for n in np.asarray(plan.nodes)[1:] if n > 0]
    named = next((n for n in path_nodes if styles[n] == "-"), path_nodes[0] if path_nodes else None)
    for node in path_nodes:  # a solid arc names the plan
        label = "plan" if node == named else None
        ax.plot(*arcs[node].T, color="tab:blue", linewidth=2.5, linestyle=styles[node], label=label)
    entry = np.asarray(tree.canonical[0])
    ax.scatter(*entry[:3], color="C0", s=30, label="entry", depthshade=False)
    ax.quiver(*entry[:3], *(3 * entry[3:6] / np.linalg.norm(entry[3:6])), color="r", linewidth=1.2)
    _equal_aspect(ax, box)
    status = f"found, reach time {float(plan.reach_time):.4g} s" if bool(plan.found) else "not found"
    ax.set_title(f"RRT in canonical space: {count} nodes, {int(tree.drawn)} samples; {status}", fontsize=10)
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles + duty_legend(duty[1:count], color="0.3"), loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def plan_figure(path, psi, space) -> Figure:
    """A plan's tip trace in canonical and real space side by side (`spatial.tip_trace`), the
    target and obstacles drawn in real space where the tissue has moved them at the end.

    Args:
        path: the plan re-simulated, a `TipPath` (`simulate_path`).
        psi: the tissue map.
        space: the `SpatialWorkspace`.

    Returns:
        The figure.
    """
    return tip_trace(_trace(path, psi), psi=psi, space=space)


def snapshots_figure(trajectory, psi, space, times) -> Figure:
    """The needle body and the workspace in real space at several times, one panel each: the
    obstacles and the target where the tissue has moved them then.

    Args:
        trajectory: the plan re-simulated (a `TipPath`), or `None` (the workspace alone).
        psi: the tissue map.
        space: the `SpatialWorkspace`.
        times: the snapshot times, s.

    Returns:
        The figure.
    """
    scene, grids, boxes = _moving_scene(psi, space, times)
    fig = plt.figure(figsize=(4.2 * len(times), 4.6))
    for k, at in enumerate(times):
        ax = axes_3d(fig, 1, len(times), k + 1)
        _draw_scene(ax, scene, [g[k] for g in grids], boxes[k])
        if trajectory is not None:
            points, inserted = (np.asarray(a) for a in _body(psi, trajectory, at))
            body = points[inserted]
            if len(body):
                ax.plot(*body.T, color="k", linewidth=2.2, label="needle")
                ax.scatter(*body[-1], color="C3", s=18, label="tip", depthshade=False)
        _equal_aspect(ax, boxes)
        ax.set_title(f"t = {at:.3g} s", fontsize=10)
        if k == 0:
            ax.legend(loc="upper left", fontsize=7)
    what = "the plan" if trajectory is not None else "no plan found: the workspace"
    fig.suptitle(f"{what} in real space, obstacles and target where the tissue has moved them")
    fig.tight_layout()
    return fig


def _animation(trajectory, psi, space, t0: float, end: float, frames: int = 40):
    """The insertion in real space, frame by frame: the workspace moving with the tissue, the
    needle body and its tip.

    Args:
        trajectory: the plan re-simulated (a `TipPath`), or `None` (the workspace alone).
        psi: the tissue map.
        space: the `SpatialWorkspace`.
        t0: the first time, s.
        end: the last time, s.
        frames: how many frames, evenly spaced in time.

    Returns:
        `(figure, update, frames)` for `write_gif`: `update(k)` moves the artists to frame
        `k` and returns them.
    """
    times = np.linspace(t0, end, frames)
    scene, grids, boxes = _moving_scene(psi, space, times)
    bodies = None
    if trajectory is not None:
        bodies = [tuple(np.asarray(a) for a in _body(psi, trajectory, at)) for at in times]
    fig = plt.figure(figsize=(6.5, 6.5))
    ax = axes_3d(fig)
    _equal_aspect(ax, boxes)
    (body,) = ax.plot([], [], [], color="k", linewidth=2.2, label="needle")
    (tip,) = ax.plot([], [], [], "o", color="C3", markersize=5, label="tip")
    stamp = ax.text2D(0.02, 0.95, "", transform=ax.transAxes)
    ax.set_title("the plan in real space" if trajectory is not None else "no plan found: the workspace in real space")
    drawn: list = []

    def update(k):
        for artist in drawn:
            artist.remove()
        drawn[:] = _draw_scene(ax, scene, [g[k] for g in grids], boxes[k])
        if bodies is not None:
            shown = bodies[k][0][bodies[k][1]]
            body.set_data_3d(*shown.T)
            tip.set_data_3d(*shown[-1:].T)
        stamp.set_text(f"t = {times[k]:.2f} s")
        return [*drawn, body, tip, stamp]

    update(0)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig, update, frames


def save_plan(plan, problem, edges, path, directory, *, prefix: str = "", snapshots: int = 4) -> list[Path]:
    """Write a 3D plan's figures (what `plan --out` writes in 3D): `tree.png`, `plan.png`
    (the plan's tip trace in both spaces, the workspace drawn where the tissue has moved it
    at the reach time), `snapshots.png` and `insertion.gif`.

    Args:
        plan: the `Plan`.
        problem: its `PlanningProblem`.
        edges: the tree's edges (`needlejax.planning.edge_paths`).
        path: the plan re-simulated, a `TipPath` (`simulate_path` of
            `plan.controls_used(needle)`), or `None` when nothing was found (no `plan.png`;
            the workspace moves alone).
        directory: where to write; created if missing.
        prefix: put before every file name.
        snapshots: how many snapshot panels, evenly spaced from the entry to the end.

    Returns:
        The paths written.
    """
    directory = Path(directory)
    t0 = float(problem.entry_time)
    end = float(_valid(path, path.t)[-1]) if path is not None else t0 + 12.0
    figures = {"tree": tree_figure(plan, problem, edges)}
    if path is not None:
        figures["plan"] = plan_figure(path, problem.tissue, problem.workspace)
    figures["snapshots"] = snapshots_figure(path, problem.tissue, problem.workspace, np.linspace(t0, end, snapshots))
    written = save_figures(figures, directory, prefix=prefix)
    fig, update, frames = _animation(path, problem.tissue, problem.workspace, t0, end)
    written.append(write_gif(fig, update, frames, directory / f"{prefix}insertion.gif"))
    plt.close(fig)
    return written
