"""What both needle models derive from a saved rollout alike: the body in real space and
the insertion length `L(t)` the driver pushed (with the thesis's compensation the needle
stays where it is in the tissue)."""

from typing import Any

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._custom_types import Scalar, ScalarLike, TissueMap
from .._results import TipPath
from .._tissue import jacobian
from .base import AbstractNeedle


def _piece_starts(psi, needle, path):
    """Each piece's position rate at its first point under the piece's own segment's control
    (its later point's): across a pause's end both ends of a piece then move, or neither,
    and the trapezoid rule stays exact there."""

    later = jax.tree.map(lambda c: c[1:], path.control)
    return jax.vmap(lambda c, q, s: needle.position_rate(psi, c, q, s))(later, path.canonical[:-1], path.t[:-1])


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
    ends = jax.vmap(lambda c, q, s: needle.position_rate(psi, c, q, s))(path.control, path.canonical, path.t)[1:]
    return _length(psi, path.t, path.position, _piece_starts(psi, needle, path), ends, t)


def needle_body(psi: TissueMap, trajectory: Any, t: ScalarLike) -> tuple[Float[Array, "m d"], Bool[Array, " m"]]:
    """The needle body in real space at time `t`: `psi(p_c(τ), t)` for the saved `τ ≤ t`
    (with the thesis's compensation, the needle stays where it is in the tissue).

    Args:
        psi: the tissue map.
        trajectory: a `Trajectory` or `TipPath` (anything with `t`, `position`, `valid`).
        t: time, s.

    Returns:
        The body points (cm) and a mask of those inserted by `t` (masked points repeat the
        tip).
    """
    inserted = trajectory.valid & (trajectory.t <= t)
    last = jnp.max(jnp.where(inserted, jnp.arange(inserted.shape[0]), 0))
    points = jax.vmap(lambda p: psi(p, t))(trajectory.position)
    return jnp.where(inserted[:, None], points, points[last]), inserted
