"""Points, vectors and boxes in any dimension: dot products and distances written out
coordinate by coordinate (the fast layout on XLA's CPU runtime), and the bounds box.
"""

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._custom_types import Point
from .._shapes import dimension, require_bounds, require_point


def _is_numeric(value) -> bool:
    try:
        return np.issubdtype(np.asarray(value).dtype, np.number)
    except (TypeError, ValueError):  # ragged lists
        return False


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
