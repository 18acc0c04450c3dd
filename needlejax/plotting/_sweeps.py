"""The figure of a plan sweep."""

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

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
