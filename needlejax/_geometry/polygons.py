"""Planar polygons: packing and checking outlines, inside tests, exact and smooth distances,
path clearance and the first crossing of a chord, and an outline carried into real space.

Polygons are stored padded to a common vertex count `V` by repeating their first vertex
(the padding edges have zero length, so they change no crossing count and no distance), and
an obstacle list is padded with far-away degenerate polygons: workspaces of the same padded
sizes share one compiled planner.
"""

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import shapely
from jaxtyping import Array, Bool, Float

from .._custom_types import Point, ScalarLike, TissueMap
from .._errors import InputError
from .._shapes import require_planar
from .base import FAR
from .vectors import _is_numeric, dot, point_segment_distance


class Polygons(NamedTuple):
    """`P` simple planar polygons (convex or not), each closed: `vertices[:, -1] == vertices[:, 0]`.
    The functions that take polygons take planar points, and refuse others at trace time."""

    vertices: Float[Array, "P V 2"]
    """Vertices, cm, padded by repeating each polygon's first vertex."""

    @property
    def starts(self) -> Float[Array, "P V-1 2"]:
        """Each edge's first vertex."""
        return self.vertices[:, :-1]

    @property
    def ends(self) -> Float[Array, "P V-1 2"]:
        """Each edge's last vertex."""
        return self.vertices[:, 1:]


def _bucket(n: int, step: int) -> int:
    """`n` rounded up to 1, 2, 4, …, `step`, then to a multiple of `step`: workspaces of
    similar sizes share one compilation, and a small one does not pay for a big padding
    (every padded edge is tested at every step of a planner)."""
    if n <= step:
        return min(step, 1 << max(n - 1, 0).bit_length())
    return -(-n // step) * step


def polygons(
    outlines: Sequence[Sequence[Sequence[float]]], count: int | None = None, vertices: int | None = None
) -> Polygons:
    """Pack vertex lists into `Polygons`, padded so that workspaces share compilations.

    Args:
        outlines: polygons as `[[x, y], ...]` vertex lists, cm.
        count: polygons after padding (default: rounded up to 1, 2, 4, then a multiple of 4).
        vertices: vertices per polygon after padding (default: rounded up to 4 or 8, then a
            multiple of 8).

    Returns:
        The `Polygons`.

    Raises:
        ValueError: when the outlines do not fit.
    """
    count = _bucket(len(outlines), 4) if count is None else count
    vertices = max(4, _bucket(max((len(o) for o in outlines), default=3), 8)) if vertices is None else vertices
    if len(outlines) > count or any(len(o) > vertices for o in outlines):
        raise ValueError(f"{len(outlines)} polygons do not fit in {count} × {vertices} vertices")
    packed = np.full((count, vertices + 1, 2), FAR)
    for i, outline in enumerate(outlines):
        outline = np.asarray(outline, dtype=float)
        packed[i, : len(outline)] = outline
        packed[i, len(outline) :] = outline[0]
    return Polygons(jnp.asarray(packed))


def polygon_centroid(vertices: Float[Array, "V 2"]) -> Point:
    """The centroid of a closed polygon's area (the shoelace formula: repeated vertices, as
    padding adds, change nothing).

    Args:
        vertices: the outline, cm, closed (`vertices[-1] == vertices[0]`) or not.

    Returns:
        The centroid, cm.
    """
    vertices = jnp.asarray(vertices)
    require_planar("polygon_centroid", "vertices", vertices, "polygons are planar")
    start, end = vertices, jnp.roll(vertices, -1, axis=0)
    cross = _cross2(start, end)
    area = jnp.sum(cross) / 2
    return jnp.sum((start + end) * cross[:, None], axis=0) / (6 * area)


def rectangle(center: Sequence[float], half_size: Sequence[float]) -> list[list[float]]:
    """The outline of an axis-aligned rectangle, counter-clockwise.

    Args:
        center: `(x, y)`, cm.
        half_size: `(hx, hy)`, cm.

    Returns:
        Four `[x, y]` corners.

    Raises:
        InputError: for half sizes that are not positive.
    """
    (cx, cy), (hx, hy) = center, half_size
    if not (hx > 0 and hy > 0):
        raise InputError("rectangle: half_size", "positive half sizes (cm)", list(half_size))
    return [[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy]]


def check_polygon(vertices: Any, argument: str) -> Any:
    """A simple polygon of at least 3 distinct vertices, as shapely judges it.

    Args:
        vertices: `[[x, y], ...]`, cm.
        argument: where, for the message.

    Returns:
        The shapely `Polygon`.

    Raises:
        InputError: naming `argument` and shapely's reason.
    """
    array = np.asarray(vertices, dtype=float) if _is_numeric(vertices) else None
    if array is None or array.ndim != 2 or array.shape[1] != 2:
        raise InputError(argument, "a polygon: a list of [x, y] vertices", vertices)
    if len(array) < 3:
        raise InputError(argument, "a polygon with at least 3 vertices", vertices)
    if not np.all(np.isfinite(array)):
        raise InputError(argument, "finite vertices", vertices)
    polygon = shapely.Polygon(array)
    if not polygon.is_valid or len({tuple(v) for v in array}) < len(array):
        reason = shapely.is_valid_reason(polygon) if not polygon.is_valid else "a vertex repeats"
        raise InputError(argument, f"a simple polygon ({reason})")
    return polygon


def _cross2(u, v):
    """The planar cross product `u × v` (a scalar). Broadcasts."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def inside(p: Point, polys: Polygons) -> Bool[Array, " P"]:
    """Whether `p` is strictly inside each polygon (even-odd rule).

    Args:
        p: a point, cm.
        polys: the polygons.

    Returns:
        One flag per polygon.
    """
    require_planar("inside", "p", p, "polygons are planar")
    a, b = polys.starts, polys.ends
    crosses = (a[..., 1] > p[1]) != (b[..., 1] > p[1])
    # p.x < the edge's x at p.y, multiplied through by dy (no division; dy ≠ 0 where it
    # crosses), the inequality flipping with dy's sign.
    dy = b[..., 1] - a[..., 1]
    left = (p[0] - a[..., 0]) * dy - (p[1] - a[..., 1]) * (b[..., 0] - a[..., 0])
    return jnp.sum(crosses & (left * dy < 0), axis=-1) % 2 == 1


def boundary_distance_squared(p: Point, polys: Polygons) -> Float[Array, " P"]:
    """Squared distance from `p` to each polygon's boundary (no square root).

    Args:
        p: a point, cm.
        polys: the polygons.

    Returns:
        One squared distance per polygon, cm².
    """
    require_planar("boundary_distance_squared", "p", p, "polygons are planar")
    a, b = polys.starts, polys.ends
    ab, ap = b - a, p - a
    length2 = dot(ab, ab)
    s = jnp.clip(dot(ap, ab) / jnp.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    offset = p - (a + s[..., None] * ab)
    return jnp.min(dot(offset, offset), axis=-1)


def boundary_distance(p: Point, polys: Polygons) -> Float[Array, " P"]:
    """Distance from `p` to each polygon's boundary.

    Args:
        p: a point, cm.
        polys: the polygons.

    Returns:
        One distance per polygon, cm.
    """
    require_planar("boundary_distance", "p", p, "polygons are planar")
    return jnp.min(point_segment_distance(p, polys.starts, polys.ends), axis=-1)


def signed_distance(p: Point, polys: Polygons):
    """Signed distance to the nearest polygon: negative inside one.

    Args:
        p: a point, cm.
        polys: the polygons.

    Returns:
        The signed distance, cm.
    """
    return jnp.min(jnp.where(inside(p, polys), -1.0, 1.0) * boundary_distance(p, polys))


def smooth_boundary_distance(p: Point, polys: Polygons, power: ScalarLike = 16.0) -> Float[Array, " P"]:
    """A smooth distance from `p` to each polygon's boundary: the power mean
    `(Σ_i d_i^-power)^(-1/power)` of the distances `d_i` to its edges, where the exact distance
    is their minimum. It is 0 on the boundary, between `E^(-1/power)` times the exact
    distance and the exact distance (`E` the polygon's edges), and has no kink where the
    nearest edge changes (the medial axis); continuously differentiable off the boundary.

    Args:
        p: a point, cm.
        polys: the polygons (padding edges of zero length are left out).
        power: the mean's exponent; larger is nearer the exact distance.

    Returns:
        One distance per polygon, cm (`FAR` for a padding polygon).
    """
    require_planar("smooth_boundary_distance", "p", p, "polygons are planar")
    a, b = polys.starts, polys.ends
    ab, ap = b - a, p - a
    length2 = dot(ab, ab)
    edge = length2 > 0
    s = jnp.clip(dot(ap, ab) / jnp.where(edge, length2, 1.0), 0.0, 1.0)
    offset = p - (a + s[..., None] * ab)
    distance2 = dot(offset, offset)
    # In logarithms: d^-power overflows near the boundary, its logarithm does not.
    logs = jnp.where(edge, -0.5 * power * jnp.log(jnp.where(edge, distance2, 1.0)), -jnp.inf)
    real = jnp.any(edge, axis=-1)
    mean = jnp.exp(-jax.nn.logsumexp(jnp.where(real[..., None], logs, 0.0), axis=-1) / power)
    return jnp.where(real, mean, FAR)


def smooth_signed_distance(p: Point, polys: Polygons, sharpness: ScalarLike = 10.0, power: ScalarLike = 16.0):
    """A smooth signed distance to the polygons, for gradients: negative inside one. Each
    polygon's `smooth_boundary_distance`, signed, then a soft minimum over the polygons
    (below their least by at most `log(P)/sharpness`). Outside every polygon it is below the
    exact `signed_distance`: a clearance it reports is kept.

    Args:
        p: a point, cm.
        polys: the polygons.
        sharpness: the soft minimum's sharpness over polygons, 1/cm.
        power: the power mean's exponent over each polygon's edges.

    Returns:
        The smooth signed distance, cm.
    """
    signed = jnp.where(inside(p, polys), -1.0, 1.0) * smooth_boundary_distance(p, polys, power)
    return -jax.nn.logsumexp(-sharpness * signed) / sharpness


def in_target(p: Point, target: Polygons) -> Bool[Array, ""]:
    """Whether `p` is strictly inside the target.

    Args:
        p: a point, cm.
        target: the target (one polygon).

    Returns:
        The flag.
    """
    return inside(p, target)[0]


def target_distance(p: Point, target: Polygons):
    """0 inside the target, else the distance to it.

    Args:
        p: a point, cm.
        target: the target (one polygon).

    Returns:
        The distance, cm.
    """
    return jnp.where(in_target(p, target), 0.0, boundary_distance(p, target)[0])


def _orientation(a, b, c):
    return jnp.sign(
        (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])
    )


def segment_distance(a0, a1, b0, b1):
    """Distance between segments `a0a1` and `b0b1`: 0 when they cross, else the least of the
    four endpoint-to-segment distances. Broadcasts.

    Args:
        a0: first segment's start, cm.
        a1: first segment's end, cm.
        b0: second segment's start, cm.
        b1: second segment's end, cm.

    Returns:
        The distance, cm.
    """
    require_planar("segment_distance", "a0", a0, "the crossing test is planar")
    require_planar("segment_distance", "b0", b0, "the crossing test is planar")
    crossing = (_orientation(a0, a1, b0) * _orientation(a0, a1, b1) < 0) & (
        _orientation(b0, b1, a0) * _orientation(b0, b1, a1) < 0
    )
    nearest = jnp.minimum(
        jnp.minimum(point_segment_distance(a0, b0, b1), point_segment_distance(a1, b0, b1)),
        jnp.minimum(point_segment_distance(b0, a0, a1), point_segment_distance(b1, a0, a1)),
    )
    return jnp.where(crossing, 0.0, nearest)


def path_clearance(points: Float[Array, "K 2"], obstacles: Polygons):
    """The least distance between a polyline (its points and the chords between them) and any
    obstacle's boundary; negative when the polyline starts inside an obstacle. A polyline at
    positive distance crosses no boundary, so its first point tells whether it lies inside.

    Args:
        points: the polyline, cm.
        obstacles: the obstacles.

    Returns:
        The clearance, cm (-1 when buried).
    """
    require_planar("path_clearance", "points", points, "polygons are planar")
    a0, a1 = points[:-1, None, None, :], points[1:, None, None, :]
    distance = jnp.min(segment_distance(a0, a1, obstacles.starts[None], obstacles.ends[None]))
    return jnp.where(jnp.any(inside(points[0], obstacles)), -1.0, distance)


def _near(p, a, b, clearance2):
    """Whether `p` is closer than `sqrt(clearance2)` to segment `ab`, without a division or
    a square root. Broadcasts."""
    ab, ap, bp = b - a, p - a, p - b
    length2 = dot(ab, ab)
    along = dot(ap, ab)
    cross = ap[..., 0] * ab[..., 1] - ap[..., 1] * ab[..., 0]
    return jnp.where(
        along <= 0,
        dot(ap, ap) < clearance2,
        jnp.where(along >= length2, dot(bp, bp) < clearance2, cross * cross < clearance2 * length2),
    )


def path_clear(points: Float[Array, "K 2"], obstacles: Polygons, clearance: ScalarLike) -> Bool[Array, ""]:
    """Whether a polyline (its points and the chords between them) keeps at least
    `clearance` from every obstacle and starts outside them all: `path_clearance(points,
    obstacles) >= clearance`, but cheaper (no square roots, no divisions), and a chord that
    crosses an edge is never clear, even at `clearance = 0`.

    Args:
        points: the polyline, cm.
        obstacles: the obstacles.
        clearance: the distance to keep, cm.

    Returns:
        The flag.
    """
    require_planar("path_clear", "points", points, "polygons are planar")
    a0, a1 = points[:-1, None, None, :], points[1:, None, None, :]
    b0, b1 = obstacles.starts[None], obstacles.ends[None]
    crossing = (_orientation(a0, a1, b0) * _orientation(a0, a1, b1) < 0) & (
        _orientation(b0, b1, a0) * _orientation(b0, b1, a1) < 0
    )
    c2 = clearance * clearance
    near = _near(a0, b0, b1, c2) | _near(a1, b0, b1, c2) | _near(b0, a0, a1, c2) | _near(b1, a0, a1, c2)
    return ~jnp.any(crossing | near) & ~jnp.any(inside(points[0], obstacles))


def polygon_crossing(a: Point, b: Point, polys: Polygons, *, check_start: bool = True) -> Float[Array, ""]:
    """Where the chord `a → b` first meets any polygon's boundary: 0 when `a` is inside one,
    `inf` when it meets none. For an obstacle it is where the chord enters it (it starts
    outside), for the target where it first touches it (a chord that crosses a corner
    counts).

    Args:
        a: the chord's start, cm (planar).
        b: its end, cm.
        polys: the polygons (padding edges, of zero length, meet nothing).
        check_start: whether to test `a` (`False`: it is known to be outside them all).

    Returns:
        The fraction of the chord, or `inf`.
    """
    require_planar("polygon_crossing", "a", a, "polygons are planar")
    require_planar("polygon_crossing", "b", b, "polygons are planar")
    # a + f·u = start + g·edge: f and g by Cramer's rule (a parallel edge meets nothing,
    # but at its ends, which the neighbouring edges meet).
    u, edge, w = b - a, polys.ends - polys.starts, polys.starts - a
    denominator = _cross2(u, edge)
    safe = jnp.where(denominator != 0, denominator, 1.0)
    f, g = _cross2(w, edge) / safe, _cross2(w, u) / safe
    meets = (denominator != 0) & (f >= 0) & (f <= 1) & (g >= 0) & (g <= 1)
    first = jnp.min(jnp.where(meets, f, jnp.inf), initial=jnp.inf)
    return jnp.where(jnp.any(inside(a, polys)), 0.0, first) if check_start else first


def real_outline(psi: TissueMap, outline: Float[Array, "V 2"], t: ScalarLike, density: int = 16) -> Float[Array, "n 2"]:
    """A canonical polygon as it is in real space at time `t`: each edge densified and mapped
    through `psi(·, t)`.

    Args:
        psi: the tissue map.
        outline: the canonical outline, cm.
        t: time, s.
        density: points per edge.

    Returns:
        The closed real outline, cm.
    """
    outline = jnp.asarray(outline)
    require_planar("real_outline", "outline", outline, "polygons are planar")
    closed = jnp.concatenate([outline, outline[:1]])
    s = jnp.linspace(0.0, 1.0, density, endpoint=False)[:, None, None]
    points = (closed[:-1] + s * (closed[1:] - closed[:-1])).transpose(1, 0, 2).reshape(-1, 2)
    points = jnp.concatenate([points, points[:1]])
    return jax.vmap(lambda p: psi(p, t))(points)
