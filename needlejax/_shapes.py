"""Shape checks at trace time: a function handed points of a dimension it does not accept
says so, naming the argument and the shapes, before any arithmetic runs. Shapes are static
under `jax.jit` and `jax.vmap`, so these checks cost nothing in compiled code."""

from typing import Any

import jax.numpy as jnp


def shape_of(value: Any) -> tuple[int, ...]:
    """The shape of an array or array-like (a list, a number).

    Args:
        value: the array-like.

    Returns:
        Its shape.
    """
    return tuple(jnp.shape(value))


def dimension(function: str, name: str, value: Any) -> int:
    """The size of the last axis of `value`: the dimension of its points.

    Args:
        function: the public function checking, for the message.
        name: the argument's name.
        value: the points.

    Returns:
        The dimension.

    Raises:
        ValueError: when `value` has no axis.
    """
    shape = shape_of(value)
    if not shape:
        raise ValueError(f"{function}: {name} must be points (a last axis of coordinates), got a scalar")
    return shape[-1]


def require_point(function: str, name: str, value: Any, size: int, of: str) -> None:
    """`value` must be one point of `size` coordinates, matching what `of` says.

    Args:
        function: the public function checking, for the message.
        name: the argument's name.
        value: the point.
        size: the coordinates it must have.
        of: why, for the message (e.g. "the path is 3D").

    Raises:
        ValueError: naming `name`, its shape and the shape expected.
    """
    if shape_of(value) != (size,):
        raise ValueError(f"{function}: {name} has shape {shape_of(value)}, but {of}: expected shape ({size},)")


def require_planar(function: str, name: str, value: Any, why: str = "") -> None:
    """`value`'s points must be planar (a last axis of 2).

    Args:
        function: the public function checking, for the message.
        name: the argument's name.
        value: the points.
        why: why the function is planar, for the message.

    Raises:
        ValueError: naming `name` and its shape.
    """
    _require_dimension(function, name, value, 2, "planar", why)


def require_spatial(function: str, name: str, value: Any, why: str = "") -> None:
    """`value`'s points must be 3D (a last axis of 3).

    Args:
        function: the public function checking, for the message.
        name: the argument's name.
        value: the points.
        why: why the function is 3D, for the message.

    Raises:
        ValueError: naming `name` and its shape.
    """
    _require_dimension(function, name, value, 3, "spatial", why)


def _require_dimension(function, name, value, expected, kind, why):
    size = dimension(function, name, value)
    if size != expected:
        reason = f" ({why})" if why else ""
        raise ValueError(
            f"{function}: {name} has shape {shape_of(value)}: {size}-dimensional points, "
            f"but this function is {kind}{reason} and takes points of shape (..., {expected})"
        )


def require_bounds(function: str, name: str, bounds: Any, size: int) -> None:
    """`bounds` must be `size` lower then `size` upper limits.

    Args:
        function: the public function checking, for the message.
        name: the argument's name.
        bounds: the limits.
        size: the points' dimension.

    Raises:
        ValueError: naming `name`, its shape and the points' dimension.
    """
    if shape_of(bounds) != (2 * size,):
        raise ValueError(
            f"{function}: {name} has shape {shape_of(bounds)}, but the points are {size}-dimensional: "
            f"expected {2 * size} values (the {size} lower limits, then the {size} upper)"
        )
