"""Which mode differentiates an objective (`docs/model.md`, "Choosing the entry"): forward
mode for a few parameters, reverse mode for many.
"""

from collections.abc import Callable

import jax
import jax.flatten_util
import jax.numpy as jnp
from jaxtyping import PyTree

from .._custom_types import Scalar

FORWARD_MODE_MAX_PARAMETERS = 64
"""Up to this many scalar parameters, `value_and_gradient(mode="auto")` differentiates in
forward mode (one `jvp` a parameter, vmapped), above it in reverse mode. On the fast path
one forward-mode derivative costs ~1.5–3× a rollout and a reverse-mode gradient ~3–5×; for
one insertion's objective forward mode stays the faster up to ~64 parameters on a 2-core
CPU (`benchmarks/optimize.py` prints the table)."""


# --- derivatives and descent ---------------------------------------------------------------


def gradient_mode(parameters: int) -> str:
    """The differentiation mode for this many scalar parameters (`FORWARD_MODE_MAX_PARAMETERS`).

    Args:
        parameters: how many scalars are differentiated.

    Returns:
        `"forward"` or `"reverse"`.
    """
    return "forward" if parameters <= FORWARD_MODE_MAX_PARAMETERS else "reverse"


def resolve_mode(mode: str, z: PyTree) -> str:
    """The mode of differentiation `mode` stands for at the parameters `z`: `"auto"` is
    `gradient_mode` of their scalar count.

    Args:
        mode: `"forward"`, `"reverse"` or `"auto"`.
        z: the parameters (only their shapes count).

    Returns:
        `"forward"` or `"reverse"`.

    Raises:
        ValueError: for an unknown mode.
    """
    if mode not in ("auto", "forward", "reverse"):
        raise ValueError(f"mode: expected 'auto', 'forward' or 'reverse', got {mode!r}")
    return gradient_mode(sum(jnp.size(leaf) for leaf in jax.tree.leaves(z))) if mode == "auto" else mode


def value_and_gradient(function: Callable[[PyTree], Scalar], *, mode: str = "auto") -> Callable:
    """`jax.value_and_grad`, in forward or reverse mode.

    A function that rolls out with `Adaptive()` must use the adjoint the mode needs:
    `solver.for_mode(resolve_mode(mode, z))`, as `optimize_insertion` does itself.

    Args:
        function: a scalar function of a pytree.
        mode: `"forward"` (`jax.jacfwd`), `"reverse"` (`jax.grad`), or `"auto"`
            (`gradient_mode` of the parameter count).

    Returns:
        `z -> (value, gradient)`.

    Raises:
        ValueError: for an unknown mode.
    """
    resolve_mode(mode, ())

    def evaluate(z):
        if resolve_mode(mode, z) == "reverse":
            return jax.value_and_grad(function)(z)

        def value_twice(w):  # the value rides along as jacfwd's aux: one evaluation
            value = function(w)
            return value, value

        gradient, value = jax.jacfwd(value_twice, has_aux=True)(z)
        return value, gradient

    return evaluate


def _reverse_by_forward(function: Callable[[PyTree], Scalar]) -> Callable[[PyTree], Scalar]:
    """`function`, whose reverse-mode derivative is computed in forward mode: what an optax
    line search (which calls `jax.value_and_grad` on the loss) differentiates when the
    rollout behind the loss has forward mode only (`Adaptive` with `ForwardMode`)."""

    @jax.custom_vjp
    def wrapped(z):
        return function(z)

    def forward(z):
        return value_and_gradient(function, mode="forward")(z)

    def backward(gradient, cotangent):
        return (jax.tree.map(lambda g: cotangent * g, gradient),)

    wrapped.defvjp(forward, backward)
    return wrapped
