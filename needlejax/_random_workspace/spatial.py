"""Seeded random 3D workspaces with a target that is reachable by construction, as
`workspaces.py` makes planar ones: a random *witness* insertion (whole segments of
`segment_time`, each rolled by a multiple of 2π/rolls, so the 3D planner's tree can
represent it exactly) is rolled out first, the target ball is placed on its end, and random
spheres and capsules (vessels) are kept only where they stay clear of the witness and the
target.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._geometry import point_segment_distance, segment_segment_distance, spatial_workspace
from .._needle import spatial
from .._rollout import FixedStep, simulate_path
from .._tissue import Breathing


class RandomSpatialWorkspace(NamedTuple):
    """A random 3D planning workspace as plain lists (cm, rad), with a known feasible plan."""

    bounds: list[float]
    """`xmin, ymin, zmin, xmax, ymax, zmax`."""
    spheres: list[dict]
    """`{"center", "radius"}` each."""
    capsules: list[dict]
    """`{"a", "b", "radius"}` each."""
    target: dict
    """The target ball, `{"center", "radius"}`."""
    position: list[float]
    """The entry's canonical position, on the box's `x = xmin` face."""
    direction: list[float]
    """The entry's canonical tangent (unit)."""
    bevel: list[float]
    """The entry's canonical bevel (unit, perpendicular to the tangent)."""
    witness: list[tuple[float, float]]
    """A feasible `(roll rad, duration s)` sequence to the target (one of many)."""


_CANDIDATES = 64  # obstacle candidates of each kind, accepted in order


@eqx.filter_jit
def _witness_path(psi, needle, ctrl, entry):
    return simulate_path(psi, needle, ctrl, entry, solver=FixedStep(8)).position


def random_spatial_workspace(
    seed: int,
    *,
    spheres: int = 8,
    capsules: int = 4,
    bounds: tuple[float, ...] = (-12.0, -8.0, -8.0, 12.0, 8.0, 8.0),
    needle: spatial.Needle | None = None,
    psi=None,
    segment_time: float = 2.0,
    segments: tuple[int, int] = (5, 9),
    rolls: int = 4,
    margin: float = 0.5,
) -> RandomSpatialWorkspace:
    """Random spheres and capsules around a witness 3D insertion that reaches the target.

    Args:
        seed: the NumPy seed; the same seed gives the same workspace.
        spheres: at most this many spheres (radius 1 to 2.5 cm).
        capsules: at most this many capsules (radius 0.3 to 0.8 cm, axis 6 to 20 cm long).
        bounds: the box, `xmin, ymin, zmin, xmax, ymax, zmax`, cm.
        needle: the witness's needle (default κ = 0.0468 1/cm, v = 1 cm/s, no rotation time).
        psi: the witness's tissue map (default a 4 s breath of 1.5 cm, width 10 cm).
        segment_time: the witness's segment duration, s.
        segments: the witness's (fewest, most) segments.
        rolls: the witness rolls by multiples of `2π/rolls`.
        margin: distance every obstacle keeps from the witness path and the target, cm.

    Returns:
        The `RandomSpatialWorkspace`.
    """
    rng = np.random.default_rng(seed)
    psi = psi if psi is not None else Breathing(amplitude=1.5, omega=np.pi / 2, width=10.0)
    needle = needle if needle is not None else spatial.Needle(0.0468, 1.0)
    low, high = np.asarray(bounds[:3], float), np.asarray(bounds[3:], float)
    sides = needle.sides(rolls)
    while True:
        position = np.array(
            [low[0], *rng.uniform(low[1:] + 0.3 * (high[1:] - low[1:]), high[1:] - 0.3 * (high[1:] - low[1:]))]
        )
        direction = np.array([1.0, *rng.uniform(-0.3, 0.3, 2)])
        direction /= np.linalg.norm(direction)
        bevel = np.cross(direction, rng.normal(size=3))
        bevel /= np.linalg.norm(bevel)
        count = int(rng.integers(segments[0], segments[1] + 1))
        chosen = [float(sides[0] if rng.random() < 0.6 else rng.choice(sides[1:])) for _ in range(count)]
        padded = [(roll, 0.0, segment_time) for roll in chosen] + [(0.0, 0.0, 0.0)] * (segments[1] - count)
        entry = spatial.entry_state(jnp.asarray(position), jnp.asarray(direction), jnp.asarray(bevel))
        path = np.asarray(_witness_path(psi, needle, spatial.controls(padded), entry))
        if np.all((path >= low) & (path <= high)):
            break
    radius = float(rng.uniform(1.0, 1.5))
    center = np.clip(path[-1] + rng.uniform(-0.4, 0.4, 3) * radius, low + radius, high - radius)
    target = {"center": center.tolist(), "radius": radius}
    sphere_centers, sphere_radii = rng.uniform(low, high, (_CANDIDATES, 3)), rng.uniform(1.0, 2.5, _CANDIDATES)
    starts = rng.uniform(low, high, (_CANDIDATES, 3))
    axes = rng.normal(size=(_CANDIDATES, 3))
    ends = starts + axes / np.linalg.norm(axes, axis=1, keepdims=True) * rng.uniform(6.0, 20.0, (_CANDIDATES, 1))
    capsule_radii = rng.uniform(0.3, 0.8, _CANDIDATES)
    to_path, to_target = (
        np.asarray(a) for a in _screen(jnp.asarray(path), jnp.asarray(center), sphere_centers, starts, ends)
    )
    radii = np.concatenate([sphere_radii, capsule_radii])
    keeps = (to_path - radii > margin) & (to_target - radii - radius > margin)
    placed_spheres = [
        {"center": sphere_centers[i].tolist(), "radius": float(sphere_radii[i])}
        for i in np.flatnonzero(keeps[:_CANDIDATES])
    ][:spheres]
    placed_capsules = [
        {"a": starts[i].tolist(), "b": ends[i].tolist(), "radius": float(capsule_radii[i])}
        for i in np.flatnonzero(keeps[_CANDIDATES:])
    ][:capsules]
    witness = []
    for roll in chosen:
        if witness and roll == 0.0:
            witness[-1] = (witness[-1][0], witness[-1][1] + segment_time)
        else:
            witness.append((roll, segment_time))
    return RandomSpatialWorkspace(
        list(bounds), placed_spheres, placed_capsules, target, position.tolist(), direction.tolist(),
        bevel.tolist(), witness,
    )  # fmt: skip


@jax.jit
def _screen(path, target_center, sphere_centers, starts, ends):
    """Each candidate's distance from the witness path (every chord) and from the target's
    centre, to its centre (a sphere) or its axis (a capsule): spheres first, then capsules."""
    a0, a1 = path[:-1], path[1:]
    sphere_gap = jax.vmap(lambda c: jnp.min(point_segment_distance(c, a0, a1)))(sphere_centers)
    capsule_gap = jax.vmap(lambda a, b: jnp.min(segment_segment_distance(a0, a1, a, b)))(starts, ends)
    sphere_target = jnp.linalg.norm(sphere_centers - target_center, axis=1)
    capsule_target = jax.vmap(lambda a, b: point_segment_distance(target_center, a, b))(starts, ends)
    return jnp.concatenate([sphere_gap, capsule_gap]), jnp.concatenate([sphere_target, capsule_target])


def workspace_of(w: RandomSpatialWorkspace):
    """The `SpatialWorkspace` of a random workspace.

    Args:
        w: a `RandomSpatialWorkspace`.

    Returns:
        The `SpatialWorkspace`, its obstacle lists padded as `spatial_workspace` pads them.
    """
    return spatial_workspace(w.bounds, w.spheres, w.capsules, w.target)
