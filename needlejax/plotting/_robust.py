"""Figures of an insertion under uncertainty (`needlejax robust`): the fan of sampled needles
coloured by outcome, in canonical space (where the geometry judged them) and in real space,
and the histogram of their final distance to the target, stacked by outcome."""

from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .. import OUTCOMES
from .._geometry import FAR, real_outline
from ._common import axes_3d, save_figures
from ._plans.planar import _draw_workspace, _ring
from .spatial import _equal_aspect, _scene

COLOURS = {
    "success": "tab:blue", "obstacle": "tab:red", "bounds": "tab:orange", "singular_map": "tab:purple", "missed": "0.45",
}  # fmt: skip
"""Each outcome's colour."""


def _label(name: str, count: int, total: int) -> str:
    return f"{name.replace('_', ' ')}: {count} of {total}"


def _lines(ax, points, outcome, dims: int) -> None:
    """The polylines, one line per outcome (apart by NaN gaps: thousands of lines draw slowly)."""
    total = len(outcome)
    for index, name in enumerate(OUTCOMES):
        picked = points[outcome == index]
        if not len(picked):
            continue
        gaps = np.full((picked.shape[0], 1, dims), np.nan)
        joined = np.concatenate([picked, gaps], axis=1).reshape(-1, dims)
        ax.plot(*joined.T, color=COLOURS[name], linewidth=0.6, alpha=0.45, label=_label(name, len(picked), total))


def _planar_real_rings(psi, space, t):
    """The bounds, the target and the obstacles as the map puts them at `t`: `(ring, kind)`."""
    xmin, ymin, xmax, ymax = np.asarray(space.bounds)
    rings = [(np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]]), "bounds")]
    rings.append((_ring(space.target.vertices[0]), "target"))
    rings += [(_ring(v), "obstacle") for v in np.asarray(space.obstacles.vertices) if np.all(np.abs(v) < FAR)]
    return [(np.asarray(real_outline(psi, jnp.asarray(ring), t, density=16)), kind) for ring, kind in rings]


def fan_figure(paths, psi, space, nominal_time: float) -> Figure:
    """The sampled needles' tip traces in canonical and real space side by side, coloured by
    outcome. In canonical space the bounds, obstacles and target are where every sample was
    judged; in real space they are drawn where the nominal map puts them at `nominal_time`
    (each sample's trace is mapped by its own, perturbed, map).

    Args:
        paths: the `SampledPaths` of `p_success(..., paths=M)`.
        psi: the nominal tissue map.
        space: the workspace (`Workspace` or `SpatialWorkspace`).
        nominal_time: when to draw the real-space geometry, s (the nominal insertion's end).

    Returns:
        The figure.
    """
    canonical, real = np.asarray(paths.canonical), np.asarray(paths.real)
    outcome = np.asarray(paths.outcome)
    dims = canonical.shape[-1]
    scene = _scene(space) if dims == 3 else []
    fig = plt.figure(figsize=(12, 5.4))
    at = f"nominal map at t = {nominal_time:.3g} s"
    for column, (title, points) in enumerate((("canonical space", canonical), ("real space", real))):
        ax = axes_3d(fig, 1, 2, column + 1) if dims == 3 else fig.add_subplot(1, 2, column + 1)
        _lines(ax, points, outcome, dims)
        if dims == 2:
            if column == 0:
                _draw_workspace(ax, space)
            else:
                for ring, kind in _planar_real_rings(psi, space, nominal_time):
                    style = {"bounds": ("0.5", "-"), "target": ("g", "--"), "obstacle": ("0.35", "-")}[kind]
                    ax.plot(*ring.T, color=style[0], linestyle=style[1], linewidth=1.2)
            ax.plot([], [], color="0.35", linewidth=3, label="obstacles" + ("" if column == 0 else f" ({at})"))
            ax.plot([], [], "g--", label="target" + ("" if column == 0 else f" ({at})"))
            ax.set_aspect("equal")
            ax.set_xlabel("x (cm)")
            ax.set_ylabel("y (cm)")
        else:
            grids, labelled = [], set()
            for grid, colour, label in scene:
                if column == 1:
                    flat = jax.vmap(lambda p: psi(p, nominal_time))(jnp.asarray(grid.reshape(-1, 3)))
                    grid = np.asarray(flat).reshape(grid.shape)
                name = None if label in labelled else (label if column == 0 else f"{label} ({at})")
                labelled.add(label)
                ax.plot_wireframe(*np.moveaxis(grid, -1, 0), color=colour, linewidth=0.4, alpha=0.5, label=name)
                grids.append(grid)
            _equal_aspect(ax, points.reshape(-1, 3), *grids)
        ax.set_title(title)
        ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(f"{len(outcome)} sampled needles by outcome")
    fig.tight_layout()
    return fig


def distance_figure(estimate, target_radius: float | None = None) -> Figure:
    """The histogram of every sample's final distance to the target's centre, stacked by
    outcome.

    Args:
        estimate: the `SuccessEstimate`.
        target_radius: the target ball's radius, cm, drawn as a line (3D), or `None`.

    Returns:
        The figure.
    """
    distance, outcome = np.asarray(estimate.final_distance), np.asarray(estimate.outcome)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    finite = distance[np.isfinite(distance)]
    bins = np.linspace(0.0, max(float(finite.max()) if finite.size else 1.0, 1e-6), 51)
    present = [(name, distance[outcome == i]) for i, name in enumerate(OUTCOMES) if np.any(outcome == i)]
    ax.hist(
        [values for _, values in present], bins=bins, stacked=True,
        color=[COLOURS[name] for name, _ in present],
        label=[_label(name, len(values), len(outcome)) for name, values in present],
    )  # fmt: skip
    if target_radius is not None:
        ax.axvline(target_radius, color="g", linestyle="--", label=f"target radius {target_radius:.3g} cm")
    lo, hi = estimate.ci
    ax.set_title(f"P(success) = {estimate.p_success:.4f}  (95 % CI {lo:.4f}–{hi:.4f}, {estimate.samples} samples)")
    ax.set_xlabel("final distance from the tip to the target's centre, canonical (cm)")
    ax.set_ylabel("samples")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def save_robust(estimate, psi, space, nominal_time: float, directory: str | Path) -> list[Path]:
    """Write `robust_paths.png` (`fan_figure`, when the estimate kept paths) and
    `robust_distance.png` (`distance_figure`).

    Args:
        estimate: the `SuccessEstimate`.
        psi: the nominal tissue map.
        space: the workspace.
        nominal_time: when to draw the real-space geometry, s.
        directory: where to write.

    Returns:
        The paths written.
    """
    radius = float(space.target.radius) if hasattr(space.target, "radius") else None
    figures = {}
    if estimate.paths is not None:
        figures["robust_paths"] = fan_figure(estimate.paths, psi, space, nominal_time)
    figures["robust_distance"] = distance_figure(estimate, radius)
    return save_figures(figures, directory)
