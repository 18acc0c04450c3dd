"""Array type aliases used across needlejax (as diffrax keeps them in one place)."""

from collections.abc import Callable
from typing import TypeAlias

from jaxtyping import Array, ArrayLike, Float

Scalar: TypeAlias = Float[Array, ""]
ScalarLike: TypeAlias = Float[ArrayLike, ""]
Point: TypeAlias = Float[Array, "2"]
"""A position `(x, y)` in cm."""
Configuration: TypeAlias = Float[Array, "3"]
"""A needle-tip configuration `(x, y, θ)`: cm, cm, rad."""
Matrix2: TypeAlias = Float[Array, "2 2"]

TissueMap: TypeAlias = Callable[[Point, ScalarLike], Point]
"""`psi(p, t)`: canonical point `p` (cm) at time `t` (s) to its real position (cm)."""
