"""Gradient descent with optax over a pytree of unconstrained coordinates, from many starts
in one vmapped loop.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PyTree

from .._custom_types import Scalar
from .._errors import InputError, finite
from .._lazy import lazy
from .gradients import _reverse_by_forward, resolve_mode, value_and_gradient

optax, optx = lazy("optax"), lazy("optimistix")  # used as an optimizer is made or traced


class Descent(NamedTuple):
    """One start's descent."""

    z: PyTree
    """The best point met (lowest finite loss), unconstrained."""
    value: Scalar
    """Its loss."""
    history: Float[Array, " steps"]
    """The loss at each step, before its update."""
    finite: Bool[Array, ""]
    """Whether every loss and gradient stayed finite (a diverging start is not)."""
    iterations: Int[Array, ""]
    """How many steps ran: `steps` for a gradient optimizer, up to `steps` for a least-squares
    solver, which stops once it has converged (`history` is NaN after that)."""


def descend(
    loss: Callable[[PyTree], Scalar],
    z: PyTree,
    *,
    optimizer: "optax.GradientTransformation",
    steps: int,
    mode: str = "auto",
) -> Descent:
    """Minimise `loss` from `z` for `steps` optimizer steps (a `lax.scan`), keeping the best
    point met. Works with any optax transformation, including `optax.lbfgs()`, whose line
    search is given the loss.

    Args:
        loss: a scalar function of the unconstrained pytree.
        z: the starting point.
        optimizer: the optax transformation (`optax.adam(0.01)`, `optax.lbfgs()`).
        steps: optimizer steps (static).
        mode: the gradient's mode (`value_and_gradient`).

    Returns:
        The `Descent`.
    """
    mode = resolve_mode(mode, z)
    evaluate = value_and_gradient(loss, mode=mode)
    optimizer = optax.with_extra_args_support(optimizer)
    # A line search differentiates the loss in reverse mode: in forward mode it gets the
    # forward-mode gradient instead, so a forward-only rollout serves it too.
    value_fn = _reverse_by_forward(loss) if mode == "forward" else loss

    def step(carry, _):
        z, state, best, best_value, finite = carry
        value, gradient = evaluate(z)
        ok = jnp.isfinite(value) & jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(gradient)]))
        better = ok & (value < best_value)
        best = jax.tree.map(lambda new, old: jnp.where(better, new, old), z, best)
        best_value = jnp.where(better, value, best_value)
        updates, state = optimizer.update(gradient, state, z, value=value, grad=gradient, value_fn=value_fn)
        return (optax.apply_updates(z, updates), state, best, best_value, finite & ok), value

    inf = jnp.asarray(jnp.inf, jnp.result_type(*jax.tree.leaves(z)))
    carry = (z, optimizer.init(z), z, inf, jnp.asarray(True))
    (z_last, _, best, best_value, finite), history = jax.lax.scan(step, carry, None, length=steps)
    last = loss(z_last)
    better = jnp.isfinite(last) & (last < best_value)
    best = jax.tree.map(lambda new, old: jnp.where(better, new, old), z_last, best)
    value = jnp.where(better, last, best_value)
    return Descent(best, value, history, finite & jnp.isfinite(last), jnp.asarray(steps))


GRADIENT_OPTIMIZERS = ("adam", "sgd", "lbfgs")
"""The gradient optimizers `optimize_insertion` takes by name: optax's `adam`, `sgd` and `lbfgs`."""


def named_optimizer(name: str, learning_rate: Any = None) -> "optax.GradientTransformation":
    """The optax transformation of a name in `GRADIENT_OPTIMIZERS` and a learning rate.

    Args:
        name: `"adam"`, `"sgd"` or `"lbfgs"`.
        learning_rate: the step size (may be traced); default 0.01 for `adam` and `sgd`, and
            none for `lbfgs`, whose line search chooses it.

    Returns:
        The transformation.

    Raises:
        InputError: an unknown name or a learning rate that is not a positive number.
    """
    if name not in GRADIENT_OPTIMIZERS:
        raise InputError(
            "optimizer", f"one of {', '.join(map(repr, GRADIENT_OPTIMIZERS))} or an optax transformation", name
        )
    if learning_rate is not None:
        finite("learning_rate", learning_rate, positive=True)
    if name == "lbfgs":
        return optax.lbfgs(learning_rate=learning_rate)
    learning_rate = 0.01 if learning_rate is None else learning_rate
    return optax.adam(learning_rate) if name == "adam" else optax.sgd(learning_rate)
