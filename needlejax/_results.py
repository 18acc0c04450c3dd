"""What a rollout returns: its status, its endpoint and its saved tip path (a leaf module,
as diffrax keeps `_solution.py`: every layer imports it, it imports none)."""

import enum
from typing import Any, NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._custom_types import State


class Status(enum.IntEnum):
    """How a rollout ended. Inside jit a status is an `int32` array holding one of these
    values; `Status(int(status)).name` is the name the command line prints."""

    ok = 0
    """It ran to the end."""
    singular_map = 1
    """`det J` fell to `min_determinant` on the path (or at the entry): the map folds there."""
    max_steps = 2
    """The adaptive solver ran out of steps (`Adaptive.max_steps`)."""
    solver_failed = 3
    """The adaptive solver failed otherwise."""
    nonfinite = 4
    """The state, or the map's `det J` where it ended, is not finite (NaN or inf): the map
    or a traced input gave NaN. Never reported as `ok`."""


class Endpoint(NamedTuple):
    """Where a rollout ended: the final time, both configurations, and its status."""

    t: Float[Array, ""]
    """Final time, s."""
    canonical: State
    """Final canonical state."""
    real: State
    """Final real configuration."""
    status: Int[Array, ""]
    """A `Status` value; on `singular_map`, `t` and `canonical` are where the map stopped
    being a diffeomorphism."""


class TipPath(NamedTuple):
    """The canonical tip at `m = 1 + segments × saves` saved times, nothing derived: what a
    planner's propagator needs. Points after an early stop hold the stop state and
    `valid = False`."""

    t: Float[Array, " m"]
    """Saved times, s."""
    canonical: Float[Array, "m n"]
    """Canonical states."""
    position: Float[Array, "m d"]
    """Canonical tip positions (the model's `position`), cm."""
    control: Any
    """The control of the segment that led to each point (leaves of shape `(m,)`)."""
    valid: Bool[Array, " m"]
    """Whether each point was reached before any early stop."""
    status: Int[Array, ""]
    """A `Status` value."""

    def truncated(self, index: Any) -> "TipPath":
        """The path up to and including point `index`; the later points repeat it, `valid =
        False` (as after an early stop). The planner cuts a segment so where a truncating
        goal test hits.

        Args:
            index: the last point kept (may be traced).

        Returns:
            The `TipPath`, of the same length.
        """
        keep = jnp.arange(self.t.shape[0]) <= index
        return self._replace(
            t=jnp.where(keep, self.t, self.t[index]),
            canonical=jnp.where(keep[:, None], self.canonical, self.canonical[index]),
            position=jnp.where(keep[:, None], self.position, self.position[index]),
            valid=self.valid & keep,
        )
