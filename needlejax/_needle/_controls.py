"""The planar needle's control type, apart from its model: `AbstractNeedle`'s planner
defaults build it too (`base.py`), and `planar.py` builds on `base.py`."""

from typing import NamedTuple

from jaxtyping import Array, Bool, Float


class Controls(NamedTuple):
    """Piecewise-constant controls of the planar needle: segment `i` runs bevel `bevel[i]`
    (`+1`, `−1`, or `0` for a pause) for `duration[i]` seconds. Another motion model brings
    its own control type; every control type has a `duration` field."""

    bevel: Float[Array, " segments"]
    """`s = ±1` per segment, or `0`: a pause (not inserted; the tissue keeps moving)."""
    duration: Float[Array, " segments"]
    """Seconds per segment (0 runs nothing: padding)."""

    @property
    def inserting(self) -> Bool[Array, " segments"]:
        """Whether each segment inserts the needle (bevel ±1, not a pause)."""
        return self.bevel != 0
