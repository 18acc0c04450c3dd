"""Which values of an insertion an optimizer may change, and the smooth maps that take an
unconstrained coordinate into each one's range (no optimizer clips).
"""

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
from jaxtyping import Array, Bool

from .._custom_types import Scalar, State
from .._errors import InputError, concrete, finite
from .._needle._controls import duty_of, inserting_segments
from .._needle.base import AbstractNeedle
from .._needle.spatial import tangent_basis, unit_vector

FREE_VALUES = (
    "entry.angle", "entry.time", "entry.along", "insertion.durations", "entry.direction", "entry.roll",
    "insertion.rolls", "insertion.duties",
)  # fmt: skip
"""The names `Freedom` accepts (the scenario's `[optimize].free`)."""


PLANAR_VALUES = ("entry.angle",)
"""The free values of a planar entry `(x, y, θ)` alone: its heading."""


SPATIAL_VALUES = ("entry.direction", "entry.roll", "insertion.rolls")
"""The free values of a 3D insertion alone: the entry's direction and the bevel's rolls."""


class Insertion(NamedTuple):
    """An insertion as an optimizer changes it: where and when it enters, and its controls.
    Any motion model's: the entry is its canonical state and the controls its control type."""

    entry: State
    """Canonical entry state: `(x, y, θ)` (cm, cm, rad) for the planar needle, `(p, t, b)`
    (`spatial.entry_state`) for the 3D one."""
    entry_time: Scalar
    """When the needle enters, s."""
    controls: Any
    """The segments (planar or spatial `Controls`); rows of zero duration are padding."""


# --- smooth maps onto the ranges ---------------------------------------------------------


def _to_range(z, bounds):
    return bounds[0] + (bounds[1] - bounds[0]) * jax.nn.sigmoid(z)


def _from_range(value, bounds):
    fraction = jnp.clip((value - bounds[0]) / (bounds[1] - bounds[0]), 1e-6, 1 - 1e-6)
    return jnp.log(fraction) - jnp.log1p(-fraction)


def _from_positive(value):
    value = jnp.maximum(value, 1e-6)
    return value + jnp.log(-jnp.expm1(-value))  # the inverse of softplus, stably


def _free_duty(controls: Any) -> Bool[Array, " S"]:
    # A spinning 3D segment cannot also be duty-cycled (docs/model3d.md).
    spinning = controls.spin != 0 if hasattr(controls, "spin") else False
    return inserting_segments(controls) & ~spinning


def _first_inserting(controls: Any) -> Bool[Array, " S"]:
    """The first inserting segment (`entry.roll`'s); pauses before it do not count."""
    inserting = inserting_segments(controls)
    return inserting & (jnp.cumsum(inserting) == 1)


def _smallest_rotation(a, b, v):
    """`v` turned by the rotation about `a × b` that takes the unit `a` to the unit `b`
    (Rodrigues' formula, `a·b > -1`)."""
    axis, cosine = jnp.cross(a, b), jnp.dot(a, b)
    turned = jnp.cross(axis, v)
    return v + turned + jnp.cross(axis, turned) / (1 + cosine)


FLAGS = {
    "entry.angle": "entry_angle", "entry.time": "entry_time", "entry.along": "entry_along",
    "insertion.durations": "durations", "entry.direction": "entry_direction", "entry.roll": "entry_roll",
    "insertion.rolls": "rolls", "insertion.duties": "duties",
}  # fmt: skip
"""Each free value's name (`FREE_VALUES`, the scenario's) and its `Freedom` flag."""


class Freedom(eqx.Module):
    """Which values of an `Insertion` an optimizer may change, and their ranges.

    Every free value reaches its range through a smooth map of an unconstrained coordinate
    (`apply`), so no optimizer clips.

        nj.Freedom(entry_angle=True, durations=True, angle_range=(-1.0, 0.5))
        nj.Freedom(entry_direction=True, rolls=True, durations=True, direction_cone=0.5)  # 3D

    Args:
        entry_angle: free the entry angle (rad, in `angle_range`) of a planar entry
            `(x, y, θ)`.
        entry_time: free the entry time (s, in `time_range`): any needle.
        entry_along: free the entry point's place along `entry_edge` (a fraction in
            [0, 1]; planar or 3D, as the entry).
        durations: free every inserting segment's duration (s, positive): any needle.
        entry_direction: free a 3D entry's tangent, within `direction_cone` of the base's
            (two coordinates: a tangent-plane offset `w`, `|w| < tan(cone)`, the direction
            `normalize(t + w)`), its bevel turned along by the smallest rotation.
        entry_roll: free the roll of the first inserting 3D segment (rad, unbounded).
        rolls: free the rolls of the other inserting 3D segments.
        duties: free every inserting segment's duty cycle, in [0, 1] (the curvature
            `κ·(1 − duty)`; a spinning 3D segment keeps none): any needle.
        angle_range: `(lo, hi)` of the entry angle, rad.
        time_range: `(lo, hi)` of the entry time, s.
        entry_edge: `[start, end]`, two points of the entry's dimension, cm.
        direction_cone: the largest angle between the entry's direction and the base's,
            rad, in (0, π/2).

    Raises:
        InputError: for no free value, `entry_along` without an edge, an edge that is not
            two points, a range that is not `lo < hi`, or a cone outside (0, π/2).
    """

    names: tuple[str, ...] = eqx.field(static=True)
    """The free values by their scenario names (`FREE_VALUES`), in the order their starts are
    drawn (`draw`)."""
    angle_range: Array
    """Entry-angle range, rad."""
    time_range: Array
    """Entry-time range, s."""
    entry_edge: Array | None
    """The entry point's segment, cm."""
    direction_cone: Array
    """The entry direction's largest turn from the base's, rad."""

    def __init__(
        self,
        *,
        entry_angle: bool = False,
        entry_time: bool = False,
        entry_along: bool = False,
        durations: bool = False,
        entry_direction: bool = False,
        entry_roll: bool = False,
        rolls: bool = False,
        duties: bool = False,
        angle_range: Any = (-math.pi / 2, math.pi / 2),
        time_range: Any = (0.0, 48.0),
        entry_edge: Any = None,
        direction_cone: Any = math.pi / 4,
    ):
        flags = dict(
            entry_angle=entry_angle, entry_time=entry_time, entry_along=entry_along, durations=durations,
            entry_direction=entry_direction, entry_roll=entry_roll, rolls=rolls, duties=duties,
        )  # fmt: skip
        for flag, value in flags.items():
            if not isinstance(value, bool):
                raise InputError(f"Freedom.{flag}", "True or False", value)
        self.names = tuple(name for name, flag in FLAGS.items() if flags[flag])
        self.angle_range, self.time_range = jnp.asarray(angle_range), jnp.asarray(time_range)
        self.entry_edge = None if entry_edge is None else jnp.asarray(entry_edge)
        self.direction_cone = jnp.asarray(direction_cone)

    @classmethod
    def from_names(cls, names: Sequence[str], **ranges: Any) -> "Freedom":
        """The `Freedom` of a scenario's `[optimize].free` list: the named values free, their
        starts drawn in the list's order (as the command always has).

        Args:
            names: names from `FREE_VALUES`, each once.
            **ranges: `angle_range`, `time_range`, `entry_edge`, `direction_cone`.

        Returns:
            The `Freedom`.

        Raises:
            InputError: for an unknown or repeated name, and what the constructor refuses.
        """
        for name in names:
            if name not in FREE_VALUES:
                raise InputError("Freedom.names", f"names from {', '.join(FREE_VALUES)}", repr(name))
        if len(set(names)) < len(names):
            raise InputError("Freedom.names", "each name once", tuple(names))
        freedom = cls(**{FLAGS[name]: True for name in names}, **ranges)
        # The list's order keys the starts' draws: set past the frozen constructor, once.
        object.__setattr__(freedom, "names", tuple(names))
        return freedom

    def __check_init__(self):
        if not self.names:
            raise InputError("Freedom", "at least one free value (entry_angle=True, durations=True, ...)", "none")
        if "entry.along" in self.names and self.entry_edge is None:
            raise InputError("Freedom.entry_edge", "the edge entry_along slides on, [start, end]", None)
        if self.entry_edge is not None and (self.entry_edge.ndim != 2 or self.entry_edge.shape[0] != 2):
            raise InputError("Freedom.entry_edge", "two points [start, end]", f"shape {self.entry_edge.shape}")
        for name in ("angle_range", "time_range"):
            value = getattr(self, name)
            if value.shape != (2,):
                raise InputError(f"Freedom.{name}", "[lo, hi]", f"shape {value.shape}")
            finite(f"Freedom.{name}", value)
            known = concrete(value)
            if known is not None and not known[0] < known[1]:
                raise InputError(f"Freedom.{name}", "lo < hi", known)
        cone = concrete(self.direction_cone)
        if self.direction_cone.shape != () or (cone is not None and not 0 < cone < math.pi / 2):
            raise InputError("Freedom.direction_cone", "an angle in (0, π/2) rad", self.direction_cone)

    def check(self, base: Insertion) -> None:
        """Refuse an insertion these free values cannot move, at trace time.

        Args:
            base: the insertion to optimize.

        Raises:
            ValueError: for `entry.angle` with an entry that is not planar `(x, y, θ)`,
                `entry.direction`, `entry.roll` or `insertion.rolls` with one that is not 3D
                `(p, t, b)`, or an `entry_edge` of another dimension than the entry's point.
        """
        shape = jnp.shape(base.entry)
        for names, expected, what in ((PLANAR_VALUES, (3,), "a planar entry (x, y, θ)"),
                                      (SPATIAL_VALUES, (9,), "a 3D entry (p, t, b)")):  # fmt: skip
            moved = [name for name in self.names if name in names]
            if moved and shape != expected:
                raise ValueError(
                    f"Freedom: {', '.join(moved)} move {what}, shape {expected}, but base.entry has shape {shape}; "
                    "entry.time, entry.along, insertion.durations and insertion.duties apply to any needle"
                )
        if "entry.along" in self.names:
            size = 2 if shape == (3,) else 3
            if self.entry_edge.shape != (2, size):
                raise ValueError(
                    f"Freedom.entry_edge: expected two points of the entry's dimension, shape (2, {size}), "
                    f"got shape {self.entry_edge.shape}"
                )

    def apply(self, z: dict[str, Array], base: Insertion, needle: AbstractNeedle | None = None) -> Insertion:
        """The insertion at unconstrained coordinates `z`.

        Args:
            z: one unconstrained value per free name (durations and rolls: one per segment;
                the direction: two).
            base: the insertion whose other values are kept.
            needle: the motion model, whose `rotation_pause` sets a pause before a segment
                whose roll is free (a 3D needle with `rotation_time > 0`; pauses are rows
                with `insert = 0`). Without it, pauses keep their durations.

        Returns:
            The `Insertion`.
        """
        self.check(base)
        entry, entry_time, controls = base.entry, base.entry_time, base.controls
        if jnp.shape(entry) == (3,):
            entry = self._planar_entry(z, entry)
        elif "entry.direction" in z or "entry.along" in z:
            entry = self._spatial_entry(z, entry)
        if "entry.time" in z:
            entry_time = _to_range(z["entry.time"], self.time_range)
        if "insertion.durations" in z:
            free = inserting_segments(controls)
            controls = controls._replace(
                duration=jnp.where(free, jax.nn.softplus(z["insertion.durations"]), controls.duration)
            )
        if "entry.roll" in z or "insertion.rolls" in z:
            controls = self._rolled(z, controls, needle)
        if "insertion.duties" in z:
            duty = jnp.where(_free_duty(controls), jax.nn.sigmoid(z["insertion.duties"]), duty_of(controls))
            controls = controls._replace(duty=duty)
        return Insertion(entry, jnp.asarray(entry_time, base.entry.dtype), controls)

    def _planar_entry(self, z, entry):
        x, y, angle = entry[0], entry[1], entry[2]
        if "entry.angle" in z:
            angle = _to_range(z["entry.angle"], self.angle_range)
        if "entry.along" in z:
            start, end = self.entry_edge[0], self.entry_edge[1]
            x, y = start + jax.nn.sigmoid(z["entry.along"]) * (end - start)
        return jnp.stack([x, y, angle])

    def _spatial_entry(self, z, entry):
        position, direction, bevel = entry[:3], entry[3:6], entry[6:9]
        if "entry.along" in z:
            start, end = self.entry_edge[0], self.entry_edge[1]
            position = start + jax.nn.sigmoid(z["entry.along"]) * (end - start)
        if "entry.direction" in z:
            v = z["entry.direction"]
            e1, e2 = tangent_basis(direction, bevel)
            # |w| < tan(cone) on all of R²: the new direction stays inside the cone, smoothly.
            w = jnp.tan(self.direction_cone) * (v[0] * e1 + v[1] * e2) / jnp.sqrt(1 + v[0] * v[0] + v[1] * v[1])
            turned = unit_vector(direction + w)
            direction, bevel = turned, _smallest_rotation(direction, turned, bevel)
        return jnp.concatenate([position, direction, bevel])

    def _rolled(self, z, controls, needle):
        first = _first_inserting(controls)
        free = jnp.zeros_like(first)
        roll = controls.roll
        if "entry.roll" in z:
            roll, free = jnp.where(first, z["entry.roll"], roll), free | first
        if "insertion.rolls" in z:
            others = inserting_segments(controls) & ~first
            roll, free = jnp.where(others, z["insertion.rolls"], roll), free | others
        controls = controls._replace(roll=roll)
        if needle is None or not hasattr(needle, "rotation_pause"):
            return controls
        # A pause is the row before the segment it turns the bevel for (`with_pauses`).
        following = jax.tree.map(lambda a: jnp.roll(a, -1), controls)
        pause = ~controls.inserting & jnp.roll(free, -1) & (jnp.arange(free.shape[0]) < free.shape[0] - 1)
        return controls._replace(duration=jnp.where(pause, needle.rotation_pause(None, following), controls.duration))

    def unconstrained(self, base: Insertion) -> dict[str, Array]:
        """The coordinates `z` of `base` itself (values outside a range are moved just
        inside it).

        Args:
            base: an insertion.

        Returns:
            `z`, for `apply(z, base)` to give `base` back.
        """
        self.check(base)
        z = {}
        size = 2 if jnp.shape(base.entry) == (3,) else 3
        for name in self.names:
            if name == "entry.angle":
                z[name] = _from_range(base.entry[2], self.angle_range)
            elif name == "entry.time":
                z[name] = _from_range(base.entry_time, self.time_range)
            elif name == "entry.along":
                start, end = self.entry_edge[0], self.entry_edge[1]
                edge = end - start
                along = jnp.dot(base.entry[:size] - start, edge) / jnp.dot(edge, edge)
                z[name] = _from_range(along, jnp.array([0.0, 1.0]))
            elif name == "entry.direction":
                z[name] = jnp.zeros(2, base.entry.dtype)
            elif name == "entry.roll":
                z[name] = jnp.sum(jnp.where(_first_inserting(base.controls), base.controls.roll, 0.0))
            elif name == "insertion.rolls":
                z[name] = base.controls.roll
            elif name == "insertion.duties":
                z[name] = _from_range(duty_of(base.controls), jnp.array([0.0, 1.0]))
            else:
                z[name] = _from_positive(base.controls.duration)
        return z

    def draw(self, key: Array, base: Insertion, count: int) -> dict[str, Array]:
        """`count` starting points: the first is `base` itself, the others uniform over the
        ranges (durations: `base`'s scaled by a factor in [e^-½, e^½]; rolls uniform in
        [-π, π); duties uniform in (0, 1); directions spread over the cone).

        Args:
            key: a JAX PRNG key.
            base: the insertion to start from.
            count: how many starts.

        Returns:
            `z` with a leading axis of `count`.
        """
        first = self.unconstrained(base)
        keys = dict(zip(self.names, jax.random.split(key, len(self.names)), strict=True))
        z = {}
        for name, value in first.items():
            if name == "insertion.durations":
                factor = jnp.exp(jax.random.uniform(keys[name], (count, *value.shape), minval=-0.5, maxval=0.5))
                drawn = _from_positive(base.controls.duration * factor)
            elif name in ("entry.roll", "insertion.rolls"):
                drawn = jax.random.uniform(keys[name], (count, *value.shape), minval=-math.pi, maxval=math.pi)
            elif name == "entry.direction":
                drawn = jax.random.normal(keys[name], (count, 2))
            elif name == "insertion.duties":  # each uniform in (0, 1)
                drawn = jax.random.logistic(keys[name], (count, *value.shape))
            else:
                drawn = jax.random.logistic(keys[name], (count,))  # sigmoid(z) uniform in (0, 1)
            z[name] = drawn.at[0].set(value)
        return z
