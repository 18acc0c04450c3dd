"""The accurate path: Tsit5 with a PID step-size controller on diffrax (the thesis used
ode45), with an event on det J.
"""

import dataclasses

import equinox as eqx
import jax.numpy as jnp

from .._errors import finite, positive_integer
from .._layout import laid_out
from .._lazy import lazy
from .._results import Status
from .base import AbstractSolver, check_mode, determinant_margin

diffrax, optx = lazy("diffrax"), lazy("optimistix")  # used as a rollout is traced

FORWARD_MODE_HINT = (
    "forward-mode differentiation (jax.jvp, jax.jacfwd) through an Adaptive() rollout needs diffrax's forward-mode "
    "adjoint: pass solver=needlejax.Adaptive(adjoint=diffrax.ForwardMode()), or solver.for_mode('forward'); "
    "reverse mode (jax.grad) takes the default adjoint. FixedStep() rollouts take either mode."
)
"""What a forward-mode derivative through the default adjoint raises instead of JAX's words."""


class Adaptive(AbstractSolver):
    """The accurate path: Tsit5 with a PID step-size controller and an event on det J.

    Args:
        rtol: relative tolerance.
        atol: absolute tolerance (cm, rad).
        saves: points kept per segment, evenly spaced in time.
        max_steps: steps allowed per segment; more ends with `Status.max_steps`.
        adjoint: diffrax's adjoint: `diffrax.ForwardMode()` for `jax.jacfwd`/`jax.jvp`;
            `None` (default): `diffrax.RecursiveCheckpointAdjoint()`, for `jax.grad`/`jax.jacrev`.
    """

    rtol: float = 1e-10
    """Relative tolerance."""
    atol: float = 1e-10
    """Absolute tolerance."""
    saves: int = eqx.field(static=True, default=200)
    """Points kept per segment."""
    max_steps: int = eqx.field(static=True, default=65536)
    """Steps allowed per segment."""
    adjoint: "diffrax.AbstractAdjoint | None" = None
    """How reverse- or forward-mode derivatives pass through the solve (`None`: diffrax's
    `RecursiveCheckpointAdjoint()`, named when the solve is traced, so that making an
    `Adaptive` imports no diffrax)."""

    def __check_init__(self):
        finite("Adaptive.rtol", self.rtol, positive=True)
        finite("Adaptive.atol", self.atol, positive=True)
        positive_integer("Adaptive.saves", self.saves, maximum=2**24)
        positive_integer("Adaptive.max_steps", self.max_steps)

    def for_mode(self, mode: str) -> "Adaptive":
        """This solver with the adjoint that a mode of differentiation needs:
        `diffrax.ForwardMode()` for `"forward"` (`jax.jvp`, `jax.jacfwd`); for `"reverse"`
        (`jax.grad`, `jax.jacrev`) the adjoint as it is, or the default (`None`:
        `RecursiveCheckpointAdjoint()`) in place of `ForwardMode()`, which has no reverse mode.

        Args:
            mode: `"forward"` or `"reverse"`.

        Returns:
            The `Adaptive` solver.
        """
        forward = self.adjoint is not None and isinstance(self.adjoint, diffrax.ForwardMode)
        if check_mode(mode) == "forward":
            return self if forward else dataclasses.replace(self, adjoint=diffrax.ForwardMode())
        return dataclasses.replace(self, adjoint=None) if forward else self

    def segment(self, needle, psi, control, q, t, clock, status, min_determinant, save):
        # Tsit5 from `t` for the control's duration (none once the trajectory has stopped),
        # ending at the first root of the det J margin.
        duration = jnp.where(status == Status.ok, control.duration, 0.0)
        t_end = t + duration
        fractions = jnp.arange(1, self.saves + 1, dtype=q.dtype) / self.saves
        # The last save is t_end itself, bit for bit: diffrax checks ts ≤ t1.
        ts = jnp.clip(t + duration * fractions, t, t_end).at[-1].set(t_end)

        def vector_field(s, y, args):
            # One state a step: the layout for few states (`_layout.py`), which compiled a 3D
            # solve ~20 % faster and ran it 1.3-1.5x faster than the batch layout.
            with laid_out("few"):
                return needle.rate(psi, args, y, s)[0]

        term = diffrax.ODETerm(vector_field)
        margin = determinant_margin(needle, psi, min_determinant)
        sol = diffrax.diffeqsolve(
            term, diffrax.Tsit5(), t, t_end, None, q, args=control,
            saveat=diffrax.SaveAt(ts=ts, t1=True) if save else diffrax.SaveAt(t1=True),
            stepsize_controller=diffrax.PIDController(rtol=self.rtol, atol=self.atol),
            event=diffrax.Event(margin, optx.Newton(rtol=self.rtol, atol=self.atol), direction=False),
            max_steps=self.max_steps, throw=False,
            adjoint=diffrax.RecursiveCheckpointAdjoint() if self.adjoint is None else self.adjoint,
        )  # fmt: skip
        # After an event diffrax writes the final (t1) save in the next slot, then inf.
        last = jnp.sum(jnp.isfinite(sol.ts)) - 1
        ts, ys = sol.ts[:-1], sol.ys[:-1]
        return sol.ys[last], sol.ts[last], _result_status(sol.result), (ts, ys, jnp.isfinite(ts))

    def explain(self, error: Exception) -> Exception | None:
        """JAX's own words for forward mode through the default adjoint ("can't apply
        forward-mode autodiff (jvp) to a custom_vjp function") name neither the solver nor
        the fix: this names both.

        Args:
            error: what JAX raised.

        Returns:
            A `TypeError` with the fix, or `None` for any other error.
        """
        if isinstance(error, TypeError) and "forward-mode" in str(error) and "custom_vjp" in str(error):
            return TypeError(FORWARD_MODE_HINT)
        return None


def _result_status(result):
    return jnp.select(
        [
            result == diffrax.RESULTS.successful,
            result == diffrax.RESULTS.event_occurred,
            result == diffrax.RESULTS.max_steps_reached,
        ],
        [Status.ok, Status.singular_map, Status.max_steps],
        Status.solver_failed,
    ).astype(jnp.int32)
