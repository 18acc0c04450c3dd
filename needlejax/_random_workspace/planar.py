"""Seeded random polygonal workspaces with a target that is reachable by construction (the
thesis's first future-work item), for tests, benchmarks and success rates.

A random *witness* insertion — whole segments of `segment_time` from the entry, so the
tree can represent it exactly — is rolled out first; the target is placed on its end, and
random star-shaped polygons (convex or not) are kept only where they stay clear of it.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._geometry import Polygons, path_clearance, polygons, rectangle
from .._needle.planar import Needle, controls
from .._rollout import FixedStep, simulate_path
from .._tissue import PeriodicStretch


class RandomWorkspace(NamedTuple):
    """A random planning workspace as plain lists (cm, rad), with a known feasible plan."""

    bounds: list[float]
    """`xmin, ymin, xmax, ymax`."""
    obstacles: list[list[list[float]]]
    """Obstacle outlines, `[[x, y], ...]` each."""
    target: list[list[float]]
    """The target's outline (a rectangle)."""
    entry: list[float]
    """Canonical `(x, y, θ)` on the left edge."""
    witness: list[tuple[int, float]]
    """A feasible control sequence to the target (one of many)."""


_VERTICES = 8  # star polygons have 3 to 7 vertices
_CANDIDATES = 96  # obstacle candidates drawn per workspace, accepted greedily in order


@eqx.filter_jit
def _witness_path(psi, needle, ctrl, entry):
    return simulate_path(psi, needle, ctrl, entry, solver=FixedStep(8)).position


@jax.jit
def _screen(keep_away, candidates):
    """Each candidate's clearance from the witness path and target, and which candidate pairs
    touch (an outline crossing or inside the other)."""
    clearance = jax.vmap(lambda c: path_clearance(keep_away, Polygons(c[None])))(candidates)

    def touch(a, b):
        return (path_clearance(a, Polygons(b[None])) <= 0) | (path_clearance(b, Polygons(a[None])) <= 0)

    overlap = jax.vmap(lambda a: jax.vmap(lambda b: touch(a, b))(candidates))(candidates)
    return clearance, overlap


def _star_polygon(rng, center, radius):
    count = int(rng.integers(3, _VERTICES))
    # Jittered even spacing keeps every angular gap below π, so the star is simple.
    angles = rng.uniform(0, 2 * np.pi) + (np.arange(count) + rng.uniform(0, 0.8, count)) * 2 * np.pi / count
    radii = radius * rng.uniform(0.35, 1.0, count)
    return np.column_stack([center[0] + radii * np.cos(angles), center[1] + radii * np.sin(angles)])


def random_workspace(
    seed: int,
    *,
    obstacles: int = 12,
    bounds: tuple[float, float, float, float] = (0.0, -20.0, 50.0, 40.0),
    needle: Needle | None = None,
    psi=None,
    segment_time: float = 4.0,
    segments: tuple[int, int] = (6, 12),
    margin: float = 0.5,
) -> RandomWorkspace:
    """A random field of polygonal obstacles around a witness insertion that reaches the target.

    Args:
        seed: the NumPy seed; the same seed gives the same workspace.
        obstacles: at most this many star-shaped polygons (3 to 7 vertices).
        bounds: `xmin, ymin, xmax, ymax`, cm.
        needle: the needle of the witness (default the thesis's, κ = 0.0468 1/cm, v = 1 cm/s).
        psi: the tissue map of the witness (default the thesis's Chapter 4 periodic stretch).
        segment_time: the witness's segment duration, s.
        segments: the witness's (fewest, most) segments.
        margin: distance every obstacle keeps from the witness path and the target, cm.

    Returns:
        The `RandomWorkspace`.
    """
    rng = np.random.default_rng(seed)
    psi = psi if psi is not None else PeriodicStretch(amplitude=0.2, omega=np.pi / 24)
    needle = needle if needle is not None else Needle(0.0468, 1.0)
    xmin, ymin, xmax, ymax = bounds
    while True:
        entry = np.array(
            [
                xmin,
                rng.uniform(ymin + 0.3 * (ymax - ymin), ymax - 0.3 * (ymax - ymin)),
                rng.uniform(-np.pi / 4, np.pi / 4),
            ]
        )
        count = int(rng.integers(segments[0], segments[1] + 1))
        bevels = [1.0 if rng.random() < 0.5 else -1.0]
        for _ in range(count - 1):
            bevels.append(bevels[-1] if rng.random() < 0.7 else -bevels[-1])
        padded = [(b, segment_time) for b in bevels] + [(1.0, 0.0)] * (segments[1] - count)  # zero-length: one compile
        path = np.asarray(_witness_path(psi, needle, controls(padded), jnp.asarray(entry)))
        inside = (path[:, 0] >= xmin) & (path[:, 0] <= xmax) & (path[:, 1] >= ymin) & (path[:, 1] <= ymax)
        if inside.all():
            break
    half = rng.uniform(1.5, 2.5, 2)
    center = path[-1] + rng.uniform(-0.5, 0.5, 2) * half
    # Inside the bounds, as every workspace's target is (the witness path ends inside them).
    center = np.clip(center, np.asarray([xmin, ymin]) + half, np.asarray([xmax, ymax]) - half)
    target = rectangle(center, half)
    keep_away = jnp.asarray(np.vstack([path, np.asarray(target + target[:1])]))
    outlines = [
        _star_polygon(rng, rng.uniform([xmin, ymin], [xmax, ymax]), rng.uniform(3.0, 8.0)) for _ in range(_CANDIDATES)
    ]
    clearance, overlap = (np.asarray(a) for a in _screen(keep_away, polygons(outlines, vertices=_VERTICES).vertices))
    accepted: list[int] = []
    for i in range(_CANDIDATES):
        if len(accepted) < obstacles and clearance[i] > margin and not overlap[i, accepted].any():
            accepted.append(i)
    placed = [outlines[i] for i in accepted]
    witness = []
    for bevel in bevels:
        if witness and witness[-1][0] == bevel:
            witness[-1] = (int(bevel), witness[-1][1] + segment_time)
        else:
            witness.append((int(bevel), segment_time))
    return RandomWorkspace(list(bounds), [p.tolist() for p in placed], target, entry.tolist(), witness)


def block_entry(w: RandomWorkspace, *, ahead: float = 2.0, depth: float = 1.0, width: float = 3.0) -> RandomWorkspace:
    """The workspace with a bar across the entry's heading, `ahead` cm in front of it: the
    needle, which turns at most κ = 0.0468 1/cm, cannot pass it from the entry angle as it
    is (for choosing the entry: `runs.optimize_scenario`).

    Args:
        w: a `RandomWorkspace`.
        ahead: distance from the entry to the bar's near side, cm.
        depth: the bar's extent along the heading, cm.
        width: its extent across the heading, cm.

    Returns:
        The `RandomWorkspace` with the bar first among its obstacles (its witness is blocked).
    """
    x, y, angle = w.entry
    c, s = float(np.cos(angle)), float(np.sin(angle))
    corners = [(ahead, -width / 2), (ahead + depth, -width / 2), (ahead + depth, width / 2), (ahead, width / 2)]
    bar = [[x + u * c - v * s, y + u * s + v * c] for u, v in corners]
    return w._replace(obstacles=[bar, *w.obstacles])


def scenario_data(w: RandomWorkspace, **sections: dict) -> dict:
    """A random workspace as a scenario's tables (`needlejax.scenario.validate` reads them),
    with the thesis's needle and Chapter 4 tissue.

    Args:
        w: a `RandomWorkspace`.
        **sections: more tables by section name (`planner={...}`, `optimize={...}`).

    Returns:
        The tables.
    """
    x, y, angle = w.entry
    return {
        "needle": {"curvature": 0.0468, "speed": 1.0},
        "tissue": {"map": "periodic_stretch", "amplitude": 0.2, "omega": float(np.pi / 24)},
        "entry": {"x": x, "y": y, "angle": angle},
        "workspace": {"bounds": list(w.bounds), "obstacles": w.obstacles},
        "target": {"polygon": w.target},
        **sections,
    }
