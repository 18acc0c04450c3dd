"""The fixed-step solver: `steps` equal steps of an explicit method per segment, stepped by a
`lax.scan` (the fast path for large batches: under `vmap`, diffrax's adaptive-ready while
loop costs 1.5–2× on the XLA CPU runtime for fixed steps, a scan of known length does not,
`benchmarks/rollout.py`). A new method is an `AbstractFixedMethod` in a file of its own.
"""

import abc
import functools
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import ScalarLike, State
from .._errors import InputError, positive_integer
from .._layout import laid_out
from .._materialize import tangents_materialized
from .._results import Status
from .._tissue import as_map, components
from .base import AbstractSolver, check_mode, determinant_margin

Rate = Callable[[Any, State], tuple[State, Any]]
"""`rate(t, y) -> (dy/dt, det J)`: the motion model at one stage."""


class AbstractFixedMethod(eqx.Module):
    """One step of an explicit fixed-step method; subclass it to add a method to `FixedStep`."""

    @abc.abstractmethod
    def step(self, rate: Rate, t: ScalarLike, y: State, h: ScalarLike) -> tuple[State, Any]:
        """Advance `y` from time `t` by `h`.

        Args:
            rate: the right-hand side with its `det J`, `rate(t, y) -> (dy/dt, det J)`.
            t: the step's start time, s.
            y: the state at `t`. States and rates are handed over component by component
                (the fast layout under `vmap`): they add, subtract, negate and scale by
                numbers as arrays do, and are PyTrees for `jax.tree.map`; write the method
                with that arithmetic and it runs on either.
            h: the step, s.

        Returns:
            `(y(t + h), least det J met at the stages)`: a step whose stages met a singular
            map is discarded by the rollout.
        """


class RK4(AbstractFixedMethod):
    """The classical fourth-order Runge–Kutta method.

    Args:
        loop: take the four stages in a `lax.scan` over one rate, not written out: the rate
            is traced and compiled once, not four times. The same method, its sums rounded
            in another order (not bitwise the unrolled one's), and as fast for small batches;
            for a program compiled more often than it runs, as the command's optimizer is
            (a 3D aim's first call, tracing and compiling, takes a third less time,
            `docs/benchmarks.md`).
    """

    loop: bool = eqx.field(static=True, default=False)
    """The stages in a loop over one rate."""

    def step(self, rate: Rate, t: ScalarLike, y: State, h: ScalarLike) -> tuple[State, Any]:
        if self.loop:
            return _looped_rk4(rate, t, y, h)
        k1, d1 = rate(t, y)
        k2, d2 = rate(t + h / 2, y + h / 2 * k1)
        k3, d3 = rate(t + h / 2, y + h / 2 * k2)
        k4, d4 = rate(t + h, y + h * k3)
        return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), jnp.minimum(jnp.minimum(d1, d2), jnp.minimum(d3, d4))


def _looped_rk4(rate: Rate, t: ScalarLike, y: State, h: ScalarLike) -> tuple[State, Any]:
    """RK4 with its four stages in a scan over one rate: stage i is the rate at `t + c_i h`,
    `y + c_i h k_(i-1)` (RK4's tableau has one term a row; `c_1 = 0`, `k_0 = 0`), weighted
    by `b_i`. The program holds the rate once: a first stage outside the loop was a second
    copy (the 3D aim's solve compiled in 6.1-6.6 s with one copy, 8.1-9.2 s with two)."""
    k, determinant = jax.eval_shape(rate, t, y)  # the carry takes the rates' shapes and dtypes
    dtype = jnp.result_type(*(leaf.dtype for leaf in jax.tree.leaves(k)))
    c = jnp.array([0.0, 0.5, 0.5, 1.0], dtype)
    b = jnp.array([1.0, 2.0, 2.0, 1.0], dtype) / 6

    def stage(carry, coefficients):
        k, total, least = carry
        c_i, b_i = coefficients
        k, determinant = rate(t + c_i * h, y + (c_i * h) * k)
        return (k, total + b_i * k, jnp.minimum(least, determinant)), None

    zero = jax.tree.map(lambda leaf: jnp.zeros(leaf.shape, leaf.dtype), k)
    least = jnp.full(determinant.shape, jnp.inf, determinant.dtype)
    (_, total, least), _ = jax.lax.scan(stage, (zero, zero, least), (c, b))
    return y + h * total, least


class _Components(eqx.Module):
    """A state as the tuple of its components, with the arithmetic of a vector: what a
    fixed-step method sees as `y` and as each rate. Under `vmap` each component is one array
    over the batch, which XLA-CPU fuses as it fuses a hand-written kernel; a stacked `(n, N)`
    state runs ~1.25x slower, its stacks and slices between stages left in place
    (`benchmarks/rollout.py`)."""

    parts: tuple

    def _map(self, other, op):
        if isinstance(other, _Components):
            return _Components(tuple(op(a, b) for a, b in zip(self.parts, other.parts, strict=True)))
        return _Components(tuple(op(a, other) for a in self.parts))

    def __add__(self, other):
        return self._map(other, lambda a, b: a + b)

    def __radd__(self, other):
        return self._map(other, lambda a, b: b + a)

    def __sub__(self, other):
        return self._map(other, lambda a, b: a - b)

    def __rsub__(self, other):
        return self._map(other, lambda a, b: b - a)

    def __mul__(self, other):
        return self._map(other, lambda a, b: a * b)

    def __rmul__(self, other):
        return self._map(other, lambda a, b: b * a)

    def __truediv__(self, other):
        return self._map(other, lambda a, b: a / b)

    def __neg__(self):
        return _Components(tuple(-a for a in self.parts))


class FixedStep(AbstractSolver):
    """The fast path: `steps` equal steps of `method` per segment, every step end saved.

    A singular map is detected at the method's stages: the rollout stops at the start of the
    first step one of whose stages met det J ≤ `min_determinant`, and reports that time and
    place (the adaptive path finds the root itself). Works with every JAX transformation,
    forward and reverse mode alike.

    Args:
        steps: steps per segment.
        method: the fixed-step method (`RK4()`).
        stacked: carry the state as one array and trace the model's rate in the layout
            for a few states at a time (`_layout.py`) (as `propagate` does), not component by
            component (the default, the fast layout for thousands). For the command's
            optimizer, 16 starts, the 3D aim's program is a third smaller, compiles about
            1 s faster and runs as fast; at 64 starts the solve runs 1.4-1.6x slower
            (`docs/benchmarks.md`).
    """

    steps: int = eqx.field(static=True, default=64)
    """Steps per segment."""
    method: AbstractFixedMethod = RK4()
    """The method of each step."""
    stacked: bool = eqx.field(static=True, default=False)
    """The state as one array, for a few states at a time."""

    def __check_init__(self):
        positive_integer("FixedStep.steps", self.steps, maximum=2**24)
        if not isinstance(self.method, AbstractFixedMethod):
            raise InputError("FixedStep.method", "an AbstractFixedMethod (RK4())", self.method)

    @property
    def saves(self) -> int:
        """Points kept per segment: every step end."""
        return self.steps

    def for_mode(self, mode: str) -> "FixedStep":
        """This solver, unchanged: a fixed-step rollout is differentiated in either mode.

        Args:
            mode: `"forward"` or `"reverse"`.

        Returns:
            The solver itself.
        """
        check_mode(mode)
        return self

    def segment(self, needle, psi, control, q, t, clock, status, min_determinant, save):
        # `steps` steps at the schedule `clock + i h`: a trajectory that stopped earlier has a
        # status other than ok, and takes no step.
        advance = fixed_step(needle, psi, control, self.method, clock, control.duration, self.steps, min_determinant)

        def step(carry, i):
            parts, s, status = carry
            y, s, status, moving = advance(parts, s, status, i)
            return (y, s, status), (s, jnp.stack(y), moving) if save else None

        # The state is carried component by component: under vmap each is one array over
        # the batch, which XLA-CPU fuses like a hand-written kernel (an (N, n) carry runs
        # ~1.3x slower, benchmarks/rollout.py). Stacked, for a few states: fewer kernels.
        carry = (q if self.stacked else tuple(q), t, status)
        (parts, t, status), saved = jax.lax.scan(step, carry, jnp.arange(self.steps, dtype=q.dtype))
        q = jnp.stack(parts)
        singular = determinant_margin(needle, psi, min_determinant)(t, q) <= 0
        status = jnp.where((status == Status.ok) & singular, Status.singular_map, status)
        return q, t, status.astype(jnp.int32), saved


@functools.partial(jax.checkpoint, prevent_cse=False)  # in a scan, which already keeps stages apart
def _rate_by_parts(needle, psi, control, parts, s):
    """The model's rate at the state of components `parts`, as components.

    Recomputed, not saved, in reverse mode: the backward pass keeps a stage's inputs, not
    its ~70 (2D) to ~135 (3D) intermediates, whose writes and reads were most of a
    gradient's time (2D: 6.2x a forward pass -> 3.7x; 3D: 9-13x -> 7x; benchmarks/check.py).
    Components in and out, each one array over the batch: a stacked state would enter the
    rematerialised rate with its batch axis moved first, and the forward pass would run
    1.2-1.45x slower. Split, not iterated: reverse mode turns an index into a pad of the
    whole rate. `psi` is a pytree here (`as_map`, in `fixed_step`).

    The stage's state cotangent is computed once (`tangents_materialized`): else XLA-CPU
    copies each component's cotangent, a stage's whole backward pass, into every kernel of
    the next stage that reads it, and six kernels of over a hundred inputs each took half the
    3D gradient's time (3D reverse mode 6.0-6.9x a forward pass -> 4.2-4.8x).
    """
    k, det = needle.rate(psi, control, tangents_materialized(jnp.stack(parts)), s)
    return components(k), det


def fixed_step(
    needle: Any,
    psi: Any,
    control: Any,
    method: AbstractFixedMethod,
    t: Any,
    duration: Any,
    count: Any,
    min_determinant: Any,
) -> Callable:
    """One fixed step of a segment, as the rollouts, `propagate` and the sampled needles of
    `p_success` take it.

    Args:
        needle: the motion model (`AbstractNeedle`).
        psi: the tissue map.
        control: the segment's control (scalar leaves).
        method: the fixed-step method.
        t: the segment's start on the schedule, s.
        duration: the segment's duration, s.
        count: the steps it takes (may be traced); steps from `count` on are not taken
            (they pad a segment to a longer one's step count).
        min_determinant: the `det J` that ends the rollout as `Status.singular_map`.

    Returns:
        `advance(y, s, status, i) -> (y, s, status, moving)`: step `i` from state `y` (a
        tuple of components, or one array) at time `s`.
    """
    h = duration / count
    tissue = as_map(psi)  # a pytree, as jax.checkpoint takes arguments

    def rate(s, y):
        if isinstance(y, _Components):
            k, det = _rate_by_parts(needle, tissue, control, y.parts, s)
            return _Components(k), det
        with laid_out("few"):  # a handful of states a step (`_layout.py`)
            return needle.rate(psi, control, y, s)

    def advance(y, s, status, i):
        # `y`: a tuple of components (the batch rollouts) or one array (`propagate`, whose
        # handful of children per planner step runs faster so, and `FixedStep(stacked=True)`).
        by_component = isinstance(y, tuple)
        if by_component:
            y_next, least = method.step(rate, t + i * h, _Components(y), h)
        else:
            y_next, least = method.step(rate, s, y, h)
        taken = i < count
        # A stage that met det J ≤ threshold spoils the step: stop before it.
        moving = (status == Status.ok) & (least > min_determinant) & taken
        if by_component:
            y = tuple(jnp.where(moving, a, b) for a, b in zip(y_next.parts, y, strict=True))
        else:
            y = jnp.where(moving, y_next, y)
        # From t, not s + h: no drift; the last step ends at t + duration, bit for bit.
        s = jnp.where(moving, jnp.where(i == count - 1, t + duration, t + (i + 1) * h), s)
        status = jnp.where(moving | (status != Status.ok) | ~taken, status, Status.singular_map)
        return y, s, status, moving

    return advance
