"""The planar workspace: bounds, polygonal obstacles and a polygonal target, in canonical
space, with vectorised JAX tests of whole rolled-out segments.
"""

from collections.abc import Sequence
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import shapely
from jaxtyping import Array, Bool, Float

from .._custom_types import Point, ScalarLike
from .._errors import InputError, concrete
from .._shapes import require_planar
from .base import FAR, AbstractWorkspace, Crossings
from .polygons import (
    Polygons,
    boundary_distance,
    boundary_distance_squared,
    check_polygon,
    in_target,
    inside,
    path_clear,
    path_clearance,
    polygon_centroid,
    polygon_crossing,
    polygons,
    signed_distance,
    smooth_signed_distance,
)
from .vectors import _is_numeric, bounds_exit, in_bounds


class Workspace(AbstractWorkspace):
    """Everything a planner checks, in canonical space (cm)."""

    bounds: Float[Array, "4"]
    """`xmin, ymin, xmax, ymax`; a point on the boundary counts as inside."""
    obstacles: Polygons
    """The obstacles."""
    target: Polygons
    """The target: one polygon (`P = 1`)."""

    dimension: ClassVar[int] = 2
    """The dimension of its points."""

    def target_contains(self, p: Point) -> Bool[Array, ""]:
        return in_target(p, self.target)

    def target_gap_squared(self, p: Point) -> Float[Array, ""]:
        return boundary_distance_squared(p, self.target)[0]

    def target_box(self) -> tuple[Point, Point]:
        return jnp.min(self.target.vertices[0], axis=0), jnp.max(self.target.vertices[0], axis=0)

    def target_center(self) -> Point:
        """The target's centroid (its area's centre).

        Returns:
            The point, cm.
        """
        return polygon_centroid(self.target.vertices[0])

    def blocks(self, p: Point) -> Bool[Array, ""]:
        return jnp.any(inside(p, self.obstacles))

    def feasible(self, points: Float[Array, "K 2"], clearance: ScalarLike) -> Bool[Array, ""]:
        return path_feasible(points, self, clearance)

    def clearance(self, points: Float[Array, "K 2"]) -> Float[Array, ""]:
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
        signed = jnp.where(inside(p, self.obstacles), -1.0, 1.0) * boundary_distance(p, self.obstacles)
        return jnp.min(signed, initial=jnp.inf)

    def smooth_clearance(self, p: Point, sharpness: ScalarLike = 10.0) -> Float[Array, ""]:
        """A point's smooth signed distance to the obstacles (`smooth_signed_distance`): the
        exact distance's soft minimum over polygons and edges.

        Args:
            p: a point, cm.
            sharpness: the soft minimum's sharpness over polygons, 1/cm.

        Returns:
            The distance, cm.
        """
        return smooth_signed_distance(p, self.obstacles, sharpness)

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
        return eqx.tree_at(lambda w: w.obstacles, self, Polygons(jnp.asarray(vertices[real])))

    def crossings(self, a: Point, b: Point, *, check_start: bool = True) -> "Crossings":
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
