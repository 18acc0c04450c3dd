"""The 3D needle's vector algebra, written out on scalars (the 3×3 algebra of `J` by its
columns, `J⁻¹` by its cofactor rows), which XLA fuses under `vmap`, and the tip's frame
(`docs/model3d.md`)."""

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._tissue import components, jacobian_columns


def unit_vector(v: ArrayLike) -> Array:
    """`v / |v|`.

    Args:
        v: a nonzero vector.

    Returns:
        The unit vector along it.
    """
    return v / jnp.sqrt(jnp.sum(v * v))


def tangent_basis(direction: ArrayLike, bevel: ArrayLike) -> tuple[Array, Array]:
    """Two unit vectors spanning the plane normal to a unit `direction`: the bevel's part in
    it first, then `direction × e₁` (the basis an entry direction is perturbed or chosen in).

    Args:
        direction: the unit entry direction.
        bevel: the bevel vector, not parallel to it.

    Returns:
        `(e₁, e₂)`.
    """
    e1 = unit_vector(bevel - jnp.dot(bevel, direction) * direction)
    return e1, jnp.cross(direction, e1)


def _columns(psi, p, t):
    """`J`'s columns as 3-vectors of scalars, `p` an array or its coordinates."""
    return tuple(components(column) for column in jacobian_columns(psi, p, t))


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def _scale(k, a):
    return k * a[0], k * a[1], k * a[2]


def _add(a, b):
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]


def _sub(a, b):
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


def _apply(columns, v):
    """`J @ v` for `J` given by its columns."""
    return _add(_add(_scale(v[0], columns[0]), _scale(v[1], columns[1])), _scale(v[2], columns[2]))


def _inverse(columns):
    """`J⁻¹` as a function, by the cofactor rows (`c1×c2, c2×c0, c0×c1`)/det, and `det J`."""
    c0, c1, c2 = columns
    r0, r1, r2 = _cross(c1, c2), _cross(c2, c0), _cross(c0, c1)
    det = _dot(c0, r0)
    return (lambda x: _scale(1 / det, (_dot(r0, x), _dot(r1, x), _dot(r2, x)))), det


def _perpendicular(u, a):
    """`P⊥(u) a = a − (u·a) u` for a unit `u`."""
    return _sub(a, _scale(_dot(u, a), u))


def _frame(columns, tangent, bevel):
    """`(|J t_c|, t_r, |P⊥(t_r) J b_c|, n_r)`."""
    jt = _apply(columns, tangent)
    length = jnp.sqrt(_dot(jt, jt))
    t_r = _scale(1 / length, jt)
    jb = _perpendicular(t_r, _apply(columns, bevel))
    width = jnp.sqrt(_dot(jb, jb))
    return length, t_r, width, _scale(1 / width, jb)


def _jet(psi, p, t, t_c, b_c):
    """`J`'s columns and `D²psi[t_c, t_c]`, `D²psi[t_c, b_c]`, as `_columns` and the rate's
    `second` give them, from one nested forward derivative vmapped over the five directions:
    the map's value is computed once. Separate derivatives each compute it again, and XLA does
    not merge the copies inside a loop's body (five exponentials a stage for `Breathing`). A
    3D planner step runs 1.4x faster so, and 1.3x faster than with one `jax.linearize`
    applied to the five directions (`benchmarks/spatial_plan.py`)."""
    directions = jnp.concatenate([jnp.eye(3, dtype=p.dtype), jnp.stack([t_c, b_c], axis=1)], axis=1)

    def along(direction):  # (J direction, D²psi[t_c, direction])
        def first(r):
            return jax.jvp(lambda r_: psi(r_, t), (r,), (direction,))[1]

        return jax.jvp(first, (p,), (t_c,))

    first, second = jax.vmap(along, in_axes=1, out_axes=1)(directions)
    return tuple(components(first[:, k]) for k in range(3)), components(second[:, 3]), components(second[:, 4])


def _state(*vectors, grid=False):
    """The vectors' components, one flat array. `grid`: stacked as a (vectors, 3) grid first.
    XLA-CPU fuses a stack of at most eight operands with what computes them, into one kernel
    that recomputes the shared work for every component: for a few states, one kernel in
    place of nine (a 3D planner step 1.5x faster, `benchmarks/spatial_plan.py`); for 10⁴ states,
    the recomputing costs 3x."""
    if grid:
        return jnp.stack([jnp.stack(vector) for vector in vectors]).reshape(-1)
    return jnp.stack([x for vector in vectors for x in vector])
