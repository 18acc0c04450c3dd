"""ITK transform files and displacement-field images, read by SimpleITK, as the pieces of
`transforms.py` in cm.

B-spline transforms keep ITK's own control grid: their sum is the one ITK evaluates.
Dense displacement fields get the interpolating cubic B-spline of their samples (SciPy's
prefilter with mirrored edges, the values of `scipy.ndimage.map_coordinates(order=3,
mode="mirror")`), not ITK's linear interpolation, whose J jumps at every voxel face.
SimpleITK and SciPy are the optional extra `needlejax[images]`, imported here only.
"""

from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

import jax.numpy as jnp
import numpy as np

from .transforms import Affine, SplineField

UNITS = {"mm": 0.1, "cm": 1.0}
"""cm per unit of a file."""

IMAGE_SUFFIXES = (".nii", ".nii.gz", ".mha", ".mhd", ".nrrd", ".nhdr", ".vtk")
"""Files read as displacement-field images rather than transform files."""


def simpleitk() -> ModuleType:
    """SimpleITK, or an `ImportError` that says what to install."""
    try:
        import SimpleITK
    except ImportError as error:
        raise ImportError(
            "registered maps and label images need SimpleITK and SciPy: pip install 'needlejax[images]'"
        ) from error
    return SimpleITK


def is_image(path: str | Path) -> bool:
    """Whether `path` names an image file (a dense displacement field) by its suffix.

    Args:
        path: a file name.

    Returns:
        True for an image, False for a transform file.
    """
    return str(path).lower().endswith(IMAGE_SUFFIXES)


def read(paths: str | Path | Sequence[str | Path], unit: float) -> tuple:
    """One phase's transform: a file, or a list composed as ITK composes them (the last
    listed is applied first).

    Args:
        paths: a transform file or a displacement-field image, or a list of them.
        unit: cm per unit of the files.

    Returns:
        The phase's pieces, in order (`map.apply` applies the last first).
    """
    sitk = simpleitk()
    if isinstance(paths, str | Path):
        paths = [paths]
    pieces = []
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no such file: {path}")
        if is_image(path):
            pieces.append(field_from_image(sitk.ReadImage(str(path)), unit))
        else:
            pieces.extend(from_transform(sitk.ReadTransform(str(path)), unit))
    return tuple(pieces)


def from_transform(transform, unit: float) -> list:
    """A SimpleITK transform as pieces, in ITK's order (a composite's first added first).

    Args:
        transform: a `SimpleITK.Transform`.
        unit: cm per unit of the transform.

    Returns:
        The pieces.

    Raises:
        ValueError: a kind of transform needlejax cannot evaluate as a smooth map.
    """
    transform = transform.Downcast()
    name = transform.GetName()
    d = transform.GetDimension()
    if name == "CompositeTransform":
        return [
            piece
            for i in range(transform.GetNumberOfTransforms())
            for piece in from_transform(transform.GetNthTransform(i), unit)
        ]
    if name == "BSplineTransform":
        if transform.GetOrder() != 3:
            raise ValueError(f"expected a cubic B-spline transform (order 3), got order {transform.GetOrder()}")
        images = transform.GetCoefficientImages()
        coefficients = np.stack([_array(image) for image in images], axis=-1)
        size = np.asarray(images[0].GetSize(), dtype=float)
        # ITK's transform is the sum inside its domain, one node in from the grid's ends.
        return [_field(images[0], coefficients * unit, unit, lower=np.ones(d), upper=size - 2.0)]
    if name == "DisplacementFieldTransform":
        return [field_from_image(transform.GetDisplacementField(), unit)]
    if name == "IdentityTransform":
        return [Affine(jnp.eye(d), jnp.zeros(d), jnp.zeros(d))]
    if name == "TranslationTransform":
        return [Affine(jnp.eye(d), jnp.zeros(d), jnp.asarray(transform.GetOffset()) * unit)]
    if hasattr(transform, "GetMatrix") and hasattr(transform, "GetCenter"):
        matrix = np.asarray(transform.GetMatrix(), dtype=float).reshape(d, d)
        center = np.asarray(transform.GetCenter(), dtype=float) * unit
        translation = np.asarray(transform.GetTranslation(), dtype=float) * unit
        return [Affine(jnp.asarray(matrix), jnp.asarray(center), jnp.asarray(translation))]
    raise ValueError(f"a {name}, which needlejax cannot evaluate as a smooth map")


def field_from_image(image, unit: float) -> SplineField:
    """A dense displacement field (a vector image) as its interpolating cubic B-spline.

    Args:
        image: a `SimpleITK.Image` of d-vectors, in the file's unit.
        unit: cm per unit.

    Returns:
        The field; defined from the first sample to the last along each axis.
    """
    from scipy import ndimage

    d = image.GetDimension()
    if image.GetNumberOfComponentsPerPixel() != d:
        raise ValueError(
            f"expected a displacement field of {d}-vectors, got {image.GetNumberOfComponentsPerPixel()} components"
        )
    samples = _array(image).astype(float)
    coefficients = np.stack([ndimage.spline_filter(samples[..., a], order=3, mode="mirror") for a in range(d)], axis=-1)
    # Mirrored past each edge, as map_coordinates extends them: nodes −2 … n + 1. The field
    # is defined from the first sample to the last, give or take rounding (the mirrored
    # nodes reach a node further).
    coefficients = np.pad(coefficients, [(2, 2)] * d + [(0, 0)], mode="reflect")
    size = np.asarray(image.GetSize(), dtype=float)
    return _field(image, coefficients * unit, unit, lower=np.full(d, 2.0 - 1e-6), upper=size + 1.0 + 1e-6, shift=2.0)


def _array(image) -> np.ndarray:
    """An image's voxels indexed `[i, j, (k), component]` in ITK's axis order (SimpleITK's
    arrays are `[(k), j, i]`)."""
    sitk = simpleitk()
    array = sitk.GetArrayFromImage(image)
    d = image.GetDimension()
    order = tuple(reversed(range(d))) + tuple(range(d, array.ndim))
    return np.ascontiguousarray(np.transpose(array, order))


def _field(image, coefficients, unit, lower, upper, shift: float = 0.0) -> SplineField:
    """The field on `image`'s grid: node `j` of `coefficients` at index `j − shift`."""
    d = image.GetDimension()
    direction = np.asarray(image.GetDirection(), dtype=float).reshape(d, d)
    to_physical = direction @ np.diag(np.asarray(image.GetSpacing(), dtype=float)) * unit  # cm per node
    origin = np.asarray(image.GetOrigin(), dtype=float) * unit - to_physical @ np.full(d, shift)
    return SplineField(
        jnp.asarray(coefficients[None]),
        jnp.asarray(origin),
        jnp.asarray(np.linalg.inv(to_physical)),
        tuple(float(v) for v in lower),
        tuple(float(v) for v in upper),
    )
