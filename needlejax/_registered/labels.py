"""`label_workspace`: obstacles and a target from a label image of the reference phase
(`docs/images.md`), read by SimpleITK (only the part over the bounds, where the format
allows it), each label's exact signed distance from SciPy's Euclidean distance transform
with the voxel spacing, and its interpolating cubic B-spline."""

import math
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .._geometry.base import AbstractWorkspace
from .._geometry.labels import DistanceField, LabelWorkspace
from .itk import UNITS, _array, _field, simpleitk

MARGIN = 1.0
"""How far past the bounds the label image is read, cm: distances up to it from a point in
the bounds are exact (a shape farther outside is not seen)."""

PAD = 12
"""Voxels read past the margin on each side: where the crop's edge changes φ's spline by
`0.268^12 ≈ 1e-7` of φ there, under 1e-7 cm inside the margin of a few-cm image."""


def label_workspace(
    labels: Any,
    *,
    obstacles: tuple[int, ...] | list[int] = (),
    target: int | None = None,
    bounds: Any = None,
    unit: str = "mm",
    workspace: AbstractWorkspace | None = None,
    margin: float = MARGIN,
) -> LabelWorkspace:
    """A workspace whose obstacles and target are labels of an image, in 2D or 3D.

    Each shape's signed distance φ (cm, negative inside) is computed once, on the image's
    grid over the bounds plus `margin`: `d_out − d_in − s/2`, the distances from outside
    voxels to the shape's and from inside voxels to the outside's (SciPy's
    `distance_transform_edt` with the spacing), less half the finest spacing `s` so that
    neighbours across the boundary read `±s/2`. Its zero set runs half-way between inside
    and outside voxel centres: within one voxel of the shape the labels were drawn from.
    Between samples φ is their interpolating cubic B-spline.

    Args:
        labels: a label image of the reference phase (any file SimpleITK reads:
            `.nii.gz`, `.mha`, `.nrrd`, …), or a `SimpleITK.Image`, of integers.
        obstacles: the label values that are obstacles (their union).
        target: the target's label value, or `None` to take `workspace`'s target.
        bounds: the box, `d` lower limits then `d` upper, cm; by default `workspace`'s, else
            the image's extent less one voxel.
        unit: the image's unit of length, `"mm"` or `"cm"`.
        workspace: analytic obstacles to keep beside the labels (a `Workspace` or
            `SpatialWorkspace`), and the target when `target` is `None`.
        margin: how far past the bounds the image is read, cm.

    Returns:
        The `LabelWorkspace`.

    Raises:
        InputError: naming `labels` (missing, unreadable, not integers, of another
            dimension than `workspace`), `obstacles` or `target` (a value that does not
            occur within the bounds), or `bounds` (outside the image).
    """
    sitk = simpleitk()
    if unit not in UNITS:
        raise InputError("label_workspace: unit", f"one of {sorted(UNITS)}", unit)
    cm = UNITS[unit]
    if isinstance(margin, bool) or not isinstance(margin, int | float) or not 0 <= margin < math.inf:
        raise InputError("label_workspace: margin", "a distance of 0 cm or more", margin)
    image, reader = _open(sitk, labels)
    d = image.GetDimension()
    if workspace is not None and workspace.dimension != d:
        raise InputError(
            "label_workspace: labels", f"a {workspace.dimension}D image, as the workspace is", f"a {d}D one"
        )
    obstacles = _values(obstacles, "obstacles")
    if target is None and workspace is None:
        raise InputError("label_workspace: target", "a target label, or a workspace whose target to use")
    if target is not None:
        (target,) = _values([target], "target")
        if target in obstacles:
            raise InputError("label_workspace: target", "a label that is not also an obstacle", target)
    _, origin, to_physical, size = _geometry(image, cm)
    spacing = np.asarray(image.GetSpacing(), dtype=float) * cm
    box = _bounds(bounds, workspace, d, origin, to_physical, size)

    # Read the voxels over the bounds and the margin, and `PAD` more: the interpolating
    # spline's prefilter reaches past them by a weight that falls 3.7-fold per voxel.
    corners = _corners(box[:d] - margin, box[d:] + margin)
    index = np.linalg.solve(to_physical, (corners - origin).T).T
    low = np.clip(np.floor(index.min(axis=0)).astype(int) - PAD, 0, size - 1)
    high = np.clip(np.ceil(index.max(axis=0)).astype(int) + PAD, 0, size - 1)
    crop = _read(sitk, image, reader, low, high - low + 1)
    if "int" not in crop.GetPixelIDTypeAsString():
        raise InputError("label_workspace: labels", "an image of integer labels", crop.GetPixelIDTypeAsString())
    voxels = _array(crop)
    fields = {}
    missing = [v for v in obstacles if not np.any(voxels == v)]
    if missing:
        raise InputError("label_workspace: obstacles", f"labels that occur within {margin} cm of the bounds", missing)
    if obstacles:
        fields["obstacles"] = np.isin(voxels, obstacles)
    if target is not None:
        fields["target"] = voxels == target
        centres = _physical(crop, cm, np.argwhere(fields["target"]))
        if not np.any(np.all((centres >= box[:d]) & (centres <= box[d:]), axis=1)):
            raise InputError("label_workspace: target", "a label with voxels within the bounds", target)

    def field(mask):
        return _distance_field(crop, mask, spacing, cm)

    analytic = workspace
    if target is None:
        lower, upper = workspace.target_box()
        target_corners, target_point = jnp.stack([lower, upper]), workspace.target_center()
    else:
        target_corners, target_point = _target_geometry(fields["target"], crop, cm, box)
    return LabelWorkspace(
        bounds=jnp.asarray(box),
        obstacles=field(fields["obstacles"]) if "obstacles" in fields else None,
        target=field(fields["target"]) if "target" in fields else None,
        target_corners=target_corners,
        target_point=target_point,
        analytic=analytic,
    )


def image_bounds(labels: Any, unit: str = "mm") -> list[float]:
    """The bounds `label_workspace` takes by default: the image's extent less one voxel.

    Args:
        labels: a label image file, or a `SimpleITK.Image` (only its header is read).
        unit: the image's unit of length, `"mm"` or `"cm"`.

    Returns:
        `d` lower limits then `d` upper, cm.

    Raises:
        InputError: naming `labels` (missing, unreadable) or `bounds` (an image whose axes
            are not the coordinate axes: its box would not be the image's).
    """
    if unit not in UNITS:
        raise InputError("label_workspace: unit", f"one of {sorted(UNITS)}", unit)
    image, _ = _open(simpleitk(), labels)
    return _bounds(None, None, *_geometry(image, UNITS[unit])).tolist()


def _geometry(image, cm):
    """An image's dimension, origin (cm), cm per voxel along each index, and size."""
    d = image.GetDimension()
    spacing = np.asarray(image.GetSpacing(), dtype=float) * cm
    to_physical = np.asarray(image.GetDirection(), dtype=float).reshape(d, d) * spacing  # cm per voxel
    return d, np.asarray(image.GetOrigin(), dtype=float) * cm, to_physical, np.asarray(image.GetSize())


def _open(sitk, labels):
    """What answers the image's geometry (`GetSize`, `GetSpacing`, …: the image, or a
    reader that has read the file's header) and the reader to stream its voxels, if any."""
    if isinstance(labels, sitk.Image):
        return labels, None
    path = Path(labels)
    if not path.is_file():
        raise InputError("label_workspace: labels", "an existing image file", str(labels))
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    try:
        reader.ReadImageInformation()
    except RuntimeError:
        raise InputError("label_workspace: labels", "an image SimpleITK can read", str(labels)) from None
    return reader, reader  # its geometry is read; its voxels wait for `_read`


def _read(sitk, image, reader, index, size):
    """The voxels `index … index + size − 1`: streamed from the file where its format
    allows, else read whole and cut."""
    index, size = [int(i) for i in index], [int(n) for n in size]
    if reader is None:
        return sitk.RegionOfInterest(image, size, index)
    reader.SetExtractIndex(index)
    reader.SetExtractSize(size)
    try:
        return reader.Execute()
    except RuntimeError:
        raise InputError("label_workspace: labels", "an image SimpleITK can read", reader.GetFileName()) from None


def _values(values, name):
    if isinstance(values, int | np.integer):
        values = [values]
    try:
        values = list(values)
    except TypeError:
        raise InputError(f"label_workspace: {name}", "integer label values", values) from None
    if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in values):
        raise InputError(f"label_workspace: {name}", "integer label values", values)
    return tuple(int(v) for v in values)


def _corners(lower, upper):
    d = len(lower)
    return np.array([[(upper if (k >> a) & 1 else lower)[a] for a in range(d)] for k in range(2**d)])


def _bounds(bounds, workspace, d, origin, to_physical, size):
    """The bounds: given, the workspace's, or the image's extent less one voxel."""
    extent = origin + _corners(np.zeros(d), size - 1.0) @ to_physical.T  # voxel centres
    inner = origin + _corners(np.ones(d), size - 2.0) @ to_physical.T
    if bounds is None and workspace is not None:
        bounds = workspace.bounds
    if bounds is None:
        if not np.all(np.sum(np.abs(to_physical) > 1e-9 * np.abs(to_physical).max(), axis=0) == 1):
            raise InputError("label_workspace: bounds", "the bounds (the image's axes are not the coordinate axes)")
        return np.concatenate([inner.min(axis=0), inner.max(axis=0)])
    box = np.asarray(bounds, dtype=float)
    if box.shape != (2 * d,) or not np.all(np.isfinite(box)) or not np.all(box[:d] < box[d:]):
        raise InputError("label_workspace: bounds", f"{d} lower limits then {d} upper, cm", np.asarray(bounds).tolist())
    index = np.linalg.solve(to_physical, (_corners(box[:d], box[d:]) - origin).T).T
    if np.any(index < -1e-9) or np.any(index > size - 1 + 1e-9):
        low, high = extent.min(axis=0), extent.max(axis=0)
        raise InputError(
            "label_workspace: bounds",
            f"bounds inside the label image's extent {np.concatenate([low, high]).round(6).tolist()} cm",
            box.tolist(),
        )
    return box


def _distance_field(crop, mask, spacing, cm) -> DistanceField:
    """The shape's signed distance on the crop's grid, as its cubic B-spline."""
    from scipy import ndimage

    d = mask.ndim
    if mask.all() or not mask.any():
        # No boundary within the crop: the distance is a bound only (the shape is all
        # there is, or nothing of it is here).
        far = np.full(mask.shape, -1.0 if mask.all() else 1.0) * float(np.sum(spacing * mask.shape))
        distance = far
    else:
        outside = ndimage.distance_transform_edt(~mask, sampling=spacing)
        inside = ndimage.distance_transform_edt(mask, sampling=spacing)
        distance = outside - inside - np.where(mask, -0.5, 0.5) * spacing.min()
    # Interpolating, so φ is exact at every voxel centre; the prefilter rings at the voxels'
    # steps, which loosens the Lipschitz bound (to 2-6 per axis) but not what it bounds.
    coefficients = ndimage.spline_filter(distance, order=3, mode="mirror")
    coefficients = np.pad(coefficients, [(2, 2)] * d, mode="reflect")
    size = np.asarray(mask.shape, dtype=float)
    spline = _field(crop, coefficients[..., None], cm, lower=np.full(d, 2.0), upper=size + 1.0, shift=2.0)
    return DistanceField(spline, jnp.asarray(_lipschitz(coefficients, spacing)))


def _lipschitz(coefficients, spacing) -> float:
    """A bound on the spline's |∇φ|: along axis a its derivative is a quadratic B-spline of
    the coefficients' differences over the spacing, bounded by their largest."""
    slopes = [np.abs(np.diff(coefficients, axis=a)).max() / spacing[a] for a in range(coefficients.ndim)]
    return float(np.sqrt(np.sum(np.square(slopes))))


def _physical(image, cm, index):
    """Points of an image's continuous index (rows), cm."""
    _, origin, to_physical, _ = _geometry(image, cm)
    return origin + np.asarray(index, dtype=float) @ to_physical.T


def _target_geometry(mask, crop, cm, box):
    """The target's voxels' bounding box (by their faces, within the bounds) and its deepest
    voxel's centre."""
    from scipy import ndimage

    d = mask.ndim
    where = np.argwhere(mask)
    points = _physical(crop, cm, _corners(where.min(axis=0) - 0.5, where.max(axis=0) + 0.5))
    lower = np.maximum(points.min(axis=0), box[:d])
    upper = np.minimum(points.max(axis=0), box[d:])
    spacing = np.asarray(crop.GetSpacing(), dtype=float) * cm
    deepest = np.unravel_index(np.argmax(ndimage.distance_transform_edt(mask, sampling=spacing)), mask.shape)
    return jnp.asarray(np.stack([lower, upper])), jnp.asarray(_physical(crop, cm, [deepest])[0])
