"""Figures of a rollout (matplotlib, Agg). Nothing else in needlejax imports this at module
level, so the core runs without a display or matplotlib's import time."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .rollout import Trajectory  # noqa: E402


def _mark_ends(ax, xy):
    ax.plot(xy[0, 0], xy[0, 1], "kx", markersize=9, label="entry")
    ax.plot(xy[-1, 0], xy[-1, 1], "ko", markerfacecolor="none", markersize=9, label="tip")


def tip_trace(trajectory: Trajectory):
    """The tip trace in canonical and real space, side by side (thesis figs 3.11, 3.16)."""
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


def angle_and_curvature(trajectory: Trajectory):
    """Tip angle and tip-trace curvature against time in both spaces (thesis figs 3.6, 3.9,
    3.10, 3.12, 3.13, 3.21, 3.22)."""
    valid = np.asarray(trajectory.valid)
    t = np.asarray(trajectory.t)[valid]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    top.plot(t, np.asarray(trajectory.canonical)[valid, 2], label="canonical θ_c")
    top.plot(t, np.asarray(trajectory.real)[valid, 2], "--", label="real θ_r")
    top.set(ylabel="tip angle (rad)")
    top.legend()
    bottom.plot(t, np.asarray(trajectory.canonical_curvature)[valid], label="canonical")
    bottom.plot(t, np.asarray(trajectory.real_curvature)[valid], "--", label="real")
    bottom.set(xlabel="time (s)", ylabel="tip-trace curvature (1/cm)")
    bottom.legend()
    fig.tight_layout()
    return fig


def needle_body(trajectory: Trajectory):
    """The needle at the final time: its body in canonical and real space, and its curvature
    along the body (thesis figs 3.5, 3.14, 3.20, 3.23)."""
    valid = np.asarray(trajectory.valid)
    body = np.asarray(trajectory.body)[valid]
    canonical = np.asarray(trajectory.canonical)[valid, :2]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, name, xy in zip(axes[:2], ("canonical", "real"), (canonical, body)):
        ax.plot(xy[:, 0], xy[:, 1], "k-", linewidth=2)
        _mark_ends(ax, xy)
        ax.set(title=f"needle body at t = {float(trajectory.t[-1]):.3g} s, {name} space", xlabel="x (cm)", ylabel="y (cm)", aspect="equal")
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(body, axis=0).T))])
    axes[2].plot(arc, np.asarray(trajectory.body_curvature)[valid])
    axes[2].set(title="curvature along the body", xlabel="arc length from entry (cm)", ylabel="curvature (1/cm)")
    fig.tight_layout()
    return fig


def insertion_length(trajectory: Trajectory, speed: float):
    """`L(t)`, the length the driver must have pushed, and the compensation `L − v (t − t0)`."""
    valid = np.asarray(trajectory.valid)
    t = np.asarray(trajectory.t)[valid]
    length = np.asarray(trajectory.insertion_length)[valid]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    top.plot(t, length)
    top.set(ylabel="insertion length L (cm)")
    bottom.plot(t, length - speed * (t - t[0]))
    bottom.set(xlabel="time (s)", ylabel="L − v (t − t0) (cm)")
    fig.tight_layout()
    return fig


def save_simulation(trajectory: Trajectory, speed: float, directory: str | Path) -> list[Path]:
    """Write every figure of a rollout as PNG into `directory`; returns the paths."""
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
