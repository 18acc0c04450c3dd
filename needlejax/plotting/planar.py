"""Figures of a planar rollout (thesis Chapter 3): the tip trace, its coordinates, angle and
curvature, the needle body and the insertion length. `plotting.spatial` has the same names
for a 3D rollout."""

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .. import AbstractNeedle, Trajectory, needle_body
from .._custom_types import TissueMap
from ._common import insertion_length_figure, pauses, save_figures, shade_pauses
from ._scene import animated, insertion_animation, snapshots_figure

__all__ = [
    "animated", "body_figure", "curvature_figure", "insertion_animation", "insertion_length_figure", "pauses",
    "save_simulation", "snapshots_figure", "tip_coordinates", "tip_trace",
]  # fmt: skip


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


def tip_coordinates(trajectory: Trajectory) -> Figure:
    """The tip's x and y against time in both spaces (thesis fig 3.18).

    Args:
        trajectory: a `Trajectory` from `simulate`.

    Returns:
        The `Figure`.
    """
    valid = np.asarray(trajectory.valid)
    t = np.asarray(trajectory.t)[valid]
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, index, name in zip(axes, (0, 1), ("x", "y"), strict=True):
        ax.plot(t, np.asarray(trajectory.canonical)[valid, index], label=f"canonical {name}_c")
        ax.plot(t, np.asarray(trajectory.real)[valid, index], "--", label=f"real {name}_r")
        ax.set(ylabel=f"tip {name} (cm)")
        shade_pauses(ax, pauses(trajectory), label=index == 0)
        ax.legend(loc="best")
    axes[1].set(xlabel="time (s)")
    fig.tight_layout()
    return fig


def curvature_figure(trajectory: Trajectory, curvature: float | None = None) -> Figure:
    """Tip angle and tip-trace curvature against time in both spaces (thesis figs 3.6, 3.9,
    3.10, 3.12, 3.13, 3.21, 3.22); pauses shaded.

    Args:
        trajectory: a `Trajectory` from `simulate`.
        curvature: the needle's `κ`, 1/cm, drawn as a reference line (optional).

    Returns:
        The `Figure`.
    """
    valid = np.asarray(trajectory.valid)
    t = np.asarray(trajectory.t)[valid]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    top.plot(t, np.asarray(trajectory.canonical)[valid, 2], label="canonical θ_c")
    top.plot(t, np.asarray(trajectory.real)[valid, 2], "--", label="real θ_r")
    top.set(ylabel="tip angle (rad)")
    intervals = pauses(trajectory)
    shade_pauses(top, intervals)
    top.legend()
    bottom.plot(t, np.asarray(trajectory.canonical_curvature)[valid], label="canonical")
    bottom.plot(t, np.asarray(trajectory.real_curvature)[valid], "--", label="real")
    if curvature is not None:
        bottom.axhline(curvature, color="0.4", linewidth=0.9, linestyle=":", label="needle κ")
    bottom.set(xlabel="time (s)", ylabel="tip-trace curvature (1/cm)")
    shade_pauses(bottom, intervals, label=False)
    bottom.legend()
    fig.tight_layout()
    return fig


def body_figure(trajectory: Trajectory, psi: TissueMap | None = None, t: float | None = None) -> Figure:
    """The needle in canonical and real space, and its curvature along the body (thesis figs
    3.5, 3.14, 3.20, 3.23): at the final time, or at any time `t` of the insertion when the
    tissue map is given (then without the curvature panel, which the trajectory holds for
    the final body only).

    Args:
        trajectory: a `Trajectory` from `simulate`.
        psi: the tissue map (needed with `t`).
        t: the time, s (default the final time).

    Returns:
        The `Figure`.
    """
    valid = np.asarray(trajectory.valid)
    final = t is None or t >= float(np.asarray(trajectory.t)[valid][-1])
    if final:
        body = np.asarray(trajectory.body)[valid]
        canonical = np.asarray(trajectory.canonical)[valid, :2]
        t = float(trajectory.t[-1])
    else:
        if psi is None:
            raise ValueError("body_figure: give the tissue map psi with a time t before the end")
        points, inserted = needle_body(psi, trajectory, t)
        inserted = np.asarray(inserted)
        body = np.asarray(points)[inserted]
        canonical = np.asarray(trajectory.canonical)[inserted, :2]
    fig, axes = plt.subplots(1, 3 if final else 2, figsize=(15 if final else 10, 4.5))
    for ax, name, xy in zip(axes[:2], ("canonical", "real"), (canonical, body)):
        ax.plot(xy[:, 0], xy[:, 1], "k-", linewidth=2)
        _mark_ends(ax, xy)
        ax.set(
            title=f"needle body at t = {t:.3g} s, {name} space",
            xlabel="x (cm)",
            ylabel="y (cm)",
            aspect="equal",
        )
    if final:
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(body, axis=0).T))])
        axes[2].plot(arc, np.asarray(trajectory.body_curvature)[valid])
        axes[2].set(title="curvature along the body", xlabel="arc length from entry (cm)", ylabel="curvature (1/cm)")
    fig.tight_layout()
    return fig


def save_simulation(trajectory: Trajectory, psi: TissueMap, needle: AbstractNeedle, directory: str | Path, *,
                    prefix: str = "") -> list[Path]:  # fmt: skip
    """Write a planar rollout's figures as PNG (what `simulate --out` writes): `tip_trace`,
    `angle_curvature`, `needle_body`, `insertion_length`.

    Args:
        trajectory: a `Trajectory` from `simulate`.
        psi: its tissue map (unused: the final body is in the trajectory; taken to match
            `plotting.spatial.save_simulation`).
        needle: its needle (the speed for the compensation, the curvature for reference).
        directory: where to write; created if missing.
        prefix: put before every file name.

    Returns:
        The paths written.
    """
    figures = {
        "tip_trace": tip_trace(trajectory),
        "angle_curvature": curvature_figure(trajectory),
        "needle_body": body_figure(trajectory),
        "insertion_length": insertion_length_figure(trajectory, float(needle.speed)),
    }
    return save_figures(figures, directory, prefix=prefix)
