"""The chance-constrained entry (`docs/uncertainty.md`, "Robust choices"): from a nominal
insertion, gradient ascent on the smooth surrogate P̃ over the free values, through fixed
draws, and p̂ of the result and of the start measured on fresh draws.

    freedom = nj.Freedom(entry_angle=True, durations=True)
    robust = nj.robust_insertion(psi, needle, nominal, freedom, space, noise, goal="end")
    robust.insertion, robust.fresh.p_success, robust.nominal_fresh.p_success

A plan that ends where it first touches the target grazes its edge: under any noise about
half its needles miss. P̃ moves the end inside, and the durations away from the obstacles.
"""

from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ._calls import Call, call_directly
from ._custom_types import ScalarLike, TissueMap
from ._errors import InputError, finite, positive_integer
from ._needle.base import AbstractNeedle
from ._optimize import Freedom, Insertion, descend, named_optimizer, resolve_mode
from ._success import SuccessEstimate, p_success, polyline_schedule, smooth_p_success
from ._uncertainty import Noise

ROBUST_SAMPLES = 500
"""Sampled needles P̃ is optimized over by default (its gradient's cost grows with them)."""
ROBUST_STEPS = 50
"""Optimizer steps by default."""
ROBUST_LEARNING_RATE = 0.1
"""Adam's (and SGD's) step by default, in the free values' unconstrained coordinates: P̃'s
gradients are small (a sigmoid's tails), so larger than the nominal optimizer's 0.01."""


class RobustInsertion(NamedTuple):
    """What `robust_insertion` found."""

    insertion: Insertion
    """The insertion of the highest P̃ met (the start itself if no step raised it)."""
    smooth: Float[Array, ""]
    """Its P̃, on the draws optimized over."""
    history: Float[Array, " steps"]
    """P̃ at each step, before its update (rising as it works)."""
    finite: Bool[Array, ""]
    """Whether every P̃ and gradient stayed finite."""
    fresh: SuccessEstimate
    """p̂ of `insertion` on fresh draws (`seed + 1`), never the ones optimized over."""
    nominal_fresh: SuccessEstimate
    """p̂ of the start, on the same fresh draws."""


@eqx.filter_jit
def _ascend(
    psi, needle, base, freedom, workspace, noise, schedule, temperature, rate, *, goal, samples, seed, name, steps, mode
):
    def loss(z):
        insertion = freedom.apply(z, base, needle)
        return -smooth_p_success(
            psi, needle, insertion.controls, insertion.entry, insertion.entry_time, workspace, noise, goal=goal,
            samples=samples, seed=seed, temperature=temperature, schedule=schedule,
        )  # fmt: skip

    # The name static, the rate traced: one compilation serves every learning rate.
    optimizer = named_optimizer(name, rate)
    descent = descend(loss, freedom.unconstrained(base), optimizer=optimizer, steps=steps, mode=mode)
    return freedom.apply(descent.z, base, needle), -descent.value, -descent.history, descent.finite


def robust_insertion(
    psi: TissueMap,
    needle: AbstractNeedle,
    nominal: Insertion,
    freedom: Freedom,
    workspace: Any,
    noise: Noise,
    *,
    goal: str = "along",
    samples: int = ROBUST_SAMPLES,
    fresh_samples: int = 10_000,
    seed: int = 0,
    temperature: ScalarLike = 0.05,
    steps: int = ROBUST_STEPS,
    optimizer: str = "adam",
    learning_rate: float | None = None,
    mode: str = "auto",
    call: Call = call_directly,
) -> RobustInsertion:
    """The insertion near `nominal` most likely to succeed under `noise`: gradient ascent on
    P̃ (`smooth_p_success`, `samples` needles of `seed`) over `freedom`'s free values, from
    `nominal` (the nominal optimum), keeping the highest P̃ met. Then p̂ (`p_success`) of the
    result and of `nominal` on `fresh_samples` fresh needles (`seed + 1`). 2D or 3D.

    The polyline's steps stay those of the nominal durations (`polyline_schedule`): the
    durations are traced under the gradient.

    Args:
        psi: the tissue map.
        needle: the needle.
        nominal: the starting insertion (entry, entry time, controls).
        freedom: the free values and their ranges (`Freedom`; rolls need the 3D needle).
        workspace: the bounds, obstacles and target.
        noise: the standard deviations.
        goal: `"along"` or `"end"` (`path_outcome`).
        samples: the needles P̃ is optimized over.
        fresh_samples: the fresh needles p̂ is measured on.
        seed: the optimized draws' seed; the fresh draws' is `seed + 1`.
        temperature: P̃'s τ, cm.
        steps: optimizer steps.
        optimizer: a gradient optimizer by name (`"adam"`, `"sgd"`, `"lbfgs"`): least
            squares does not apply to a probability.
        learning_rate: its step size (default `ROBUST_LEARNING_RATE`; none for `"lbfgs"`,
            whose line search chooses it).
        mode: P̃'s gradient (`value_and_gradient`): `"forward"`, `"reverse"`, or `"auto"`
            (`gradient_mode`: forward for up to 64 free values). Forward mode's tangents run
            batched: on `scenarios/robust_aim.toml` (3 free values) 50 steps take 7.5 s
            forward and 8.3 s reverse, and reverse mode compiles 12 s longer.
        call: how each jitted call (the ascent, and `p_success`'s chunks) is made,
            `call(function, *args, **kwargs)` (default: `function(*args, **kwargs)`); the
            command passes one that compiles ahead and times the compilation.

    Returns:
        The `RobustInsertion`.

    Raises:
        InputError: for an optimizer that is not a gradient one, counts that are not positive
            integers, or input `p_success` refuses.
        ValueError: for an unknown mode.
    """
    where = "robust_insertion"
    positive_integer(f"{where}: steps", steps)
    positive_integer(f"{where}: samples", samples, maximum=2**24)
    finite(f"{where}: temperature", temperature, positive=True)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise InputError(f"{where}: seed", "an integer", seed)
    if not isinstance(nominal, Insertion):
        raise InputError(f"{where}: nominal", "an Insertion(entry, entry_time, controls)", type(nominal).__name__)
    named_optimizer(optimizer, learning_rate)  # refuses a bad name or rate by name
    resolve_mode(mode, ())  # refuses an unknown mode
    if learning_rate is None and optimizer != "lbfgs":
        learning_rate = ROBUST_LEARNING_RATE
    rate = None if learning_rate is None else jnp.asarray(learning_rate, nominal.entry.dtype)
    freedom.check(nominal)
    common = (psi, needle)

    def judged(insertion):  # p̂ on the fresh draws
        return p_success(
            *common, insertion.controls, insertion.entry, insertion.entry_time, workspace, noise, goal=goal,
            samples=fresh_samples, seed=seed + 1, call=call,
        )  # fmt: skip

    nominal_fresh = judged(nominal)  # first: it refuses bad input by name, before compiling the ascent
    schedule = polyline_schedule(needle, nominal.controls)
    arguments = (*common, nominal, freedom, workspace, noise, schedule, jnp.asarray(temperature, nominal.entry.dtype))
    options = dict(goal=goal, samples=samples, seed=seed, name=optimizer, steps=steps, mode=mode)
    insertion, smooth, history, ok = call(_ascend, *arguments, rate, **options)
    return RobustInsertion(insertion, smooth, history, ok, judged(insertion), nominal_fresh)
