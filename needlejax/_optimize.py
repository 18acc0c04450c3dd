"""The entry optimiser: gradient descent (optax) on a differentiable insertion outcome over
the values left free — entry angle, entry time, entry point along an edge, segment
durations — from many starts in one vmapped call.

Free values live in unconstrained coordinates `z` and reach their ranges through smooth maps
(a scaled sigmoid for a range, a softplus for a duration), so the optimiser never clips:

    freedom = nj.Freedom(("entry.angle", "insertion.durations"), angle_range=(-1.0, 1.0))
    objective = nj.Objective(center=jnp.array([20.0, 25.0]))
    result = nj.optimize_insertion(psi, needle, base, objective, freedom, key=jax.random.key(0))

`docs/model.md` ("Choosing the entry") states the objective and the modes.
"""

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optax
from jaxtyping import Array, Bool, Float, PyTree

from ._custom_types import Scalar, State, TissueMap
from ._errors import InputError, concrete, finite, fits_in_memory, positive_integer
from ._geometry import FAR, Polygons
from ._needle.base import AbstractNeedle
from ._outcomes import bounds_penalty, clearance_penalty, final_distance2
from ._results import TipPath
from ._rollout import FixedStep, Solver, simulate_path

FREE_VALUES = ("entry.angle", "entry.time", "entry.along", "insertion.durations")
"""The names `Freedom` accepts (the scenario's `[optimize].free`)."""
FORWARD_MODE_MAX_PARAMETERS = 64
"""Up to this many scalar parameters, `value_and_gradient(mode="auto")` differentiates in
forward mode (one `jvp` a parameter, vmapped), above it in reverse mode. On the fast path
one forward-mode derivative costs ~2–3× a rollout and a reverse-mode gradient ~8–12×
(reverse mode through a `lax.scan` stores and re-reads every step); for one insertion's
objective forward mode stays the faster up to ~128 parameters on a 2-core CPU
(`benchmarks/optimize.py` prints the table)."""
UNBOUNDED = (-FAR, -FAR, FAR, FAR)
"""Bounds that bound nothing (an aim problem without `[workspace]`)."""


class Insertion(NamedTuple):
    """An insertion as an optimiser changes it: where and when it enters, and its controls.
    Any motion model's: the entry is its canonical state and the controls its control type."""

    entry: State
    """Canonical entry state: `(x, y, θ)` (cm, cm, rad) for the planar needle, `(p, t, b)`
    (`spatial.entry_state`) for the 3D one."""
    entry_time: Scalar
    """When the needle enters, s."""
    controls: Any
    """The segments (planar or spatial `Controls`); rows of zero duration are padding."""


# --- smooth maps onto the ranges ---------------------------------------------------------


def _to_range(z, bounds):
    return bounds[0] + (bounds[1] - bounds[0]) * jax.nn.sigmoid(z)


def _from_range(value, bounds):
    fraction = jnp.clip((value - bounds[0]) / (bounds[1] - bounds[0]), 1e-6, 1 - 1e-6)
    return jnp.log(fraction) - jnp.log1p(-fraction)


def _from_positive(value):
    value = jnp.maximum(value, 1e-6)
    return value + jnp.log(-jnp.expm1(-value))  # the inverse of softplus, stably


def _free_duration(controls: Any) -> Bool[Array, " S"]:
    # Pauses keep the rotation time they need, and padding stays empty.
    return controls.inserting & (controls.duration > 0)


PLANAR_ENTRY = ("entry.angle", "entry.along")
"""The free values that move a planar entry `(x, y, θ)`: its heading and its point on a
planar edge."""


class Freedom(eqx.Module):
    """Which values of an `Insertion` an optimiser may change, and their ranges.

    Args:
        names: any of `FREE_VALUES`: `"entry.angle"` (rad, in `angle_range`), `"entry.time"`
            (s, in `time_range`), `"entry.along"` (a fraction in [0, 1] of `entry_edge`:
            the entry point slides on that segment) and `"insertion.durations"` (every
            inserting segment's duration, s, positive). `entry.time` and
            `insertion.durations` apply to any motion model; `entry.angle` and
            `entry.along` move a planar entry `(x, y, θ)` and refuse any other.
        angle_range: `(lo, hi)` of the entry angle, rad.
        time_range: `(lo, hi)` of the entry time, s.
        entry_edge: `[[x0, y0], [x1, y1]]`, cm, the segment `entry.along` moves on.

    Raises:
        ValueError: for an unknown or repeated name, an empty `names`, `entry.along` without
            an edge, or an edge that is not two planar points.
    """

    names: tuple[str, ...] = eqx.field(static=True)
    """The free values, in `FREE_VALUES`."""
    angle_range: Array = eqx.field(converter=jnp.asarray, default=(-math.pi / 2, math.pi / 2))
    """Entry-angle range, rad."""
    time_range: Array = eqx.field(converter=jnp.asarray, default=(0.0, 48.0))
    """Entry-time range, s."""
    entry_edge: Array | None = eqx.field(converter=lambda e: None if e is None else jnp.asarray(e), default=None)
    """The entry point's segment, cm."""

    def __check_init__(self):
        if not self.names:
            raise InputError("Freedom.names", "at least one free value", self.names)
        for name in self.names:
            if name not in FREE_VALUES:
                raise InputError("Freedom.names", f"names from {', '.join(FREE_VALUES)}", repr(name))
        if len(set(self.names)) < len(self.names):
            raise InputError("Freedom.names", "each name once", self.names)
        if "entry.along" in self.names and self.entry_edge is None:
            raise InputError("Freedom.entry_edge", "the edge entry.along slides on, [[x0, y0], [x1, y1]]", None)
        if self.entry_edge is not None and self.entry_edge.shape != (2, 2):
            raise InputError(
                "Freedom.entry_edge", "two planar points [[x0, y0], [x1, y1]]", f"shape {self.entry_edge.shape}"
            )
        for name in ("angle_range", "time_range"):
            value = getattr(self, name)
            if value.shape != (2,):
                raise InputError(f"Freedom.{name}", "[lo, hi]", f"shape {value.shape}")
            finite(f"Freedom.{name}", value)
            known = concrete(value)
            if known is not None and not known[0] < known[1]:
                raise InputError(f"Freedom.{name}", "lo < hi", known)

    def check(self, base: Insertion) -> None:
        """Refuse an insertion these free values cannot move, at trace time.

        Args:
            base: the insertion to optimise.

        Raises:
            ValueError: for `entry.angle` or `entry.along` with an entry that is not planar
                `(x, y, θ)`, naming the entry's shape.
        """
        planar = [name for name in self.names if name in PLANAR_ENTRY]
        if planar and jnp.shape(base.entry) != (3,):
            raise ValueError(
                f"Freedom: {', '.join(planar)} move a planar entry (x, y, θ), shape (3,), but base.entry has shape "
                f"{jnp.shape(base.entry)}; entry.time and insertion.durations apply to any needle"
            )

    def apply(self, z: dict[str, Array], base: Insertion) -> Insertion:
        """The insertion at unconstrained coordinates `z`.

        Args:
            z: one unconstrained value per free name (durations: one per segment).
            base: the insertion whose other values are kept.

        Returns:
            The `Insertion`.
        """
        self.check(base)
        entry, entry_time, controls = base.entry, base.entry_time, base.controls
        if "entry.angle" in z or "entry.along" in z:
            x, y, angle = entry[0], entry[1], entry[2]
            if "entry.angle" in z:
                angle = _to_range(z["entry.angle"], self.angle_range)
            if "entry.along" in z:
                start, end = self.entry_edge[0], self.entry_edge[1]
                x, y = start + jax.nn.sigmoid(z["entry.along"]) * (end - start)
            entry = jnp.stack([x, y, angle])
        if "entry.time" in z:
            entry_time = _to_range(z["entry.time"], self.time_range)
        if "insertion.durations" in z:
            free = _free_duration(controls)
            controls = controls._replace(
                duration=jnp.where(free, jax.nn.softplus(z["insertion.durations"]), controls.duration)
            )
        return Insertion(entry, jnp.asarray(entry_time, base.entry.dtype), controls)

    def unconstrained(self, base: Insertion) -> dict[str, Array]:
        """The coordinates `z` of `base` itself (values outside a range are moved just
        inside it).

        Args:
            base: an insertion.

        Returns:
            `z`, for `apply(z, base)` to give `base` back.
        """
        self.check(base)
        z = {}
        for name in self.names:
            if name == "entry.angle":
                z[name] = _from_range(base.entry[2], self.angle_range)
            elif name == "entry.time":
                z[name] = _from_range(base.entry_time, self.time_range)
            elif name == "entry.along":
                start, end = self.entry_edge[0], self.entry_edge[1]
                edge = end - start
                along = jnp.dot(base.entry[:2] - start, edge) / jnp.dot(edge, edge)
                z[name] = _from_range(along, jnp.array([0.0, 1.0]))
            else:
                z[name] = _from_positive(base.controls.duration)
        return z

    def draw(self, key: Array, base: Insertion, count: int) -> dict[str, Array]:
        """`count` starting points: the first is `base` itself, the others uniform over the
        ranges (durations: `base`'s scaled by a factor in [e^-½, e^½]).

        Args:
            key: a JAX PRNG key.
            base: the insertion to start from.
            count: how many starts.

        Returns:
            `z` with a leading axis of `count`.
        """
        first = self.unconstrained(base)
        keys = dict(zip(self.names, jax.random.split(key, len(self.names)), strict=True))
        z = {}
        for name, value in first.items():
            if name == "insertion.durations":
                factor = jnp.exp(jax.random.uniform(keys[name], (count, *value.shape), minval=-0.5, maxval=0.5))
                drawn = _from_positive(base.controls.duration * factor)
            else:
                drawn = jax.random.logistic(keys[name], (count,))  # sigmoid(z) uniform in (0, 1)
            z[name] = drawn.at[0].set(value)
        return z


class Objective(eqx.Module):
    """The loss of an insertion's path: the final tip's squared distance to `center`, plus
    `penalty` times the clearance and bounds penalties (`outcomes.clearance_penalty`,
    `outcomes.bounds_penalty`), all in canonical space. In the path's dimension: a 3D
    needle's path takes a 3D `center` and bounds of six values; obstacles are planar
    polygons, for a planar path.

    Args:
        center: the target's centre, cm, a point of the path's dimension.
        obstacles: planar obstacles (default none: no clearance term).
        bounds: the lower limits then the upper, cm (`xmin, ymin, xmax, ymax` in the
            plane; default none: no bounds term).
        margin: clearance kept from the obstacles, cm.
        penalty: weight of the penalties (their unit, cm², is the distance term's).
        sharpness: the smooth signed distance's sharpness, 1/cm.
    """

    center: Array = eqx.field(converter=jnp.asarray)
    """The target's centre, cm."""
    obstacles: Polygons | None = None
    """The obstacles, or none."""
    bounds: Array | None = eqx.field(converter=lambda b: None if b is None else jnp.asarray(b), default=None)
    """The bounds, cm, or none."""
    margin: Array = eqx.field(converter=jnp.asarray, default=0.05)
    """Clearance kept, cm."""
    penalty: Array = eqx.field(converter=jnp.asarray, default=1e4)
    """The penalties' weight."""
    sharpness: Array = eqx.field(converter=jnp.asarray, default=10.0)
    """Soft-minimum sharpness, 1/cm."""

    def __call__(self, path: TipPath) -> Scalar:
        """The loss of `path`, cm².

        Args:
            path: a rollout's `TipPath`.

        Returns:
            The loss.
        """
        penalties = []
        if self.obstacles is not None:
            penalties.append(clearance_penalty(path, self.obstacles, margin=self.margin, sharpness=self.sharpness))
        if self.bounds is not None:
            penalties.append(bounds_penalty(path, self.bounds))
        distance2 = final_distance2(path, self.center)
        if not penalties:
            return distance2
        return distance2 + self.penalty * sum(penalties[1:], penalties[0])  # as one weighted sum


def insertion_loss(
    psi: TissueMap,
    needle: AbstractNeedle,
    insertion: Insertion,
    objective: Callable[[TipPath], Scalar],
    *,
    solver: Solver = FixedStep(64),
) -> Scalar:
    """The objective of one insertion's rolled-out path.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        insertion: the `Insertion`.
        objective: `objective(path) -> loss`, e.g. an `Objective`.
        solver: the rollout's solver.

    Returns:
        The loss.
    """
    path = simulate_path(psi, needle, insertion.controls, insertion.entry, insertion.entry_time, solver=solver)
    return objective(path)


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


def descend(
    loss: Callable[[PyTree], Scalar],
    z: PyTree,
    *,
    optimizer: optax.GradientTransformation,
    steps: int,
    mode: str = "auto",
) -> Descent:
    """Minimise `loss` from `z` for `steps` optimiser steps (a `lax.scan`), keeping the best
    point met. Works with any optax transformation, including `optax.lbfgs()`, whose line
    search is given the loss.

    Args:
        loss: a scalar function of the unconstrained pytree.
        z: the starting point.
        optimizer: the optax transformation (`optax.adam(0.01)`, `optax.lbfgs()`).
        steps: optimiser steps (static).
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
    return Descent(best, jnp.where(better, last, best_value), history, finite & jnp.isfinite(last))


OPTIMIZERS = ("adam", "sgd", "lbfgs")
"""The optimizers `optimize_insertion` takes by name: optax's `adam`, `sgd` and `lbfgs`."""


def named_optimizer(name: str, learning_rate: Any = None) -> optax.GradientTransformation:
    """The optax transformation of a name in `OPTIMIZERS` and a learning rate.

    Args:
        name: `"adam"`, `"sgd"` or `"lbfgs"`.
        learning_rate: the step size (may be traced); default 0.01 for `adam` and `sgd`, and
            none for `lbfgs`, whose line search chooses it.

    Returns:
        The transformation.

    Raises:
        InputError: an unknown name or a learning rate that is not a positive number.
    """
    if name not in OPTIMIZERS:
        raise InputError("optimizer", f"one of {', '.join(map(repr, OPTIMIZERS))} or an optax transformation", name)
    if learning_rate is not None:
        finite("learning_rate", learning_rate, positive=True)
    if name == "lbfgs":
        return optax.lbfgs(learning_rate=learning_rate)
    learning_rate = 0.01 if learning_rate is None else learning_rate
    return optax.adam(learning_rate) if name == "adam" else optax.sgd(learning_rate)


class Optimised(NamedTuple):
    """Every start of `optimize_insertion`, best point each (leading axis: the starts)."""

    insertion: Insertion
    """Each start's best insertion."""
    value: Float[Array, " starts"]
    """Its loss."""
    history: Float[Array, "starts steps"]
    """Each start's loss history."""
    finite: Bool[Array, " starts"]
    """Whether each start stayed finite."""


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
    optimizer: str | optax.GradientTransformation = "adam",
    learning_rate: float | None = None,
    solver: Solver = FixedStep(64),
    mode: str = "auto",
) -> Optimised:
    """Optimise the free values of an insertion from `starts` points (`Freedom.draw`) in one
    vmapped call, compiled inside: a second call with the same settings and new values of
    the same shapes (another base, objective, map parameter or learning rate) runs without
    compiling again.

    Args:
        psi: the tissue map.
        needle: the motion model and its parameters.
        base: the insertion whose free values are optimised (and the first start).
        objective: `objective(path) -> loss` (an `Objective`).
        freedom: the free values and their ranges.
        key: a JAX PRNG key for the other starts (default `jax.random.key(0)`).
        starts: how many starts.
        steps: optimiser steps.
        optimizer: a name in `OPTIMIZERS` (`"adam"`, `"sgd"`, `"lbfgs"`), with
            `learning_rate`; or an optax transformation, compiled once per object (so make
            it once and reuse it: a new `optax.adam(0.05)` each call compiles each call).
        learning_rate: the named optimizer's step size (default 0.01; `lbfgs`: its line
            search); a number, so a new value reuses the compiled code.
        solver: the rollout's solver (the fast path by default); an `Adaptive` solver is
            given the adjoint the mode needs (`Adaptive.for_mode`).
        mode: the gradient's mode (`value_and_gradient`).

    Returns:
        The `Optimised` starts.
    """
    positive_integer("optimize_insertion: starts", starts, maximum=2**20)
    positive_integer("optimize_insertion: steps", steps, maximum=2**20)
    if isinstance(optimizer, str):
        named_optimizer(optimizer, learning_rate)  # refuses a bad name or rate now
        learning_rate = None if learning_rate is None else jnp.asarray(learning_rate, float)
    elif not isinstance(optimizer, optax.GradientTransformation):
        raise InputError("optimize_insertion: optimizer", "a name or an optax transformation", optimizer)
    elif learning_rate is not None:
        raise InputError(
            "optimize_insertion: learning_rate", "none with an optax transformation (it has its own)", learning_rate
        )
    # Each start keeps its history and, while differentiated, a few copies of its whole path.
    points = jnp.shape(base.controls.duration)[0] * solver.saves + 1
    fits_in_memory(
        "optimize_insertion: starts and steps", starts * (2 * steps + 8 * points * jnp.shape(base.entry)[0]) * 8
    )
    key = jax.random.key(0) if key is None else key
    mode = resolve_mode(mode, freedom.unconstrained(base))
    return _optimize_insertion(
        psi, needle, base, objective, freedom, key, starts, steps, optimizer, learning_rate, solver.for_mode(mode), mode
    )


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)
def _optimize_insertion(
    psi, needle, base, objective, freedom, key, starts, steps, optimizer, learning_rate, solver, mode
):
    if isinstance(optimizer, str):
        optimizer = named_optimizer(optimizer, learning_rate)
    z0 = freedom.draw(key, base, starts)

    def loss(z):
        return insertion_loss(psi, needle, freedom.apply(z, base), objective, solver=solver)

    runs = jax.vmap(lambda z: descend(loss, z, optimizer=optimizer, steps=steps, mode=mode))(z0)
    insertions = jax.vmap(lambda z: freedom.apply(z, base))(runs.z)
    return Optimised(insertions, runs.value, runs.history, runs.finite)
