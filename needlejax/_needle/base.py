"""What every needle model is: an `AbstractNeedle`, whose fields are the needle's parameters
and whose methods say how its canonical state moves under a segment's control.

The rollouts and the planner see nothing else, so a new model (the planar needle of
`planar.py`, the spatial one of `spatial.py`, a needle whose curvature drifts) needs no
edit inside them.
"""

import abc
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import Point, Scalar, ScalarLike, State, TissueMap
from .._errors import InputError, concrete, finite
from .._tissue import determinant


class AbstractNeedle(eqx.Module):
    """A motion model: the needle's parameters (fields) and how its canonical state moves.

    Subclasses implement `rate`, `to_real` and `position`; `trajectory` is needed only by
    `simulate`. The rollouts (`simulate_endpoint`, `simulate_path`, `propagate`) and the
    planner use nothing else, so a new model needs no edit inside them.
    """

    state_size: ClassVar[int | None] = None
    """The length of the canonical state, when the model fixes it (the rollouts then check
    an entry's shape)."""

    def check_controls(self, controls: Any, where: str) -> None:
        """Refuse concrete controls this model cannot run; by default, negative durations.

        Args:
            controls: the control sequence (leaves of shape `(segments,)`).
            where: the function checking, for the message.

        Raises:
            InputError: naming the field.
        """
        if hasattr(controls, "duration"):
            check_durations(controls.duration, f"{where}: controls.duration")

    def check_state(self, q: Any, where: str) -> Any:
        """A canonical state as this model takes it: a float array of `state_size` numbers,
        finite where it is known. Integers become floats.

        Args:
            q: the state.
            where: the function checking, for the message.

        Returns:
            `q` as a float array.

        Raises:
            InputError: on a wrong shape or a non-finite value.
        """
        q = jnp.asarray(q)
        if not jnp.issubdtype(q.dtype, jnp.floating):
            if not jnp.issubdtype(q.dtype, jnp.integer) and q.dtype != bool:
                raise InputError(f"{where}: entry", "real numbers", q.dtype)
            q = q.astype(jnp.result_type(float))
        if self.state_size is not None and q.shape != (self.state_size,):
            name = type(self).__name__
            raise InputError(f"{where}: entry", f"a state of shape ({self.state_size},) for {name}", f"shape {q.shape}")
        finite(f"{where}: entry", q)
        return q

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


def check_needle(needle: AbstractNeedle) -> None:
    """Refuse a needle whose concrete parameters cannot be: a curvature that is not finite, a
    speed that is not positive, a negative rotation time (traced values pass).

    Args:
        needle: a needle with `curvature`, `speed` and `rotation_time` fields.

    Raises:
        InputError: naming the field.
    """
    name = type(needle).__name__
    finite(f"{name}.curvature", needle.curvature)
    finite(f"{name}.speed", needle.speed, positive=True)
    finite(f"{name}.rotation_time", needle.rotation_time, nonnegative=True)


def check_durations(duration: Any, where: str) -> None:
    """Refuse concrete durations that are negative or not finite (zero rows are padding).

    Args:
        duration: seconds per segment.
        where: the field, for the message.

    Raises:
        InputError: naming it.
    """
    finite(where, duration, nonnegative=True)
    known = concrete(duration)
    if known is not None and known.ndim != 1:
        raise InputError(where, "one duration a segment, shape (segments,)", f"shape {known.shape}")
