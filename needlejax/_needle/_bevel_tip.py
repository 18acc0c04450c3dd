"""What the planar and the 3D bevel-tip needles share beside their controls: the checks of
their parameters, and the parts of a sampled needle that do not depend on the dimension
(its curvature, its segments' durations; `docs/uncertainty.md`)."""

from typing import Any

import equinox as eqx
import jax.numpy as jnp

from .._errors import InputError, concrete, finite
from ._controls import inserting_segments


def check_needle(needle: Any) -> None:
    """Refuse a bevel-tip needle whose concrete parameters cannot be: a curvature that is not
    finite, a speed that is not positive, a negative rotation time (traced values pass).

    Args:
        needle: a needle with `curvature`, `speed` and `rotation_time` fields.

    Raises:
        InputError: naming the field.
    """
    name = type(needle).__name__
    finite(f"{name}.curvature", needle.curvature)
    finite(f"{name}.speed", needle.speed, positive=True)
    finite(f"{name}.rotation_time", needle.rotation_time, nonnegative=True)


def refuse_noise(noise: Any, names: tuple[str, ...], kind: str) -> None:
    """Refuse standard deviations another model's insertion takes, given as concrete values
    other than 0.

    Args:
        noise: the `Noise`.
        names: its fields this model has no use for.
        kind: what the names perturb (`"a 3D insertion"`), for the message.

    Raises:
        InputError: naming the first such field.
    """
    for name in names:
        value = concrete(getattr(noise, name))
        if value is not None and value != 0:
            raise InputError(f"Noise.{name}", f"0 for this entry ({name} perturbs {kind})", value)


def with_curvature_noise(needle: Any, noise: Any, draws: Any) -> Any:
    """The needle with its curvature `κ·(1 + curvature_sd·z)`.

    Args:
        needle: a needle with a `curvature` field.
        noise: the `Noise`.
        draws: one sample's `Draws`.

    Returns:
        The needle.
    """
    return eqx.tree_at(lambda n: n.curvature, needle, needle.curvature * (1 + noise.curvature_sd * draws.curvature))


def perturbed_durations(noise: Any, draws: Any, controls: Any) -> tuple[Any, Any, Any]:
    """Each inserting segment's duration `d·max(0, 1 + duration_sd·z_j)`, `z_j` the `j`-th
    inserting segment's draw (pauses and padding take none and keep theirs).

    Args:
        noise: the `Noise`.
        draws: one sample's `Draws`.
        controls: the control sequence (with `inserting` and `duration`).

    Returns:
        `(controls, inserting, picked)`: the controls with their durations perturbed, which
        segments insert, and each segment's draw index.

    Raises:
        InputError: for more inserting segments than draws (known now).
    """
    inserting = inserting_segments(controls)
    index = jnp.cumsum(inserting) - 1  # each one's place among them
    count = draws.duration.shape[-1]
    known = concrete(jnp.sum(inserting))
    if known is not None and known > count:
        raise InputError("perturb: draws", f"draws for every inserting segment ({int(known)})", f"{count}")
    picked = jnp.clip(index, 0, count - 1)
    factor = jnp.maximum(0.0, 1 + noise.duration_sd * draws.duration[picked])
    controls = controls._replace(duration=jnp.where(inserting, controls.duration * factor, controls.duration))
    return controls, inserting, picked
