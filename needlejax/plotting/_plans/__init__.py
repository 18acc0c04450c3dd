"""Figures of a plan, the planar (`planar.py`) and the 3D (`spatial.py`) under the same
names: each function here asks the workspace its dimension and draws with that family."""

from pathlib import Path

from matplotlib.figure import Figure

from .. import _scene
from . import planar, spatial


def _family(space, function: str):
    """The module that draws plans in the workspace's dimension."""
    dimension = getattr(space, "dimension", None)
    if dimension not in (2, 3):
        raise ValueError(f"plotting.{function}: a workspace of 2 or 3 dimensions, got {type(space).__name__}")
    return planar if dimension == 2 else spatial


def _dimension_of(path) -> int | None:
    """The dimension of a path's tip positions, or `None` without a path."""
    position = getattr(path, "position", None)
    return None if position is None else position.shape[-1]


def tree_figure(plan, problem, edges) -> Figure:
    """The tree in canonical space, each edge drawn as the arc the needle follows (the
    planner's own propagation), and the plan highlighted (thesis figs 4.1, 4.3, 4.5–4.7,
    4.9, 4.10), with the bounds, the obstacles and the target; in the plane or in 3D, as the
    problem's workspace is.

    Args:
        plan: the `Plan` from `needlejax.plan`.
        problem: its `PlanningProblem`.
        edges: the tree's edges, `needlejax.planning.edge_paths(plan.tree, problem, config=config)`.

    Returns:
        The matplotlib `Figure`.
    """
    return _family(problem.workspace, "tree_figure").tree_figure(plan, problem, edges)


def plan_figure(path, psi, space) -> Figure:
    """A 3D plan's tip trace in canonical and real space side by side (`spatial.tip_trace`),
    the target and obstacles drawn in real space where the tissue has moved them at the end.

    Args:
        path: the plan re-simulated, a `TipPath` (`simulate_path`).
        psi: the tissue map.
        space: the 3D workspace.

    Returns:
        The figure.

    Raises:
        ValueError: for a planar workspace (a planar plan's figures are `snapshots_figure`
            and `insertion_animation`).
    """
    if _family(space, "plan_figure") is planar:
        raise ValueError(
            "plotting.plan_figure draws a 3D plan's tip trace; a planar plan's figures are "
            "snapshots_figure and insertion_animation"
        )
    return spatial.plan_figure(path, psi, space)


def snapshots_figure(path, psi, space, times, pauses=(), entry=None) -> Figure:
    """The plan in real space at several times, one panel each, the workspace where the
    tissue has moved it then: in the plane the tissue as a grid of crosses, the needle body
    and its entry; in 3D the needle body and the obstacles' and target's wireframes.

    Args:
        path: the plan re-simulated (a `TipPath`), or `None` (the workspace alone).
        psi: the tissue map.
        space: the workspace, or `None` (planar only: the tissue and the needle alone).
        times: the snapshot times, s.
        pauses: `(start, end)` of each bevel-rotation pause, s (planar: marked in the titles).
        entry: the canonical entry state (planar: the entry point is marked), or `None`.

    Returns:
        The figure.
    """
    if space is None and _dimension_of(path) != 3:  # the planar scene draws no workspace
        return _scene.snapshots_figure(path, psi, space, times, pauses, entry)
    if _family(space, "snapshots_figure") is spatial:
        return spatial.snapshots_figure(path, psi, space, times)
    return _scene.snapshots_figure(path, psi, space, times, pauses, entry)


def save_plan(
    plan, problem, edges, path, directory, *, prefix: str = "", period: float = 12.0, snapshots: int = 4
) -> list[Path]:
    """Write a plan's figures into `directory`, what `plan --out` writes: `tree.png`,
    `snapshots.png` and `insertion.gif`; in 3D also `plan.png` (the tip trace in both
    spaces).

    Args:
        plan: the `Plan` from `needlejax.plan`.
        problem: its `PlanningProblem`.
        edges: the tree's edges (`needlejax.planning.edge_paths`).
        path: the plan's path (`needlejax.planning.plan_path` in the plane, the re-simulated
            `TipPath` in 3D), or `None` when none was found.
        directory: where to write; created if missing.
        prefix: put before every file name.
        period: in the plane, the time between snapshots, s (the thesis's 0, 12, 24 s…).
        snapshots: in 3D, how many snapshot panels, evenly spaced from the entry to the end.

    Returns:
        The paths written.
    """
    if _family(problem.workspace, "save_plan") is spatial:
        return spatial.save_plan(plan, problem, edges, path, directory, prefix=prefix, snapshots=snapshots)
    return planar.save_plan(plan, problem, edges, path, directory, period=period, prefix=prefix)
