"""A uniform cubic B-spline on a grid of coefficients, with its derivatives from the basis.

The registered map evaluates displacement fields, and the motion model differentiates them
twice in space and once in time (J, ∂J/∂p, ∂J/∂t). Autodiff of a gather differentiates the
gather; here the 4^d nodes that reach a point are gathered and their terms blended (by the
weights, the powers of the time) in plain JAX, which has no derivative in the point, and
every derivative in the continuous index `x` is the same contraction of those nodes with
the cubic basis's own derivative in that axis (`jax.custom_jvp`, recursively to the third;
the fourth is zero). The contraction is linear in the nodes, so their tangents (the
gradient with respect to the registration, the rate in time) are the same sum again.
"""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jaxtyping import Array, Float

ORDER = 3
"""The spline's degree: four coefficients per axis reach each point."""


def basis(u: Float[Array, ""], derivative: int) -> Float[Array, "4"]:
    """The cubic B-spline's four weights for the nodes `floor(x) − 1 … floor(x) + 2`.

    Args:
        u: `x − floor(x) ∈ [0, 1)`, in nodes.
        derivative: which derivative in `u` (0 to 3; higher ones are zero).

    Returns:
        `(4,)` weights, per node^derivative.
    """
    if derivative == 0:
        v = 1.0 - u
        return jnp.stack([v**3, (3.0 * u - 6.0) * u**2 + 4.0, ((-3.0 * u + 3.0) * u + 3.0) * u + 1.0, u**3]) / 6.0
    if derivative == 1:
        v = 1.0 - u
        return jnp.stack([-0.5 * v**2, (1.5 * u - 2.0) * u, (-1.5 * u + 1.0) * u + 0.5, 0.5 * u**2])
    if derivative == 2:
        return jnp.stack([1.0 - u, 3.0 * u - 2.0, 1.0 - 3.0 * u, u])
    if derivative == 3:
        one = jnp.ones_like(u)
        return jnp.stack([-one, 3.0 * one, -3.0 * one, one])
    return jnp.zeros((4,), u.dtype)


def _gathered(rows: Array, base: Array, grid: tuple[int, ...], x: Float[Array, " d"]) -> tuple[Array, Array]:
    """The `(4^d, T, c)` rows of the nodes that reach `x`, and `x`'s offsets past `floor(x)`.

    One gather of whole rows from a table that fits in cache: XLA-CPU's multi-dimensional
    slices (`dynamic_slice` under `vmap`) and one gather per node both ran 5-15x slower.
    """
    d = x.shape[0]
    floor = jnp.floor(x)
    start = floor.astype(jnp.int32) - 1
    strides = [int(np.prod(grid[a + 1 :])) for a in range(d)]
    offsets = np.array(
        [
            sum(o * s for o, s in zip(offset, strides, strict=True))
            for offset in itertools.product(range(ORDER + 1), repeat=d)
        ]
    )
    first = base + sum(start[a] * strides[a] for a in range(d))
    flat = rows.reshape(rows.shape[0], -1)  # rows of T·c numbers: a gather of 2D slices is slower
    return flat[first + offsets].reshape(len(offsets), *rows.shape[1:]), x - floor


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def contracted(nodes: Array, u: Array, derivatives: tuple[int, ...]) -> Array:
    """`Σ_j B(u − j + 1) nodes[j]` over a `4^d` neighbourhood, differentiated
    `derivatives[a]` times in `u_a`.

    Args:
        nodes: `(4,)*d + (c,)`, the coefficients of the nodes `floor(x) − 1 … floor(x) + 2`.
        u: `(d,)`, `x − floor(x)`, in nodes.
        derivatives: one derivative order per axis.

    Returns:
        `(c,)`, in the nodes' unit per node^(Σ derivatives).
    """
    for axis in reversed(range(u.shape[0])):
        nodes = jnp.tensordot(basis(u[axis], derivatives[axis]), nodes, axes=([0], [axis]))
    return nodes


def _contracted_jvp(derivatives, primals, tangents):
    nodes, u = primals
    dnodes, du = tangents
    value = contracted(nodes, u, derivatives)
    tangent = jnp.zeros_like(value)
    if not isinstance(dnodes, SymbolicZero):
        tangent = tangent + contracted(dnodes, u, derivatives)
    if not isinstance(du, SymbolicZero):
        for axis in range(u.shape[0]):
            higher = tuple(order + (a == axis) for a, order in enumerate(derivatives))
            if higher[axis] <= ORDER:
                tangent = tangent + contracted(nodes, u, higher) * du[axis]
    return value, tangent


contracted.defjvp(_contracted_jvp, symbolic_zeros=True)


def spline(
    rows: Array, base: Array, weights: Array, x: Array, grid: tuple[int, ...], derivatives: tuple[int, ...]
) -> Array:
    """`Σ_j B(x − j) Σ_m weights_m rows[base + id(j), m]`, differentiated `derivatives[a]`
    times along index axis `a`.

    The terms are blended first, by plain JAX: the blend is linear in the rows and the
    weights, and its nodes, picked by `floor(x)`, do not vary with `x`, so every derivative
    in `x` of one evaluation reads one blend (a 3D motion model's stage reads ~14 derivatives,
    each of which blended again when the blend sat inside the custom derivative).

    Args:
        rows: `(R, T, c)`: a grid's nodes flattened in C order (node `j` at row
            `base + id(j)`), each T terms of c components.
        base: the first row of the grid in `rows` (an integer).
        weights: `(T,)`, the terms' weights (a phase blend, or powers of the time).
        x: `(d,)`, the continuous index, in nodes; at least one node inside each edge of
            `grid` and two from its far ends (the caller checks it: no index is clamped).
        grid: the grid's shape, `(n_0, …, n_{d-1})`.
        derivatives: one derivative order per axis of `x`.

    Returns:
        `(c,)`: the value, in the rows' unit per node^(Σ derivatives).
    """
    nodes, u = _gathered(rows, base, grid, x)
    # (4^d, c), written out: XLA-CPU runs a batched dot of this size 6x slower.
    blended = sum(weights[m] * nodes[:, m] for m in range(nodes.shape[1]))
    return contracted(blended.reshape((ORDER + 1,) * x.shape[0] + blended.shape[-1:]), u, derivatives)


def value(rows: Array, base: Array, weights: Array, x: Array, grid: tuple[int, ...]) -> Array:
    """The spline itself: `spline` with no derivative, which autodiff differentiates.

    Args:
        rows: `(R, T, c)`, as `spline` takes them.
        base: the grid's first row.
        weights: `(T,)`, the terms' weights.
        x: `(d,)`, the continuous index, in nodes.
        grid: the grid's shape.

    Returns:
        `(c,)`, in the rows' unit.
    """
    return spline(rows, base, weights, x, grid, (0,) * x.shape[0])
