"""What a user wants from a planar rollout besides the tip: both spaces, the insertion length
the driver must push, tip-trace curvatures, and the needle body with its curvature.

`simulate` builds a `Trajectory` through `Needle.trajectory`, from the saved `TipPath`.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._custom_types import Scalar, ScalarLike, TissueMap
from .kinematics import AbstractNeedle, Needle, to_real
from .rollout import Endpoint, TipPath
from .tissue import jacobian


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
    bevel: Float[Array, " m"]
    """The bevel of the segment that led to each point (0: a pause)."""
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


def _piece_starts(psi, needle, path):
    """Each piece's position rate at its first point under the piece's own segment's control
    (its later point's): across a pause's end both ends of a piece then move, or neither,
    and the trapezoid rule stays exact there."""

    def rate(control, q, s):
        return needle.position(needle.rate(psi, control, q, s)[0])

    later = jax.tree.map(lambda c: c[1:], path.control)
    return jax.vmap(rate)(later, path.canonical[:-1], path.t[:-1])


def _length(psi, t, positions, starts, ends, at):
    """The body's length at time `at`: `∫ |J(p_c(τ), at) ṗ_c(τ)| dτ` over the saved `τ ≤ at`,
    by the trapezoid rule; piece `j` runs from `positions[j]` (rate `starts[j]`) to
    `positions[j + 1]` (rate `ends[j]`)."""

    def speed(p, pdot):
        J = jacobian(psi, p, at)
        return jnp.sqrt(jnp.sum((J @ pdot) ** 2))

    pieces = 0.5 * (jax.vmap(speed)(positions[1:], ends) + jax.vmap(speed)(positions[:-1], starts)) * jnp.diff(t)
    return jnp.sum(jnp.where(t[1:] <= at, pieces, 0.0))


def insertion_length(psi: TissueMap, needle: AbstractNeedle, path: TipPath, t: ScalarLike) -> Scalar:
    """`L(t)`: the length of the needle body at time `t`, what the driver must have pushed
    (with the thesis's compensation the needle stays where it is in the tissue).

    Args:
        psi: the tissue map.
        needle: the motion model that made `path` (planar or 3D).
        path: the rollout's `TipPath`.
        t: time, s.

    Returns:
        `L(t) = ∫ |J(p_c(τ), t) ṗ_c(τ)| dτ` over the saved `τ ≤ t` (trapezoid rule), cm.
    """
    rates = jax.vmap(lambda c, q, s: needle.rate(psi, c, q, s)[0])(path.control, path.canonical, path.t)
    # The position's rate is the rate's position part: `position` slices the state.
    ends = jax.vmap(needle.position)(rates)[1:]
    return _length(psi, path.t, path.position, _piece_starts(psi, needle, path), ends, t)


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
        t, canonical, real, bevel, path.valid, path.status,
        lengths, canonical_curvature, real_curvature, body, body_curvature,
    )  # fmt: skip
