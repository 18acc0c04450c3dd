"""Solids in 3D (`docs/model3d.md`, "Planning in 3D"): spheres and capsules for obstacles (a
capsule is every point within its radius of a segment: a vessel) and a ball for the target,
with exact vectorised tests of whole rolled-out segments: the point–segment distance to a
sphere's centre and the segment–segment distance to a capsule's axis, on every saved point
and every chord between them, no sampling.

Obstacle lists are padded to a multiple of `BUCKET` with far-away spheres and capsules of
radius 0, so workspaces of the same padded sizes share one compiled planner.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._custom_types import Point
from .._shapes import require_spatial
from .vectors import _dot, _minus, coordinates, dot, point_segment_distance

BUCKET = 4
"""Obstacle lists are padded to a multiple of this many entries."""


class Spheres(NamedTuple):
    """Spherical obstacles (padding: radius 0 at `FAR`)."""

    center: Float[Array, "S 3"]
    """Centres, cm."""
    radius: Float[Array, " S"]
    """Radii, cm."""


class Capsules(NamedTuple):
    """Capsule obstacles: the points within `radius` of the segment `a`–`b` (padding: radius
    0 at `FAR`)."""

    a: Float[Array, "C 3"]
    """Axis starts, cm."""
    b: Float[Array, "C 3"]
    """Axis ends, cm."""
    radius: Float[Array, " C"]
    """Radii, cm."""


class Ball(NamedTuple):
    """The target: a closed ball."""

    center: Float[Array, " 3"]
    """Centre, cm."""
    radius: Float[Array, ""]
    """Radius, cm."""


class SpatialObstacles(NamedTuple):
    """A 3D workspace's obstacles: spheres and capsules."""

    spheres: Spheres
    """The spherical obstacles."""
    capsules: Capsules
    """The capsule obstacles."""


def _padded(count: int) -> int:
    return max(BUCKET, -(-count // BUCKET) * BUCKET)


def _obstacle_distance_numpy(p, centers, radii, a, b, widths) -> np.ndarray:
    """Signed distances of `p` to each obstacle, spheres first (for the checks, on the host)."""
    out = [np.linalg.norm(p - c) - r for c, r in zip(centers, radii, strict=True)]
    for start, end, r in zip(a, b, widths, strict=True):
        axis = end - start
        s = np.clip(np.dot(p - start, axis) / max(np.dot(axis, axis), 1e-300), 0.0, 1.0)
        out.append(np.linalg.norm(p - (start + s * axis)) - r)
    return np.asarray(out)


def segment_segment_distance(p0: Point, p1: Point, q0: Point, q1: Point):
    """The least distance between the segments `p0p1` and `q0q1`, exactly, in any dimension
    (either may be a point). Broadcasts.

    The closest parameters `(s, t)` minimise a convex quadratic over the unit square: the
    unconstrained minimiser clamped to `[0, 1]`, then `t` recomputed and clamped, then `s`
    (Ericson, *Real-Time Collision Detection*, 5.1.9), written without branches.

    Args:
        p0: the first segment's start, cm.
        p1: the first segment's end, cm.
        q0: the second segment's start, cm.
        q1: the second segment's end, cm.

    Returns:
        The distance, cm.
    """
    p0, p1, q0, q1 = coordinates(p0, p1, q0, q1)  # (see `coordinates`: no d-wide intermediates)
    d1, d2, r = _minus(p1, p0), _minus(q1, q0), _minus(p0, q0)
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    tiny = 1e-300
    first_point, second_point = a <= tiny, e <= tiny
    # Parallel within 1e-6 rad (sin² ≤ 1e-12): every s is as good, up to that angle times
    # the length; take s = 0, as for a first segment that is a point.
    denom = a * e - b * b
    general = denom > 1e-12 * a * e
    s = jnp.where(general & ~first_point, jnp.clip((b * f - c * e) / jnp.where(general, denom, 1.0), 0.0, 1.0), 0.0)
    t = jnp.where(second_point, 0.0, (b * s + f) / jnp.where(second_point, 1.0, e))
    # t outside [0, 1] (or the second segment a point): clamp it, then take the s nearest
    # that point of the second segment.
    t_clamped = jnp.clip(t, 0.0, 1.0)
    redo = ((t_clamped != t) | second_point) & ~first_point
    s = jnp.where(redo, jnp.clip((b * t_clamped - c) / jnp.where(first_point, 1.0, a), 0.0, 1.0), s)
    offset = tuple(
        (p_i + s * d1_i) - (q_i + t_clamped * d2_i) for p_i, d1_i, q_i, d2_i in zip(p0, d1, q0, d2, strict=True)
    )
    return jnp.sqrt(_dot(offset, offset))


def _require_spatial(function: str, name: str, value) -> None:
    require_spatial(function, name, value, "its obstacles are spheres and capsules")


def obstacle_distance(p: Float[Array, "... 3"], obstacles: SpatialObstacles) -> Float[Array, "..."]:
    """The signed distance of points to the nearest obstacle's surface: negative inside one.

    Args:
        p: points, cm, shape `(..., 3)`.
        obstacles: the obstacles.

    Returns:
        The distance, cm (`FAR`-sized without obstacles).
    """
    _require_spatial("obstacle_distance", "p", p)
    spheres, capsules = obstacles
    point = p[..., None, :]
    to_spheres = jnp.sqrt(dot(point - spheres.center, point - spheres.center)) - spheres.radius
    to_capsules = point_segment_distance(point, capsules.a, capsules.b) - capsules.radius
    nearest = jnp.minimum(jnp.min(to_spheres, axis=-1, initial=jnp.inf), jnp.min(to_capsules, axis=-1, initial=jnp.inf))
    return nearest


def spatial_path_clearance(points: Float[Array, "K 3"], obstacles: SpatialObstacles):
    """The least signed distance between a polyline (its points and the chords between them)
    and any obstacle's surface: negative where it goes inside one. Exact: a chord's distance
    to a sphere is its distance to the centre less the radius, to a capsule its distance to
    the axis less the radius.

    Args:
        points: the polyline, cm.
        obstacles: the obstacles.

    Returns:
        The clearance, cm.
    """
    _require_spatial("spatial_path_clearance", "points", points)
    if points.shape[0] == 1:  # one point, no chord
        return obstacle_distance(points[0], obstacles)
    spheres, capsules = obstacles
    a0, a1 = points[:-1, None, :], points[1:, None, :]
    to_spheres = point_segment_distance(spheres.center[None], a0, a1) - spheres.radius
    to_capsules = segment_segment_distance(a0, a1, capsules.a[None], capsules.b[None]) - capsules.radius
    return jnp.minimum(jnp.min(to_spheres), jnp.min(to_capsules))


def in_ball(p: Float[Array, "... 3"], ball: Ball) -> Bool[Array, "..."]:
    """Whether points lie in the closed target ball.

    Args:
        p: points, cm.
        ball: the target.

    Returns:
        One flag per point.
    """
    _require_spatial("in_ball", "p", p)
    offset = p - ball.center
    return dot(offset, offset) <= ball.radius * ball.radius


def _sphere_roots(a, u, center, radius):
    """The chord `a + f·u` against spheres: `(uu, disc, f)`, the quadratic's leading
    coefficient, its discriminant and its smaller root (where a real one exists)."""
    w = a - center
    uu, uw = dot(u, u), dot(u, w)
    disc = uw * uw - uu * (dot(w, w) - radius * radius)
    f = (-uw - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.where(uu > 0, uu, 1.0)
    return uu, disc, f


def _first(f, hit):
    """The least fraction in [0, 1] where `hit`, or `inf` (also of none at all)."""
    return jnp.min(jnp.where(hit & (f >= 0) & (f <= 1), f, jnp.inf), initial=jnp.inf)


def obstacle_entry(a: Point, b: Point, obstacles: SpatialObstacles, *, check_start: bool = True) -> Float[Array, ""]:
    """Where the chord `a → b` first enters an obstacle (a distance below 0, no clearance):
    0 when `a` is inside one, `inf` when it enters none. Exact: a sphere's quadratic; a
    capsule's as the union of its cylinder's side and its two end balls, the first that the
    chord meets (the cylinder's end discs lie inside the balls).

    Args:
        a: the chord's start, cm (3D).
        b: its end, cm.
        obstacles: the obstacles (padding, of radius 0, is never entered).
        check_start: whether to test `a` (`False`: it is known to be outside them all).

    Returns:
        The fraction of the chord, or `inf`.
    """
    _require_spatial("obstacle_entry", "a", a)
    _require_spatial("obstacle_entry", "b", b)
    u = b - a
    spheres, capsules = obstacles
    uu, disc, f = _sphere_roots(a, u, spheres.center, spheres.radius)
    first = _first(f, (uu > 0) & (disc > 0))
    for end in (capsules.a, capsules.b):
        uu, disc, f = _sphere_roots(a, u, end, capsules.radius)
        first = jnp.minimum(first, _first(f, (uu > 0) & (disc > 0)))
    # The side: the part of u and of a − start normal to the axis, against the radius.
    axis, offset = capsules.b - capsules.a, a - capsules.a
    aa, au, ao = dot(axis, axis), dot(axis, u), dot(axis, offset)
    qa = aa * dot(u, u) - au * au
    qb = aa * dot(u, offset) - ao * au
    qc = aa * dot(offset, offset) - ao * ao - capsules.radius * capsules.radius * aa
    disc = qb * qb - qa * qc
    f = (-qb - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.where(qa > 0, qa, 1.0)
    along = ao + f * au
    first = jnp.minimum(first, _first(f, (qa > 0) & (disc > 0) & (along > 0) & (along < aa)))
    return jnp.where(obstacle_distance(a, obstacles) < 0, 0.0, first) if check_start else first


def ball_meeting(a: Point, b: Point, ball: Ball, *, check_start: bool = True) -> Float[Array, ""]:
    """Where the chord `a → b` first meets the closed target ball: 0 when `a` is in it,
    `inf` when it never meets it.

    Args:
        a: the chord's start, cm (3D).
        b: its end, cm.
        ball: the target.
        check_start: whether to test `a` (`False`: it is known to be outside).

    Returns:
        The fraction of the chord, or `inf`.
    """
    _require_spatial("ball_meeting", "a", a)
    _require_spatial("ball_meeting", "b", b)
    uu, disc, f = _sphere_roots(a, b - a, ball.center, ball.radius)
    first = _first(f, (uu > 0) & (disc >= 0))
    return jnp.where(in_ball(a, ball), 0.0, first) if check_start else first
