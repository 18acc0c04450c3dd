"""Tissue maps `psi(p, t)` and their derivatives, all by automatic differentiation.

A tissue map sends a material point `p` of the tissue at rest (canonical space) to where it
is at time `t` (real space). It must be a diffeomorphism in `p` for every `t` (det J > 0).
The built-in maps are `equinox.Module`s whose fields are their parameters: gradients and
`vmap` reach those parameters, and new values of the same shape never recompile. Any plain
JAX function `psi(p, t)` is a map too.
"""

import abc
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._custom_types import Matrix, Point, Scalar, ScalarLike, TissueMap
from ._errors import as_numbers


class AbstractMap(eqx.Module):
    """A tissue map as a Module: its fields are its parameters. Subclassing it is optional (any
    `equinox.Module` or plain function `psi(p, t)` is a map); it documents the contract."""

    costly: ClassVar[bool] = False
    """True for a map whose one evaluation costs more than a model's arithmetic around it (a
    table read and blended, as `RegisteredMap`): the motion models then take every
    derivative they need at a point from one nested evaluation (`_layout.one_evaluation`).
    A layout hint only; the numbers are the same either way."""

    @abc.abstractmethod
    def __call__(self, p: Point, t: ScalarLike) -> Point:
        """The real position of canonical point `p` at time `t`.

        Args:
            p: canonical point, cm.
            t: time, s.

        Returns:
            The real position, cm.
        """


class Identity(AbstractMap):
    """The stationary, undeformed tissue: `psi(p, t) = p` (thesis 3.4.2)."""

    def __call__(self, p: Point, t: ScalarLike) -> Point:
        return p


def _dimension(p: Point) -> int:
    if p.ndim != 1 or p.shape[0] not in (2, 3):
        raise ValueError(f"a tissue map takes a point of shape (2,) or (3,), got shape {p.shape}")
    return p.shape[0]


def components(p: Point) -> tuple[Scalar, ...]:
    """The coordinates of `p` as scalars, split rather than indexed.

    Reverse mode turns a split into one concatenation of the coordinates' cotangents; an
    index becomes a pad, and the pads' sum a kernel that XLA-CPU fuses with everything that
    feeds it, reading every saved residual. The built-in maps and the motion models take
    their coordinates so.

    Args:
        p: a point or vector, shape `(d,)`.

    Returns:
        Its `d` coordinates.
    """
    return tuple(jnp.squeeze(x, 0) for x in jax.lax.split(p, (1,) * p.shape[0]))


def _axis(value) -> int:
    if value not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {value!r}")
    return int(value)


def _stretched(p: Point, axis: int, factor) -> Point:
    """`p` with coordinate `axis` times `factor`, the others as they are."""
    d = _dimension(p)
    if axis >= d:
        raise ValueError(f"axis {axis} is outside a {d}D point")
    return jnp.stack([factor * x if i == axis else x for i, x in enumerate(components(p))])


class Scale(AbstractMap):
    """A constant scaling `(sx·x, sy·y)` in the plane, `(sx·x, sy·y, sz·z)` in space, applied
    before insertion (thesis 3.4.3).

    Args:
        sx: scale factor along x (dimensionless, > 0).
        sy: scale factor along y (dimensionless, > 0).
        sz: scale factor along z (dimensionless, > 0; planar points have no z).
    """

    sx: Array = eqx.field(converter=as_numbers("Scale.sx"), default=1.0)
    """Scale factor along x."""
    sy: Array = eqx.field(converter=as_numbers("Scale.sy"), default=1.0)
    """Scale factor along y."""
    sz: Array = eqx.field(converter=as_numbers("Scale.sz"), default=1.0)
    """Scale factor along z (3D only)."""

    def __call__(self, p: Point, t: ScalarLike) -> Point:
        _dimension(p)  # refuses a point that is neither planar nor spatial
        factors = (self.sx, self.sy, self.sz)  # a planar point leaves sz unused
        return jnp.stack([factor * x for factor, x in zip(factors, components(p), strict=False)])


class LinearStretch(AbstractMap):
    """A stretch growing linearly in time along one axis: that coordinate times
    `offset + rate·t`, the others unchanged (thesis 3.4.4.1 stretches x).

    Args:
        offset: the stretch factor at `t = 0` (dimensionless).
        rate: its growth, 1/s.
        axis: the stretched axis, 0 (x), 1 (y) or 2 (z, 3D only); static, so a new axis
            recompiles.
    """

    offset: Array = eqx.field(converter=as_numbers("LinearStretch.offset"), default=0.05)
    """Stretch factor at `t = 0`."""
    rate: Array = eqx.field(converter=as_numbers("LinearStretch.rate"), default=1.0)
    """Growth of the stretch factor, 1/s."""
    axis: int = eqx.field(static=True, default=0, converter=_axis)
    """The stretched axis (0, 1 or 2)."""

    def __call__(self, p: Point, t: ScalarLike) -> Point:
        return _stretched(p, self.axis, self.offset + self.rate * t)


class PeriodicStretch(AbstractMap):
    """A periodic stretch along one axis: that coordinate times `1 + amplitude·sin(omega·t)`,
    the others unchanged (thesis 3.4.4.2 stretches x; Chapter 4 uses `omega = π/24`, a 48 s
    period). The same formula in the plane and in space.

    Args:
        amplitude: relative stretch amplitude (dimensionless, |amplitude| < 1 keeps it a
            diffeomorphism).
        omega: angular frequency, rad/s.
        axis: the stretched axis, 0 (x), 1 (y) or 2 (z, 3D only); static, so a new axis
            recompiles.
    """

    amplitude: Array = eqx.field(converter=as_numbers("PeriodicStretch.amplitude"), default=0.2)
    """Relative stretch amplitude."""
    omega: Array = eqx.field(converter=as_numbers("PeriodicStretch.omega"), default=2.0)
    """Angular frequency, rad/s."""
    axis: int = eqx.field(static=True, default=0, converter=_axis)
    """The stretched axis (0, 1 or 2)."""

    def __call__(self, p: Point, t: ScalarLike) -> Point:
        return _stretched(p, self.axis, 1.0 + self.amplitude * jnp.sin(self.omega * t))


class Breathing(AbstractMap):
    """A respiratory-like displacement along z that fades away from the z axis:
    `p + amplitude·sin²(omega·t/2)·exp(−(x² + y²)/width²)·e_z`.

    A shear (det J = 1 everywhere): a diffeomorphism for every parameter value. Typical
    values: amplitude 1.5 cm, omega 2π/4 rad/s (a 4 s breath), width 10 cm.

    Args:
        amplitude: the largest displacement, on the axis at full inhalation, cm.
        omega: angular frequency, rad/s (the breath lasts 2π/omega).
        width: how far from the axis the displacement reaches, cm.
    """

    amplitude: Array = eqx.field(converter=as_numbers("Breathing.amplitude"), default=1.5)
    """Largest displacement, cm."""
    omega: Array = eqx.field(converter=as_numbers("Breathing.omega"), default=2 * 3.141592653589793 / 4)
    """Angular frequency, rad/s."""
    width: Array = eqx.field(converter=as_numbers("Breathing.width"), default=10.0)
    """Reach from the axis, cm."""

    def __call__(self, p: Point, t: ScalarLike) -> Point:
        phase = jnp.sin(0.5 * self.omega * t)
        x, y, z = components(p)
        lift = self.amplitude * phase * phase * jnp.exp(-(x * x + y * y) / (self.width * self.width))
        return jnp.stack([x, y, z + lift])


class FunctionMap(AbstractMap):
    """A plain function `psi(p, t)` held as a static field, so that a pytree holding the map
    (a `PlanningProblem`) has only arrays as leaves and `jax.vmap` accepts it.

    Args:
        function: the map, `psi(p, t)`: cm and s to cm. It must be hashable (functions are).
    """

    function: Callable = eqx.field(static=True)
    """The wrapped map."""

    def __call__(self, p: Point, t: ScalarLike) -> Point:
        return self.function(p, t)


def as_map(psi: TissueMap) -> TissueMap:
    """`psi` itself when it is an `equinox.Module`, else wrapped in a `FunctionMap`.

    Args:
        psi: a tissue map.

    Returns:
        A map whose pytree leaves are arrays only.
    """
    if isinstance(psi, eqx.Module):
        return psi
    if not callable(psi):
        raise TypeError(f"a tissue map must be callable as psi(p, t), got {type(psi).__name__}")
    return FunctionMap(psi)


def jacobian(psi: TissueMap, p: Point, t: ScalarLike) -> Matrix:
    """`J = ∂psi/∂p`.

    Args:
        psi: the tissue map.
        p: canonical point, cm.
        t: time, s.

    Returns:
        `J` (dimensionless, d×d).
    """
    return jax.jacfwd(psi, argnums=0)(p, t)


def jacobian_columns(psi: TissueMap, p: Point | tuple, t: ScalarLike) -> tuple[Point, ...]:
    """The columns of `J = ∂psi/∂p`, one forward-mode derivative per canonical axis.

    The same numbers as `jacobian`, cheaper inside a batched rollout. The unit tangents are
    constants that XLA folds into each column, where `jax.jacfwd`'s `vmap` over them leaves
    an `(N, d, d)` array under the batch's `vmap`. Each derivative starts from its own stack
    of `p`'s coordinates, so that reverse mode sums their cotangents coordinate by
    coordinate, not as `d`-vectors. 3D rollouts: 1.9x the hand-fused kernel's time against
    1.3-1.4x; with the split coordinates, their reverse-mode gradient 19x a forward pass
    against 9-13x (`benchmarks/rollout.py`, `benchmarks/check.py`).

    Args:
        psi: the tissue map.
        p: canonical point, cm: an array, or its coordinates.
        t: time, s.

    Returns:
        `(∂psi/∂p_0, ..., ∂psi/∂p_{d-1})`, each a `(d,)` array (dimensionless).
    """
    coordinates = p if isinstance(p, tuple) else components(p)
    axes = np.eye(len(coordinates), dtype=jnp.result_type(*coordinates))
    return tuple(jax.jvp(lambda r: psi(r, t), (jnp.stack(coordinates),), (axis,))[1] for axis in axes)


def jacobian_rate(psi: TissueMap, p: Point, t: ScalarLike) -> Matrix:
    """`∂J/∂t` at fixed `p`: the partial derivative, not the thesis's total one (3.19).

    Args:
        psi: the tissue map.
        p: canonical point, cm.
        t: time, s.

    Returns:
        `∂J/∂t`, 1/s.
    """
    return jax.jacfwd(jacobian, argnums=2)(psi, p, t)


def jacobian_derivative(psi: TissueMap, p: Point, t: ScalarLike, direction: Point) -> Matrix:
    """`D_pJ[direction]`: the derivative of `J` along `direction`.

    Args:
        psi: the tissue map.
        p: canonical point, cm.
        t: time, s.
        direction: a canonical vector.

    Returns:
        `D_pJ[direction]`, in 1/cm times the units of `direction`.
    """
    return jax.jvp(lambda q: jacobian(psi, q, t), (p,), (direction,))[1]


def velocity(psi: TissueMap, p: Point, t: ScalarLike) -> Point:
    """`∂psi/∂t` at fixed `p`: the real velocity of the material point.

    Args:
        psi: the tissue map.
        p: canonical point, cm.
        t: time, s.

    Returns:
        The velocity, cm/s.
    """
    return jax.jvp(lambda s: psi(p, s), (t,), (jnp.ones_like(t),))[1]


def determinant(psi: TissueMap, p: Point, t: ScalarLike) -> Scalar:
    """`det J`: the map is a local orientation-preserving diffeomorphism where it is > 0.

    Args:
        psi: the tissue map.
        p: canonical point, cm.
        t: time, s.

    Returns:
        `det J` (dimensionless).
    """
    J = jacobian(psi, p, t)
    # Written out: fuses under vmap, unlike a batched LU.
    if J.shape == (2, 2):
        return J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
    if J.shape == (3, 3):
        return jnp.sum(J[:, 0] * jnp.cross(J[:, 1], J[:, 2]))
    return jnp.linalg.det(J)


class Jet(NamedTuple):
    """A tissue map and its first derivatives at one point and time."""

    position: Point
    """`psi(p, t)`, cm."""
    jacobian: Matrix
    """`J = ∂psi/∂p`."""
    jacobian_rate: Matrix
    """`∂J/∂t` at fixed `p`, 1/s."""
    velocity: Point
    """`∂psi/∂t` at fixed `p`, cm/s."""


def jet(psi: TissueMap, p: Point, t: ScalarLike) -> Jet:
    """Everything about `psi` at `(p, t)` that the motion model and its plots use.

    Args:
        psi: the tissue map.
        p: canonical point, cm.
        t: time, s.

    Returns:
        The `Jet`: position, `J`, `∂J/∂t` and `∂psi/∂t`.
    """
    return Jet(
        position=psi(p, t),
        jacobian=jacobian(psi, p, t),
        jacobian_rate=jacobian_rate(psi, p, t),
        velocity=velocity(psi, p, t),
    )
