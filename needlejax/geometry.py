"""Canonical-space geometry for planning: the workspace bounds, polygonal obstacles and the
target, with vectorised JAX tests of whole rolled-out segments.

Polygons are stored padded to a common vertex count `V` by repeating their first vertex
(the padding edges have zero length, so they change no crossing count and no distance), and
the obstacle list is padded with far-away degenerate polygons: scenarios of the same padded
sizes share one compiled planner.
"""

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._custom_types import Point, ScalarLike, TissueMap

FAR = 1e6
"""Where padding polygons sit (cm): never inside, never near."""


class Polygons(NamedTuple):
    """`P` simple polygons (convex or not), each closed: `vertices[:, -1] == vertices[:, 0]`."""

    vertices: Float[Array, "P V 2"]

    @property
    def starts(self):
        return self.vertices[:, :-1]

    @property
    def ends(self):
        return self.vertices[:, 1:]


def _bucket(n: int, step: int) -> int:
    return max(step, -(-n // step) * step)


def polygons(
    outlines: Sequence[Sequence[Sequence[float]]], count: int | None = None, vertices: int | None = None
) -> Polygons:
    """Pack vertex lists into `Polygons`, padded to `count` polygons of `vertices` vertices
    (by default rounded up to multiples of 4 and 8, to share compilations)."""
    count = _bucket(len(outlines), 4) if count is None else count
    vertices = _bucket(max((len(o) for o in outlines), default=3), 8) if vertices is None else vertices
    if len(outlines) > count or any(len(o) > vertices for o in outlines):
        raise ValueError(f"{len(outlines)} polygons do not fit in {count} × {vertices} vertices")
    packed = np.full((count, vertices + 1, 2), FAR)
    for i, outline in enumerate(outlines):
        outline = np.asarray(outline, dtype=float)
        packed[i, : len(outline)] = outline
        packed[i, len(outline) :] = outline[0]
    return Polygons(jnp.asarray(packed))


def rectangle(center: Sequence[float], half_size: Sequence[float]) -> list[list[float]]:
    """The outline of an axis-aligned rectangle, counter-clockwise."""
    (cx, cy), (hx, hy) = center, half_size
    return [[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy]]


class Workspace(NamedTuple):
    """Everything a planner checks, in canonical space (cm)."""

    bounds: Float[Array, "4"]
    """`xmin, ymin, xmax, ymax`; a point on the boundary counts as inside."""
    obstacles: Polygons
    target: Polygons
    """One polygon (`P = 1`)."""


def workspace(bounds, obstacles, target) -> Workspace:
    """A `Workspace` from plain lists: bounds, obstacle outlines and a target outline."""
    return Workspace(jnp.asarray(bounds, dtype=float), polygons(obstacles), polygons([target], count=1))


# --- points --------------------------------------------------------------------------


def point_segment_distance(p: Point, a: Point, b: Point):
    """Distance (cm) from `p` to the segment `ab` (a point when `a == b`)."""
    ab, ap = b - a, p - a
    length2 = jnp.sum(ab * ab, axis=-1)
    s = jnp.clip(jnp.sum(ap * ab, axis=-1) / jnp.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    closest = a + s[..., None] * ab
    return jnp.linalg.norm(p - closest, axis=-1)


def inside(p: Point, polys: Polygons) -> Bool[Array, " P"]:
    """Whether `p` is strictly inside each polygon (even-odd rule)."""
    a, b = polys.starts, polys.ends
    crosses = (a[..., 1] > p[1]) != (b[..., 1] > p[1])
    dy = jnp.where(crosses, b[..., 1] - a[..., 1], 1.0)
    x_at = a[..., 0] + (p[1] - a[..., 1]) * (b[..., 0] - a[..., 0]) / dy
    return jnp.sum(crosses & (p[0] < x_at), axis=-1) % 2 == 1


def boundary_distance(p: Point, polys: Polygons) -> Float[Array, " P"]:
    """Distance (cm) from `p` to each polygon's boundary."""
    return jnp.min(point_segment_distance(p, polys.starts, polys.ends), axis=-1)


def signed_distance(p: Point, polys: Polygons):
    """Signed distance (cm) to the nearest polygon: negative inside one."""
    return jnp.min(jnp.where(inside(p, polys), -1.0, 1.0) * boundary_distance(p, polys))


def smooth_signed_distance(p: Point, polys: Polygons, sharpness: ScalarLike = 10.0):
    """A soft minimum over the polygons of each one's exact signed distance (cm), for
    gradients: continuous, differentiable almost everywhere (not on a polygon's medial
    axis), and below `signed_distance` by at most `log(P)/sharpness` (`sharpness` in 1/cm)."""
    signed = jnp.where(inside(p, polys), -1.0, 1.0) * boundary_distance(p, polys)
    return -jax.nn.logsumexp(-sharpness * signed) / sharpness


def in_target(p: Point, target: Polygons):
    return inside(p, target)[0]


def target_distance(p: Point, target: Polygons):
    """0 inside the target, else the distance (cm) to it."""
    return jnp.where(in_target(p, target), 0.0, boundary_distance(p, target)[0])


def in_bounds(p: Point, bounds):
    return (p[..., 0] >= bounds[0]) & (p[..., 1] >= bounds[1]) & (p[..., 0] <= bounds[2]) & (p[..., 1] <= bounds[3])


# --- segments --------------------------------------------------------------------------


def _orientation(a, b, c):
    return jnp.sign(
        (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])
    )


def segment_distance(a0, a1, b0, b1):
    """Distance (cm) between segments `a0a1` and `b0b1`: 0 when they cross, else the least of
    the four endpoint-to-segment distances. Broadcasts."""
    crossing = (_orientation(a0, a1, b0) * _orientation(a0, a1, b1) < 0) & (
        _orientation(b0, b1, a0) * _orientation(b0, b1, a1) < 0
    )
    nearest = jnp.minimum(
        jnp.minimum(point_segment_distance(a0, b0, b1), point_segment_distance(a1, b0, b1)),
        jnp.minimum(point_segment_distance(b0, a0, a1), point_segment_distance(b1, a0, a1)),
    )
    return jnp.where(crossing, 0.0, nearest)


def path_clearance(points: Float[Array, "K 2"], obstacles: Polygons):
    """The least distance (cm) between a polyline (its points and the chords between them)
    and any obstacle's boundary; negative when the polyline starts inside an obstacle. A
    polyline at positive distance crosses no boundary, so its first point tells whether it
    lies inside."""
    a0, a1 = points[:-1, None, None, :], points[1:, None, None, :]
    distance = jnp.min(segment_distance(a0, a1, obstacles.starts[None], obstacles.ends[None]))
    return jnp.where(jnp.any(inside(points[0], obstacles)), -1.0, distance)


def path_feasible(points: Float[Array, "K 2"], space: Workspace, clearance: ScalarLike):
    """Whether a rolled-out segment (every saved sub-step and the chords between them) stays
    inside the bounds and at least `clearance` (cm) from every obstacle. The bounds are a
    convex rectangle, so chords between inside points are inside."""
    return jnp.all(in_bounds(points, space.bounds)) & (path_clearance(points, space.obstacles) >= clearance)


# --- real space ------------------------------------------------------------------------


def real_outline(psi: TissueMap, outline: Float[Array, "V 2"], t: ScalarLike, density: int = 16) -> Float[Array, "n 2"]:
    """A canonical polygon as it is in real space at time `t` (s): each edge densified to
    `density` points and mapped through `psi(·, t)`; closed."""
    outline = jnp.asarray(outline)
    closed = jnp.concatenate([outline, outline[:1]])
    s = jnp.linspace(0.0, 1.0, density, endpoint=False)[:, None, None]
    points = (closed[:-1] + s * (closed[1:] - closed[:-1])).transpose(1, 0, 2).reshape(-1, 2)
    points = jnp.concatenate([points, points[:1]])
    return jax.vmap(lambda p: psi(p, t))(points)
