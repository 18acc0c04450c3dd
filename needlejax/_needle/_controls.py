"""The planar needle's control type, and what every bevel-tip control sequence answers: its
duty cycles, the curvature factor of a duty, the segments that insert."""

from typing import Any, NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float


class Controls(NamedTuple):
    """Piecewise-constant controls of the planar needle: segment `i` runs bevel `bevel[i]`
    (`+1`, `−1`, or `0` for a pause) for `duration[i]` seconds, duty-cycled by `duty[i]`.
    Another motion model brings its own control type; every control type has a `duration`
    field."""

    bevel: Float[Array, " segments"]
    """`s = ±1` per segment, or `0`: a pause (not inserted; the tissue keeps moving)."""
    duration: Float[Array, " segments"]
    """Seconds per segment (0 runs nothing: padding)."""
    duty: Float[Array, " segments"] | None = None
    """The fraction of each segment spent spinning, in [0, 1]: the tip follows an arc of
    curvature `κ·(1 − duty)` (`docs/model.md`, "Duty cycling"); `None` is 0 throughout."""

    @property
    def inserting(self) -> Bool[Array, " segments"]:
        """Whether each segment inserts the needle (bevel ±1, not a pause)."""
        return self.bevel != 0


def duty_of(controls: Any) -> Any:
    """Each segment's duty cycle: `controls.duty`, or zeros for controls without one.

    Args:
        controls: controls with a `duration` and an optional `duty` field.

    Returns:
        An array shaped as `controls.duration`.
    """
    return jnp.zeros_like(controls.duration) if controls.duty is None else controls.duty


def curvature_scale(control: Any) -> Any:
    """`1 − duty`, the factor duty cycling puts on the curvature, or `1.0` without a duty.

    Args:
        control: a control with an optional `duty` field.

    Returns:
        The factor (an array, or the float 1.0).
    """
    return 1.0 if control.duty is None else 1.0 - control.duty


def inserting_segments(controls: Any) -> Any:
    """The segments that insert the needle for some time: not pauses (which keep the
    rotation time they need), not padding (zero durations).

    Args:
        controls: controls with an `inserting` property and a `duration` field.

    Returns:
        One flag per segment.
    """
    return controls.inserting & (controls.duration > 0)
