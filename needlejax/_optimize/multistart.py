"""The entry optimizer's entry points: the best insertion from many starts, by least squares
or by gradient descent, and `aim` at a target point.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._custom_types import Scalar, TissueMap
from .._errors import InputError, as_numbers, finite, fits_in_memory, positive_integer
from .._lazy import lazy
from .._needle.base import AbstractNeedle
from .._results import TipPath
from .._rollout import AbstractSolver, simulate_path
from .descent import GRADIENT_OPTIMIZERS, Descent, descend, named_optimizer
from .freedom import Freedom, Insertion
from .gradients import resolve_mode
from .least_squares import LEAST_SQUARES, STARTS_AXIS, least_squares
from .objective import OPTIMIZE_SOLVER, Objective

optax, optx = lazy("optax"), lazy("optimistix")  # used as an optimizer is made or traced


class Optimized(NamedTuple):
    """Every start of `optimize_insertion`, best point each (leading axis: the starts)."""

    insertion: Insertion
    """Each start's best insertion."""
    value: Float[Array, " starts"]
    """Its loss, cm² for an `Objective`."""
    history: Float[Array, "starts steps"]
    """Each start's loss at each step (NaN after a least-squares solver converged)."""
    finite: Bool[Array, " starts"]
    """Whether each start stayed finite."""
    iterations: Int[Array, " starts"]
    """The steps each start ran."""

    def best(self) -> int:
        """The start with the lowest finite loss (the first start when none is finite).

        Returns:
            Its index.
        """
        finite, value = np.asarray(self.finite), np.asarray(self.value)  # on the host: no program to compile
        return int(np.argmin(np.where(finite & np.isfinite(value), value, np.inf)))

    def take(self, index: int) -> "Optimized":
        """One start, its leading axis dropped.

        Args:
            index: which start.

        Returns:
            That start's `Optimized`.
        """
        return jax.tree.map(lambda leaf: leaf[index], self)


def _check_optimizer(optimizer, learning_rate, objective):
    """The optimizer as `_optimize_insertion` takes it, refusing bad names, rates and pairings."""
    if optimizer is None:
        optimizer = "levenberg_marquardt" if hasattr(objective, "residuals") else "adam"
    if _is_least_squares(optimizer):
        if not hasattr(objective, "residuals"):
            raise InputError(
                "optimize_insertion: objective", "an objective with residuals(path) (an Objective) for a least-squares "
                "optimizer; or a gradient optimizer such as 'adam'", type(objective).__name__,
            )  # fmt: skip
        if learning_rate is not None:
            raise InputError("optimize_insertion: learning_rate", "none for a least-squares optimizer", learning_rate)
        return optimizer, None
    if isinstance(optimizer, str):
        if optimizer not in OPTIMIZERS:
            raise InputError(
                "optimize_insertion: optimizer", f"one of {', '.join(map(repr, OPTIMIZERS))} or an optax transformation",
                optimizer,
            )  # fmt: skip
        named_optimizer(optimizer, learning_rate)  # refuses a bad rate now
        return optimizer, None if learning_rate is None else jnp.asarray(learning_rate, float)
    if not isinstance(optimizer, optax.GradientTransformation):
        raise InputError(
            "optimize_insertion: optimizer", "a name, an optax transformation or an optimistix solver", optimizer
        )
    if learning_rate is not None:
        raise InputError(
            "optimize_insertion: learning_rate", "none with an optax transformation (it has its own)", learning_rate
        )
    return optimizer, None


OPTIMIZERS = (*LEAST_SQUARES, *GRADIENT_OPTIMIZERS)
"""Every optimizer `optimize_insertion` takes by name."""


UNTIL = ("all", "first")
"""When `optimize_insertion`'s batch of starts ends: each at its own convergence, or all at
the first start's on a zero of its residuals."""


def optimize_insertion(
    psi: TissueMap,
    needle: AbstractNeedle,
    base: Insertion,
    objective: Callable[[TipPath], Scalar],
    freedom: Freedom,
    *,
    key: Any = None,
    starts: int = 64,
    steps: int = 200,
    optimizer: "str | optax.GradientTransformation | optx.AbstractGaussNewton | None" = None,
    learning_rate: float | None = None,
    solver: AbstractSolver = OPTIMIZE_SOLVER,
    mode: str = "auto",
    until: str = "all",
) -> Optimized:
    """Optimize the free values of an insertion from `starts` points (`Freedom.draw`) in one
    vmapped call, compiled inside: a second call with the same settings and new values of
    the same shapes (another base, objective, map parameter or learning rate) runs without
    compiling again.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        base: the insertion whose free values are optimized (and the first start).
        objective: `objective(path) -> loss` (an `Objective`). A least-squares optimizer
            needs its `residuals(path)`, which an `Objective` has.
        freedom: the free values and their ranges.
        key: a JAX PRNG key for the other starts (default `jax.random.key(0)`).
        starts: how many starts.
        steps: optimizer steps; for a least-squares solver the iteration limit (it stops
            at convergence, `least_squares`).
        optimizer: a name in `OPTIMIZERS`: `"levenberg_marquardt"` or `"gauss_newton"`
            (optimistix, on `objective.residuals`; no learning rate), or `"adam"`, `"sgd"`,
            `"lbfgs"` (optax, on the loss, with `learning_rate`). Or an optax transformation
            or an optimistix Gauss–Newton-type solver (`optx.AbstractGaussNewton`), compiled once per object (so make it once
            and reuse it: a new `optax.adam(0.05)` each call compiles each call). Default:
            `"levenberg_marquardt"` for an objective with residuals, else `"adam"`.
        learning_rate: a named gradient optimizer's step size (default 0.01; `lbfgs`: its
            line search); a number, so a new value reuses the compiled code.
        solver: the rollout's solver (default `OPTIMIZE_SOLVER`: the fast path, RK4's stages in
            a loop); an `Adaptive` solver is
            given the adjoint the mode needs (`Adaptive.for_mode`).
        mode: the derivatives' mode (`value_and_gradient`; a least-squares solver's
            Jacobian: `"auto"` is forward mode).
        until: `"all"` (default): each start runs to its own convergence (or `steps`);
            `"first"`: a least-squares batch ends once one start has converged onto a zero
            of its residuals (`REACHED`), the others where they are (aiming, which needs
            one answer: the batch then takes the steps of its fastest start that hits).

    Returns:
        The `Optimized` starts.

    Raises:
        InputError: for a bad count, optimizer or rate, a learning rate with a
            least-squares solver or an optax object, a least-squares solver with an
            objective that has no residuals, or `until="first"` with a gradient optimizer.
    """
    positive_integer("optimize_insertion: starts", starts, maximum=2**20)
    positive_integer("optimize_insertion: steps", steps, maximum=2**20)
    optimizer, learning_rate = _check_optimizer(optimizer, learning_rate, objective)
    if until not in UNTIL:
        raise InputError("optimize_insertion: until", f"one of {', '.join(map(repr, UNTIL))}", until)
    if until == "first" and not _is_least_squares(optimizer):
        raise InputError("optimize_insertion: until", "'all' for a gradient optimizer (it has no convergence)", until)
    # Each start keeps its history and, while differentiated, a few copies of its whole path.
    points = jnp.shape(base.controls.duration)[0] * solver.saves + 1
    fits_in_memory(
        "optimize_insertion: starts and steps", starts * (2 * steps + 8 * points * jnp.shape(base.entry)[0]) * 8
    )
    key = jax.random.key(0) if key is None else key
    # A least-squares solver's Jacobian has one column a free value: forward mode, unless asked.
    auto_forward = mode == "auto" and _is_least_squares(optimizer)
    mode = "forward" if auto_forward else resolve_mode(mode, freedom.unconstrained(base))
    return _optimize_insertion(
        psi, needle, base, objective, freedom, key, starts, steps, optimizer, learning_rate, solver.for_mode(mode), mode,
        until,
    )  # fmt: skip


def descend_insertion(
    psi: TissueMap,
    needle: AbstractNeedle,
    base: Insertion,
    objective: Callable[[TipPath], Scalar],
    freedom: Freedom,
    z: dict[str, Array],
    *,
    steps: int,
    optimizer: Any,
    learning_rate: Any = None,
    solver: AbstractSolver = OPTIMIZE_SOLVER,
    mode: str = "auto",
    stop_with: str | None = None,
) -> Descent:
    """One start's descent over the free values from `z`: `least_squares` on
    `objective.residuals` for a least-squares optimizer, else `descend` on `objective`.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        base: the insertion whose free values are optimized.
        objective: the loss of a path (an `Objective`; its `residuals` for least squares).
        freedom: the free values and their ranges.
        z: the start, unconstrained.
        steps: the iteration limit (static).
        optimizer: a name in `OPTIMIZERS`, an optax transformation or an optimistix
            Gauss–Newton-type solver.
        learning_rate: a named gradient optimizer's step size, or `None`.
        solver: the rollout's solver (default `OPTIMIZE_SOLVER`).
        mode: the derivatives' mode; `"auto"` is forward mode for least squares.
        stop_with: for least squares, `least_squares`' `stop_with` (a vmap axis name).

    Returns:
        The `Descent`.
    """

    def path(w):
        insertion = freedom.apply(w, base, needle)
        return simulate_path(psi, needle, insertion.controls, insertion.entry, insertion.entry_time, solver=solver)

    if _is_least_squares(optimizer):
        mode = "forward" if mode == "auto" else mode
        # Jitted: the solver traces the residuals three times (for shapes, in its init and in
        # its step); a nested jit traces the rollout once (3D aim: 1.2 s of 7 s).
        residuals = jax.jit(lambda w: objective.residuals(path(w)))
        return least_squares(residuals, z, optimizer=optimizer, steps=steps, mode=mode, stop_with=stop_with)
    transformation = named_optimizer(optimizer, learning_rate) if isinstance(optimizer, str) else optimizer
    return descend(lambda w: objective(path(w)), z, optimizer=transformation, steps=steps, mode=mode)


def _is_least_squares(optimizer) -> bool:
    """Whether `optimizer` names or is a least-squares solver (else a gradient optimizer)."""
    return optimizer in LEAST_SQUARES if isinstance(optimizer, str) else isinstance(optimizer, optx.AbstractGaussNewton)


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)
def _optimize_insertion(
    psi, needle, base, objective, freedom, key, starts, steps, optimizer, learning_rate, solver, mode, until
):
    z0 = freedom.draw(key, base, starts)
    stop_with = STARTS_AXIS if until == "first" else None

    def run(z):
        options = {"optimizer": optimizer, "learning_rate": learning_rate, "solver": solver, "mode": mode}
        return descend_insertion(psi, needle, base, objective, freedom, z, steps=steps, stop_with=stop_with, **options)

    runs = jax.vmap(run, axis_name=STARTS_AXIS)(z0)
    insertions = jax.vmap(lambda z: freedom.apply(z, base, needle))(runs.z)
    return Optimized(insertions, runs.value, runs.history, runs.finite, runs.iterations)


def aim(
    psi: TissueMap,
    needle: AbstractNeedle,
    base: Insertion,
    target: ArrayLike,
    freedom: Freedom,
    **options: Any,
) -> Optimized:
    """Aim an insertion at a point: `optimize_insertion` on `Objective(center=target)`, by
    Levenberg–Marquardt unless `options` name another optimizer. What `needlejax optimize`
    runs in mode `"aim"` without a `[workspace]`.

        result = nj.aim(psi, needle, base, jnp.array([18.0, 8.0]), freedom, starts=16)
        best = result.take(result.best())
        distance = jnp.sqrt(best.value)  # cm, the final tip to the target

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        base: the insertion whose free values are chosen.
        target: the point, cm, canonical, of the needle's dimension.
        freedom: the free values and their ranges.
        **options: `optimize_insertion`'s keywords (`key`, `starts`, `steps`, `optimizer`, ...).

    Returns:
        The `Optimized` starts; each `value` is the squared distance of the final tip to
        `target`, cm².
    """
    finite("aim: target", as_numbers("aim: target")(target))
    return optimize_insertion(psi, needle, base, Objective(center=target), freedom, **options)
