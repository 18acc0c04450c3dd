"""Least squares by optimistix's Levenberg–Marquardt over the objective's residuals, from many
starts in one vmapped solve.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
from jaxtyping import Array, PyTree

from .._errors import InputError, finite, positive_integer
from .._lazy import lazy
from .descent import Descent

optax, optx = lazy("optax"), lazy("optimistix")  # used as an optimizer is made or traced


LEAST_SQUARES = ("levenberg_marquardt", "gauss_newton")
"""The least-squares solvers `least_squares` takes by name: optimistix's
`LevenbergMarquardt` and `GaussNewton`."""


TOLERANCE = 1e-10
"""`least_squares`' default tolerance: its steps stop once both the unconstrained values and
the residuals (cm) change by less than `TOLERANCE·(1 + |value|)` (optimistix's Cauchy test)."""


REACHED = 1e-12
"""The sum of squares (cm², the tip's 1e-6 cm from the target) below which a converged start
of a batch run `until="first"` has reached a zero of its residuals, and ends the batch."""


STARTS_AXIS = "starts"
"""The name of `optimize_insertion`'s vmapped axis of starts."""


def least_squares_solver(name: str, tolerance: float = TOLERANCE) -> "optx.AbstractGaussNewton":
    """The optimistix solver of a name in `LEAST_SQUARES`.

    Args:
        name: `"levenberg_marquardt"` or `"gauss_newton"`.
        tolerance: the relative and absolute tolerance of its termination test.

    Returns:
        The solver.

    Raises:
        InputError: for an unknown name or a tolerance that is not a positive number.
    """
    if name not in LEAST_SQUARES:
        raise InputError("optimizer", f"one of {', '.join(map(repr, LEAST_SQUARES))}", name)
    finite("tolerance", tolerance, positive=True)
    if name == "gauss_newton":
        return optx.GaussNewton(rtol=tolerance, atol=tolerance)
    # optimistix's trust region lowers the damping only after a step that achieves 99 % of
    # the reduction the linear model predicts. Short of that, it stays, and the 3D aim's
    # solve converged linearly (its sum of squares 5-10x smaller an iteration). Lowered 8x
    # after a step that achieves half, its first start converges in 8 iterations, not 14,
    # and the seven 2D aims of tests/test_aim.py in 8 each, not 9-14 (docs/optimizer.md).
    solver = optx.LevenbergMarquardt(rtol=tolerance, atol=tolerance)
    return eqx.tree_at(lambda s: s.search, solver, optx.ClassicalTrustRegion(high_cutoff=0.5, high_constant=8.0))


def _with_jacobian(residuals: Callable[[PyTree], Array], mode: str) -> Callable[[PyTree], Array]:
    """`residuals`, whose derivative is its Jacobian, materialised in one pass (`jax.jacfwd`,
    or `jax.jacrev` in reverse mode) with the value. A solver that linearises the residuals
    then multiplies by a small matrix: the rollout is compiled once, where linearising it
    compiles its tangent apart for each use of the Jacobian (a 3D aim: 3 MB of StableHLO
    and 20 s of compilation)."""

    @jax.custom_jvp
    def wrapped(z):
        return residuals(z)

    @wrapped.defjvp
    def rule(primals, tangents):
        (z,), (dz,) = primals, tangents
        flat, unravel = jax.flatten_util.ravel_pytree(z)

        def twice(w):
            value = residuals(unravel(w))
            return value, value

        jacobian = jax.jacfwd if mode == "forward" else jax.jacrev
        matrix, value = jacobian(twice, has_aux=True)(flat)
        return value, matrix @ jax.flatten_util.ravel_pytree(dz)[0]

    return wrapped


def least_squares(
    residuals: Callable[[PyTree], Array],
    z: PyTree,
    *,
    optimizer: "str | optx.AbstractGaussNewton" = "levenberg_marquardt",
    steps: int,
    mode: str = "forward",
    stop_with: str | None = None,
) -> Descent:
    """Minimise the sum of squares of `residuals` from `z` by a Gauss–Newton-type solver, for
    at most `steps` iterations (a `lax.while_loop` that stops at convergence). No learning
    rate: each step solves the linearised problem, damped (Levenberg–Marquardt) or not.

    Args:
        residuals: a function of the unconstrained pytree, returning a vector (cm).
        z: the starting point.
        optimizer: a name in `LEAST_SQUARES`, or an optimistix Gauss–Newton-type solver
            (`optx.AbstractGaussNewton`: `LevenbergMarquardt`, `GaussNewton`, `Dogleg`), whose
            state holds the residuals this loop records.
        steps: the iteration limit (static).
        mode: how the residuals' Jacobian is taken: `"forward"` (one `jvp` a parameter,
            the default) or `"reverse"` (one `vjp` a residual).
        stop_with: under `jax.vmap(..., axis_name=stop_with)`, the loop of every point
            on that axis ends once one has converged with a sum of squares of at most
            `REACHED` (a multi-start that needs one answer, `optimize_insertion(until=
            "first")`); `None` (default): each point runs to its own convergence.

    Returns:
        The `Descent`: the last accepted point, its sum of squares (cm²), the sum at each
        iteration, and the iterations run.
    """
    positive_integer("least_squares: steps", steps, maximum=2**20)
    if mode not in ("forward", "reverse"):
        raise ValueError(f"mode: expected 'forward' or 'reverse', got {mode!r}")
    solver = least_squares_solver(optimizer) if isinstance(optimizer, str) else optimizer
    with_jacobian = _with_jacobian(residuals, mode)

    def fn(y, args):
        return with_jacobian(y), None

    options, tags = {"jac": "fwd"}, frozenset()
    state = solver.init(fn, z, None, options, jax.eval_shape(residuals, z), None, tags)
    dynamic, static = eqx.partition(state, eqx.is_array)
    dtype = jnp.result_type(*jax.tree.leaves(z))

    # optimistix's own loop, keeping the sum of squares at each iteration's accepted point.
    def cond(carry):
        i, _, _, done, result, _, reached = carry
        going = (i < steps) & ~done & (result == optx.RESULTS.successful)
        if stop_with is not None:  # one of the batch on a zero of its residuals: all stop
            going &= jax.lax.psum(reached.astype(int), stop_with) == 0
        return going

    def body(carry):
        i, y, dynamic, _, _, history, _ = carry
        y, state, _ = solver.step(fn, y, None, options, eqx.combine(dynamic, static), tags)
        done, result = solver.terminate(fn, y, None, options, state, tags)
        value = jnp.sum(state.f_info.residual**2)
        history = history.at[i].set(value)
        reached = done & (result == optx.RESULTS.successful) & (value <= REACHED)
        return i + 1, y, eqx.filter(state, eqx.is_array), done, result, history, reached

    history = jnp.full(steps, jnp.nan, dtype)
    carry = (jnp.asarray(0), z, dynamic, jnp.asarray(False), optx.RESULTS.successful, history, jnp.asarray(False))
    iterations, y, dynamic, _, _, history, _ = jax.lax.while_loop(cond, body, carry)
    value = jnp.sum(eqx.combine(dynamic, static).f_info.residual ** 2)
    ok = jnp.isfinite(value) & jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(y)]))
    return Descent(y, value, history, ok, iterations)
