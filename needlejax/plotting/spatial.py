"""Pictures of a 3D insertion (matplotlib's mplot3d): the tip trace in both spaces, the needle
body at chosen times, curvature and torsion against time, and an animation of the insertion
with the tissue drawn as a moving lattice of points. `plotting.planar` has the same names for
a planar rollout.

Every 3D axis has equal aspect, so that a circle looks like one.
"""

from pathlib import Path

import contourpy
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .. import AbstractNeedle, SpatialWorkspace, needle_body, spatial
from .._custom_types import TissueMap
from ._common import (
    axes_3d,
    below_axes,
    duty_legend,
    duty_runs,
    duty_style,
    insertion_length_figure,
    pauses,
    sampled_field,
    save_figures,
    write_gif,
)

__all__ = [
    "animated", "body_figure", "curvature_figure", "insertion_length_figure", "lattice", "pauses", "save_simulation",
    "tip_trace",
]  # fmt: skip

Trajectory = spatial.Trajectory


def _equal_aspect(ax, *clouds) -> None:
    """Equal scale on the three axes around every point of `clouds`."""
    points = np.vstack([np.asarray(c).reshape(-1, 3) for c in clouds])
    low, high = points.min(axis=0), points.max(axis=0)
    centre, half = (low + high) / 2, max(float((high - low).max()) / 2, 1e-3) * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_zlabel("z (cm)")


def _valid(trajectory: Trajectory, values) -> np.ndarray:
    return np.asarray(values)[np.asarray(trajectory.valid)]


def _sphere_grid(center, radius, count: int = 16) -> np.ndarray:
    """A sphere's wireframe, `(count // 2 + 1, count + 1, 3)` points."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, count + 1), np.linspace(0, np.pi, count // 2 + 1))
    return np.asarray(center) + radius * np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)


def _tube_grid(a, b, radius, count: int = 16) -> np.ndarray:
    """A capsule's tube (its axis a–b, its radius), `(9, count + 1, 3)` points."""
    a, b = np.asarray(a), np.asarray(b)
    axis = (b - a) / np.linalg.norm(b - a)
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = np.cross(axis, helper) / np.linalg.norm(np.cross(axis, helper))
    e2 = np.cross(axis, e1)
    s, u = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 2 * np.pi, count + 1), indexing="ij")
    ring = radius * (np.cos(u)[..., None] * e1 + np.sin(u)[..., None] * e2)
    return a + s[..., None] * (b - a) + ring


def _level_set(space, field, slices: int = 5) -> list[np.ndarray]:
    """The zero level set of a field over a workspace, as its contour lines in planes of
    constant x, of constant y and of constant z: `slices` spread through the bounds (a tube
    along one axis shows in the planes across it) and the three through the target's
    centre; each line a one-row grid `(1, m, 3)`."""
    axes, values = sampled_field(space, field, count=49)
    center = np.asarray(space.target_center(), dtype=float)
    lines = []
    for normal in range(3):
        u, v = [a for a in range(3) if a != normal]
        spread = np.linspace(0, len(axes[normal]) - 1, slices + 2).round().astype(int)[1:-1]
        through = np.argmin(np.abs(axes[normal] - center[normal]))
        for k in sorted({*spread.tolist(), int(through)}):
            plane = np.take(values, k, axis=normal)  # indexed (u, v)
            for line in contourpy.contour_generator(axes[u], axes[v], plane.T).lines(0.0):
                points = np.empty((len(line), 3))
                points[:, u], points[:, v], points[:, normal] = line[:, 0], line[:, 1], axes[normal][k]
                lines.append(points[None])
    return lines


def _scene(space) -> list[tuple[np.ndarray, str, str]]:
    """`(grid, colour, label)` for the target ball and every obstacle (padding left out); for
    a workspace kind the figures do not know, the zero contours of its `target_depth` and
    `signed_distance` in a few sections across each axis."""
    if not isinstance(space, SpatialWorkspace):
        items = [(line, "C2", "target") for line in _level_set(space, jax.vmap(space.target_depth))]
        return items + [(line, "0.35", "obstacle") for line in _level_set(space, space.signed_distance)]
    items = [(_sphere_grid(space.target.center, float(space.target.radius)), "C2", "target")]
    spheres, capsules = space.obstacles
    for center, radius in zip(np.asarray(spheres.center), np.asarray(spheres.radius), strict=True):
        if radius > 0:
            items.append((_sphere_grid(center, float(radius)), "0.35", "obstacle"))
    for a, b, radius in zip(np.asarray(capsules.a), np.asarray(capsules.b), np.asarray(capsules.radius), strict=True):
        if radius > 0:
            items.append((_tube_grid(a, b, float(radius)), "0.35", "obstacle"))
    return items


def tip_trace(trajectory: Trajectory, *, psi: TissueMap | None = None, space=None) -> Figure:
    """The tip trace in canonical and real space, side by side, start and end marked; with a
    `SpatialWorkspace`, its target ball and obstacles as wireframes, in real space where the
    tissue has moved them at the trace's last time.

    Args:
        trajectory: a `Trajectory` from `simulate`.
        psi: its tissue map (needed with `space`).
        space: a `SpatialWorkspace`, or `None`.

    Returns:
        The figure.

    Raises:
        ValueError: for a `space` without `psi`.
    """
    if space is not None and psi is None:
        raise ValueError("tip_trace: a space needs its tissue map, psi, to be drawn in real space")
    scene = [] if space is None else _scene(space)
    end = float(np.asarray(trajectory.t)[np.asarray(trajectory.valid)][-1])
    fig = plt.figure(figsize=(11, 5.2))
    for column, (title, points) in enumerate(
        (("canonical space", trajectory.position), ("real space", trajectory.real_position))
    ):
        ax = axes_3d(fig, 1, 2, column + 1)
        xyz = _valid(trajectory, points)
        runs = duty_runs(trajectory.control, len(xyz))
        named = next((k for k, run in enumerate(runs) if run[2] == 0), 0)  # a solid run names the trace
        for k, (first, last, duty) in enumerate(runs):
            # Duty-cycled segments dashed, straight ones dotted (`duty_style`).
            label = "tip trace" if k == named else None
            ax.plot(*xyz[first : last + 1].T, color="C0", linewidth=1.6, linestyle=duty_style(duty), label=label)
        ax.scatter(*xyz[0], color="C2", s=30, label="entry", depthshade=False)
        ax.scatter(*xyz[-1], color="C3", s=30, label="end", depthshade=False)
        grids, labelled = [], set()
        for grid, colour, label in scene:
            if column == 1:  # where the tissue has moved it at the end
                flat = jax.vmap(lambda p: psi(p, end))(jnp.asarray(grid.reshape(-1, 3)))
                grid = np.asarray(flat).reshape(grid.shape)
            name = None if label in labelled else (label if column == 0 else f"{label} at t = {end:.3g} s")
            labelled.add(label)
            ax.plot_wireframe(*np.moveaxis(grid, -1, 0), color=colour, linewidth=0.4, alpha=0.6, label=name)
            grids.append(grid)
        _equal_aspect(ax, xyz, *grids)
        ax.set_title(title)
        handles, _ = ax.get_legend_handles_labels()
        ax.legend(handles=handles + duty_legend([u for *_, u in runs], color="C0"), loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def body_figure(trajectory: Trajectory, psi: TissueMap, t=None) -> Figure:
    """The needle body in real space at chosen times (with the thesis's compensation it stays
    where it is in the tissue), and the real tip trace.

    Args:
        trajectory: a `Trajectory` from `simulate`.
        psi: its tissue map.
        t: a time or several, s (default: a quarter, half, three quarters and the end).

    Returns:
        The figure.
    """
    saved = np.asarray(trajectory.t)
    times = np.quantile(saved, [0.25, 0.5, 0.75, 1.0]) if t is None else np.atleast_1d(np.asarray(t, dtype=float))
    fig = plt.figure(figsize=(6.5, 6))
    ax = axes_3d(fig)
    trace = _valid(trajectory, trajectory.real_position)
    ax.plot(*trace.T, color="0.6", linewidth=1, linestyle="--", label="real tip trace")
    bodies = []
    for k, at in enumerate(times):
        points, inserted = (np.asarray(a) for a in needle_body(psi, trajectory, at))
        body = points[inserted]
        bodies.append(body)
        ax.plot(*body.T, color=plt.cm.viridis(k / max(len(times) - 1, 1)), linewidth=2.2, label=f"body at {at:.3g} s")
    _equal_aspect(ax, trace, *bodies)
    ax.set_title("the needle body in real space")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def _robust_limits(ax, values) -> None:
    """y limits from the 1st to the 99th percentile: torsion is singular where a trace runs
    straight for an instant, and one spike would flatten the rest."""
    low, high = np.percentile(values, [1, 99])
    pad = 0.1 * max(high - low, 1e-6)
    ax.set_ylim(low - pad, high + pad)


def curvature_figure(trajectory: Trajectory, curvature: float | None = None) -> Figure:
    """Curvature and torsion of the tip trace against time: canonical (left) and real (right)
    each on its own scale; pauses shaded.

    Args:
        trajectory: a `Trajectory` from `simulate`.
        curvature: the needle's `κ`, 1/cm, drawn as a reference line (optional).

    Returns:
        The figure.
    """
    t = _valid(trajectory, trajectory.t)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    columns = (
        ("canonical", trajectory.canonical_curvature, trajectory.canonical_torsion, "C0"),
        ("real", trajectory.real_curvature, trajectory.real_torsion, "C1"),
    )
    intervals = pauses(trajectory)
    for column, (space, kappa, tau, color) in enumerate(columns):
        top, bottom = axes[0, column], axes[1, column]
        top.plot(t, _valid(trajectory, kappa), color=color, label=f"{space} trace")
        if curvature is not None:
            top.axhline(curvature, color="0.4", linewidth=0.9, linestyle=":", label="needle κ")
        torsion = _valid(trajectory, tau)
        bottom.plot(t, torsion, color=color)
        _robust_limits(bottom, torsion)
        top.set_title(f"{space} space")
        top.set_ylabel("curvature (1/cm)")
        bottom.set_ylabel("torsion (1/cm)")
        bottom.set_xlabel("time (s)")
        for ax in (top, bottom):
            for k, (start, end) in enumerate(intervals):
                ax.axvspan(start, end, color="0.85", label="pause" if ax is top and k == 0 else None)
            ax.grid(alpha=0.3)
        top.legend(fontsize=8, loc="upper right")
    fig.suptitle("the tip trace: curvature and torsion")
    fig.tight_layout()
    return fig


def lattice(trajectory: Trajectory, count: int = 6) -> np.ndarray:
    """A lattice of canonical tissue points around the insertion: `count³` points on the box
    around the canonical trace, grown by a fifth on every side.

    Args:
        trajectory: a `Trajectory`.
        count: points per axis.

    Returns:
        The points, `(count³, 3)`, cm.
    """
    xyz = _valid(trajectory, trajectory.position)
    low, high = xyz.min(axis=0), xyz.max(axis=0)
    pad = np.maximum(0.2 * (high - low), 0.5)
    axes = [np.linspace(lo, hi, count) for lo, hi in zip(low - pad, high + pad, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def animated(path, psi: TissueMap, *, t0=None, end=None, frames: int = 40, lattice_points: int = 6):
    """The insertion in real space, frame by frame: the tissue lattice moving with `psi`, the
    needle body and its tip (`plotting.planar.animated` is the same for a planar insertion).

    Args:
        path: the insertion's `Trajectory` (from `simulate`) or `TipPath`.
        psi: its tissue map.
        t0: the first time, s (default the path's first).
        end: the last time, s (default the path's last).
        frames: how many frames, evenly spaced in time.
        lattice_points: lattice points per axis.

    Returns:
        `(figure, update, frames)` for `write_gif` (or matplotlib's `FuncAnimation`):
        `update(k)` moves the artists to frame `k` and returns them.
    """
    t = _valid(path, path.t)
    times = np.linspace(t[0] if t0 is None else t0, t[-1] if end is None else end, frames)
    points = jnp.asarray(lattice(path, lattice_points))
    tissue = np.asarray(jax.vmap(lambda at: jax.vmap(lambda p: psi(p, at))(points))(jnp.asarray(times)))
    bodies = [tuple(np.asarray(a) for a in needle_body(psi, path, at)) for at in times]
    fig = plt.figure(figsize=(6.5, 6.5))
    ax = axes_3d(fig)
    _equal_aspect(ax, tissue, *(b[0][b[1]] for b in bodies))
    cloud = ax.scatter(*tissue[0].T, s=6, color="0.55", alpha=0.6, label="tissue", depthshade=False)
    (body,) = ax.plot([], [], [], color="k", linewidth=2.2, label="needle")
    (tip,) = ax.plot([], [], [], "o", color="C3", markersize=5, label="tip")
    stamp = ax.text2D(0.02, 0.95, "", transform=ax.transAxes)
    ax.set_title("the insertion in real space")
    below_axes(fig, ax)

    def update(k):
        cloud._offsets3d = tuple(tissue[k].T)
        shown = bodies[k][0][bodies[k][1]]
        body.set_data_3d(*shown.T)
        tip.set_data_3d(*shown[-1:].T)
        stamp.set_text(f"t = {times[k]:.2f} s")
        return [cloud, body, tip, stamp]

    update(0)
    return fig, update, frames


def save_simulation(trajectory: Trajectory, psi: TissueMap, needle: AbstractNeedle, directory: str | Path, *,
                    prefix: str = "", space=None) -> list[Path]:  # fmt: skip
    """Write a 3D rollout's figures and animation (what `simulate --out` writes in 3D):
    `tip_trace.png`, `needle_body.png`, `curvature_torsion.png`, `insertion.gif`.

    Args:
        trajectory: a `Trajectory` from `simulate`.
        psi: its tissue map.
        needle: its needle (its curvature is drawn for reference).
        directory: where to write; created if missing.
        prefix: put before every file name.
        space: a `SpatialWorkspace` whose target and obstacles the tip trace draws, or `None`.

    Returns:
        The paths written.
    """
    figures = {
        "tip_trace": tip_trace(trajectory, psi=psi, space=space),
        "needle_body": body_figure(trajectory, psi),
        "curvature_torsion": curvature_figure(trajectory, float(needle.curvature)),
    }
    written = save_figures(figures, directory, prefix=prefix)
    fig, update, frames = animated(trajectory, psi)
    written.append(write_gif(fig, update, frames, Path(directory) / f"{prefix}insertion.gif"))
    plt.close(fig)
    return written
