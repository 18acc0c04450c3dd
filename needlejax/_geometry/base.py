"""What every workspace is: an `AbstractWorkspace`, the bounds, obstacles and target of a
planning problem in canonical space, and the questions the planner, the judge of sampled
needles (`p_success`), its surrogate, the optimizer's penalties and the figures ask of it.
None of them knows a workspace's kind or dimension: a new kind (obstacles from a label image,
from an implicit function) is a subclass in a file of its own.
"""

import abc
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._custom_types import Point, ScalarLike
from .._errors import InputError
from .vectors import in_bounds

FAR = 1e6
"""Where padding obstacles sit (cm): never inside, never near."""


class Crossings(NamedTuple):
    """Where along one chord `a → b` things first happen, as fractions `f ∈ [0, 1]` of it
    (the point `a + f·(b − a)`), `inf` where they do not: 0 when `a` itself is already out
    of the bounds, in an obstacle or in the target. What classifying a sampled needle needs
    (`docs/uncertainty.md`, "Success"), exactly."""

    bounds: Float[Array, ""]
    """Where the chord leaves the closed bounds."""
    obstacle: Float[Array, ""]
    """Where it enters an obstacle (meets its boundary, from outside)."""
    target: Float[Array, ""]
    """Where it meets the target (its boundary or its inside)."""


class AbstractWorkspace(eqx.Module):
    """Bounds, obstacles and a target in canonical space, cm, in `dimension` dimensions.

    A subclass gives `dimension` and `bounds` and answers the abstract questions below; the
    others have defaults in terms of those, which a subclass may answer faster or more
    exactly. Every point is an array of shape `(dimension,)`, every polyline `(K, dimension)`.
    """

    dimension: eqx.AbstractClassVar[int]
    """The dimension `d` of its points."""
    bounds: eqx.AbstractVar[Array]
    """The box `d` lower limits then `d` upper, cm, shape `(2d,)`; its boundary is inside."""

    @abc.abstractmethod
    def target_contains(self, p: Point) -> Bool[Array, ""]:
        """Whether a point is in the target.

        Args:
            p: a point, cm.

        Returns:
            The flag.
        """

    @abc.abstractmethod
    def target_depth(self, p: Point) -> Float[Array, ""]:
        """How deep a point is in the target: its distance to the target's boundary,
        positive inside, negative outside.

        Args:
            p: a point, cm.

        Returns:
            The depth, cm.
        """

    @abc.abstractmethod
    def target_box(self) -> tuple[Point, Point]:
        """The target's bounding box (where goal-biased samples are drawn).

        Returns:
            `(lower, upper)` corners, cm.
        """

    @abc.abstractmethod
    def point_clearance(self, p: Point) -> Float[Array, ""]:
        """A point's signed distance to the nearest obstacle, negative inside one (`inf`
        without obstacles).

        Args:
            p: a point, cm.

        Returns:
            The distance, cm.
        """

    @abc.abstractmethod
    def clearance(self, points: Float[Array, "K d"]) -> Float[Array, ""]:
        """The least distance between a polyline, its points and the chords between them,
        and any obstacle.

        Args:
            points: the polyline, cm.

        Returns:
            The distance, cm (0 or negative where it enters an obstacle).
        """

    @abc.abstractmethod
    def crossings(self, a: Point, b: Point, *, check_start: bool = True) -> Crossings:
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

    def target_gap_squared(self, p: Point) -> Float[Array, ""]:
        """The squared distance from a point outside the target to it (the planner's
        `closest`); by default from `target_depth`.

        Args:
            p: a point, cm.

        Returns:
            The squared distance, cm² (0 inside).
        """
        gap = jnp.maximum(-self.target_depth(p), 0.0)
        return gap * gap

    def target_center(self) -> Point:
        """The target's centre (where a figure or an aim points); by default its box's.

        Returns:
            The point, cm.
        """
        lower, upper = self.target_box()
        return (lower + upper) / 2

    def blocks(self, p: Point) -> Bool[Array, ""]:
        """Whether a point lies inside an obstacle (a rejected sample); by default where
        `point_clearance` is negative.

        Args:
            p: a point, cm.

        Returns:
            The flag.
        """
        return self.point_clearance(p) < 0

    def feasible(self, points: Float[Array, "K d"], clearance: ScalarLike) -> Bool[Array, ""]:
        """Whether a polyline stays in the bounds and `clearance` from every obstacle, every
        point and chord (the planner's validity test). By default from `in_bounds` (the box
        is convex: points inside it keep their chords inside) and `clearance`.

        Args:
            points: the polyline, cm.
            clearance: the distance to keep, cm.

        Returns:
            The flag.
        """
        return jnp.all(in_bounds(points, self.bounds)) & (self.clearance(points) >= clearance)

    def signed_distance(self, points: Float[Array, "... d"]) -> Float[Array, "..."]:
        """The signed distance of points to the obstacles, negative inside: `point_clearance`
        over any leading axes. What a figure draws of a kind it does not know (the zero
        contour in the plane, sections in 3D).

        Args:
            points: points, cm, shape `(..., d)`.

        Returns:
            One distance per point, cm.
        """
        points = jnp.asarray(points)
        if points.shape[-1:] != (self.dimension,):
            raise ValueError(
                f"{type(self).__name__}.signed_distance: points of shape {points.shape}: expected (..., {self.dimension})"
            )
        flat = points.reshape(-1, self.dimension)
        return jax.vmap(self.point_clearance)(flat).reshape(points.shape[:-1])

    def smooth_clearance(self, p: Point, sharpness: ScalarLike = 10.0) -> Float[Array, ""]:
        """A point's signed distance to the obstacles, smoothed where its gradient jumps, for
        the optimizer's clearance penalty; by default `point_clearance` itself.

        Args:
            p: a point, cm.
            sharpness: how close the smoothing stays to the exact distance, 1/cm (a kind
                whose distance is smooth ignores it).

        Returns:
            The distance, cm.
        """
        return self.point_clearance(p)

    def trimmed(self) -> "AbstractWorkspace":
        """This workspace without the padding that lets workspaces share compilations (for a
        batch that checks every obstacle at every step); by default itself.

        Returns:
            The workspace.
        """
        return self


def check_workspace_kind(where: str, workspace: object) -> AbstractWorkspace:
    """Refuse what is not a workspace.

    Args:
        where: the argument, for the message.
        workspace: the value.

    Returns:
        `workspace`.

    Raises:
        InputError: naming `where`.
    """
    if not isinstance(workspace, AbstractWorkspace):
        raise InputError(
            where,
            "an AbstractWorkspace (needlejax.workspace(...) in the plane, needlejax.spatial_workspace(...) in 3D)",
            type(workspace).__name__,
        )
    return workspace
