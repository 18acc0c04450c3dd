"""A workspace whose obstacles and target come from a label image (`docs/images.md`,
"Obstacles and targets from a label image"): each as a signed distance φ (cm, negative
inside), the interpolating cubic B-spline of its exact samples, in 2D or 3D.

A chord meets φ's zero set where sphere tracing (steps of φ / L, L a bound on |∇φ|) first
finds φ below zero, refined by bisection to `TOLERANCE`: a chord that grazes a shape
between its ends is not missed. A polyline's clearance is a lower bound that the spline's
Lipschitz bound makes safe between samples.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._custom_types import Point, ScalarLike
from .._registered.transforms import SplineField
from .base import AbstractWorkspace, Crossings
from .vectors import bounds_exit

TOLERANCE = 1e-6
"""How closely a chord's first meeting with a shape is found, cm."""

MIN_STEP = 1e-3
"""Sphere tracing's shortest step, cm: a dip below zero shallower than `L · MIN_STEP / 2`
between two steps (under 10 µm for L near 1) can go unseen; steps end the loop on a grazing
chord."""

SAMPLES = 8
"""Points per chord where a polyline's clearance is sampled (its ends included)."""


class DistanceField(eqx.Module):
    """A signed distance φ in cm, negative inside: the interpolating cubic B-spline of its
    samples on a grid, continued outside the grid by the distance to it (a 1-Lipschitz
    extension, so no point is NaN)."""

    spline: SplineField
    """The samples' B-spline (one component, cm)."""
    lipschitz: Float[Array, ""]
    """A bound on |∇φ| over the grid, from the coefficients' differences (dimensionless, near
    1): sphere tracing's steps are φ over it."""

    def __call__(self, p: Point) -> Float[Array, ""]:
        """φ at a point.

        Args:
            p: a point, cm.

        Returns:
            The signed distance, cm.
        """
        spline = self.spline
        x = spline.continuous_index(p)
        inside = jnp.clip(x, jnp.asarray(spline.lower), jnp.asarray(spline.upper))
        offset = jnp.linalg.solve(spline.index, inside - x)  # cm, from p to the grid
        squared = jnp.sum(offset * offset)
        positive = squared > 0
        gap = jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)
        return spline.sum(inside)[0] + gap

    def first_meeting(self, a: Point, b: Point, *, inclusive: bool) -> Float[Array, ""]:
        """Where along the chord `a → b` φ first drops below zero (`inclusive`: reaches
        zero), as a fraction of the chord, to `TOLERANCE` cm; `inf` where it does not; 0 when
        `a` itself is there.

        Args:
            a: the chord's start, cm.
            b: its end, cm.
            inclusive: whether φ = 0 counts (a target's boundary does, an obstacle's does not).

        Returns:
            The fraction.
        """
        chord = b - a
        squared = jnp.sum(chord * chord)
        length = jnp.sqrt(jnp.where(squared > 0, squared, 1.0)) * (squared > 0)
        direction = chord / jnp.where(length > 0, length, 1.0)

        def at(s):
            return self(a + s * direction)

        def met(value):
            return value <= 0 if inclusive else value < 0

        def marching(state):
            s, value, _ = state
            return (s < length) & ~met(value)

        def step(state):
            s, value, _ = state
            ahead = jnp.minimum(s + jnp.maximum(value / self.lipschitz, MIN_STEP), length)
            return ahead, at(ahead), s

        start = at(jnp.zeros(()))
        s, value, before = jax.lax.while_loop(marching, step, (jnp.zeros(()), start, jnp.zeros(())))
        found = met(value)
        # Bisection between the last point outside and the first found inside.
        low, high = jnp.where(found, before, s), s

        def wide(bracket):
            return bracket[1] - bracket[0] > TOLERANCE

        def halve(bracket):
            low, high = bracket
            middle = (low + high) / 2
            inside = met(at(middle))
            return jnp.where(inside, low, middle), jnp.where(inside, middle, high)

        _, high = jax.lax.while_loop(wide, halve, (low, high))
        fraction = jnp.where(length > 0, high / jnp.where(length > 0, length, 1.0), 0.0)
        return jnp.where(found, fraction, jnp.inf)

    def polyline_lower_bound(self, points: Float[Array, "K d"]) -> Float[Array, ""]:
        """A lower bound of φ's least value along a polyline: `SAMPLES` points per chord,
        and between two samples `v₁, v₂` a distance `Δ` apart, `(v₁ + v₂ − L Δ) / 2`.

        Args:
            points: the polyline, cm.

        Returns:
            The bound, cm (within `L Δ / 2` of the least value).
        """
        if points.shape[0] == 1:
            return self(points[0])
        a, b = points[:-1], points[1:]
        fractions = jnp.linspace(0.0, 1.0, SAMPLES)
        samples = a[:, None] + fractions[None, :, None] * (b - a)[:, None]
        values = jax.vmap(jax.vmap(self))(samples)
        spacing = jnp.linalg.norm(b - a, axis=-1)[:, None] / (SAMPLES - 1)
        return jnp.min((values[:, 1:] + values[:, :-1] - self.lipschitz * spacing) / 2)


class LabelWorkspace(AbstractWorkspace):
    """Obstacles and a target from a label image, in 2D or 3D (the dimension is the
    bounds'), beside the obstacles, and perhaps the target, of an analytic workspace.
    Built by `needlejax.label_workspace`."""

    bounds: Float[Array, " 2d"]
    """The box, `d` lower limits then `d` upper, cm."""
    obstacles: DistanceField | None
    """The obstacle labels' signed distance, or `None` (only analytic obstacles)."""
    target: DistanceField | None
    """The target label's signed distance, or `None` (the analytic workspace's target)."""
    target_corners: Float[Array, "2 d"]
    """The target's bounding box, its lower then upper corner, cm."""
    target_point: Float[Array, " d"]
    """The target's deepest point (where figures mark it and aims point), cm."""
    analytic: AbstractWorkspace | None
    """Obstacles beside the labels, and the target when `target` is `None`."""

    @property
    def dimension(self) -> int:  # type: ignore[override]
        """The dimension of its points: the bounds'."""
        return self.bounds.shape[0] // 2

    def target_contains(self, p: Point) -> Bool[Array, ""]:
        if self.target is None:
            return self.analytic.target_contains(p)
        return self.target(p) <= 0

    def target_depth(self, p: Point) -> Float[Array, ""]:
        """How deep a point is in the target: `−φ`, positive inside.

        Args:
            p: a point, cm.

        Returns:
            The depth, cm.
        """
        if self.target is None:
            return self.analytic.target_depth(p)
        return -self.target(p)

    def target_box(self) -> tuple[Point, Point]:
        return self.target_corners[0], self.target_corners[1]

    def target_center(self) -> Point:
        """The target's deepest point (a label's voxel farthest inside; the analytic
        target's centre).

        Returns:
            The point, cm.
        """
        return self.target_point

    def point_clearance(self, p: Point) -> Float[Array, ""]:
        distance = jnp.inf if self.analytic is None else self.analytic.point_clearance(p)
        return distance if self.obstacles is None else jnp.minimum(distance, self.obstacles(p))

    def smooth_clearance(self, p: Point, sharpness: ScalarLike = 10.0) -> Float[Array, ""]:
        """A point's signed distance to the obstacles for the optimizer: the labels' φ is
        already C² in the voxels' interior, so only the analytic obstacles are smoothed.

        Args:
            p: a point, cm.
            sharpness: the analytic workspace's smoothing, 1/cm.

        Returns:
            The distance, cm.
        """
        distance = jnp.inf if self.analytic is None else self.analytic.smooth_clearance(p, sharpness)
        return distance if self.obstacles is None else jnp.minimum(distance, self.obstacles(p))

    def clearance(self, points: Float[Array, "K d"]) -> Float[Array, ""]:
        """The least distance between a polyline and any obstacle: exact for the analytic
        ones, a lower bound within `L Δ / 2` for the labels (`DistanceField.polyline_lower_bound`).

        Args:
            points: the polyline, cm.

        Returns:
            The distance, cm.
        """
        distance = jnp.inf if self.analytic is None else self.analytic.clearance(points)
        return (
            distance if self.obstacles is None else jnp.minimum(distance, self.obstacles.polyline_lower_bound(points))
        )

    def crossings(self, a: Point, b: Point, *, check_start: bool = True) -> Crossings:
        analytic = None if self.analytic is None else self.analytic.crossings(a, b, check_start=check_start)
        obstacle = jnp.inf if analytic is None else analytic.obstacle
        if self.obstacles is not None:
            obstacle = jnp.minimum(obstacle, self.obstacles.first_meeting(a, b, inclusive=False))
        if self.target is None:
            target = analytic.target
        else:
            target = self.target.first_meeting(a, b, inclusive=True)
        return Crossings(bounds_exit(a, b, self.bounds, check_start=check_start), obstacle, target)

    def trimmed(self) -> "LabelWorkspace":
        """This workspace with its analytic part trimmed (`AbstractWorkspace.trimmed`).

        Returns:
            The `LabelWorkspace`.
        """
        if self.analytic is None:
            return self
        return LabelWorkspace(
            self.bounds, self.obstacles, self.target, self.target_corners, self.target_point, self.analytic.trimmed()
        )
