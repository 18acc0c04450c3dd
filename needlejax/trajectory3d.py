"""What a user wants from a 3D rollout besides the tip: both spaces with their frames, the
insertion length, the tip trace's curvature and torsion in both spaces, and the body.

`simulate` builds a `Trajectory3` through `Needle3.trajectory`, from the saved `TipPath`.
Derivatives along the flow (velocity, acceleration, jerk of a trace) are nested `jax.jvp`s
along the motion model's own vector field: nothing is differenced.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._custom_types import TissueMap
from .needle3d import Controls3, Needle3
from .rollout import Endpoint, TipPath
from .trajectory import _length, _piece_starts


class Trajectory3(NamedTuple):
    """A whole 3D rollout, at `m = 1 + segments × saves` saved times.

    Points after an early stop are flagged by `valid = False` and hold the stop state.
    """

    t: Float[Array, " m"]
    """Saved times, s."""
    canonical: Float[Array, "m 9"]
    """Canonical states `(p_c, t_c, b_c)`."""
    real: Float[Array, "m 9"]
    """Real configurations `(p_r, t_r, n_r)`: position (cm), unit tangent, unit bevel
    direction."""
    control: Controls3
    """The control of the segment that led to each point (leaves of shape `(m,)`)."""
    valid: Bool[Array, " m"]
    """Whether each point was reached before any early stop."""
    status: Int[Array, ""]
    """A `Status` value."""
    insertion_length: Float[Array, " m"]
    """`L(t)`, cm: the length of the needle body at each saved time, what the driver pushed."""
    canonical_curvature: Float[Array, " m"]
    """Curvature of the canonical tip trace, 1/cm (0 during pauses)."""
    canonical_torsion: Float[Array, " m"]
    """Torsion of the canonical tip trace, 1/cm (0 during pauses and where it is straight)."""
    real_curvature: Float[Array, " m"]
    """Curvature of the real tip trace, 1/cm (0 during pauses)."""
    real_torsion: Float[Array, " m"]
    """Torsion of the real tip trace, 1/cm (0 during pauses and where it is straight)."""
    body: Float[Array, "m 3"]
    """The needle body in real space at the final time: `psi(p_c(τ), t_end)` at saved `τ`."""

    @property
    def position(self) -> Float[Array, "m 3"]:
        """Canonical tip positions, cm."""
        return self.canonical[:, :3]

    @property
    def real_position(self) -> Float[Array, "m 3"]:
        """Real tip positions, cm."""
        return self.real[:, :3]

    @property
    def endpoint(self) -> Endpoint:
        """The final `Endpoint`."""
        return Endpoint(self.t[-1], self.canonical[-1], self.real[-1], self.status)


def curvature_and_torsion(velocity: Any, acceleration: Any, jerk: Any) -> tuple[Any, Any]:
    """`|ṙ×r̈|/|ṙ|³` and `(ṙ×r̈)·r⃛/|ṙ×r̈|²`; 0 where the trace stands still or runs straight
    (curvature below 1e-9/cm), never NaN.

    Args:
        velocity: `ṙ`, cm/s, a 3-vector.
        acceleration: `r̈`, cm/s².
        jerk: `r⃛`, cm/s³.

    Returns:
        `(curvature 1/cm, torsion 1/cm)`.
    """
    cross = jnp.cross(velocity, acceleration)
    speed2 = jnp.sum(velocity * velocity)
    cross2 = jnp.sum(cross * cross)
    moving = speed2 > 0
    bent = cross2 > (1e-9 * speed2**1.5) ** 2
    curvature = jnp.where(
        moving & bent, jnp.sqrt(jnp.where(bent, cross2, 1.0)) / jnp.where(moving, speed2, 1.0) ** 1.5, 0
    )
    torsion = jnp.where(bent, jnp.sum(cross * jerk) / jnp.where(bent, cross2, 1.0), 0.0)
    return curvature, torsion


def _flow_jet(field, q, s):
    """`q̇, q̈, q⃛` along the flow `q̇ = field(q, s)`: the third from the second derivative of
    `field` along the flow's own Taylor polynomial (two nested jvps in one scalar)."""
    one = jnp.ones_like(s)
    qd = field(q, s)
    qdd = jax.jvp(field, (q, s), (qd, one))[1]

    def rate_along(tau):
        return field(q + tau * qd + 0.5 * tau * tau * qdd, s + tau)

    def change(tau):
        return jax.jvp(rate_along, (tau,), (one,))[1]

    return qd, qdd, jax.jvp(change, (jnp.zeros_like(s),), (one,))[1]


def _trace_jet(trace, jet, q, s):
    """Velocity, acceleration and jerk of `trace(q, s)` given the flow's jet at `(q, s)`:
    derivatives in one scalar of `trace` along the flow's Taylor polynomial."""
    qd, qdd, qddd = jet
    one = jnp.ones_like(s)

    def along(tau):
        return trace(q + tau * qd + tau * tau / 2 * qdd + tau * tau * tau / 6 * qddd, s + tau)

    def derivative(f):
        return lambda tau: jax.jvp(f, (tau,), (one,))[1]

    first = derivative(along)
    second = derivative(first)
    zero = jnp.zeros_like(s)
    return first(zero), second(zero), derivative(second)(zero)


def describe3(psi: TissueMap, needle: Needle3, path: TipPath) -> Trajectory3:
    """The `Trajectory3` of a saved 3D rollout.

    Args:
        psi: the 3D tissue map.
        needle: the `Needle3` that made `path`.
        path: the rollout's `TipPath`.

    Returns:
        Both spaces, `L(t)`, curvature and torsion of both traces, the final body.
    """
    t, canonical = path.t, path.canonical
    real = jax.vmap(lambda q, s: needle.to_real(psi, q, s))(canonical, t)

    def geometry(control, q, s):
        def field(q_, s_):
            return needle.rate(psi, control, q_, s_)[0]

        jet = _flow_jet(field, q, s)
        qd, qdd, qddd = jet
        real_jet = _trace_jet(lambda q_, s_: psi(q_[:3], s_), jet, q, s)
        return qd, curvature_and_torsion(qd[:3], qdd[:3], qddd[:3]), curvature_and_torsion(*real_jet)

    qdot, (k_c, tau_c), (k_r, tau_r) = jax.vmap(geometry)(path.control, canonical, t)
    # During a pause the real tip still moves with the tissue; its trace has no needle
    # curvature to show, so it is masked like the canonical one.
    inserting = path.control.insert != 0

    def masked(values):
        return jnp.where(inserting, values, 0.0)

    # L(t_j) = ∫_{t0}^{t_j} |J(p_c(τ), t_j) ṗ_c(τ)| dτ at every saved t_j: O(m²).
    starts = _piece_starts(psi, needle, path)
    lengths = jax.vmap(lambda at: _length(psi, t, canonical[:, :3], starts, qdot[1:, :3], at))(t)
    body = jax.vmap(lambda p: psi(p, t[-1]))(canonical[:, :3])
    return Trajectory3(
        t, canonical, real, path.control, path.valid, path.status, lengths,
        masked(k_c), masked(tau_c), masked(k_r), masked(tau_r), body,
    )  # fmt: skip
