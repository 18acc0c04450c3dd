"""The bevel-tip needle's motion model in moving tissue (thesis 3.6, 3.13, 3.24).

The tip moves in canonical space so that, relative to the tissue and in real space, it
travels at speed `v` on an arc of curvature `κ`, turning counter-clockwise for bevel
`s = +1`. The 2×2 algebra is written out as scalar expressions: under `vmap` it stays
element-wise on the batch, which XLA fuses far better than batched small matrix products.

A motion model is an `AbstractNeedle`: its fields are the needle's parameters, its methods
say how the canonical state moves under a segment's control. `Needle` is the planar model
of the thesis; another model (`Needle3`, a needle whose curvature drifts) subclasses
`AbstractNeedle` and every rollout and batch accepts it unchanged. The planner accepts it
where its workspace has the tip's dimension: its polygons are planar, so a 3D needle is
refused there.
"""

import abc
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ._custom_types import Configuration, Point, Scalar, ScalarLike, State, TissueMap
from .tissue import determinant, jacobian, jacobian_rate


class AbstractNeedle(eqx.Module):
    """A motion model: the needle's parameters (fields) and how its canonical state moves.

    Subclasses implement `rate`, `to_real` and `position`; `trajectory` is needed only by
    `simulate`. The rollouts (`simulate_endpoint`, `simulate_path`, `propagate`) and the
    planner use nothing else, so a new model needs no edit inside them.
    """

    @abc.abstractmethod
    def rate(self, psi: TissueMap, control: Any, q: State, t: ScalarLike) -> tuple[State, Scalar]:
        """The canonical rate and the map's `det J` at the tip.

        Args:
            psi: the tissue map.
            control: one segment's control (scalar leaves), e.g. `Controls` for the planar model.
            q: canonical state.
            t: time, s.

        Returns:
            `(dq/dt, det J)`: the rollouts stop where `det J` falls to their threshold.
        """

    @abc.abstractmethod
    def to_real(self, psi: TissueMap, q: State, t: ScalarLike) -> State:
        """The real configuration of a canonical state.

        Args:
            psi: the tissue map.
            q: canonical state.
            t: time, s.

        Returns:
            The real configuration.
        """

    @abc.abstractmethod
    def position(self, q: State) -> Point:
        """The canonical tip position: what the planner's geometry sees.

        Args:
            q: canonical state.

        Returns:
            The position, cm.
        """

    def determinant(self, psi: TissueMap, q: State, t: ScalarLike) -> Scalar:
        """`det J` at the tip.

        Args:
            psi: the tissue map.
            q: canonical state.
            t: time, s.

        Returns:
            `det J` at `position(q)` (dimensionless).
        """
        return determinant(psi, self.position(q), t)

    def start_segment(self, psi: TissueMap, control: Any, q: State, t: ScalarLike) -> State:
        """The state a segment starts from (an instant change, such as a roll of the bevel);
        the planar model has none.

        Args:
            psi: the tissue map.
            control: the segment's control.
            q: canonical state at the segment's start.
            t: time, s.

        Returns:
            The state the segment integrates from.
        """
        return q

    def rotation_pause(self, previous: Any, control: Any) -> Scalar:
        """How long the needle pauses before a segment, to turn its bevel (the tip holds its
        canonical state while the tissue moves on). The planner puts this pause before every
        child; none by default.

        Args:
            previous: the control of the segment before (scalar leaves); at the entry, a
                control whose segment inserted nothing (planar: bevel 0).
            control: the control of the segment about to start.

        Returns:
            The pause, s.
        """
        return jnp.zeros(())

    def trajectory(self, psi: TissueMap, path: Any) -> Any:
        """Everything derived from a saved rollout (`simulate`'s result).

        Args:
            psi: the tissue map.
            path: the `TipPath` of the rollout.

        Returns:
            The model's trajectory type.
        """
        raise NotImplementedError(f"{type(self).__name__} does not describe trajectories; use simulate_path")


class Needle(AbstractNeedle):
    """The planar bevel-tip needle of the thesis, and how it is driven.

    State `(x_c, y_c, θ_c)` (cm, cm, rad); control `Controls(bevel, duration)` with bevel
    `s = +1` (counter-clockwise), `−1`, or `0`: a pause, the needle not inserted (speed 0)
    while time, and the tissue, go on.

    Args:
        curvature: `κ`, 1/cm: curvature of the arc the tip follows relative to the tissue.
        speed: `v`, cm/s: insertion speed relative to the tissue, in real space.
        rotation_time: s: the pause a bevel change takes (the planner's; default 0).
    """

    curvature: Array = eqx.field(converter=jnp.asarray)
    """`κ`, 1/cm."""
    speed: Array = eqx.field(converter=jnp.asarray)
    """`v`, cm/s."""
    rotation_time: Array = eqx.field(converter=jnp.asarray, default=0.0)
    """The pause at a bevel change, s."""

    def rate(self, psi: TissueMap, control: Any, q: Configuration, t: ScalarLike) -> tuple[Configuration, Scalar]:
        rate, det = canonical_rate_and_determinant(psi, self, control.bevel, q, t)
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

    def position(self, q: Configuration) -> Point:
        return q[:2]

    def trajectory(self, psi: TissueMap, path: Any) -> Any:
        from .trajectory import describe  # trajectory.py builds on this module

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
    p = q[:2]
    cos, sin = jnp.cos(q[2]), jnp.sin(q[2])
    # D_pJ is linear in its direction and ṗ_c = step·w_c: one jvp gives J and D_pJ[w_c].
    J, along = jax.jvp(lambda p_: jacobian(psi, p_, t), (p,), (jnp.stack([cos, sin]),))
    # Materialised once: every entry below reads J, and without the barrier XLA's CPU
    # fusion recomputes the map (its sin, exp, ...) inside each consumer's kernel.
    J, along = jax.lax.optimization_barrier((J, along))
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
