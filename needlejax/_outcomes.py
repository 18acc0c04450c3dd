"""Differentiable insertion outcomes: smooth scalar functions of a rollout's `TipPath`.

Each is a plain function of the path (and of the workspace pieces it needs), so
`jax.grad`, `jax.jacfwd` and `jax.vmap` go through it and through the rollout behind it, to
the entry, the needle's parameters, the segment durations and the map's parameters alike.
Everything is measured in canonical space, where the target and the obstacles are fixed.
Each works in the dimension of the path's positions (a planar or a 3D needle alike); the
clearance takes a workspace of the path's dimension (its `smooth_clearance`), or the
obstacles themselves: planar polygons for a planar path, spheres and capsules for a 3D one. A
point, bounds or obstacles of another dimension are refused at trace time, naming the
argument.

    path = nj.simulate_path(psi, needle, controls, entry, t0)
    loss = nj.final_distance_squared(path, center) + 10.0 * nj.optimize.clearance_penalty(path, obstacles, margin=0.05)
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._custom_types import Scalar, ScalarLike
from ._geometry import AbstractWorkspace, Polygons, SpatialObstacles, dot, obstacle_distance, smooth_signed_distance
from ._results import TipPath
from ._shapes import dimension, require_bounds, require_planar, require_point, require_spatial


def _tip_dimension(path: TipPath) -> int:
    return dimension("outcomes", "path.position", path.position)


def final_distance_squared(path: TipPath, center: Float[Array, " d"]) -> Scalar:
    """Squared distance of the final tip to a point (the target's centre).

    Args:
        path: a rollout's `TipPath`.
        center: the point, cm (canonical), of the path's dimension.

    Returns:
        `|p(t_end) - center|²`, cm².
    """
    require_point("final_distance_squared", "center", center, _tip_dimension(path), "the path's positions are")
    offset = path.position[-1] - jnp.asarray(center)
    return dot(offset, offset)


def closest_approach(path: TipPath, center: Float[Array, " d"], *, sharpness: ScalarLike = 10.0) -> Scalar:
    """The closest approach of the tip to a point along the whole path, as a soft minimum over
    the saved points (below the exact minimum by at most `log(m)/sharpness`).

    Args:
        path: a rollout's `TipPath`; points after an early stop are left out.
        center: the point, cm (canonical), of the path's dimension.
        sharpness: the soft minimum's sharpness, 1/cm.

    Returns:
        The soft-minimum distance, cm.
    """
    require_point("closest_approach", "center", center, _tip_dimension(path), "the path's positions are")
    offset = path.position - jnp.asarray(center)
    # sqrt(d² + ε²): smooth where the path passes through the point itself.
    distance = jnp.sqrt(dot(offset, offset) + 1e-12)
    return -jax.nn.logsumexp(jnp.where(path.valid, -sharpness * distance, -jnp.inf)) / sharpness


def clearance_residuals(
    path: TipPath,
    obstacles: AbstractWorkspace | Polygons | SpatialObstacles,
    *,
    margin: ScalarLike = 0.05,
    sharpness: ScalarLike = 10.0,
) -> Float[Array, " m"]:
    """How far each saved point goes inside `margin` of the obstacles, as least-squares
    residuals: `max(0, margin - d)/√m` for `m` saved points, `d` the smooth signed distance
    (`geometry.smooth_signed_distance`), 0 where the point keeps the margin or lies after an
    early stop. Their sum of squares is `clearance_penalty`.

    Args:
        path: a rollout's `TipPath`.
        obstacles: the obstacles (canonical): an `AbstractWorkspace` of the path's
            dimension (its `smooth_clearance`), planar polygons for a planar path, or spheres
            and capsules (`SpatialObstacles`, exact distances) for a 3D one.
        margin: the clearance to keep, cm.
        sharpness: the soft minimum's sharpness over polygons, 1/cm.

    Returns:
        One residual per saved point, cm.

    Raises:
        ValueError: for a path whose dimension is not the obstacles'.
    """
    return _clearance_residuals("clearance_residuals", path, obstacles, margin, sharpness)


def _clearance_residuals(function, path, obstacles, margin, sharpness):
    if isinstance(obstacles, AbstractWorkspace):  # any kind: its own smooth distance
        size = obstacles.dimension
        require_point(function, "path.position", path.position[0], size, f"the workspace's points are {size}D")
        distance = jax.vmap(lambda p: obstacles.smooth_clearance(p, sharpness))(path.position)
    elif isinstance(obstacles, SpatialObstacles):  # exact distances to spheres and capsules
        require_spatial(function, "path.position", path.position, "its obstacles are spheres and capsules")
        distance = obstacle_distance(path.position, obstacles)
    else:
        require_planar(function, "path.position", path.position, "its obstacles are polygons")
        distance = jax.vmap(lambda p: smooth_signed_distance(p, obstacles, sharpness))(path.position)
    inside = jnp.where(path.valid, jnp.maximum(margin - distance, 0.0), 0.0)
    return inside / jnp.sqrt(inside.shape[0])


def clearance_penalty(
    path: TipPath,
    obstacles: AbstractWorkspace | Polygons | SpatialObstacles,
    *,
    margin: ScalarLike = 0.05,
    sharpness: ScalarLike = 10.0,
) -> Scalar:
    """How far the path goes inside `margin` of the obstacles: the mean over the saved points
    of `max(0, margin - d)²`, with `d` the smooth signed distance to the obstacles
    (`geometry.smooth_signed_distance`). Zero on a path that keeps the margin; continuously
    differentiable.

    Args:
        path: a rollout's `TipPath`.
        obstacles: the obstacles (canonical): an `AbstractWorkspace` of the path's
            dimension (its `smooth_clearance`), planar polygons for a planar path, or spheres
            and capsules (`SpatialObstacles`, exact distances) for a 3D one.
        margin: the clearance to keep, cm.
        sharpness: the soft minimum's sharpness over polygons, 1/cm.

    Returns:
        The penalty, cm².

    Raises:
        ValueError: for a path whose dimension is not the obstacles'.
    """
    residuals = _clearance_residuals("clearance_penalty", path, obstacles, margin, sharpness)
    return dot(residuals, residuals)


def bounds_residuals(path: TipPath, bounds: Float[Array, " 2d"]) -> Float[Array, " m*2d"]:
    """How far each saved point lies outside the bounds, coordinate by coordinate, as
    least-squares residuals scaled by `1/√m` for `m` saved points (0 inside, and after an
    early stop). Their sum of squares is `bounds_penalty`.

    Args:
        path: a rollout's `TipPath`.
        bounds: the `d` lower limits then the `d` upper, cm.

    Returns:
        `2d` residuals per saved point, flattened, cm.
    """
    return _bounds_residuals("bounds_residuals", path, bounds)


def _bounds_residuals(function, path, bounds):
    size = _tip_dimension(path)
    require_bounds(function, "bounds", bounds, size)
    bounds = jnp.asarray(bounds)
    low = jnp.maximum(bounds[:size] - path.position, 0.0)
    high = jnp.maximum(path.position - bounds[size:], 0.0)
    outside = jnp.where(path.valid[:, None], jnp.concatenate([low, high], axis=1), 0.0)
    return jnp.ravel(outside) / jnp.sqrt(outside.shape[0])


def bounds_penalty(path: TipPath, bounds: Float[Array, " 2d"]) -> Scalar:
    """How far the path leaves the bounds: the mean over the saved points of the squared
    distance outside the box. Zero inside; continuously differentiable.

    Args:
        path: a rollout's `TipPath`.
        bounds: the `d` lower limits then the `d` upper, cm (`xmin, ymin, xmax, ymax` for a
            planar path, `xmin, ymin, zmin, xmax, ymax, zmax` in 3D).

    Returns:
        The penalty, cm².
    """
    residuals = _bounds_residuals("bounds_penalty", path, bounds)
    return dot(residuals, residuals)


def path_length(path: TipPath) -> Scalar:
    """The length of the tip's canonical trace (chords between saved points): how far the tip
    went through the tissue at rest.

    Args:
        path: a rollout's `TipPath`.

    Returns:
        The length, cm.
    """
    step = jnp.diff(path.position, axis=0)
    # sqrt(|Δ|² + ε²) - ε: smooth through pauses, where consecutive points coincide.
    chords = jnp.sqrt(dot(step, step) + 1e-24) - 1e-12
    return jnp.sum(jnp.where(path.valid[1:], chords, 0.0))
