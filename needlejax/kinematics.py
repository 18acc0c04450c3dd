"""The bevel-tip needle's motion model in moving tissue (thesis 3.6, 3.13, 3.24).

The tip moves in canonical space so that, relative to the tissue and in real space, it
travels at speed `v` on an arc of curvature `κ`, turning counter-clockwise for bevel
`s = +1`. The 2×2 algebra is written out as scalar expressions: under `vmap` it stays
element-wise on the batch, which XLA fuses far better than batched small matrix products.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._custom_types import Configuration, Scalar, ScalarLike, TissueMap
from .tissue import jacobian, jacobian_rate


class Needle(NamedTuple):
    """A bevel-tip needle and how it is driven."""

    curvature: ScalarLike
    """`κ`, 1/cm: curvature of the arc the tip follows relative to the tissue."""
    speed: ScalarLike
    """`v`, cm/s: insertion speed relative to the tissue, in real space."""


def _apply(J, a, b):
    """`J @ (a, b)` written out."""
    return J[0, 0] * a + J[0, 1] * b, J[1, 0] * a + J[1, 1] * b


def canonical_rate_and_determinant(
    psi: TissueMap, needle: Needle, bevel: ScalarLike, q: Configuration, t: ScalarLike
) -> tuple[Configuration, Scalar]:
    """`canonical_rate` and `det J` at the same point, from one Jacobian (the fast path's
    singularity check comes for free)."""
    p = q[:2]
    cos, sin = jnp.cos(q[2]), jnp.sin(q[2])
    # D_pJ is linear in its direction and ṗ_c = step·w_c: one jvp gives J and D_pJ[w_c].
    J, along = jax.jvp(lambda p_: jacobian(psi, p_, t), (p,), (jnp.stack([cos, sin]),))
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
    determinant = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
    return jnp.stack([pdot[0], pdot[1], thetadot]), determinant


def canonical_rate(psi: TissueMap, needle: Needle, bevel: ScalarLike, q: Configuration, t: ScalarLike) -> Configuration:
    """`dq_c/dt` at canonical configuration `q = (x_c, y_c, θ_c)` and time `t` (s).

    Implements thesis 3.13 (`ṗ_c = J⁻¹ v ŵ_r = v w_c/|J w_c|`) and 3.24
    (`θ̇_c = (κ v s − k12)/k3`) as made precise in model.md; `bevel` is `s = ±1`.
    Returns (cm/s, cm/s, rad/s).
    """
    return canonical_rate_and_determinant(psi, needle, bevel, q, t)[0]


def to_real(psi: TissueMap, q: Configuration, t: ScalarLike) -> Configuration:
    """The configuration map ψ̄ (thesis 3.6): canonical `(x_c, y_c, θ_c)` at time `t` to real
    `(x_r, y_r, θ_r)` with `θ_r` the angle of `w_r = J (cos θ_c, sin θ_c)`."""
    p = q[:2]
    J = jacobian(psi, p, t)
    wr_x, wr_y = _apply(J, jnp.cos(q[2]), jnp.sin(q[2]))
    p_r = psi(p, t)
    return jnp.stack([p_r[0], p_r[1], jnp.arctan2(wr_y, wr_x)])


def real_rate(psi: TissueMap, needle: Needle, bevel: ScalarLike, q: Configuration, t: ScalarLike) -> Configuration:
    """`dq_r/dt` (cm/s, cm/s, rad/s): the time derivative of ψ̄ along the canonical flow,
    `ṗ_r = ∂psi/∂t + J ṗ_c` and `θ̇_r = g·(∂J/∂t w_c) + κ v s`."""
    qdot = canonical_rate(psi, needle, bevel, q, t)
    return jax.jvp(lambda q_, t_: to_real(psi, q_, t_), (q, t), (qdot, jnp.ones_like(t)))[1]


def tissue_turn_rate(psi: TissueMap, q: Configuration, t: ScalarLike) -> Scalar:
    """`g·(∂J/∂t w_c)` (rad/s): how fast the tissue's own motion turns the real tip angle."""
    p = q[:2]
    cos, sin = jnp.cos(q[2]), jnp.sin(q[2])
    wr_x, wr_y = _apply(jacobian(psi, p, t), cos, sin)
    a_x, a_y = _apply(jacobian_rate(psi, p, t), cos, sin)
    return (wr_x * a_y - wr_y * a_x) / (wr_x * wr_x + wr_y * wr_y)


def relative_speed(psi: TissueMap, needle: Needle, bevel: ScalarLike, q: Configuration, t: ScalarLike) -> Scalar:
    """`|J ṗ_c|` (cm/s): the tip's speed relative to the tissue, which the model holds at `v`."""
    pdot = canonical_rate(psi, needle, bevel, q, t)
    x, y = _apply(jacobian(psi, q[:2], t), pdot[0], pdot[1])
    return jnp.hypot(x, y)
