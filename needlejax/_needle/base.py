"""What every needle model is: an `AbstractNeedle`, whose fields are the needle's parameters
and whose methods say how its canonical state moves under a segment's control.

The rollouts, the planner and the judge of sampled needles see nothing else, so a new model
(the planar needle of `planar.py`, the spatial one of `spatial.py`, a needle whose curvature
drifts) needs no edit inside them (`docs/extending.md`).
"""

import abc
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._custom_types import Point, Scalar, ScalarLike, State, TissueMap
from .._errors import InputError, as_numbers, concrete, finite
from .._tissue import determinant


class AbstractNeedle(eqx.Module):
    """A motion model: the needle's parameters (fields) and how its canonical state moves.

    Subclasses give `speed` and implement the motion (`rate`, `to_real`, `position`) and the
    planner's control set (`sides`, `side_control`, `continues`, `plan_controls`); how a
    sampled needle differs (`perturb`) is needed only by `p_success`, `trajectory` only by
    `simulate`. The
    rollouts (`simulate_endpoint`, `simulate_path`, `propagate`), the planner and
    `p_success` use nothing else, and no method knows a dimension.
    """

    speed: eqx.AbstractVar[Any]
    """`v`, cm/s: the insertion speed relative to the tissue, in real space (what fixes a
    sampled needle's steps, `polyline_schedule`)."""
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
        q = as_numbers(f"{where}: entry")(q)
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
        """The canonical rate and the map's `det J` at the tip: the model's equations. Values
        worth computing once are marked with `_layout.barrier` and `materialized`, and a model
        may lay its maths out otherwise for a few states a step (`_layout.layout() == "few"`,
        which the rollout layer sets while it traces `propagate`): the same numbers either way.

        Args:
            psi: the tissue map.
            control: one segment's control (scalar leaves), e.g. `Controls` for the planar model.
            q: canonical state.
            t: time, s.

        Returns:
            `(dq/dt, det J)`: the rollouts stop where `det J` falls to their threshold.
        """

    def position_rate(self, psi: TissueMap, control: Any, q: State, t: ScalarLike) -> Point:
        """The tip position's canonical rate, `position` of `rate`: what the insertion length
        and the trace's jets need. A model may give it more cheaply (the 3D needle's needs
        `J` alone, its whole rate `D²psi` too).

        Args:
            psi: the tissue map.
            control: one segment's control (scalar leaves).
            q: canonical state.
            t: time, s.

        Returns:
            `dp_c/dt`, cm/s.
        """
        return self.position(self.rate(psi, control, q, t)[0])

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

    # The planner's control set (OMPL's control space): the sides an expansion's children
    # take, the control of a side, and how a plan's rows become controls again; and how a
    # sampled needle differs from the nominal one (`p_success`). Each model answers them.

    @abc.abstractmethod
    def sides(self, rolls: int | None) -> np.ndarray:
        """The sides of the children every expansion rolls out, in the planner's order (the
        planar needle's bevels `+1, −1`, the thesis's children; the 3D needle's rolls
        `2πk/rolls`).

        Args:
            rolls: `PlannerConfig.rolls`, or `None` for the model's default.

        Returns:
            One float per side (static: a NumPy array).

        Raises:
            InputError: for a `rolls` the model cannot take.
        """

    @abc.abstractmethod
    def side_control(self, side: Any, duration: Any, duty: Any = None) -> Any:
        """The control that inserts for `duration` s on `side`, with no spin: a planner's
        child; with `duration = 0`, the control before a child, for its `rotation_pause`.

        Args:
            side: a value of `sides` (arrays broadcast).
            duration: s.
            duty: the duty cycle in [0, 1], or `None` (none: the full curvature).

        Returns:
            The model's control.
        """

    @abc.abstractmethod
    def continues(self, previous: Any, side: Any) -> Any:
        """Whether a segment on `side` after a run on `previous` only lengthens that run, so
        a plan merges them into one row (planar: the same bevel; 3D: no roll).

        Args:
            previous: the side of the run before.
            side: the side of the segment after it.

        Returns:
            A boolean (array).
        """

    @abc.abstractmethod
    def plan_controls(self, side: Any, duration: Any, pause: Any, duty: Any = None) -> Any:
        """A plan's rows as the model's controls, ready to roll out.

        Args:
            side: per row.
            duration: s, per row.
            pause: booleans, per row: the rows that are bevel-rotation pauses (the needle
                not inserted).
            duty: per row, or `None` (no duty cycling).

        Returns:
            The model's controls.
        """

    def perturb(self, noise: Any, draws: Any, controls: Any, entry: State) -> tuple["AbstractNeedle", Any, State]:
        """One sampled needle: this needle, its controls and its entry moved by `noise` times
        one sample's `draws` (`docs/uncertainty.md`); with every standard deviation 0,
        exactly the nominal ones. The map's noise and the entry time's are not the needle's
        (`needlejax.perturb` adds them).

        Args:
            noise: the standard deviations (`Noise`).
            draws: one sample's standard normals (`Draws`, no leading axis).
            controls: the control sequence.
            entry: the canonical entry state.

        Returns:
            `(needle, controls, entry)` of the sample.

        Raises:
            InputError: for a noise this model cannot take (given as a concrete value other
                than 0), or more inserting segments than draws.
            NotImplementedError: for a model that does not say (the default): it rolls out
                and plans, but is not sampled.
        """
        raise NotImplementedError(f"{type(self).__name__} does not say how a sampled needle differs: implement perturb")

    def trajectory(self, psi: TissueMap, path: Any) -> Any:
        """Everything derived from a saved rollout (`simulate`'s result).

        Args:
            psi: the tissue map.
            path: the `TipPath` of the rollout.

        Returns:
            The model's trajectory type.
        """
        raise NotImplementedError(f"{type(self).__name__} does not describe trajectories; use simulate_path")


def check_duty(duty: Any, where: str) -> None:
    """Refuse a concrete duty outside [0, 1] or not finite (`None` passes: no duty cycling).

    Args:
        duty: the fraction of each segment spent spinning, or `None`.
        where: the field, for the message.

    Raises:
        InputError: naming it.
    """
    if duty is None:
        return
    finite(where, duty)
    known = concrete(duty)
    if known is not None and not np.all((known >= 0) & (known <= 1)):
        raise InputError(where, "duties in [0, 1] (0: the full curvature, 1: straight)", known)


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
