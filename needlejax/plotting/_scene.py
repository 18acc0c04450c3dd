"""Real-space pictures of a planar insertion: the tissue as a moving grid, the workspace
moving with it, the needle body inserted so far; as snapshots and as animations."""

from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .. import needle_body, rectangle
from .._geometry import FAR, Workspace
from ..geometry import real_outline
from ._common import below_axes, sampled_field, write_gif

VERTICES = 200
"""The most vertices a contour outline keeps (`_outlines`): each is mapped at 8 points per
edge in every frame."""


def _outlines(space) -> tuple[np.ndarray, list[np.ndarray]]:
    """The canonical outlines of a planar workspace's target and obstacles: a `Workspace`'s
    polygons; for any other kind, the zero contours of its `signed_distance` and its
    `target_depth` on a grid over the bounds (the target's longest), at most `VERTICES`
    each."""
    if isinstance(space, Workspace):
        real = [v for v in np.asarray(space.obstacles.vertices) if np.all(np.abs(v) < FAR)]
        return np.asarray(space.target.vertices[0])[:-1], [v[:-1] for v in real]
    import contourpy  # matplotlib's own contouring

    def contours(field):
        (x, y), values = sampled_field(space, field)
        lines = contourpy.contour_generator(x, y, values.T).lines(0.0)
        return [line[:: max(1, -(-len(line) // VERTICES))] for line in lines if len(line) > 2]

    target = contours(jax.vmap(space.target_depth))
    center = np.asarray(space.target_center(), dtype=float)
    ring = max(target, key=len) if target else center[None]
    return ring, contours(space.signed_distance)


class Scene:
    """Everything a real-space picture draws, at each of `times`, mapped through the tissue
    map in one batched call: the tissue as a grid of crosses, the bounds, obstacles and
    target, the entry point with its initial direction, and the needle body inserted so far.

    Args:
        psi: the tissue map.
        space: the workspace (canonical), or `None` (a rollout without one: the grid covers
            the path).
        path: the insertion's `TipPath` or `Trajectory` (or `None`: the tissue alone).
        entry: the canonical entry `(x, y, θ)`.
        times: the times, s.
        pauses: bevel-rotation pauses as `(start, end)` times, s.
    """

    def __init__(self, psi, space, path, entry, times, pauses=()):
        self.times = np.asarray(times, dtype=float)
        self.pauses = list(pauses)
        entry = np.asarray(entry, dtype=float)
        if space is not None:
            box = np.asarray(space.bounds, dtype=float)
        else:
            points = np.asarray(path.position if hasattr(path, "position") else path.canonical[:, :2])[:, :2]
            low, high = points.min(axis=0), points.max(axis=0)
            pad = 0.15 * float((high - low).max()) + 1.0
            box = np.concatenate([low - pad, high + pad])
        gx, gy = np.meshgrid(np.linspace(box[0], box[2], 9), np.linspace(box[1], box[3], 9))
        grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
        direction = entry[:2] + np.outer(np.linspace(0.0, 3.0, 8), [np.cos(entry[2]), np.sin(entry[2])])
        rings = [
            np.asarray(
                rectangle(
                    [(box[0] + box[2]) / 2, (box[1] + box[3]) / 2], [(box[2] - box[0]) / 2, (box[3] - box[1]) / 2]
                )
            )
        ]
        self.obstacles = 0
        if space is not None:
            target, obstacles = _outlines(space)
            self.obstacles = len(obstacles)
            rings += [target, *obstacles]
        width = max(len(r) for r in rings)
        packed = np.stack([np.concatenate([r, np.repeat(r[-1:], width - len(r), axis=0)]) for r in rings])

        @jax.jit
        def at(t):
            mapped = jax.vmap(lambda p: psi(p, t))
            outlines = jax.vmap(lambda ring: real_outline(psi, ring, t, density=8))(jnp.asarray(packed))
            frame = {
                "crosses": mapped(jnp.asarray(grid)),
                "outlines": outlines,
                "direction": mapped(jnp.asarray(direction)),
            }
            if path is not None:
                frame["body"], frame["inserted"] = needle_body(psi, path, t)
            return frame

        frames = jax.vmap(at)(jnp.asarray(self.times))
        self.frames = {key: np.asarray(value) for key, value in frames.items()}
        self.has_workspace = space is not None
        self.has_path = path is not None
        every = np.concatenate([self.frames["crosses"].reshape(-1, 2), self.frames["outlines"].reshape(-1, 2)])
        low, high = every.min(axis=0), every.max(axis=0)
        pad = 0.04 * (high - low)
        self.limits = ((low[0] - pad[0], high[0] + pad[0]), (low[1] - pad[1], high[1] + pad[1]))

    def title(self, k: int) -> str:
        """The time stamp of a frame, and whether the bevel is being turned.

        Args:
            k: the frame's index in `times`.

        Returns:
            `"t = 12.0 s"`, with `" (bevel rotation)"` during a pause.
        """
        t = float(self.times[k])
        pausing = any(start <= t <= stop for start, stop in self.pauses)
        return f"t = {t:.1f} s" + (" (bevel rotation)" if pausing else "")

    def draw(self, ax, k: int) -> dict:
        """Draw a frame.

        Args:
            ax: the matplotlib `Axes` to draw on.
            k: the frame's index in `times`.

        Returns:
            The artists by name, for `update`.
        """
        frame = {key: value[k] for key, value in self.frames.items()}
        outlines = frame["outlines"]
        artists = {
            "crosses": ax.plot(
                *frame["crosses"].T, "x", color="tab:blue", markersize=4, alpha=0.6, label="tissue (grid at rest)"
            )[0],
            "bounds": ax.plot(
                *outlines[0].T, color="0.5", linewidth=0.8, label="bounds" if self.has_workspace else None
            )[0],
            "direction": ax.plot(*frame["direction"].T, "k--", linewidth=1, label="entry and initial direction")[0],
            "entry": ax.plot(*frame["direction"][0], "bo", markersize=5)[0],
        }
        if self.has_workspace:
            artists["target"] = ax.plot(*outlines[1].T, "g--", linewidth=1.5, label="target")[0]
            artists["obstacles"] = [
                ax.fill(*ring.T, color="0.35", alpha=0.8, label="obstacle" if i == 0 else None)[0]
                for i, ring in enumerate(outlines[2 : 2 + self.obstacles])
            ]
        if self.has_path:
            body = frame["body"][frame["inserted"]]
            artists["body"] = ax.plot(*body.T, "k-", linewidth=2, label="needle")[0]
            artists["tip"] = ax.plot(*body[-1], "ko", markerfacecolor="none")[0]
        ax.set(xlim=self.limits[0], ylim=self.limits[1], aspect="equal", xlabel="x (cm)", ylabel="y (cm)")
        ax.set_title(self.title(k))
        return artists

    def update(self, ax, artists: dict, k: int) -> list:
        """Move the artists to another frame (nothing is drawn afresh).

        Args:
            ax: the `Axes` that `draw` drew on.
            artists: what `draw` returned.
            k: the frame's index in `times`.

        Returns:
            The artists moved.
        """
        frame = {key: value[k] for key, value in self.frames.items()}
        outlines = frame["outlines"]
        artists["crosses"].set_data(*frame["crosses"].T)
        artists["bounds"].set_data(*outlines[0].T)
        artists["direction"].set_data(*frame["direction"].T)
        artists["entry"].set_data([frame["direction"][0, 0]], [frame["direction"][0, 1]])
        if self.has_workspace:
            artists["target"].set_data(*outlines[1].T)
            for patch, ring in zip(artists["obstacles"], outlines[2 : 2 + self.obstacles], strict=True):
                patch.set_xy(ring)
        if self.has_path:
            body = frame["body"][frame["inserted"]]
            artists["body"].set_data(*body.T)
            artists["tip"].set_data([body[-1, 0]], [body[-1, 1]])
        ax.set_title(self.title(k))
        return [a for value in artists.values() for a in (value if isinstance(value, list) else [value])]


def _span(path, t0, end) -> tuple[float, float]:
    """`t0` and `end`, by default the path's first and last valid times (with no path, as
    when nothing was planned, both must be given)."""
    if t0 is not None and end is not None:
        return float(t0), float(end)
    if path is None:
        raise ValueError("with no path, give t0 and end: the times to show")
    t = np.asarray(path.t)[np.asarray(path.valid)]
    return (float(t[0]) if t0 is None else float(t0)), (float(t[-1]) if end is None else float(end))


def pause_intervals(segments, t0: float) -> list[tuple[float, float]]:
    """The pauses (bevel-0 rows) of `(bevel, duration)` rows from `t0`.

    Args:
        segments: `(bevel, duration s)` rows.
        t0: the first row's start, s.

    Returns:
        The pauses as `(start, end)` time intervals, s.
    """
    pauses, clock = [], t0
    for bevel, duration in segments:
        if bevel == 0:
            pauses.append((clock, clock + duration))
        clock += duration
    return pauses


def _filled_times(times) -> np.ndarray:
    """Snapshot times that fill whole rows of three: the given ones, or as many evenly
    spaced between the first and the last as fill the rows."""
    times = np.asarray(times, dtype=float)
    if len(times) <= 3 or len(times) % 3 == 0:
        return times
    return np.linspace(times[0], times[-1], 3 * -(-len(times) // 3))


def snapshots_figure(path, psi, space, times, pauses=(), entry=None) -> Figure:
    """Real-space snapshots (thesis figs 3.15, 3.17, 4.2, 4.4, 4.8, 4.11): the tissue as a
    moving grid of crosses, the obstacles and target moving with it, the entry point and
    its initial direction, the needle body inserted so far. The panels fill whole rows
    (times are respaced evenly when they would leave a panel empty) and share axes and one
    legend.

    Args:
        path: the insertion's `TipPath` or `Trajectory` (or `None`: the tissue alone).
        psi: the tissue map.
        space: the workspace (canonical), or `None`.
        times: snapshot times, s.
        pauses: bevel-rotation pauses as `(start, end)` times, s; their snapshots say so.
        entry: the canonical entry `(x, y, θ)` (default the path's first state).

    Returns:
        The `Figure`.
    """
    times = _filled_times(times)
    entry = np.asarray(path.canonical[0]) if entry is None else entry
    scene = Scene(psi, space, path, entry, times, pauses)
    columns = min(3, len(times))
    rows = -(-len(times) // columns)
    fig, axes = plt.subplots(
        rows, columns, figsize=(4.6 * columns, 4.2 * rows + 0.6), squeeze=False, sharex=True, sharey=True
    )
    for k, ax in enumerate(axes.ravel()):
        scene.draw(ax, k)
        ax.label_outer()
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False)
    fig.suptitle("real space")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return fig


def insertion_animation(path, psi, *, space=None, t0=None, end=None, pauses=(), entry=None, step: float = 1.0):
    """The insertion in real space as a matplotlib animation: the tissue breathing, the
    needle body following it, a time stamp, rotation pauses named. One frame per `step`
    seconds of tissue time; the artists are drawn once and moved.

    Args:
        path: the insertion's `TipPath` or `Trajectory`.
        psi: the tissue map.
        space: the workspace (canonical), or `None`.
        t0: the first time, s (default the path's first).
        end: the last time, s (default the path's last).
        pauses: bevel-rotation pauses as `(start, end)` times, s.
        entry: the canonical entry (default the path's first state).
        step: tissue time between frames, s.

    Returns:
        `(animation, figure)`: a `FuncAnimation` (`.save(...)`, or `.to_jshtml()` in a
        notebook) and its `Figure`.
    """
    from matplotlib.animation import FuncAnimation

    fig, update, count = animated(path, psi, space=space, t0=t0, end=end, pauses=pauses, entry=entry, step=step)
    return FuncAnimation(fig, update, frames=count, interval=125), fig


def animated(path, psi, *, space=None, t0=None, end=None, pauses=(), entry=None, step: float = 1.0):
    """The pieces of `insertion_animation`, for `write_gif` (`plotting.spatial.animated` is
    the same for a 3D insertion).

    Args:
        path: the insertion's `TipPath` or `Trajectory`.
        psi: the tissue map.
        space: the workspace (canonical), or `None`.
        t0: the first time, s (default the path's first).
        end: the last time, s (default the path's last).
        pauses: bevel-rotation pauses as `(start, end)` times, s.
        entry: the canonical entry (default the path's first state).
        step: tissue time between frames, s.

    Returns:
        `(figure, update, frames)`: `update(k)` moves the artists to frame `k` and returns them.
    """
    t0, end = _span(path, t0, end)
    times = np.append(np.arange(t0, end, step), end)
    entry = np.asarray(path.canonical[0]) if entry is None else entry
    scene = Scene(psi, space, path, entry, times, pauses)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    artists = scene.draw(ax, 0)
    below_axes(fig, ax)  # the data moves under any corner of the axes
    return fig, lambda k: scene.update(ax, artists, k), len(times)


def save_motion(
    path, psi, space, t0: float, end: float, pauses, directory, *, period: float = 12.0, entry=None, prefix: str = ""
) -> list[Path]:
    """Write `snapshots.png` (every `period` s from `t0` to `end`, the thesis's 0, 12, 24,
    36, 48 s…, respaced to fill whole rows) and `insertion.gif` (`insertion_animation`, 650
    px, a frame a second of tissue time, 8 frames a second, `write_gif`).

    Args:
        path: the insertion's `TipPath` or `Trajectory`.
        psi: the tissue map.
        space: the workspace (canonical), or `None`.
        t0: the entry time, s.
        end: the last time shown, s.
        pauses: bevel-rotation pauses as `(start, end)` times, s.
        directory: where to write; created if missing.
        period: time between snapshots, s.
        entry: the canonical entry (default the path's first state).
        prefix: put before every file name.

    Returns:
        The paths written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    snapshots, gif = directory / f"{prefix}snapshots.png", directory / f"{prefix}insertion.gif"
    times = list(np.arange(t0, end, period)) + [end]
    fig = snapshots_figure(path, psi, space, times, pauses, entry)
    fig.savefig(snapshots, dpi=90)
    plt.close(fig)
    fig, update, count = animated(path, psi, space=space, t0=t0, end=end, pauses=pauses, entry=entry)
    write_gif(fig, update, count, gif)
    plt.close(fig)
    return [snapshots, gif]
