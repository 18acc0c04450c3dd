"""The pieces a registration's transform is made of, in cm: affine maps and cubic B-spline
displacement fields on a grid. Each is an `equinox.Module` whose arrays are its
parameters, in any dimension (the shapes say which)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._custom_types import Point
from .bspline import value


class Affine(eqx.Module):
    """`T(p) = A (p − c) + c + t`: ITK's affine, rigid, similarity and translation
    transforms."""

    matrix: Float[Array, "d d"]
    """`A` (dimensionless)."""
    center: Float[Array, " d"]
    """`c`, cm."""
    translation: Float[Array, " d"]
    """`t`, cm."""

    def __call__(self, p: Point) -> Point:
        """`T(p)`.

        Args:
            p: a point, cm.

        Returns:
            Its image, cm.
        """
        return self.matrix @ (p - self.center) + self.center + self.translation


class SplineField(eqx.Module):
    """`T(p) = p + u(p)`, `u` a cubic B-spline over a grid of displacement coefficients.

    The node `j` of the grid sits at `origin + inverse(index) · j`; a point's continuous
    index is `index · (p − origin)`.
    """

    coefficients: Float[Array, "1 *grid d"]
    """The displacement coefficients, cm, one grid (the leading axis holds phases when
    several are blended)."""
    origin: Float[Array, " d"]
    """The physical position of node 0, cm."""
    index: Float[Array, "d d"]
    """From cm to nodes: `inverse(direction · diag(spacing))`, 1/cm."""
    lower: tuple[float, ...] = eqx.field(static=True)
    """The continuous indices where the field is defined, from (inclusive)…"""
    upper: tuple[float, ...] = eqx.field(static=True)
    """…to (exclusive for ITK's B-splines, which vanish past their domain)."""

    @property
    def dimension(self) -> int:
        """2 or 3."""
        return self.origin.shape[0]

    @property
    def grid(self) -> tuple[int, ...]:
        """The grid's shape, in nodes per axis."""
        return self.coefficients.shape[1:-1]

    def continuous_index(self, p: Point) -> Point:
        """Where `p` lies in the grid.

        Args:
            p: a point, cm.

        Returns:
            Its continuous index, in nodes.
        """
        return self.index @ (p - self.origin)

    def displacement(self, p: Point) -> Point:
        """`u(p)` (the first grid's, when several are stacked).

        Args:
            p: a point inside the field's domain, cm.

        Returns:
            The displacement, cm.
        """
        x = self.continuous_index(p)
        return self.guard(x, self.sum(x))

    def sum(self, x: Point) -> Point:
        """The B-spline sum at a continuous index (the first grid's), unguarded.

        Args:
            x: a continuous index inside `[lower, upper]`, in nodes (nothing is clamped).

        Returns:
            The sum, in the coefficients' unit.
        """
        rows = self.coefficients[0].reshape(-1, 1, self.coefficients.shape[-1])
        one = jnp.ones((1,), self.coefficients.dtype)
        return value(rows, jnp.zeros((), jnp.int32), one, x, self.grid)

    def guard(self, x: Point, displacement: Point) -> Point:
        """`displacement`, or NaN where `x` lies outside the domain: there the sum would read
        nodes past the grid, and a rollout that gets there ends `nonfinite`.

        Args:
            x: a continuous index, in nodes.
            displacement: the sum at `x`, cm.

        Returns:
            `displacement`, or NaNs.
        """
        inside = jnp.all((x >= jnp.asarray(self.lower)) & (x < jnp.asarray(self.upper)))
        # A factor, not a `where`: its NaN reaches every derivative too (a `where` would
        # leave J = I outside, and the rollout would go on as if the tissue were still).
        return displacement * jnp.where(inside, 1.0, jnp.nan)

    def __call__(self, p: Point) -> Point:
        """`T(p) = p + u(p)`.

        Args:
            p: a point inside the field's domain, cm.

        Returns:
            Its image, cm.
        """
        return p + self.displacement(p)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Whether points lie where the field is defined.

        Args:
            points: `(..., d)`, cm.

        Returns:
            `(...,)` booleans.
        """
        x = (np.asarray(points) - np.asarray(self.origin)) @ np.asarray(self.index).T
        return np.all((x >= np.asarray(self.lower)) & (x < np.asarray(self.upper)), axis=-1)

    def spacing(self) -> float:
        """The smallest distance between neighbouring nodes, cm."""
        return float(np.min(np.linalg.norm(np.linalg.inv(np.asarray(self.index)), axis=0)))


def same_grid(a: SplineField, b: SplineField) -> bool:
    """Whether two fields share their grid: then their coefficients blend before the sum.

    Args:
        a: a field.
        b: another.

    Returns:
        True when their grids' shape, placement and domain agree.
    """
    return (
        a.coefficients.shape == b.coefficients.shape
        and a.lower == b.lower
        and a.upper == b.upper
        and np.allclose(np.asarray(a.origin), np.asarray(b.origin), rtol=0.0, atol=1e-12)
        and np.allclose(np.asarray(a.index), np.asarray(b.index), rtol=1e-14, atol=0.0)
    )
