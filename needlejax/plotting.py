"""Figures of rollouts and plans (matplotlib). Nothing else in needlejax imports this at module
level, so the core runs without matplotlib's import time; the backend is the caller's (the
command line picks Agg)."""

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .geometry import FAR
from .trajectory import Trajectory


def trajectory_pauses(trajectory: Trajectory) -> list[tuple[float, float]]:
    """The bevel-rotation pauses (bevel-0 segments) of a trajectory.

    Args:
        trajectory: a `Trajectory` from `simulate`.

    Returns:
        The pauses as `(start, end)` time intervals, s.
    """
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
        _shade_pauses(ax, trajectory_pauses(trajectory), label=index == 0)
        ax.legend(loc="best")
    axes[1].set(xlabel="time (s)")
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
    pauses = trajectory_pauses(trajectory)
    _shade_pauses(top, pauses)
    top.legend()
    bottom.plot(t, np.asarray(trajectory.canonical_curvature)[valid], label="canonical")
    bottom.plot(t, np.asarray(trajectory.real_curvature)[valid], "--", label="real")
    bottom.set(xlabel="time (s)", ylabel="tip-trace curvature (1/cm)")
    _shade_pauses(bottom, pauses, label=False)
    bottom.legend()
    fig.tight_layout()
    return fig


def needle_body(trajectory: Trajectory, psi=None, t: float | None = None) -> Figure:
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
        from .rollout import needle_body as body_at

        if psi is None:
            raise ValueError("needle_body: give the tissue map psi with a time t before the end")
        points, inserted = body_at(psi, trajectory, t)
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
    pauses = trajectory_pauses(trajectory)
    _shade_pauses(top, pauses)
    _shade_pauses(bottom, pauses, label=False)
    if pauses:
        top.legend()
    fig.tight_layout()
    return fig


def save_simulation(trajectory: Trajectory, speed: float, directory: str | Path, *, prefix: str = "") -> list[Path]:
    """Write the rollout's figures as PNG (what `simulate --out` writes).

    Args:
        trajectory: a `Trajectory` from `simulate`.
        speed: the insertion speed `v`, cm/s.
        directory: where to write; created if missing.
        prefix: put before every file name.

    Returns:
        The paths written.
    """
    figures = {
        "tip_trace": tip_trace(trajectory),
        "angle_curvature": angle_and_curvature(trajectory),
        "needle_body": needle_body(trajectory),
        "insertion_length": insertion_length(trajectory, speed),
    }
    return save_figures(figures, directory, prefix=prefix)


def save_figures(figures: dict[str, Figure], directory: str | Path, *, prefix: str = "") -> list[Path]:
    """Write figures as `{prefix}{name}.png` at 110 dpi and close them.

    Args:
        figures: the figures by file name (without `.png`).
        directory: where to write; created if missing.
        prefix: put before every file name.

    Returns:
        The paths written, in order.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in figures.items():
        path = directory / f"{prefix}{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


# --- plans --------------------------------------------------------------------------------


def _draw_workspace(ax, space):
    """Bounds, obstacles and target, in canonical space (the tree's)."""

    def outline(vertices):
        vertices = np.asarray(vertices)
        ring = vertices[: np.nonzero(np.any(vertices != vertices[0], axis=1))[0].max() + 1]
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
        arcs = np.asarray(edge_paths(tree, problem, config=config).position)
        for arc in arcs[1:count]:
            ax.plot(arc[:, 0], arc[:, 1], color="tab:red", linewidth=0.5, alpha=0.6)
        for node in np.asarray(plan.nodes)[1:]:
            if node > 0:
                ax.plot(arcs[node][:, 0], arcs[node][:, 1], color="tab:blue", linewidth=2.5)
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
        import jax
        import jax.numpy as jnp

        from .geometry import real_outline, rectangle
        from .rollout import needle_body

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
            real = [v for v in np.asarray(space.obstacles.vertices) if np.all(np.abs(v) < FAR)]
            self.obstacles = len(real)
            rings += [np.asarray(space.target.vertices[0])[:-1], *(v[:-1] for v in real)]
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


def _pause_intervals(segments, t0: float) -> list[tuple[float, float]]:
    """The pauses (bevel-0 rows) of `(bevel, duration)` rows from `t0`, as time intervals, s."""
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


def insertion_animation(path, psi, space, t0: float, end: float, pauses=(), entry=None, *, step: float = 1.0):
    """The insertion in real space as a matplotlib animation: the tissue breathing, the
    needle body following it, a time stamp, rotation pauses named. One frame per `step`
    seconds of tissue time; the artists are drawn once and moved.

    Args:
        path: the insertion's `TipPath` or `Trajectory`.
        psi: the tissue map.
        space: the workspace (canonical), or `None`.
        t0: the entry time, s.
        end: the last time, s.
        pauses: bevel-rotation pauses as `(start, end)` times, s.
        entry: the canonical entry (default the path's first state).
        step: tissue time between frames, s.

    Returns:
        `(animation, figure)`: a `FuncAnimation` (`.save(...)`, or `.to_jshtml()` in a
        notebook) and its `Figure`.
    """
    from matplotlib.animation import FuncAnimation

    fig, update, count = animated(path, psi, space, t0, end, pauses, entry, step)
    return FuncAnimation(fig, update, frames=count, interval=125), fig


def animated(path, psi, space, t0: float, end: float, pauses=(), entry=None, step: float = 1.0):
    """The pieces of `insertion_animation`, for `write_gif`.

    Args:
        path: the insertion's `TipPath` or `Trajectory`.
        psi: the tissue map.
        space: the workspace (canonical), or `None`.
        t0: the entry time, s.
        end: the last time, s.
        pauses: bevel-rotation pauses as `(start, end)` times, s.
        entry: the canonical entry (default the path's first state).
        step: tissue time between frames, s.

    Returns:
        `(figure, update, frames)`: `update(k)` moves the artists to frame `k`.
    """
    times = np.append(np.arange(t0, end, step), end)
    entry = np.asarray(path.canonical[0]) if entry is None else entry
    scene = Scene(psi, space, path, entry, times, pauses)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    artists = scene.draw(ax, 0)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig, lambda k: scene.update(ax, artists, k), len(times)


def write_gif(fig: Figure, update, frames: int, path, *, fps: float = 8.0) -> Path:
    """Write an animation as a GIF with Pillow, fast: every frame drawn once on the figure's
    own canvas and mapped onto the first frame's palette (matplotlib's `PillowWriter`
    quantises each frame afresh, which costs more than drawing it).

    Args:
        fig: the animated figure.
        update: `update(k)` moves the artists to frame `k`.
        frames: how many frames.
        path: the file to write.
        fps: frames per second.

    Returns:
        The path.
    """
    from PIL import Image

    images = []
    for frame in range(frames):
        update(frame)
        fig.canvas.draw()
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]))
    palette = images[0].quantize(colors=96, method=Image.Quantize.FASTOCTREE)
    frames = [image.quantize(palette=palette, dither=Image.Dither.NONE) for image in images]
    path = Path(path)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return path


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
    fig, update, count = animated(path, psi, space, t0, end, pauses, entry, 1.0)
    write_gif(fig, update, count, gif)
    plt.close(fig)
    return [snapshots, gif]


def save_plan(plan, problem, config, directory, *, period: float = 12.0, prefix: str = "") -> list[Path]:
    """Write `tree.png`, `snapshots.png` (every `period` s from the entry to the reach time,
    the thesis's 0, 12, 24, 36, 48 s…) and `insertion.gif` into `directory`.

    Args:
        plan: the `Plan` from `needlejax.plan`.
        problem: its `PlanningProblem`.
        config: its `PlannerConfig`.
        directory: where to write; created if missing.
        period: time between snapshots, s.
        prefix: put before every file name.

    Returns:
        The paths written.
    """
    from .plans import plan_path

    t0 = float(problem.entry_time)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tree = directory / f"{prefix}tree.png"
    fig = tree_figure(plan, problem, config)
    fig.savefig(tree, dpi=110)
    plt.close(fig)
    path, end = None, t0 + 4 * period
    if bool(plan.found):
        path = plan_path(plan, problem, config=config)
        end = float(plan.reach_time)
    pauses = _pause_intervals(plan.segments(), t0)
    space, entry = problem.workspace, problem.entry
    motion = save_motion(
        path, problem.tissue, space, t0, end, pauses, directory, period=period, entry=entry, prefix=prefix
    )
    return [tree, *motion]


# --- plan sweeps -------------------------------------------------------------------------------

_UNITS = {"angle": "rad", "x": "cm", "y": "cm", "time": "s", "curvature": "1/cm", "speed": "cm/s",
          "rotation_time": "s", "clearance": "cm", "segment_times": "s"}  # fmt: skip


def _label(key: str) -> str:
    parts = key.split(".")
    unit = next((_UNITS[p] for p in reversed(parts) if p in _UNITS), None)
    return f"{key} ({unit})" if unit else key


def sweep_success_figure(columns: dict, found, reach_time) -> Figure:
    """A plan sweep's success against each swept value: one panel a key, the share of rows
    that found a plan (over the other keys' values) and, on the right axis, their median
    reach time.

    Args:
        columns: the swept values per row, by key.
        found: whether each row found a plan.
        reach_time: each row's reach time, s (NaN where none was found).

    Returns:
        The `Figure`.
    """
    found, reach_time = np.asarray(found, bool), np.asarray(reach_time, float)
    fig, axes = plt.subplots(len(columns), 1, figsize=(6.5, 3.2 * len(columns)), squeeze=False)
    for ax, (key, column) in zip(axes[:, 0], columns.items(), strict=True):
        values = np.unique(column)
        share = np.asarray([found[column == v].mean() for v in values])
        medians = np.asarray([np.median(reach_time[(column == v) & found]) if found[column == v].any() else np.nan
                              for v in values])  # fmt: skip
        style = {"marker": "o", "markersize": 3} if len(values) <= 60 else {}
        ax.plot(values, share, color="tab:blue", **style)
        ax.set(xlabel=_label(key), ylabel="plans found (share)", ylim=(-0.05, 1.05))
        ax.yaxis.label.set_color("tab:blue")
        ax.grid(True, alpha=0.3)
        right = ax.twinx()
        right.plot(values, medians, color="tab:orange", **style)
        right.set_ylabel("median reach time of found plans (s)", color="tab:orange")
    axes[0, 0].set_title(f"plan sweep: {int(found.sum())} of {len(found)} found")
    fig.tight_layout()
    return fig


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
        xlabel="optimiser step (iterations)",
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
    needle = run.scenario.needle()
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
    return written + save_motion(path, psi, space, t0, end, pauses, directory, entry=insertion.entry)
