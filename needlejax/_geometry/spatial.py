"""The 3D workspace: a box for the bounds, spheres and capsules for the obstacles and a ball
for the target, in canonical space (`docs/model3d.md`, "Planning in 3D").
"""

from collections.abc import Sequence
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._custom_types import Point, ScalarLike
from .._errors import InputError, concrete
from .base import FAR, AbstractWorkspace, Crossings
from .solids import (
    Ball,
    Capsules,
    SpatialObstacles,
    Spheres,
    _obstacle_distance_numpy,
    _padded,
    _require_spatial,
    ball_meeting,
    in_ball,
    obstacle_distance,
    obstacle_entry,
    spatial_path_clearance,
)
from .vectors import _is_numeric, bounds_exit, dot, in_bounds


class SpatialWorkspace(AbstractWorkspace):
    """Everything a 3D planner checks, in canonical space (cm)."""

    bounds: Float[Array, " 6"]
    """`xmin, ymin, zmin, xmax, ymax, zmax`; a point on the boundary counts as inside."""
    obstacles: SpatialObstacles
    """The obstacles."""
    target: Ball
    """The target ball."""

    dimension: ClassVar[int] = 3
    """The dimension of its points."""

    def target_contains(self, p: Point) -> Bool[Array, ""]:
        return in_ball(p, self.target)

    def target_gap_squared(self, p: Point) -> Float[Array, ""]:
        offset = p - self.target.center
        gap = jnp.maximum(jnp.sqrt(dot(offset, offset)) - self.target.radius, 0.0)
        return gap * gap

    def target_box(self) -> tuple[Point, Point]:
        return self.target.center - self.target.radius, self.target.center + self.target.radius

    def target_center(self) -> Point:
        """The target ball's centre.

        Returns:
            The point, cm.
        """
        return self.target.center

    def blocks(self, p: Point) -> Bool[Array, ""]:
        return obstacle_distance(p, self.obstacles) < 0

    def feasible(self, points: Float[Array, "K 3"], clearance: ScalarLike) -> Bool[Array, ""]:
        return spatial_path_feasible(points, self, clearance)

    def clearance(self, points: Float[Array, "K 3"]) -> Float[Array, ""]:
        return spatial_path_clearance(points, self.obstacles)

    def target_depth(self, p: Point) -> Float[Array, ""]:
        """How deep a point is in the target ball: its radius less the distance to its
        centre, positive inside.

        Args:
            p: a point, cm.

        Returns:
            The depth, cm.
        """
        offset = p - self.target.center
        return self.target.radius - jnp.sqrt(dot(offset, offset))

    def point_clearance(self, p: Point) -> Float[Array, ""]:
        return obstacle_distance(p, self.obstacles)

    def trimmed(self) -> "SpatialWorkspace":
        """This workspace without its padding obstacles but one of a kind where none is real
        (for a batch that checks every obstacle at every step; a planner keeps the padding,
        to share compilations).

        Returns:
            The `SpatialWorkspace` (itself, when traced).
        """
        spheres, capsules = self.obstacles
        radii, widths = concrete(spheres.radius), concrete(capsules.radius)
        if radii is None or widths is None:  # traced (under jit or vmap): as it is
            return self
        keep, tubes = radii > 0, widths > 0
        # One padding entry stays where none is real: XLA gets no empty arrays.
        keep[0] |= not keep.any()
        tubes[0] |= not tubes.any()
        obstacles = SpatialObstacles(
            Spheres(*(jnp.asarray(np.asarray(a)[keep]) for a in spheres)),
            Capsules(*(jnp.asarray(np.asarray(a)[tubes]) for a in capsules)),
        )
        return eqx.tree_at(lambda w: w.obstacles, self, obstacles)

    def crossings(self, a: Point, b: Point, *, check_start: bool = True) -> Crossings:
        return Crossings(
            bounds_exit(a, b, self.bounds, check_start=check_start),
            obstacle_entry(a, b, self.obstacles, check_start=check_start),
            ball_meeting(a, b, self.target, check_start=check_start),
        )


def _vector(value: Any, argument: str) -> np.ndarray:
    array = np.asarray(value, dtype=float) if _is_numeric(value) else None
    if array is None or array.shape != (3,) or not np.all(np.isfinite(array)):
        raise InputError(argument, "[x, y, z], finite numbers", value)
    return array


def _radius(value: Any, argument: str) -> float:
    if not _is_numeric(value) or np.ndim(value) != 0 or not np.isfinite(value) or float(value) <= 0:
        raise InputError(argument, "a positive radius (cm)", value)
    return float(value)


def check_spatial_workspace(
    bounds: Any,
    spheres: Sequence[dict] = (),
    capsules: Sequence[dict] = (),
    target: dict | None = None,
    *,
    entry: Sequence[float] | None = None,
) -> None:
    """What makes a 3D workspace one: ordered finite bounds, obstacles of positive radius, a
    target ball inside the bounds whose centre is outside every obstacle, and an entry point
    inside the bounds and outside every obstacle. The scenario files are checked by the same
    function.

    Args:
        bounds: `xmin, ymin, zmin, xmax, ymax, zmax`, cm.
        spheres: `{"center": [x, y, z], "radius": r}` each, cm.
        capsules: `{"a": [x, y, z], "b": [x, y, z], "radius": r}` each, cm.
        target: `{"center": [x, y, z], "radius": r}`, or `None` (nothing to check).
        entry: the entry point, cm, or `None` (nothing to check).

    Raises:
        InputError: naming `workspace.bounds`, `workspace.spheres.i.center`, ...,
            `target.radius`, `target` or `entry`.
    """
    box = np.asarray(bounds, dtype=float) if _is_numeric(bounds) else None
    if box is None or box.shape != (6,) or not np.all(np.isfinite(box)):
        raise InputError("workspace.bounds", "[xmin, ymin, zmin, xmax, ymax, zmax], finite numbers", bounds)
    if not np.all(box[:3] < box[3:]):
        raise InputError("workspace.bounds", "xmin < xmax, ymin < ymax and zmin < zmax", bounds)
    parsed = _parse(spheres, capsules)
    if entry is not None:
        point = _vector(entry, "entry")
        if np.any(point < box[:3]) or np.any(point > box[3:]):
            raise InputError("entry", f"an entry inside workspace.bounds {box.tolist()}")
        distance = _obstacle_distance_numpy(point, *parsed)
        if distance.size and distance.min() <= 0:
            raise InputError("entry", f"an entry outside obstacle {_name(int(distance.argmin()), len(spheres))}")
    if target is None:
        return
    center, radius = _vector(target.get("center"), "target.center"), _radius(target.get("radius"), "target.radius")
    if np.any(center - radius < box[:3]) or np.any(center + radius > box[3:]):
        raise InputError("target", f"a target ball inside the bounds {box.tolist()}")
    distance = _obstacle_distance_numpy(center, *parsed)
    if distance.size and distance.min() <= 0:
        raise InputError("target", f"a target centre outside obstacle {_name(int(distance.argmin()), len(spheres))}")


def _parse(spheres, capsules):
    centers = [_vector(s.get("center"), f"workspace.spheres.{i}.center") for i, s in enumerate(spheres)]
    radii = [_radius(s.get("radius"), f"workspace.spheres.{i}.radius") for i, s in enumerate(spheres)]
    a = [_vector(c.get("a"), f"workspace.capsules.{i}.a") for i, c in enumerate(capsules)]
    b = [_vector(c.get("b"), f"workspace.capsules.{i}.b") for i, c in enumerate(capsules)]
    widths = [_radius(c.get("radius"), f"workspace.capsules.{i}.radius") for i, c in enumerate(capsules)]
    return centers, radii, a, b, widths


def _name(index: int, spheres: int) -> str:
    return f"workspace.spheres.{index}" if index < spheres else f"workspace.capsules.{index - spheres}"


def spatial_workspace(
    bounds: Sequence[float], spheres: Sequence[dict] = (), capsules: Sequence[dict] = (), target: dict | None = None
) -> SpatialWorkspace:
    """A `SpatialWorkspace` from plain values, as the scenario's `[workspace]` and `[target]`
    write them.

    Args:
        bounds: `xmin, ymin, zmin, xmax, ymax, zmax`, cm.
        spheres: `{"center": [x, y, z], "radius": r}` each, cm.
        capsules: `{"a": [x, y, z], "b": [x, y, z], "radius": r}` each, cm.
        target: `{"center": [x, y, z], "radius": r}`, cm.

    Returns:
        The workspace, its obstacle lists padded to a multiple of `BUCKET`.

    Raises:
        InputError: as `check_spatial_workspace` does, and for a missing target.
    """
    if target is None:
        raise InputError("target", "a target ball {center = [x, y, z], radius = r}", None)
    check_spatial_workspace(bounds, spheres, capsules, target)
    centers, radii, a, b, widths = _parse(spheres, capsules)
    far = np.full(3, FAR)

    def pad(rows, count, fill):
        return jnp.asarray(np.array(rows + [fill] * (count - len(rows)), dtype=float).reshape(count, *np.shape(fill)))

    count, capsule_count = _padded(len(centers)), _padded(len(a))
    return SpatialWorkspace(
        bounds=jnp.asarray(bounds, dtype=float),
        obstacles=SpatialObstacles(
            Spheres(pad(centers, count, far), pad(radii, count, 0.0)),
            Capsules(pad(a, capsule_count, far), pad(b, capsule_count, far), pad(widths, capsule_count, 0.0)),
        ),
        target=Ball(jnp.asarray(target["center"], dtype=float), jnp.asarray(target["radius"], dtype=float)),
    )


def spatial_path_feasible(
    points: Float[Array, "K 3"], space: SpatialWorkspace, clearance: ScalarLike
) -> Bool[Array, ""]:
    """Whether a rolled-out 3D segment (every saved sub-step and the chords between them)
    stays inside the box and at least `clearance` outside every obstacle. The box is convex,
    so chords between inside points are inside.

    Args:
        points: the segment's saved positions, cm.
        space: the workspace.
        clearance: the distance to keep, cm.

    Returns:
        The flag.
    """
    _require_spatial("spatial_path_feasible", "points", points)
    return jnp.all(in_bounds(points, space.bounds)) & (spatial_path_clearance(points, space.obstacles) >= clearance)
