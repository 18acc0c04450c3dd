"""Insertions under uncertainty, the first layer (`docs/uncertainty.md`): the noise model as
a pytree of standard deviations, its standard-normal draws as a pure function of a key,
one sample's perturbed insertion, and the Wilson interval of an estimated probability.

    noise = nj.Noise(curvature_sd=0.05, angle_sd=0.02, tissue_sd={"amplitude": 0.1})
    draws = nj.uncertainty.draw_noise(jax.random.key(0), 10_000, segments=2, dimension=2, tissue=("amplitude",))
    sample = jax.tree.map(lambda leaf: leaf[7], draws)          # the draws of sample 7
    psi7, needle7, controls7, entry7, t7 = nj.perturb(noise, sample, psi, needle, controls, entry, t0)

The same draws serve every candidate insertion (common random numbers): draw `j` of a
per-segment noise belongs to the `j`-th inserting segment, pauses taking none.
"""

import zlib
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._custom_types import ScalarLike, State, TissueMap
from ._errors import InputError, as_numbers, concrete, finite
from ._needle.base import AbstractNeedle

WILSON_Z = 1.959963984540054
"""The standard normal's 97.5 % quantile: a 95 % interval."""

NOISE_SOURCES = ("curvature", "angle", "direction", "entry", "time", "duration", "roll")
"""The draws' sources (`Noise`'s fields are `{source}_sd`). Every sample draws them all, in
a fixed layout, whichever are used: a standard deviation only scales its draws, so adding
one changes none of the others."""


class Noise(eqx.Module):
    """The noise model: standard deviations, all 0 by default (`docs/uncertainty.md`).

    Args:
        curvature_sd: relative: `κ ← κ·(1 + curvature_sd·z)`, one `z` for the insertion.
        angle_sd: rad: the planar entry angle `θ ← θ + angle_sd·z`.
        direction_sd: the 3D entry direction `d ← normalize(d + direction_sd·(z₁e₁ + z₂e₂))`,
            `e₁` along the bevel's part normal to `d`, `e₂ = d × e₁`.
        entry_sd: cm: every coordinate of the entry point, one `z` each.
        time_sd: s: the entry time (the tissue's phase at entry).
        duration_sd: relative: each inserting segment's duration `d ← d·max(0, 1 + sd·z)`.
        roll_sd: rad: each 3D segment's roll `φ ← φ + roll_sd·z`, where the nominal roll is
            not 0.
        tissue_sd: relative, per named numeric field of the map: `a ← a·(1 + sd·z)`.
    """

    curvature_sd: Array = eqx.field(converter=as_numbers("Noise.curvature_sd"), default=0.0)
    """Relative."""
    angle_sd: Array = eqx.field(converter=as_numbers("Noise.angle_sd"), default=0.0)
    """rad (planar)."""
    direction_sd: Array = eqx.field(converter=as_numbers("Noise.direction_sd"), default=0.0)
    """The direction's offset normal to it (3D)."""
    entry_sd: Array = eqx.field(converter=as_numbers("Noise.entry_sd"), default=0.0)
    """cm, per coordinate."""
    time_sd: Array = eqx.field(converter=as_numbers("Noise.time_sd"), default=0.0)
    """s."""
    duration_sd: Array = eqx.field(converter=as_numbers("Noise.duration_sd"), default=0.0)
    """Relative, per inserting segment."""
    roll_sd: Array = eqx.field(converter=as_numbers("Noise.roll_sd"), default=0.0)
    """rad, per rolled segment (3D)."""
    tissue_sd: dict[str, Array] = eqx.field(default_factory=dict)
    """Relative, per named numeric field of the map."""

    def __check_init__(self):
        named = {f"{source}_sd": getattr(self, f"{source}_sd") for source in NOISE_SOURCES}
        named |= {f"tissue_sd.{key}": value for key, value in self.tissue_sd.items()}
        for name, value in named.items():
            finite(f"Noise.{name}", value, nonnegative=True)
            if jnp.shape(value) != ():
                raise InputError(f"Noise.{name}", "one standard deviation (a scalar)", f"shape {jnp.shape(value)}")


class Draws(NamedTuple):
    """Standard normals of the noise sources, for a leading axis of samples (or one sample,
    without it)."""

    curvature: Float[Array, " N"]
    """For `curvature_sd`: one a sample."""
    angle: Float[Array, " N"]
    """For `angle_sd` (planar)."""
    direction: Float[Array, "N 2"]
    """For `direction_sd` (3D): the offset's two coordinates."""
    entry: Float[Array, "N d"]
    """For `entry_sd`: one per coordinate of the entry point."""
    time: Float[Array, " N"]
    """For `time_sd`."""
    duration: Float[Array, "N S"]
    """For `duration_sd`: one per inserting segment, in order (pauses take none)."""
    roll: Float[Array, "N S"]
    """For `roll_sd` (3D): one per inserting segment, in order."""
    tissue: dict[str, Float[Array, " N"]]
    """For `tissue_sd`: one per named map field."""


def draw_noise(key: Array, samples: int, *, segments: int, dimension: int, tissue: tuple[str, ...] = ()) -> Draws:
    """The standard normals of samples `0 … samples − 1`: `sample_draws` of each, stacked.

    Args:
        key: a JAX PRNG key.
        samples: how many samples.
        segments: the most inserting segments any insertion evaluated on these draws has.
        dimension: the entry point's, 2 or 3.
        tissue: the map fields `Noise.tissue_sd` names.

    Returns:
        The `Draws`, each leaf with a leading axis of `samples`.

    Raises:
        InputError: for a count below 1 or a dimension other than 2 or 3.
    """
    _positive("draw_noise: samples", samples)
    return jax.vmap(lambda i: sample_draws(key, i, segments=segments, dimension=dimension, tissue=tissue))(
        jnp.arange(samples)
    )


def sample_draws(key: Array, index: Any, *, segments: int, dimension: int, tissue: tuple[str, ...] = ()) -> Draws:
    """The standard normals of sample `index`: a pure function of `key` and `index`, the
    same whatever the sample count or the blocks the samples are computed in. Segment `j`'s
    draws come from a key of their own, so they are the same for every insertion (whatever
    its segment count), and so are a named map field's (whatever the other names).

    Three draws a sample, in fixed layouts: the entry's and the needle's eight numbers
    (curvature, angle, direction ×2, entry point ×3, time), two a segment (duration, roll),
    one a named field.

    Args:
        key: a JAX PRNG key.
        index: the sample's number (an integer, may be traced).
        segments: the most inserting segments any insertion evaluated on these draws has.
        dimension: the entry point's, 2 or 3.
        tissue: the map fields `Noise.tissue_sd` names.

    Returns:
        One sample's `Draws` (no leading axis).

    Raises:
        InputError: for a segment count below 1 or a dimension other than 2 or 3.
    """
    _positive("draw_noise: segments", segments)
    if dimension not in (2, 3):
        raise InputError("draw_noise: dimension", "2 or 3", dimension)
    entry_key, segment_key, tissue_key = (jax.random.fold_in(jax.random.fold_in(key, i), index) for i in range(3))
    fixed = jax.random.normal(entry_key, (8,))
    per_segment = jax.vmap(lambda j: jax.random.normal(jax.random.fold_in(segment_key, j), (2,)))(jnp.arange(segments))
    named = {}
    if tissue:  # (no vmap over no names: XLA gets no empty arrays)
        names = jnp.asarray([_name_index(name) for name in tissue], dtype=jnp.uint32)
        normals = jax.vmap(lambda n: jax.random.normal(jax.random.fold_in(tissue_key, n)))(names)
        named = {name: normals[i] for i, name in enumerate(tissue)}
    return Draws(
        curvature=fixed[0], angle=fixed[1], direction=fixed[2:4], entry=fixed[4 : 4 + dimension], time=fixed[7],
        duration=per_segment[:, 0], roll=per_segment[:, 1], tissue=named,
    )  # fmt: skip


def _positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(name, "a positive integer", value)


def _name_index(name: str) -> int:
    """A stable integer of a field name (not Python's `hash`, which is salted per process)."""
    return zlib.crc32(name.encode()) % (2**31 - 1)


def perturb(
    noise: Noise,
    draws: Draws,
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    entry_time: ScalarLike,
) -> tuple[TissueMap, AbstractNeedle, Any, State, Array]:
    """One sample's insertion: the nominal one moved by `noise` times that sample's `draws`
    (no leading axis). With every standard deviation 0 it is the nominal insertion exactly.

    Args:
        noise: the standard deviations.
        draws: one sample's standard normals (`draw_noise`, one row).
        psi: the tissue map; a named `tissue_sd` field must be one of its numeric fields.
        needle: the needle: it perturbs itself, its controls and its entry
            (`AbstractNeedle.perturb`).
        controls: the needle's control sequence.
        entry: the needle's canonical entry state.
        entry_time: s.

    Returns:
        `(psi, needle, controls, entry, entry_time)` of the sample.

    Raises:
        InputError: for an entry of another shape than the needle's, a `tissue_sd` name
            the map has no numeric field of, more inserting segments than draws, or a noise
            the needle cannot take (`angle_sd` in 3D, `direction_sd` or `roll_sd` in 2D,
            given as a concrete value other than 0).
    """
    for name in noise.tissue_sd:
        field = getattr(psi, name, None)
        if field is None or not isinstance(field, jax.Array | float | int) or isinstance(field, bool):
            raise InputError(f"Noise.tissue_sd.{name}", f"a numeric field of the map {type(psi).__name__}", name)
    entry = needle.check_state(entry, "perturb")
    needle, controls, entry = needle.perturb(noise, draws, controls, entry)
    for name, sd in noise.tissue_sd.items():
        psi = eqx.tree_at(
            lambda m, name=name: getattr(m, name), psi, getattr(psi, name) * (1 + sd * draws.tissue[name])
        )
    return psi, needle, controls, entry, jnp.asarray(entry_time) + noise.time_sd * draws.time


def wilson_interval(successes: ScalarLike, samples: ScalarLike, z: float = WILSON_Z) -> tuple[Array, Array]:
    """The Wilson score interval of a binomial proportion (95 % by default).

    Args:
        successes: `k`, how many samples succeeded.
        samples: `n ≥ 1`.
        z: the normal quantile of the interval's level.

    Returns:
        `(lo, hi)`, both in [0, 1]: JAX arrays for traced counts, NumPy's for known ones
        (each jnp operation on a known value would compile a program of its own on its
        first call, some 40 ms each).
    """
    xp = np if all(concrete(v) is not None for v in (successes, samples)) else jnp
    n = xp.asarray(samples, float)
    p = xp.asarray(successes, float) / n
    scale = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / scale
    half = z * xp.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / scale
    return xp.maximum(centre - half, 0.0), xp.minimum(centre + half, 1.0)
