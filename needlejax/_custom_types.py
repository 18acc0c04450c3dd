"""Array type aliases used across needlejax (as diffrax keeps them in one place)."""

from collections.abc import Callable
from typing import TypeAlias

from jaxtyping import Array, ArrayLike, Float

Scalar: TypeAlias = Float[Array, ""]
ScalarLike: TypeAlias = Float[ArrayLike, ""]
Point: TypeAlias = Float[Array, " d"]
"""A position in cm: `(x, y)` in the plane, `(x, y, z)` in 3D."""
State: TypeAlias = Float[Array, " n"]
"""A canonical needle state, whose layout the motion model defines (planar: `(x, y, θ)`)."""
Configuration: TypeAlias = Float[Array, "3"]
"""A planar needle-tip configuration `(x, y, θ)`: cm, cm, rad."""
Matrix: TypeAlias = Float[Array, "d d"]

TissueMap: TypeAlias = Callable[[Point, ScalarLike], Point]
"""`psi(p, t)`: canonical point `p` (cm) at time `t` (s) to its real position (cm)."""
