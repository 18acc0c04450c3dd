"""The smooth surrogate of P(success) (`docs/uncertainty.md`, "A differentiable surrogate"):
each sampled needle's success replaced by a sigmoid of a signed margin, in cm, so that
gradients with respect to the entry, the durations and the rolls flow through the fixed
draws.

    margins = nj.uncertainty.success_margins(psi, needle, controls, entry, t0, workspace, noise, samples=2000)
    smooth = nj.smooth_p_success(psi, needle, controls, entry, t0, workspace, noise, samples=2000)
    jax.grad(lambda angle: nj.smooth_p_success(..., entry.at[2].set(angle), ...))(angle)

The needles are the polylines `p_success` judges, rolled out by the same code on the same
draws, so that as the temperature goes to 0 the surrogate tends to `p_success`'s p̂ (up to
the difference between points and chords).
"""

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._custom_types import ScalarLike, State, TissueMap
from .._errors import InputError, concrete, finite, positive_integer
from .._geometry import bounds_margin
from .._needle.base import AbstractNeedle
from .._uncertainty import Noise
from .estimate import Schedule, _goal, _problem, _sampling, _walk


def _soft_min(a: Any, b: Any, temperature: Any) -> Any:
    """`min(a, b)`, softly: `−τ log(e^{−a/τ} + e^{−b/τ})`, at most `τ log 2` below it."""
    return -temperature * jnp.logaddexp(-a / temperature, -b / temperature)


def _soft_max(a: Any, b: Any, temperature: Any) -> Any:
    return temperature * jnp.logaddexp(a / temperature, b / temperature)


class _Margins(NamedTuple):
    """The surrogate's judge: the least clearance of the path so far (obstacles and bounds,
    softly), and the best point to stop at so far, `max_k min(depth_k, clearance up to k)`
    (for `"along"`); whether the map failed."""

    along: bool
    temperature: Any

    def clearance(self, workspace, p):
        margin = jnp.concatenate([bounds_margin(p, workspace.bounds), workspace.point_clearance(p)[None]])
        return -self.temperature * jax.nn.logsumexp(-margin / self.temperature)

    def start(self, workspace, point, dtype, singular):
        clear = self.clearance(workspace, point)
        return clear, _soft_min(workspace.target_depth(point), clear, self.temperature), singular

    def chord(self, state, workspace, a, b, k, moving, failed):
        clear, best, broken = state
        new_clear = _soft_min(clear, self.clearance(workspace, b), self.temperature)
        new_best = _soft_max(best, _soft_min(workspace.target_depth(b), new_clear, self.temperature), self.temperature)
        keep = ~moving  # a step not taken (a padding step, or after the map failed) adds no point
        return jnp.where(keep, clear, new_clear), jnp.where(keep, best, new_best), broken | failed

    def finish(self, state, workspace, last):
        clear, best, broken = state
        margin = best if self.along else _soft_min(workspace.target_depth(last), clear, self.temperature)
        # A needle whose map fails fails: a margin far below any temperature's reach.
        return jnp.where(broken, -jnp.inf, margin)


def success_margins(
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    entry_time: ScalarLike,
    workspace: Any,
    noise: Noise,
    *,
    goal: str = "along",
    samples: int = 2_000,
    seed: int = 0,
    temperature: ScalarLike = 0.05,
    schedule: Schedule | None = None,
    min_determinant: float = 1e-9,
) -> Float[Array, " N"]:
    """Each sampled needle's signed margin of success, cm: positive where it succeeds, by
    how far (`docs/uncertainty.md`). With signed distances positive inside the target,
    outside the obstacles and inside the bounds, and every min and max a soft one at
    `temperature`:

    - `"end"`: `min(depth of the last point in the target, least clearance of the path)`;
    - `"along"`: `max over the points k of min(depth of point k, least clearance up to k)`,
      the best point to stop at, given that the path must be clear up to it.

    A needle whose map fails on the way has margin `-inf`. Jittable and differentiable (in
    forward and reverse mode) with respect to every array argument; the draws are fixed by
    `seed`, so a gradient is of the same samples.

    Args:
        psi: the tissue map.
        needle: the needle (planar or 3D).
        controls: the controls (their durations may be traced, with `schedule` given).
        entry: the canonical entry state.
        entry_time: s.
        workspace: the bounds, obstacles and target.
        noise: the standard deviations.
        goal: `"along"` or `"end"`.
        samples: how many needles (one `vmap`, not streamed: keep it to thousands).
        seed: the draws' seed: `p_success(..., seed=seed)` judges the same needles.
        temperature: τ, cm: the soft minima's and maxima's.
        schedule: the steps (`polyline_schedule` of the nominal controls); needed when the
            durations or the speed are traced (under `jax.grad`).
        min_determinant: the `det J` at which the map counts as singular.

    Returns:
        The margins, cm, one per sample.

    Raises:
        InputError: as `p_success` does, for a temperature that is not positive, and for
            traced durations without a `schedule`.
    """
    where = "success_margins"
    along = _goal(where, goal)
    positive_integer(f"{where}: samples", samples, maximum=2**24)
    finite(f"{where}: temperature", temperature, positive=True)
    if schedule is None and (concrete(controls.duration) is None or concrete(needle.speed) is None):
        raise InputError(
            f"{where}: schedule", "polyline_schedule(needle, nominal controls) with traced durations", None
        )
    problem = _problem(
        where, psi, needle, controls, entry, entry_time, workspace, noise, seed, min_determinant, schedule
    )
    judge = _Margins(along, jnp.asarray(temperature, problem.entry.dtype))
    return _margins(problem, judge, samples, **_sampling(problem))


# Checked in Python, then run compiled, as the rollouts are: called eagerly, the vmapped walk
# dispatched its ~200 operations one by one, 0.5 s a call for 1,000 needles.
@eqx.filter_jit
def _margins(problem, judge, samples, **statics):
    return jax.vmap(lambda index: _walk(problem, index, judge, **statics)[0])(jnp.arange(samples))


def smooth_p_success(
    psi: TissueMap,
    needle: AbstractNeedle,
    controls: Any,
    entry: State,
    entry_time: ScalarLike,
    workspace: Any,
    noise: Noise,
    *,
    goal: str = "along",
    samples: int = 2_000,
    seed: int = 0,
    temperature: ScalarLike = 0.05,
    schedule: Schedule | None = None,
    min_determinant: float = 1e-9,
) -> Float[Array, ""]:
    """P̃, the differentiable surrogate of P(success): the mean over the sampled needles of
    `sigmoid(margin / temperature)` (`success_margins`). As the temperature goes to 0 it
    tends to `p_success`'s p̂ on the same draws.

    Args:
        psi: the tissue map.
        needle: the needle.
        controls: the controls.
        entry: the canonical entry state.
        entry_time: s.
        workspace: the bounds, obstacles and target.
        noise: the standard deviations.
        goal: `"along"` or `"end"`.
        samples: how many needles.
        seed: the draws' seed.
        temperature: τ, cm.
        schedule: the steps, needed when the durations are traced.
        min_determinant: the `det J` at which the map counts as singular.

    Returns:
        P̃, in [0, 1].
    """
    margins = success_margins(
        psi, needle, controls, entry, entry_time, workspace, noise, goal=goal, samples=samples, seed=seed,
        temperature=temperature, schedule=schedule, min_determinant=min_determinant,
    )  # fmt: skip
    return jnp.mean(jax.nn.sigmoid(margins / temperature))
