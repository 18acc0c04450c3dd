"""Canonical-space geometry for planning: the workspace bounds, polygonal obstacles and the
target, with vectorised JAX tests of whole rolled-out segments.

Polygons are stored padded to a common vertex count `V` by repeating their first vertex
(the padding edges have zero length, so they change no crossing count and no distance), and
the obstacle list is padded with far-away degenerate polygons: scenarios of the same padded
sizes share one compiled planner.
"""

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import shapely
from jaxtyping import Array, Bool, Float

from ._custom_types import Point, ScalarLike, TissueMap
from ._errors import InputError, concrete
from ._shapes import dimension, require_bounds, require_planar, require_point

FAR = 1e6
"""Where padding polygons sit (cm): never inside, never near."""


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


class Workspace(NamedTuple):
    """Everything a planner checks, in canonical space (cm)."""

    bounds: Float[Array, "4"]
    """`xmin, ymin, xmax, ymax`; a point on the boundary counts as inside."""
    obstacles: Polygons
    """The obstacles."""
    target: Polygons
    """The target: one polygon (`P = 1`)."""

    # What a planner asks of a workspace, in any dimension (`SpatialWorkspace` answers the
    # same questions in 3D): the planner's loop and its default pieces ask only these.
    dimension = 2
    """The dimension of its points."""

    def target_contains(self, p: Point) -> Bool[Array, ""]:
        """Whether a point is in the target.

        Args:
            p: a point, cm.

        Returns:
            The flag.
        """
        return in_target(p, self.target)

    def target_gap2(self, p: Point) -> Float[Array, ""]:
        """The squared distance from a point outside the target to it (the planner's `closest`).

        Args:
            p: a point, cm.

        Returns:
            The squared distance, cm².
        """
        return boundary_distance2(p, self.target)[0]

    def target_box(self) -> tuple[Point, Point]:
        """The target's bounding box (where goal-biased samples are drawn).

        Returns:
            `(lower, upper)` corners, cm.
        """
        return jnp.min(self.target.vertices[0], axis=0), jnp.max(self.target.vertices[0], axis=0)

    def target_center(self) -> Point:
        """The target's centroid (its area's centre).

        Returns:
            The point, cm.
        """
        return polygon_centroid(self.target.vertices[0])

    def blocks(self, p: Point) -> Bool[Array, ""]:
        """Whether a point lies inside an obstacle (a rejected sample).

        Args:
            p: a point, cm.

        Returns:
            The flag.
        """
        return jnp.any(inside(p, self.obstacles))

    def feasible(self, points: Float[Array, "K 2"], clearance: ScalarLike) -> Bool[Array, ""]:
        """Whether a polyline stays in the bounds and `clearance` from every obstacle, every point and chord.

        Args:
            points: the polyline, cm.
            clearance: the distance to keep, cm.

        Returns:
            The flag.
        """
        return path_feasible(points, self, clearance)

    def clearance(self, points: Float[Array, "K 2"]) -> Float[Array, ""]:
        """The least distance between a polyline (points and chords) and any obstacle.

        Args:
            points: the polyline, cm.

        Returns:
            The distance, cm (negative inside an obstacle, in 3D).
        """
        return path_clearance(points, self.obstacles)

    def target_depth(self, p: Point) -> Float[Array, ""]:
        """How deep a point is in the target: the distance to its boundary, positive inside.

        Args:
            p: a point, cm.

        Returns:
            The depth, cm.
        """
        return -signed_distance(p, self.target)

    def point_clearance(self, p: Point) -> Float[Array, ""]:
        """A point's signed distance to the nearest obstacle, negative inside one (`inf`
        without obstacles).

        Args:
            p: a point, cm.

        Returns:
            The distance, cm.
        """
        signed = jnp.where(inside(p, self.obstacles), -1.0, 1.0) * boundary_distance(p, self.obstacles)
        return jnp.min(signed, initial=jnp.inf)

    def trimmed(self) -> "Workspace":
        """This workspace without its padding polygons but one, where none is real (for a
        batch that checks every edge at every step; a planner keeps the padding, to share
        compilations).

        Returns:
            The `Workspace` (itself, when traced).
        """
        vertices = concrete(self.obstacles.vertices)
        if vertices is None:  # traced (under jit or vmap): as it is
            return self
        real = np.all(np.abs(vertices) < FAR, axis=(1, 2))
        real[0] |= not real.any()  # one padding polygon stays where none is real: no empty arrays
        return self._replace(obstacles=Polygons(jnp.asarray(vertices[real])))

    def crossings(self, a: Point, b: Point, *, check_start: bool = True) -> "Crossings":
        """Where along the chord `a → b` it first leaves the bounds, enters an obstacle and
        meets the target (`docs/uncertainty.md`, "Success").

        Args:
            a: the chord's start, cm.
            b: its end, cm.
            check_start: whether to test `a` itself (`False` for a polyline's later chords:
                their start ended the chord before, which found what happens there).

        Returns:
            The `Crossings`, fractions of the chord.
        """
        return Crossings(
            bounds_exit(a, b, self.bounds, check_start=check_start),
            polygon_crossing(a, b, self.obstacles, check_start=check_start),
            polygon_crossing(a, b, self.target, check_start=check_start),
        )


def workspace(
    bounds: Sequence[float], obstacles: Sequence[Sequence[Sequence[float]]], target: Sequence[Sequence[float]]
) -> Workspace:
    """A `Workspace` from plain lists.

    Args:
        bounds: `xmin, ymin, xmax, ymax`, cm.
        obstacles: obstacle outlines, `[[x, y], ...]` each, cm.
        target: the target's outline, cm.

    Returns:
        The `Workspace`, padded to share compilations.

    Raises:
        InputError: as `check_workspace` does.
    """
    check_workspace(bounds, obstacles, target)
    return Workspace(jnp.asarray(bounds, dtype=float), polygons(obstacles), polygons([target], count=1))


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


def _is_numeric(value) -> bool:
    try:
        return np.issubdtype(np.asarray(value).dtype, np.number)
    except (TypeError, ValueError):  # ragged lists
        return False


def check_workspace(bounds: Any, obstacles: Any, target: Any = None) -> None:
    """What makes a workspace one: ordered finite bounds, simple obstacle polygons, and a
    simple target inside the bounds and not inside an obstacle. The scenario files are
    checked by the same function.

    Args:
        bounds: `xmin, ymin, xmax, ymax`, cm.
        obstacles: obstacle outlines.
        target: the target's outline (`None`: no target to check).

    Raises:
        InputError: naming `workspace.bounds`, `workspace.obstacles.i` or `workspace.target`.
    """
    box = np.asarray(bounds, dtype=float) if _is_numeric(bounds) else None
    if box is None or box.shape != (4,) or not np.all(np.isfinite(box)):
        raise InputError("workspace.bounds", "[xmin, ymin, xmax, ymax], finite numbers", bounds)
    xmin, ymin, xmax, ymax = box
    if not (xmin < xmax and ymin < ymax):
        raise InputError("workspace.bounds", "xmin < xmax and ymin < ymax", bounds)
    polygons_ = [check_polygon(o, f"workspace.obstacles.{i}") for i, o in enumerate(obstacles)]
    if target is None:
        return
    goal = check_polygon(target, "workspace.target")
    if not shapely.box(xmin, ymin, xmax, ymax).covers(goal):
        raise InputError("workspace.target", f"a target inside the bounds {box.tolist()}")
    for i, obstacle in enumerate(polygons_):
        if obstacle.covers(goal):
            raise InputError("workspace.target", f"a target outside obstacle workspace.obstacles.{i}")


# --- points --------------------------------------------------------------------------


def dot(u: Float[Array, "... d"], v: Float[Array, "... d"]) -> Float[Array, "..."]:
    """The dot product of vectors over their last axis, in any dimension, written out: a sum
    over an axis of two or three is, for XLA's CPU compiler, a reduction it hands to a
    library call, slow at these sizes; a few products and adds fuse with everything around
    them.

    Args:
        u: vectors, shape `(..., d)`.
        v: vectors, shape `(..., d)` (the same `d`; the other axes broadcast).

    Returns:
        `u·v`, shape `(...)`.

    Raises:
        ValueError: when the two last axes differ.
    """
    size = dimension("dot", "u", u)
    if dimension("dot", "v", v) != size:
        raise ValueError(f"dot: u has shape {jnp.shape(u)} and v {jnp.shape(v)}: their last axes differ")
    return _dot(*coordinates(u, v))


def _cross2(u, v):
    """The planar cross product `u × v` (a scalar). Broadcasts."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def point_segment_distance(p: Point, a: Point, b: Point):
    """Distance from `p` to the segment `ab` (a point when `a == b`), in any dimension.
    Broadcasts.

    Args:
        p: a point, cm.
        a: the segment's start, cm.
        b: the segment's end, cm.

    Returns:
        The distance, cm.
    """
    p, a, b = coordinates(p, a, b)
    ab, ap = _minus(b, a), _minus(p, a)
    length2 = _dot(ab, ab)
    s = jnp.clip(_dot(ap, ab) / jnp.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    offset = tuple(p_i - (a_i + s * ab_i) for p_i, a_i, ab_i in zip(p, a, ab, strict=True))
    return jnp.sqrt(_dot(offset, offset))


def coordinates(*points: Float[Array, "... d"]) -> tuple[tuple[Array, ...], ...]:
    """Each array of points as the tuple of its coordinates (the last axis split off), for
    arithmetic that broadcasts coordinate by coordinate. Broadcasting `(..., d)` arrays would
    hold `d`-wide intermediates that a planner step writes out; over a few chords and
    obstacles they pass 512 bytes, where XLA's CPU runtime stops running a program's kernels
    in one sequence and schedules them as a graph, several times slower for such small
    kernels (`docs/planner.md`, "Speed").

    Args:
        points: arrays of points of one dimension `d` (their other axes broadcast).

    Returns:
        One tuple of `d` arrays per argument.

    Raises:
        ValueError: when the last axes differ.
    """
    sizes = {dimension("coordinates", "points", x) for x in points}
    if len(sizes) != 1:
        raise ValueError(f"coordinates: points of different dimensions, shapes {[jnp.shape(x) for x in points]}")
    (size,) = sizes
    return tuple(tuple(x[..., i] for i in range(size)) for x in points)


def _minus(u, v):
    return tuple(a - b for a, b in zip(u, v, strict=True))


def _dot(u, v):
    total = u[0] * v[0]
    for a, b in zip(u[1:], v[1:], strict=True):
        total = total + a * b
    return total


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


def boundary_distance2(p: Point, polys: Polygons) -> Float[Array, " P"]:
    """Squared distance from `p` to each polygon's boundary (no square root).

    Args:
        p: a point, cm.
        polys: the polygons.

    Returns:
        One squared distance per polygon, cm².
    """
    require_planar("boundary_distance2", "p", p, "polygons are planar")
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


def bounds_margin(p: Point, bounds: Float[Array, " 2d"]) -> Float[Array, " 2d"]:
    """A point's distance to each face of the box `bounds`, in any dimension: positive
    inside, negative beyond that face.

    Args:
        p: a point, cm, shape `(d,)`.
        bounds: the `d` lower limits then the `d` upper, cm.

    Returns:
        `p − lower` then `upper − p`, cm.
    """
    size = dimension("bounds_margin", "p", p)
    require_bounds("bounds_margin", "bounds", bounds, size)
    return jnp.concatenate([p - bounds[:size], bounds[size:] - p])


def in_bounds(p: Float[Array, "... d"], bounds: Float[Array, " 2d"]) -> Bool[Array, "..."]:
    """Whether points lie in the closed box `bounds` (on its boundary counts as inside), in
    any dimension.

    Args:
        p: points, cm, shape `(..., d)`.
        bounds: the `d` lower limits then the `d` upper (`xmin, ymin, xmax, ymax` in the
            plane), cm.

    Returns:
        One flag per point.

    Raises:
        ValueError: when `bounds` does not have `2d` values.
    """
    size = dimension("in_bounds", "p", p)
    require_bounds("in_bounds", "bounds", bounds, size)
    flags = p[..., 0] >= bounds[0]
    for i in range(1, size):
        flags = flags & (p[..., i] >= bounds[i])
    for i in range(size):
        flags = flags & (p[..., i] <= bounds[size + i])
    return flags


# --- segments --------------------------------------------------------------------------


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


def path_feasible(points: Float[Array, "K 2"], space: Workspace, clearance: ScalarLike):
    """Whether a rolled-out segment (every saved sub-step and the chords between them) stays
    inside the bounds and at least `clearance` from every obstacle. The bounds are a convex
    rectangle, so chords between inside points are inside.

    Args:
        points: the segment's saved positions, cm.
        space: the workspace.
        clearance: the distance to keep, cm.

    Returns:
        The flag.
    """
    require_planar("path_feasible", "points", points, "the workspace's obstacles are polygons")
    return jnp.all(in_bounds(points, space.bounds)) & path_clear(points, space.obstacles, clearance)


# --- first crossings along a chord ---------------------------------------------------------
# Where a polyline first does something, as a fraction of the chord it happens on, exactly:
# what classifying a sampled needle needs (`docs/uncertainty.md`, "Success"), in any dimension
# for the bounds (and in 3D for spheres, capsules and the target ball, `_geometry3d.py`).


class Crossings(NamedTuple):
    """Where along one chord `a → b` things first happen, as fractions `f ∈ [0, 1]` of it
    (the point `a + f·(b − a)`), `inf` where they do not: 0 when `a` itself is already out
    of the bounds, in an obstacle or in the target."""

    bounds: Float[Array, ""]
    """Where the chord leaves the closed bounds."""
    obstacle: Float[Array, ""]
    """Where it enters an obstacle (meets its boundary, from outside)."""
    target: Float[Array, ""]
    """Where it meets the target (its boundary or its inside)."""


def bounds_exit(a: Point, b: Point, bounds: Float[Array, " 2d"], *, check_start: bool = True) -> Float[Array, ""]:
    """Where the chord `a → b` first leaves the closed box `bounds`, in any dimension: 0 when
    `a` is outside it, `inf` when the chord stays inside (a point on the boundary is inside).

    Args:
        a: the chord's start, cm, shape `(d,)`.
        b: its end, cm.
        bounds: the `d` lower limits then the `d` upper, cm.
        check_start: whether to test `a` (`False`: it is known to be inside).

    Returns:
        The fraction of the chord, or `inf`.
    """
    size = dimension("bounds_exit", "a", a)
    require_point("bounds_exit", "b", b, size, f"a is a point of {size} coordinates")
    require_bounds("bounds_exit", "bounds", bounds, size)
    first = jnp.full(jnp.shape(a)[:-1], jnp.inf, dtype=jnp.result_type(a, b, float))
    for i in range(size):
        low, high = bounds[i], bounds[size + i]
        step = b[..., i] - a[..., i]
        # Leaving through a face, from inside: the step points out of it, so is not 0.
        for out, face in ((b[..., i] > high, high), (b[..., i] < low, low)):
            first = jnp.minimum(first, jnp.where(out, (face - a[..., i]) / jnp.where(out, step, 1.0), jnp.inf))
    return jnp.where(in_bounds(a, bounds), first, 0.0) if check_start else first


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


# --- real space ------------------------------------------------------------------------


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
