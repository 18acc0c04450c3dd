"""What the entry optimizer minimises: the squared distance of the insertion's end to the
target, with penalties for leaving the bounds and nearing the obstacles, in canonical space.
"""

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._custom_types import Scalar, TissueMap
from .._errors import as_numbers, finite
from .._geometry import FAR, AbstractWorkspace, Polygons, SpatialObstacles
from .._needle.base import AbstractNeedle
from .._outcomes import bounds_penalty, bounds_residuals, clearance_penalty, clearance_residuals, final_distance_squared
from .._results import TipPath
from .._rollout import RK4, AbstractSolver, FixedStep, simulate_path
from .freedom import Insertion

UNBOUNDED = (-FAR, -FAR, FAR, FAR)
"""Bounds that bound nothing (an aim problem without `[workspace]`)."""


class Objective(eqx.Module):
    """The loss of an insertion's path: the final tip's squared distance to `center`, plus
    `penalty` times the clearance and bounds penalties (`outcomes.clearance_penalty`,
    `outcomes.bounds_penalty`), all in canonical space. In the path's dimension: a 3D
    needle's path takes a 3D `center` and bounds of six values; the obstacles are a
    workspace of the path's dimension, or a built-in workspace's obstacles.

    Args:
        center: the target's centre, cm, a point of the path's dimension.
        obstacles: an `AbstractWorkspace` (its `smooth_clearance`), planar `Polygons` or 3D
            `SpatialObstacles` (default none: no clearance term).
        bounds: the lower limits then the upper, cm (`xmin, ymin, xmax, ymax` in the
            plane; default none: no bounds term).
        margin: clearance kept from the obstacles, cm.
        penalty: weight of the penalties (their unit, cm², is the distance term's).
        sharpness: the smooth signed distance's sharpness, 1/cm.
    """

    center: Array = eqx.field(converter=as_numbers("Objective.center"))
    """The target's centre, cm."""
    obstacles: AbstractWorkspace | Polygons | SpatialObstacles | None = None
    """The obstacles, or none."""
    bounds: Array | None = eqx.field(
        converter=lambda b: None if b is None else as_numbers("Objective.bounds")(b), default=None
    )
    """The bounds, cm, or none."""
    margin: Array = eqx.field(converter=as_numbers("Objective.margin"), default=0.05)
    """Clearance kept, cm."""
    penalty: Array = eqx.field(converter=as_numbers("Objective.penalty"), default=1e4)
    """The penalties' weight."""
    sharpness: Array = eqx.field(converter=as_numbers("Objective.sharpness"), default=10.0)
    """Soft-minimum sharpness, 1/cm."""

    def __check_init__(self):
        finite("Objective.center", self.center)
        if self.bounds is not None:
            finite("Objective.bounds", self.bounds)
        finite("Objective.margin", self.margin, nonnegative=True)
        finite("Objective.penalty", self.penalty, nonnegative=True)
        finite("Objective.sharpness", self.sharpness, positive=True)

    def __call__(self, path: TipPath) -> Scalar:
        """The loss of `path`, cm²: the sum of squares of `residuals(path)`.

        Args:
            path: a rollout's `TipPath`.

        Returns:
            The loss.
        """
        penalties = []
        if self.obstacles is not None:
            penalties.append(clearance_penalty(path, self.obstacles, margin=self.margin, sharpness=self.sharpness))
        if self.bounds is not None:
            penalties.append(bounds_penalty(path, self.bounds))
        distance2 = final_distance_squared(path, self.center)
        if not penalties:
            return distance2
        return distance2 + self.penalty * sum(penalties[1:], penalties[0])  # as one weighted sum

    def residuals(self, path: TipPath) -> Float[Array, " r"]:
        """The loss as least-squares residuals, cm: the final tip minus `center`, then the
        penalties' residuals (`outcomes.clearance_residuals`, `outcomes.bounds_residuals`)
        times `√penalty`. Their sum of squares is `self(path)`.

        Args:
            path: a rollout's `TipPath`.

        Returns:
            The residuals: the tip's offset first (`d` of them), then the penalties'.
        """
        final_distance_squared(path, self.center)  # refuses a centre of another dimension, by name
        parts = [path.position[-1] - self.center]
        weight = jnp.sqrt(self.penalty)
        if self.obstacles is not None:
            residuals = clearance_residuals(path, self.obstacles, margin=self.margin, sharpness=self.sharpness)
            parts.append(weight * residuals)
        if self.bounds is not None:
            parts.append(weight * bounds_residuals(path, self.bounds))
        return jnp.concatenate(parts)


OPTIMIZE_SOLVER = FixedStep(64, RK4(loop=True))
"""The rollout an optimizer differentiates by default: RK4, 64 steps a segment (the fast
path), its stages in a loop over one rate. An optimization compiles its solve as often as
it runs it: the loop halves the program (a 3D aim's, 16 starts: 17,625 -> 9,454 HLO
instructions, its first call 19.8 -> 9.9 s) and runs as fast (`benchmarks/first_call.py`)."""


def insertion_loss(
    psi: TissueMap,
    needle: AbstractNeedle,
    insertion: Insertion,
    objective: Callable[[TipPath], Scalar],
    *,
    solver: AbstractSolver = OPTIMIZE_SOLVER,
) -> Scalar:
    """The objective of one insertion's rolled-out path.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        insertion: the `Insertion`.
        objective: `objective(path) -> loss`, e.g. an `Objective`.
        solver: the rollout's solver (default `OPTIMIZE_SOLVER`).

    Returns:
        The loss.
    """
    path = simulate_path(psi, needle, insertion.controls, insertion.entry, insertion.entry_time, solver=solver)
    return objective(path)
