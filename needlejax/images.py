"""Tissue from images (`docs/images.md`): the registered map's pieces, for building one
from arrays rather than files, and the distance field of a label workspace.
`RegisteredMap`, `registered_map`, `LabelWorkspace` and `label_workspace` are top-level
names.

    from needlejax import images
    phases = images.phase_spline([0.0, 1.0, 2.0, 3.0], period=4.0)
"""

from ._geometry.labels import DistanceField as DistanceField
from ._registered.phases import PhaseSpline as PhaseSpline
from ._registered.phases import phase_spline as phase_spline
from ._registered.transforms import Affine as Affine
from ._registered.transforms import SplineField as SplineField

__all__ = ["Affine", "DistanceField", "PhaseSpline", "SplineField", "phase_spline"]
