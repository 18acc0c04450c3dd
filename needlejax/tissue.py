"""Tissue maps `psi(p, t)` and their derivatives, all by automatic differentiation.

A tissue map sends a material point `p` of the tissue at rest (canonical space) to where it
is at time `t` (real space). It must be a diffeomorphism in `p` for every `t` (det J > 0).
Built-in maps are *factories*: called with their parameters, they return a plain JAX function
`psi(p, t)`. Calling a factory inside a differentiated function lets gradients flow into its
parameters, so factories never branch in Python on parameter values.
"""

import importlib
import inspect
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._custom_types import Matrix2, Point, Scalar, ScalarLike, TissueMap


def identity() -> TissueMap:
    """The stationary, undeformed tissue: `psi(p, t) = p` (thesis 3.4.2)."""

    def psi(p, t):
        return p

    return psi


def scale(sx: ScalarLike = 1.0, sy: ScalarLike = 1.0) -> TissueMap:
    """A constant scaling `(sx·x, sy·y)`, applied before insertion (thesis 3.4.3)."""

    def psi(p, t):
        return jnp.stack([sx * p[0], sy * p[1]])

    return psi


def linear_stretch(offset: ScalarLike = 0.05, rate: ScalarLike = 1.0) -> TissueMap:
    """A stretch growing linearly in time, `((offset + rate·t)·x, y)`; `rate` in 1/s
    (thesis 3.4.4.1)."""

    def psi(p, t):
        return jnp.stack([(offset + rate * t) * p[0], p[1]])

    return psi


def periodic_stretch(amplitude: ScalarLike = 0.2, omega: ScalarLike = 2.0) -> TissueMap:
    """A periodic stretch `((1 + amplitude·sin(omega·t))·x, y)`; `omega` in rad/s
    (thesis 3.4.4.2; Chapter 4 uses omega = π/24)."""

    def psi(p, t):
        return jnp.stack([(1.0 + amplitude * jnp.sin(omega * t)) * p[0], p[1]])

    return psi


BUILTIN_MAPS: dict[str, Callable[..., TissueMap]] = {
    "identity": identity,
    "scale": scale,
    "linear_stretch": linear_stretch,
    "periodic_stretch": periodic_stretch,
}


def resolve_map(name: str) -> Callable[..., TissueMap]:
    """The factory named `name`: a built-in map, or `"package.module:factory"`.

    Raises `ValueError` with a readable message when it cannot be found.
    """
    if name in BUILTIN_MAPS:
        return BUILTIN_MAPS[name]
    if ":" not in name:
        known = ", ".join(BUILTIN_MAPS)
        raise ValueError(f"unknown map {name!r}: expected one of {known} or 'module:factory'")
    module_name, _, attr = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(f"cannot import map module {module_name!r}: {error}") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"module {module_name!r} has no callable {attr!r}")
    return factory


def map_parameters(factory: Callable[..., TissueMap]) -> dict[str, object]:
    """The keyword parameters of a map factory and their defaults (`inspect.Parameter.empty`
    where there is none)."""
    signature = inspect.signature(factory)
    return {
        name: parameter.default
        for name, parameter in signature.parameters.items()
        if parameter.kind in (parameter.POSITIONAL_OR_KEYWORD, parameter.KEYWORD_ONLY)
    }


def jacobian(psi: TissueMap, p: Point, t: ScalarLike) -> Matrix2:
    """`J = ∂psi/∂p` at `(p, t)` (dimensionless, 2×2)."""
    return jax.jacfwd(psi, argnums=0)(p, t)


def jacobian_rate(psi: TissueMap, p: Point, t: ScalarLike) -> Matrix2:
    """`∂J/∂t` at fixed `p` (1/s): the partial derivative, not the thesis's total one."""
    return jax.jacfwd(jacobian, argnums=2)(psi, p, t)


def jacobian_derivative(psi: TissueMap, p: Point, t: ScalarLike, direction: Point) -> Matrix2:
    """`D_pJ[direction]`: the derivative of `J` at `(p, t)` along `direction`."""
    return jax.jvp(lambda q: jacobian(psi, q, t), (p,), (direction,))[1]


def velocity(psi: TissueMap, p: Point, t: ScalarLike) -> Point:
    """`∂psi/∂t` at fixed `p`: the real velocity of the material point (cm/s)."""
    return jax.jvp(lambda s: psi(p, s), (t,), (jnp.ones_like(t),))[1]


def determinant(psi: TissueMap, p: Point, t: ScalarLike) -> Scalar:
    """`det J` at `(p, t)`; the map is a local diffeomorphism there when it is > 0."""
    J = jacobian(psi, p, t)
    return J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]


class Jet(NamedTuple):
    """A tissue map and its first derivatives at one point and time."""

    position: Point
    """`psi(p, t)`, cm."""
    jacobian: Matrix2
    """`J = ∂psi/∂p`."""
    jacobian_rate: Matrix2
    """`∂J/∂t` at fixed `p`, 1/s."""
    velocity: Point
    """`∂psi/∂t` at fixed `p`, cm/s."""


def jet(psi: TissueMap, p: Point, t: ScalarLike) -> Jet:
    """Everything about `psi` at `(p, t)` that the motion model and its plots use."""
    return Jet(
        position=psi(p, t),
        jacobian=jacobian(psi, p, t),
        jacobian_rate=jacobian_rate(psi, p, t),
        velocity=velocity(psi, p, t),
    )
