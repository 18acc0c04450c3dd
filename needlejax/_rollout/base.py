"""What every solver is: an `AbstractSolver`, which integrates one segment of a motion model
under a constant control. The rollouts (`simulate`, `simulate_endpoint`, `simulate_path`)
call nothing else of it, so a new solver is a subclass in a file of its own.
"""

import abc
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import Scalar, ScalarLike, State, TissueMap

MODES = ("forward", "reverse")
"""The modes of differentiation a solver is asked for (`AbstractSolver.for_mode`)."""


class AbstractSolver(eqx.Module):
    """A solver of the rollouts: how one segment is integrated, and how many points of it are
    kept. It knows no dimension: the state's layout, rate and tip are the needle's.
    """

    saves: eqx.AbstractVar[int]
    """Points kept per segment (static): a segment's saved arrays have this length."""

    @abc.abstractmethod
    def segment(
        self,
        needle: Any,
        psi: TissueMap,
        control: Any,
        q: State,
        t: Scalar,
        clock: Scalar,
        status: Any,
        min_determinant: Scalar,
        save: bool,
    ) -> tuple[State, Scalar, Any, Any]:
        """Integrate one segment of `control` from canonical `q` at time `t`.

        Args:
            needle: the motion model (`AbstractNeedle`): its `rate` (and `determinant`) is
                all a solver needs, traced in a layout the solver may choose (`_layout.py`).
            psi: the tissue map.
            control: the segment's control, scalar leaves (`control.duration`, s).
            q: canonical state at the segment's start (after `needle.start_segment`).
            t: the time the trajectory is at, s.
            clock: when the segment starts on the schedule, s: `t` while the trajectory
                runs.
            status: the trajectory's `Status` so far (int32): a solver integrates nothing
                for a trajectory that stopped (the rollout keeps its state).
            min_determinant: the `det J` at which the rollout ends with
                `Status.singular_map`, at that time and place.
            save: whether to return the saved points (static).

        Returns:
            `(q, t, status, saved)` at the segment's end; `saved` is `None`, or with `save`
            `(times, states, valid)` of shapes `(saves,)`, `(saves, n)`, `(saves,)`.
        """

    @abc.abstractmethod
    def for_mode(self, mode: str) -> "AbstractSolver":
        """This solver as a mode of differentiation needs it.

        Args:
            mode: `"forward"` (`jax.jvp`, `jax.jacfwd`) or `"reverse"` (`jax.grad`).

        Returns:
            The solver to roll out with.
        """

    def explain(self, error: Exception) -> Exception | None:
        """A clearer error for one raised as a rollout with this solver was traced or
        differentiated, or `None` to let it through unchanged (the default).

        Args:
            error: what JAX raised.

        Returns:
            The error to raise in its place, or `None`.
        """
        return None


def check_mode(mode: str) -> str:
    """A mode of differentiation, checked.

    Args:
        mode: `"forward"` or `"reverse"`.

    Returns:
        `mode`.

    Raises:
        ValueError: for another value.
    """
    if mode not in MODES:
        raise ValueError(f"mode: expected 'forward' or 'reverse', got {mode!r}")
    return mode


def determinant_margin(needle: Any, psi: TissueMap, min_determinant: ScalarLike) -> Callable[..., Scalar]:
    """How far the map at the tip is from singular: `det J − min_determinant`, positive while
    the rollout may go on.

    Args:
        needle: the motion model (its `determinant`).
        psi: the tissue map.
        min_determinant: the threshold.

    Returns:
        `margin(t, q, args=None, **kwargs)`, in the default float dtype (diffrax's event
        root-find pairs it with a Python 0.0).
    """

    def margin(t, y, args=None, **kwargs):
        return (needle.determinant(psi, y, t) - min_determinant).astype(jnp.result_type(float))

    return margin
