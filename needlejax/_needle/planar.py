"""The bevel-tip needle's motion model in moving tissue (thesis 3.6, 3.13, 3.24).

The tip moves in canonical space so that, relative to the tissue and in real space, it
travels at speed `v` on an arc of curvature `κ`, turning counter-clockwise for bevel
`s = +1`. The 2×2 algebra is written out as scalar expressions: under `vmap` it stays
element-wise on the batch, which XLA fuses far better than batched small matrix products.

Public as `needlejax.planar` (and, as the thesis's model, at the top level): the model
`Needle`, its `Controls`, and the `Trajectory` that `describe` derives from a saved rollout:
both spaces, the insertion length the driver must push, tip-trace curvatures and the needle
body with its curvature. `needlejax.spatial` has the same names for the needle in 3D.
"""

from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._custom_types import Configuration, Point, Scalar, ScalarLike, TissueMap
from .._errors import InputError, as_numbers, concrete
from .._layout import barrier, layout
from .._materialize import materialized
from .._results import Endpoint, TipPath
from .._tissue import jacobian, jacobian_rate
from ._bevel_tip import check_needle, perturbed_durations, refuse_noise, with_curvature_noise
from ._body import _length, _piece_starts
from ._controls import Controls, curvature_scale
from .base import AbstractNeedle, check_durations, check_duty

# The model's public names (`nj.planar`, `nj.spatial`): the rest are its helpers.
__all__ = [
    "Controls",
    "Needle",
    "Trajectory",
    "canonical_rate",
    "controls",
    "describe",
    "real_rate",
    "relative_speed",
    "tissue_turn_rate",
    "to_real",
]


def controls(segments: Sequence[tuple[float, float] | tuple[float, float, float]]) -> Controls:
    """`Controls` from a sequence of `(bevel, duration)` pairs, or `(bevel, duration, duty)`
    triples (duty cycled: the curvature `κ·(1 − duty)`).

    Args:
        segments: `(bevel, duration s)` pairs or `(bevel, duration s, duty)` triples, all
            of one kind.

    Returns:
        The stacked `Controls` (its `duty` `None` for pairs).
    """
    sizes = {len(segment) for segment in segments}
    if not sizes <= {2, 3} or len(sizes) != 1:
        raise InputError(
            "controls: segments", "all (bevel, duration) pairs or all (bevel, duration, duty) triples", sorted(sizes)
        )
    columns = list(zip(*segments, strict=True))
    duty = jnp.stack([jnp.asarray(u, dtype=float) for u in columns[2]]) if len(columns) == 3 else None
    return Controls(jnp.asarray(columns[0], dtype=float), jnp.stack([jnp.asarray(d) for d in columns[1]]), duty)


class Needle(AbstractNeedle):
    """The planar bevel-tip needle of the thesis, and how it is driven.

    State `(x_c, y_c, θ_c)` (cm, cm, rad); control `Controls(bevel, duration, duty)` with
    bevel `s = +1` (counter-clockwise), `−1`, or `0`: a pause, the needle not inserted
    (speed 0) while time, and the tissue, go on; a duty `u` makes the curvature `κ·(1 − u)`.

    Args:
        curvature: `κ`, 1/cm: curvature of the arc the tip follows relative to the tissue.
        speed: `v`, cm/s: insertion speed relative to the tissue, in real space.
        rotation_time: s: the pause a bevel change takes (the planner's; default 0).
    """

    curvature: Array = eqx.field(converter=as_numbers("Needle.curvature"))
    """`κ`, 1/cm."""
    speed: Array = eqx.field(converter=as_numbers("Needle.speed"))
    """`v`, cm/s."""
    rotation_time: Array = eqx.field(converter=as_numbers("Needle.rotation_time"), default=0.0)
    """The pause at a bevel change, s."""
    state_size: ClassVar[int] = 3
    """`(x_c, y_c, θ_c)`."""

    def __check_init__(self):
        check_needle(self)

    def check_controls(self, controls: Any, where: str) -> None:
        """Refuse concrete controls this model cannot run: a bevel other than −1, 0 (a pause)
        or +1, or a negative duration (zero rows are padding).

        Args:
            controls: the `Controls`.
            where: the function checking, for the message.

        Raises:
            InputError: naming the field.
        """
        if not isinstance(controls, Controls):
            raise InputError(
                f"{where}: controls", "the planar needle's Controls(bevel, duration)", type(controls).__name__
            )
        check_durations(controls.duration, f"{where}: controls.duration")
        check_duty(controls.duty, f"{where}: controls.duty")
        bevel = concrete(controls.bevel)
        if bevel is not None and not np.all(np.isin(bevel, (-1.0, 0.0, 1.0))):
            raise InputError(f"{where}: controls.bevel", "bevels of -1, 0 (a pause) or +1", bevel)

    def rate(self, psi: TissueMap, control: Any, q: Configuration, t: ScalarLike) -> tuple[Configuration, Scalar]:
        # Duty cycling scales the curvature: thetadot's κ·v·s term with s·(1 − duty).
        bevel = control.bevel * curvature_scale(control)
        rate, det = _rate_and_determinant(psi, self, bevel, q, t)
        # Bevel 0 is a pause (thesis 5.2): not inserted, the tip holds its canonical state.
        return rate * jnp.abs(control.bevel), det

    def to_real(self, psi: TissueMap, q: Configuration, t: ScalarLike) -> Configuration:
        return to_real(psi, q, t)

    def rotation_pause(self, previous: Any, control: Any) -> Scalar:
        """`rotation_time` where the bevel changes between two inserting segments, else 0:
        the entry and a pause (bevel 0) before a segment need no turn.

        Args:
            previous: the `Controls` of the segment before (bevel 0 at the entry).
            control: the `Controls` of the segment about to start.

        Returns:
            The pause, s.
        """
        return jnp.where((previous.bevel != 0) & (control.bevel != previous.bevel), self.rotation_time, 0.0)

    def sides(self, rolls: int | None) -> np.ndarray:
        """The bevels `+1, −1`: the thesis's two children.

        Args:
            rolls: `PlannerConfig.rolls`: `None` or 2, the only value a two-sided needle takes.

        Returns:
            `[1.0, -1.0]`.

        Raises:
            InputError: for another `rolls`.
        """
        if rolls not in (None, 2):
            raise InputError("PlannerConfig.rolls", f"2 or None for the {type(self).__name__} (bevels ±1)", rolls)
        return np.array([1.0, -1.0])

    def side_control(self, side: Any, duration: Any, duty: Any = None) -> Controls:
        return Controls(side, duration, duty)

    def continues(self, previous: Any, side: Any) -> Any:
        return side == previous  # the same bevel

    def plan_controls(self, side: Any, duration: Any, pause: Any, duty: Any = None) -> Controls:
        return Controls(jnp.where(pause, 0.0, side), duration, duty)  # bevel 0: a pause

    def perturb(self, noise: Any, draws: Any, controls: Any, entry: Any) -> tuple["Needle", Controls, Any]:
        """The curvature, the entry point and angle `θ ← θ + angle_sd·z`, and each inserting
        segment's duration, perturbed (`AbstractNeedle.perturb`).

        Args:
            noise: the standard deviations (`Noise`; `direction_sd` and `roll_sd` are 3D's).
            draws: one sample's standard normals.
            controls: the `Controls`.
            entry: `(x_c, y_c, θ_c)`.

        Returns:
            `(needle, controls, entry)` of the sample.
        """
        refuse_noise(noise, ("direction_sd", "roll_sd"), "a 3D insertion")
        entry = jnp.concatenate([entry[:2] + noise.entry_sd * draws.entry, entry[2:] + noise.angle_sd * draws.angle])
        controls, _, _ = perturbed_durations(noise, draws, controls)
        return with_curvature_noise(self, noise, draws), controls, entry

    def position(self, q: Configuration) -> Point:
        return q[:2]

    def trajectory(self, psi: TissueMap, path: Any) -> Any:
        return describe(psi, self, path)


def _apply(J, a, b):
    """`J @ (a, b)` written out."""
    return J[0, 0] * a + J[0, 1] * b, J[1, 0] * a + J[1, 1] * b


def canonical_rate_and_determinant(
    psi: TissueMap, needle: Needle, bevel: ScalarLike, q: Configuration, t: ScalarLike
) -> tuple[Configuration, Scalar]:
    """`canonical_rate` and `det J` at the same point, from one Jacobian (the fast path's
    singularity check comes for free).

    Args:
        psi: the tissue map.
        needle: curvature (1/cm) and speed (cm/s).
        bevel: `s = ±1`.
        q: canonical configuration `(x_c, y_c, θ_c)`.
        t: time, s.

    Returns:
        `(dq_c/dt, det J)`.
    """
    return _rate_and_determinant(psi, needle, bevel, q, t)


def _rate_and_determinant(psi, needle, bevel, q, t):
    p = q[:2]
    cos, sin = jnp.cos(q[2]), jnp.sin(q[2])
    if layout() == "many":
        # XLA-CPU otherwise computes them again in each kernel that reads them: ten times a
        # stage in a gradient's backward pass (benchmarks/check.py). For a few states a
        # step, a kernel of their own costs more than computing them again (a plan 1.1-1.6x
        # slower with it, `benchmarks/plan.py`).
        cos, sin = materialized(cos, sin)
    # D_pJ is linear in its direction and ṗ_c = step·w_c: one jvp gives J and D_pJ[w_c].
    J, along = jax.jvp(lambda p_: jacobian(psi, p_, t), (p,), (jnp.stack([cos, sin]),))
    # Materialised once: every entry below reads J, and without the barrier XLA's CPU
    # fusion recomputes the map (its sin, exp, ...) inside each consumer's kernel.
    J, along = barrier((J, along))
    wr_x, wr_y = _apply(J, cos, sin)
    norm2 = wr_x * wr_x + wr_y * wr_y
    step = needle.speed / jnp.sqrt(norm2)
    pdot = jnp.stack([step * cos, step * sin])
    # g = ∇atan2(w_r) = (-w_r.y, w_r.x)/|w_r|²; k12 = g·(D_pJ[ṗ_c] w_c), k3 = g·(J u).
    a_x, a_y = _apply(along, cos, sin)
    k12 = step * (wr_x * a_y - wr_y * a_x) / norm2
    ju_x, ju_y = _apply(J, -sin, cos)
    k3 = (wr_x * ju_y - wr_y * ju_x) / norm2
    thetadot = (needle.curvature * needle.speed * bevel - k12) / k3
    det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
    return jnp.stack([pdot[0], pdot[1], thetadot]), det


def canonical_rate(psi: TissueMap, needle: Needle, bevel: ScalarLike, q: Configuration, t: ScalarLike) -> Configuration:
    """`dq_c/dt`: thesis 3.13 (`ṗ_c = J⁻¹ v ŵ_r = v w_c/|J w_c|`) and 3.24
    (`θ̇_c = (κ v s − k12)/k3`), as made precise in `docs/model.md`.

    Args:
        psi: the tissue map.
        needle: curvature (1/cm) and speed (cm/s).
        bevel: `s = ±1`; `+1` turns counter-clockwise.
        q: canonical configuration `(x_c, y_c, θ_c)`: cm, cm, rad.
        t: time, s.

    Returns:
        `dq_c/dt`: (cm/s, cm/s, rad/s).
    """
    return canonical_rate_and_determinant(psi, needle, bevel, q, t)[0]


def to_real(psi: TissueMap, q: Configuration, t: ScalarLike) -> Configuration:
    """The configuration map ψ̄ (thesis 3.6): `θ_r` is the angle of `w_r = J (cos θ_c, sin θ_c)`.

    Args:
        psi: the tissue map.
        q: canonical configuration `(x_c, y_c, θ_c)`.
        t: time, s.

    Returns:
        Real configuration `(x_r, y_r, θ_r)`: cm, cm, rad.
    """
    p = q[:2]
    J = jacobian(psi, p, t)
    wr_x, wr_y = _apply(J, jnp.cos(q[2]), jnp.sin(q[2]))
    p_r = psi(p, t)
    return jnp.stack([p_r[0], p_r[1], jnp.arctan2(wr_y, wr_x)])


def real_rate(psi: TissueMap, needle: Needle, bevel: ScalarLike, q: Configuration, t: ScalarLike) -> Configuration:
    """`dq_r/dt`, the time derivative of ψ̄ along the canonical flow:
    `ṗ_r = ∂psi/∂t + J ṗ_c` and `θ̇_r = g·(∂J/∂t w_c) + κ v s`.

    Args:
        psi: the tissue map.
        needle: curvature (1/cm) and speed (cm/s).
        bevel: `s = ±1`.
        q: canonical configuration.
        t: time, s.

    Returns:
        `dq_r/dt`: (cm/s, cm/s, rad/s).
    """
    qdot = canonical_rate(psi, needle, bevel, q, t)
    return jax.jvp(lambda q_, t_: to_real(psi, q_, t_), (q, t), (qdot, jnp.ones_like(t)))[1]


def tissue_turn_rate(psi: TissueMap, q: Configuration, t: ScalarLike) -> Scalar:
    """`g·(∂J/∂t w_c)`: how fast the tissue's own motion turns the real tip angle.

    Args:
        psi: the tissue map.
        q: canonical configuration.
        t: time, s.

    Returns:
        The turn rate, rad/s.
    """
    p = q[:2]
    cos, sin = jnp.cos(q[2]), jnp.sin(q[2])
    wr_x, wr_y = _apply(jacobian(psi, p, t), cos, sin)
    a_x, a_y = _apply(jacobian_rate(psi, p, t), cos, sin)
    return (wr_x * a_y - wr_y * a_x) / (wr_x * wr_x + wr_y * wr_y)


def relative_speed(psi: TissueMap, needle: Needle, bevel: ScalarLike, q: Configuration, t: ScalarLike) -> Scalar:
    """`|J ṗ_c|`: the tip's speed relative to the tissue, which the model holds at `v`.

    Args:
        psi: the tissue map.
        needle: curvature (1/cm) and speed (cm/s).
        bevel: `s = ±1`.
        q: canonical configuration.
        t: time, s.

    Returns:
        The speed, cm/s.
    """
    pdot = canonical_rate(psi, needle, bevel, q, t)
    x, y = _apply(jacobian(psi, q[:2], t), pdot[0], pdot[1])
    return jnp.hypot(x, y)


class Trajectory(NamedTuple):
    """A whole planar rollout, at `m = 1 + segments × saves` saved times.

    Points after an early stop are flagged by `valid = False` and hold the stop state.
    """

    t: Float[Array, " m"]
    """Saved times, s."""
    canonical: Float[Array, "m 3"]
    """Canonical configurations `(x_c, y_c, θ_c)`."""
    real: Float[Array, "m 3"]
    """Real configurations `(x_r, y_r, θ_r)` (thesis 3.6)."""
    control: Controls
    """The control of the segment that led to each point (leaves of shape `(m,)`; bevel 0:
    a pause)."""
    valid: Bool[Array, " m"]
    """Whether each point was reached before any early stop."""
    status: Int[Array, ""]
    """A `Status` value."""
    insertion_length: Float[Array, " m"]
    """`L(t)`, cm: the length of the needle body at each saved time, what the driver pushed."""
    canonical_curvature: Float[Array, " m"]
    """Curvature of the canonical tip trace, 1/cm (0 during pauses)."""
    real_curvature: Float[Array, " m"]
    """Curvature of the real tip trace, 1/cm (0 during pauses)."""
    body: Float[Array, "m 2"]
    """The needle body in real space at the final time: `psi(p_c(τ), t_end)` at saved `τ`."""
    body_curvature: Float[Array, " m"]
    """Curvature along that body, 1/cm."""

    @property
    def bevel(self) -> Float[Array, " m"]:
        """The bevel of the segment that led to each point (0: a pause)."""
        return self.control.bevel

    @property
    def position(self) -> Float[Array, "m 2"]:
        """Canonical tip positions `(x_c, y_c)`, cm."""
        return self.canonical[:, :2]

    @property
    def endpoint(self) -> Endpoint:
        """The final `Endpoint`."""
        return Endpoint(self.t[-1], self.canonical[-1], self.real[-1], self.status)


def _flow_jet(psi, needle, control, q, t):
    """Rate and acceleration of the canonical configuration along the flow."""

    def rate(q_, t_):
        return needle.rate(psi, control, q_, t_)[0]

    qdot = rate(q, t)
    return qdot, jax.jvp(rate, (q, t), (qdot, jnp.ones_like(t)))[1]


def _curvature(velocity, acceleration):
    """`(ẋÿ − ẏẍ)/|ṗ|³`, and 0 where the trace stands still (a pause), never NaN."""
    cross = velocity[0] * acceleration[1] - velocity[1] * acceleration[0]
    speed = jnp.hypot(velocity[0], velocity[1])
    return jnp.where(speed > 0, cross / jnp.where(speed > 0, speed, 1.0) ** 3, 0.0)


def describe(psi: TissueMap, needle: Needle, path: TipPath) -> Trajectory:
    """The `Trajectory` of a saved planar rollout.

    Args:
        psi: the tissue map.
        needle: the planar needle that made `path`.
        path: the rollout's `TipPath` (its `control.bevel` gives each point's bevel).

    Returns:
        Both spaces, `L(t)`, tip-trace curvatures, the final body and its curvature.
    """
    t, canonical, bevel = path.t, path.canonical, path.control.bevel
    real = jax.vmap(lambda q, s: to_real(psi, q, s))(canonical, t)
    qdot, qddot = jax.vmap(lambda c, q, s: _flow_jet(psi, needle, c, q, s))(path.control, canonical, t)

    def real_jet(q, s, qd, qdd):
        def real_velocity(q_, s_, qd_):
            return jax.jvp(lambda a, b: to_real(psi, a, b), (q_, s_), (qd_, jnp.ones_like(s_)))[1]

        vel, acc = jax.jvp(real_velocity, (q, s, qd), (qd, jnp.ones_like(s), qdd))
        return _curvature(vel, acc)

    # During a pause the real tip still moves with the tissue; its trace has no needle
    # curvature to show, so it is masked like the canonical one.
    inserting = bevel != 0
    real_curvature = jnp.where(inserting, jax.vmap(real_jet)(canonical, t, qdot, qddot), 0.0)
    canonical_curvature = jax.vmap(_curvature)(qdot, qddot)

    # L(t_j) = ∫_{t0}^{t_j} |J(p_c(τ), t_j) ṗ_c(τ)| dτ at every saved t_j: O(m²).
    starts = _piece_starts(psi, needle, path)
    lengths = jax.vmap(lambda at: _length(psi, t, canonical[:, :2], starts, qdot[1:, :2], at))(t)

    t_end = t[-1]

    def body_point(q, qd, qdd):
        p, pd, pdd = q[:2], qd[:2], qdd[:2]
        point, tangent = jax.jvp(lambda p_: psi(p_, t_end), (p,), (pd,))
        bend = jax.jvp(lambda p_, v_: jacobian(psi, p_, t_end) @ v_, (p, pd), (pd, pdd))[1]
        return point, _curvature(tangent, bend)

    body, body_curvature = jax.vmap(body_point)(canonical, qdot, qddot)
    return Trajectory(
        t, canonical, real, path.control, path.valid, path.status,
        lengths, canonical_curvature, real_curvature, body, body_curvature,
    )  # fmt: skip
