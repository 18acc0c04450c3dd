"""`registered_map`: the tissue map from one registration result per phase of a cycle, read
from ITK files (or SimpleITK transforms) and checked once over the workspace's bounds."""

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .._errors import InputError
from .itk import UNITS, field_from_image, from_transform, is_image, simpleitk
from .map import RegisteredMap, check_folding, check_inside
from .phases import phase_spline

DIRECTIONS = ("reference_to_phase", "phase_to_reference")
"""Which way each transform maps: from the reference phase to phase k (ITK's convention
when the reference is the fixed image), or back."""

INVERSE_POINTS = (8, 64)
"""The fewest and most samples per axis of the grid on which a `phase_to_reference`
transform is inverted (four per node spacing of its finest field between)."""


def registered_map(
    transforms: Sequence,
    period: float | None = None,
    *,
    start: float = 0.0,
    times: Sequence[float] | None = None,
    periodic: bool = True,
    direction: str = "reference_to_phase",
    scale: float = 1.0,
    unit: str = "mm",
    min_determinant: float = 0.2,
    bounds=None,
) -> RegisteredMap:
    """The tissue's motion through K registered phases: `psi(p, t) = p + scale · Σ_k w_k(t) u_k(p)`.

    `u_k(p) = T_k(p) − p`, and `w_k` are the weights of the cubic spline through the phases
    in time, so `psi(·, t_k) = T_k`. Canonical space is the reference phase's physical space
    in cm (the files' coordinates divided by 10 for `unit="mm"`).

    Args:
        transforms: one entry per phase: an ITK transform file (B-spline, displacement
            field, affine, rigid, composite…), a displacement-field image (`.nii.gz`,
            `.mha`, `.nrrd`), a list of them composed as ITK composes them (the last listed
            applied first), or a `SimpleITK.Transform`.
        period: the cycle, s (needed unless `times` is given and `periodic` is false).
        start: the time of phase 0, s, when `times` is not given.
        times: one time per phase, s, increasing, instead of `start + k · period / K`.
        periodic: the periodic spline in time (C², of period `period`); else the clamped
            spline through the phases, held at its end values.
        direction: `"reference_to_phase"` (the default), or `"phase_to_reference"` when
            each phase was the fixed image: then each transform is inverted at load, on a
            grid over `bounds` (SimpleITK's `InvertDisplacementField`).
        scale: multiplies every displacement (dimensionless).
        unit: the files' unit of length, `"mm"` or `"cm"`.
        min_determinant: the least `det J` allowed on the check grid.
        bounds: `(d, 2)` cm: if given, the map is checked over it: inside every field's
            domain, and `det J > min_determinant` at every phase and half-way between.

    Returns:
        The `RegisteredMap`.

    Raises:
        InputError: a missing or unreadable file, a transform that cannot be evaluated, bad
            times, bounds outside a field, or a map that folds the tissue.
    """
    if unit not in UNITS:
        raise InputError("registered_map: unit", f"one of {sorted(UNITS)}", unit)
    if direction not in DIRECTIONS:
        raise InputError("registered_map: direction", f"one of {list(DIRECTIONS)}", direction)
    if isinstance(transforms, str | Path) or len(transforms) == 0:
        raise InputError("registered_map: transforms", "a list with one transform per phase", transforms)
    cm = UNITS[unit]
    phases = _phases(len(transforms), period, start, times, periodic)
    if bounds is not None:
        bounds = np.asarray(bounds, dtype=float)
    sitk = simpleitk()
    chains = []
    for k, entry in enumerate(transforms):
        where = f"registered_map: transforms[{k}]"
        transform = _read(sitk, entry, where)
        if direction == "phase_to_reference":
            if bounds is None:
                raise InputError("registered_map: bounds", "the bounds to invert the transforms over")
            inverse = _inverse(sitk, transform, bounds, _finest(transform, cm), cm)
            chains.append((field_from_image(inverse, cm),))
        else:
            try:
                chains.append(tuple(from_transform(transform, cm)))
            except ValueError as error:
                raise InputError(where, "a transform needlejax can evaluate", str(error)) from None
    try:
        psi = RegisteredMap.from_phases(chains, phases, scale)
    except ValueError as error:
        raise InputError("registered_map: transforms", str(error).removeprefix("expected ")) from None
    if bounds is not None:
        if bounds.ndim != 2 or bounds.shape[1] != 2 or bounds.shape[0] not in (2, 3):
            raise InputError("registered_map: bounds", "(d, 2) numbers, cm: each axis's low and high", bounds.tolist())
        if bounds.shape[0] != psi.dimension:
            raise InputError(
                "registered_map: transforms",
                f"{bounds.shape[0]}D transforms, as the bounds are",
                f"{psi.dimension}D ones",
            )
        # Blended phases share one grid: phase 0's file stands for them all.
        names = ["registered_map: transforms[0]"] if psi.blended is not None else _field_names(chains)
        check_inside(psi, bounds, names)
        check_folding(psi, bounds, min_determinant, cm)
    return psi


def _phases(K, period, start, times, periodic):
    if times is None:
        if period is None:
            raise InputError("registered_map: period", "a period, s (or the phases' times)")
        times = start + np.arange(K) * float(period) / K
    elif len(times) != K:
        raise InputError("registered_map: times", f"one time per phase ({K})", list(times))
    if periodic and period is None:
        raise InputError("registered_map: period", "a period, s, for the periodic spline (or periodic=False)")
    try:
        return phase_spline(times, float(period) if periodic else None)
    except ValueError as error:
        raise InputError("registered_map: times", str(error).removeprefix("expected "), list(times)) from None


def _read(sitk, entry, where):
    """A phase's SimpleITK transform: from a file, an image, a list composed, or as given."""
    if isinstance(entry, sitk.Transform):
        return entry
    paths = [entry] if isinstance(entry, str | Path) else list(entry)
    pieces = []
    for path in map(Path, paths):
        if not path.is_file():
            raise InputError(where, "an existing file", str(path))
        try:
            if is_image(path):
                image = sitk.ReadImage(str(path), sitk.sitkVectorFloat64)
                pieces.append(sitk.DisplacementFieldTransform(image))
            else:
                pieces.append(sitk.ReadTransform(str(path)))
        except RuntimeError as error:
            first = str(error).strip().splitlines()[-1] if str(error).strip() else "unreadable"
            raise InputError(where, "a file SimpleITK reads as a transform", f"{path}: {first}") from None
    return pieces[0] if len(pieces) == 1 else sitk.CompositeTransform(pieces)


def _finest(transform, cm) -> float:
    """The smallest node spacing of `transform`'s fields, cm (infinite for affine ones)."""
    spacings = [piece.spacing() for piece in from_transform(transform, cm) if hasattr(piece, "spacing")]
    return min(spacings, default=np.inf)


def _inverse(sitk, transform, bounds, finest, cm):
    """`transform`'s inverse as a displacement field on a grid over the bounds (a tenth
    wider each side), in the files' unit."""
    low, high = bounds[:, 0] / cm, bounds[:, 1] / cm
    margin = 0.1 * (high - low)
    low, high = low - margin, high + margin
    fewest, most = INVERSE_POINTS
    counts = np.clip(np.ceil(4 * (high - low) * cm / finest) + 1, fewest, most).astype(int)
    spacing = (high - low) / (counts - 1)
    forward = sitk.TransformToDisplacementField(
        transform, sitk.sitkVectorFloat64, counts.tolist(), low.tolist(), spacing.tolist()
    )
    return sitk.InvertDisplacementField(
        forward,
        maximumNumberOfIterations=50,
        maxErrorToleranceThreshold=1e-4,
        meanErrorToleranceThreshold=1e-6,
        enforceBoundaryCondition=False,
    )


def _field_names(chains):
    from .transforms import SplineField

    return [
        f"registered_map: transforms[{k}]"
        for k, chain in enumerate(chains)
        for piece in chain
        if isinstance(piece, SplineField)
    ]


registered_map.smooth_parameters = ("scale",)  # what gradients and sweeps of a scenario reach
