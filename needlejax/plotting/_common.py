"""What every figure family shares: writing figures and animations to files, the pauses
of a trajectory (planar bevel 0, spatial `insert = 0`: `Controls.inserting` says which),
and the line style of a duty-cycled segment."""

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D


def duty_style(duty: float) -> str:
    """The line style of a segment of duty cycle `duty`: solid at the full curvature, dashed
    when duty-cycled, dotted when straight (duty 1).

    Args:
        duty: in [0, 1].

    Returns:
        A matplotlib line style.
    """
    return "-" if duty <= 0 else (":" if duty >= 1 else "--")


def duty_runs(control, count: int) -> list[tuple[int, int, float]]:
    """The runs of a saved trace whose segments share a duty cycle: `(first, last, duty)`,
    point indices inclusive, each run from the point its first segment starts at.

    Args:
        control: the trace's per-point control (`TipPath.control`: each point's is the
            segment's that led to it), with an optional `duty`.
        count: points in the trace.

    Returns:
        The runs, in order; one run of duty 0 without a duty.
    """
    if getattr(control, "duty", None) is None or count < 2:
        return [(0, count - 1, 0.0)]
    duty = np.asarray(control.duty)[:count]
    runs, first = [], 0
    for i in range(2, count):
        if duty[i] != duty[i - 1]:
            runs.append((first, i - 1, float(duty[i - 1])))
            first = i - 1
    return runs + [(first, count - 1, float(duty[count - 1]))]


def duty_legend(duties, **line) -> list:
    """Legend handles for the duty cycles other than 0 in `duties` (one per line style).

    Args:
        duties: the duty cycles drawn.
        **line: the handles' other line properties (colour, width).

    Returns:
        Matplotlib `Line2D` handles.
    """
    styles = {duty_style(u): u for u in duties if u > 0}
    names = {"--": "duty-cycled", ":": "straight (duty 1)"}
    return [Line2D([], [], linestyle=s, label=names[s], **line) for s in sorted(styles, reverse=True)]


def pauses(trajectory) -> list[tuple[float, float]]:
    """The pauses of a trajectory (segments that insert nothing: bevel rotations and rolls).

    Args:
        trajectory: a planar or spatial `Trajectory` from `simulate`.

    Returns:
        The pauses as `(start, end)` time intervals of positive length, s.
    """
    valid = np.asarray(trajectory.valid)
    t, paused = np.asarray(trajectory.t)[valid], ~np.asarray(trajectory.control.inserting)[valid]
    intervals: list[tuple[float, float]] = []
    # A point's control is the segment's that led to it: a paused point ends a paused step.
    for i in range(1, len(t)):
        if paused[i] and t[i] > t[i - 1]:
            if intervals and intervals[-1][1] == t[i - 1]:
                intervals[-1] = (intervals[-1][0], float(t[i]))
            else:
                intervals.append((float(t[i - 1]), float(t[i])))
    return intervals


def shade_pauses(ax, intervals, label: bool = True) -> None:
    """Grey bands over the pauses of a time axis.

    Args:
        ax: the matplotlib `Axes`.
        intervals: `(start, end)` times, s.
        label: whether the first band is named in the legend.
    """
    for i, (start, stop) in enumerate(intervals):
        ax.axvspan(start, stop, color="0.85", zorder=0, label="bevel rotation (pause)" if label and i == 0 else None)


def insertion_length_figure(trajectory, speed: float) -> Figure:
    """`L(t)`, the length the driver must have pushed, and the compensation `L − v·(time
    inserting)`: any dimension.

    Args:
        trajectory: a planar or spatial `Trajectory` from `simulate`.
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
    inserting = np.asarray(trajectory.control.inserting)[valid][1:]
    bottom.plot(t, length - speed * np.concatenate([[0.0], np.cumsum(np.diff(t) * inserting)]))
    bottom.set(xlabel="time (s)", ylabel="L − v · (time inserting) (cm)")
    intervals = pauses(trajectory)
    shade_pauses(top, intervals)
    shade_pauses(bottom, intervals, label=False)
    if intervals:
        top.legend()
    fig.tight_layout()
    return fig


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


def write_gif(fig: Figure, update, frames: int, path, *, fps: float = 8.0) -> Path:
    """Write an animation as a GIF with Pillow, fast: each frame drawn on the figure's own
    canvas and mapped onto the first frame's palette (matplotlib's `PillowWriter` quantises
    each frame afresh, which costs more than drawing it).

    When `update` returns the artists it moves (as `FuncAnimation`'s `blit=True` asks),
    the rest of the figure (axes, ticks, labels, panes) is drawn once and each frame draws
    only those artists and the axes' titles, with the legends' pixels laid over them
    (`benchmarks/figures.py`).

    Args:
        fig: the animated figure.
        update: `update(k)` moves the artists to frame `k`; it may return them.
        frames: how many frames.
        path: the file to write.
        fps: frames per second.

    Returns:
        The path.
    """
    from PIL import Image

    # Over the moving artists, as in a full draw: the titles (a title may change) drawn each
    # frame, the legends' pixels copied (their text is most of a frame's drawing).
    titles = [t for ax in fig.axes for t in (ax.title, ax._left_title, ax._right_title)]
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    moved = update(0)
    background = None
    if moved is not None:
        for artist in [*moved, *titles, *legends]:
            artist.set_animated(True)
        fig.canvas.draw()  # everything that does not move
        background = fig.canvas.copy_from_bbox(fig.bbox)
        for legend in legends:
            fig.draw_artist(legend)
        legends_drawn = [fig.canvas.copy_from_bbox(legend.get_window_extent().padded(2)) for legend in legends]
    images = []
    for frame in range(frames):
        moved = update(frame)
        if background is None:
            fig.canvas.draw()
        else:
            fig.canvas.restore_region(background)
            for artist in [*sorted(moved, key=lambda a: a.get_zorder()), *titles]:
                artist.set_animated(True)  # one added this frame
                if hasattr(artist, "do_3d_projection"):  # what a 3D axes does before drawing
                    artist.do_3d_projection()
                fig.draw_artist(artist)
            for pixels in legends_drawn:
                fig.canvas.restore_region(pixels)
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]))
    if background is not None:  # the figure draws as before, every artist in it
        for artist in [*moved, *titles, *legends]:
            artist.set_animated(False)
    palette = images[0].quantize(colors=96, method=Image.Quantize.FASTOCTREE)
    frames = [image.quantize(palette=palette, dither=Image.Dither.NONE) for image in images]
    path = Path(path)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return path


def sampled_field(space, field, count: int = 121) -> tuple[list[np.ndarray], np.ndarray]:
    """A workspace's scalar field on a grid over its bounds: what a figure draws of a
    workspace kind it does not know (the zero contours of its `signed_distance` and of its
    `target_depth`).

    Args:
        space: an `AbstractWorkspace`.
        field: a JAX function of points `(N, d)` to values `(N,)`, cm.
        count: grid points along each axis.

    Returns:
        `(axes, values)`: the grid's coordinates along each axis, and the field on the grid,
        shape `(count,) * d`.
    """
    bounds = np.asarray(space.bounds, dtype=float)
    size = bounds.shape[0] // 2
    axes = [np.linspace(bounds[i], bounds[size + i], count) for i in range(size)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    values = jax.jit(lambda flat: field(flat))(jnp.asarray(points.reshape(-1, size)))  # one compilation
    return axes, np.asarray(values).reshape(points.shape[:-1])


def axes_3d(fig: Any, *position: int, ticks: int = 5) -> Any:
    """A 3D axes of `fig` (`fig.add_subplot(*position, projection="3d")`) with at most `ticks`
    ticks on each axis: matplotlib's default crowds a narrow panel's labels into one another.

    Args:
        fig: the figure.
        *position: `add_subplot`'s `(rows, columns, index)`, or nothing for one axes.
        ticks: the most ticks an axis shows.

    Returns:
        The axes.
    """
    from matplotlib.ticker import MaxNLocator

    ax = fig.add_subplot(*position, projection="3d")
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(ticks))
    return ax


def below_axes(fig: Any, ax: Any, columns: int = 3) -> None:
    """`ax`'s legend under the axes, outside the data (an animation's tip and tissue move
    under any corner), and the layout tightened above it.

    Args:
        fig: the figure.
        ax: the axes whose labelled artists the legend lists.
        columns: the legend's columns.
    """
    handles, labels = ax.get_legend_handles_labels()
    rows = -(-len(labels) // columns)
    fig.legend(handles, labels, loc="lower center", ncol=columns, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.035 * rows + 0.01, 1, 1))
