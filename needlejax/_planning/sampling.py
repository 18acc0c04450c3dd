"""The planner's samples: a block at a time, each a pure function of the problem's key and its
number, whatever the batch, the capacity, or when it is drawn.
"""

from typing import Any, Protocol

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .problem import PlanningProblem, check_dimensions

SAMPLE_BLOCK = 16
"""Samples are drawn this many at a time, one key per block: sample `i` is a pure function of
the problem's key and `i`, whatever the batch, the capacity, or when it is drawn."""


def _mix(x):
    """MurmurHash3's 32-bit finaliser: a bijection of uint32 that scrambles every bit."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def _uniform_words(key, block, count: int) -> Float[Array, " count"]:
    """`count` uniform float32 numbers in [0, 1) for one block of samples: a counter-mode
    hash of the key's words, the block number and the position. Unlike `jax.random`, whose
    threefry rounds run as a loop of small kernels on XLA's CPU runtime, it is one fused
    elementwise computation; its 24-bit resolution is ~1e-6 cm on a 40 cm workspace, far
    below anything the planner resolves."""
    seed = jnp.uint32(0x9E3779B9)
    for word in jax.random.key_data(key).reshape(-1):
        seed = _mix(seed ^ word.astype(jnp.uint32))
    base = _mix(seed ^ _mix(jnp.asarray(block).astype(jnp.uint32) + jnp.uint32(0x632BE5AB)))
    bits = _mix(base + jnp.arange(count, dtype=jnp.uint32) * jnp.uint32(0x9E3779B9))
    return (bits >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)


def sample_block(problem: PlanningProblem, block, *, candidates: int = 16) -> Float[Array, "16 d"]:
    """Samples `16·block … 16·block + 15`: each, with probability `goal_bias`, uniform over the
    target's bounding box inside the target, else uniform over the bounds outside the
    obstacles, by rejection (`candidates` tries; the last is kept if all fail).

    Args:
        problem: the planning problem (its `key`, `workspace` and `goal_bias`).
        block: the block's number (0, 1, …).
        candidates: rejection-sampling tries per sample.

    Returns:
        The block's samples, cm, in the problem's dimension `d`.
    """
    size = check_dimensions(problem)
    space = problem.workspace
    dtype = space.bounds.dtype
    words = _uniform_words(problem.key, block, SAMPLE_BLOCK * (1 + size * candidates))
    towards_goal = words[:SAMPLE_BLOCK] < problem.goal_bias
    unit = words[SAMPLE_BLOCK:].reshape(SAMPLE_BLOCK, candidates, size).astype(dtype)
    goal_lower, goal_upper = space.target_box()
    lower = jnp.where(towards_goal[:, None], goal_lower, space.bounds[:size])[:, None, :]
    upper = jnp.where(towards_goal[:, None], goal_upper, space.bounds[size:])[:, None, :]
    points = lower + (upper - lower) * unit
    blocked = jax.vmap(jax.vmap(space.blocks))(points)
    outside_goal = ~jax.vmap(jax.vmap(space.target_contains))(points)
    rejected = jnp.where(towards_goal[:, None], outside_goal, blocked)
    index = jnp.where(jnp.all(rejected, axis=1), candidates - 1, jnp.argmin(rejected, axis=1))
    return points[jnp.arange(SAMPLE_BLOCK), index]


class Sampler(Protocol):
    """The planner's sampler: block `block` of `SAMPLE_BLOCK` samples, a pure function of the
    problem (its key) and the block's number, so that sample `i` is the same whenever it is
    drawn. `sample_block` is the library's; a custom one (another distribution, or another
    planner's samples, as a test feeds the 2D planner's to the 3D one) takes the same
    arguments."""

    def __call__(self, problem: PlanningProblem, block: Any, *, candidates: int) -> Float[Array, "16 d"]:
        """One block of samples.

        Args:
            problem: the planning problem (its key, workspace and goal bias).
            block: the block's number (a traced int32 scalar).
            candidates: rejection-sampling tries per sample (`PlannerConfig.candidates`).

        Returns:
            Samples `SAMPLE_BLOCK·block …`, cm, shape `(SAMPLE_BLOCK, d)` (`d` the tip's
            dimension).
        """
        ...


def samples(
    problem: PlanningProblem, count: int, *, candidates: int = 16, sample: "Sampler | None" = None
) -> Float[Array, "count d"]:
    """The first `count` samples of a problem, as the planner draws them.

    Args:
        problem: the planning problem.
        count: how many.
        candidates: rejection-sampling tries per sample (`PlannerConfig.candidates`).
        sample: the sampler (default `sample_block`).

    Returns:
        The samples, cm, shape `(count, d)`.
    """
    sample = sample_block if sample is None else sample
    blocks = -(-count // SAMPLE_BLOCK)
    drawn = jax.vmap(lambda b: sample(problem, b, candidates=candidates))(jnp.arange(blocks))
    return drawn.reshape(blocks * SAMPLE_BLOCK, -1)[:count]
