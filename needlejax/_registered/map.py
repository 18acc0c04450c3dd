"""The tissue's motion from image registration: `psi(p, t) = p + scale · Σ_k w_k(t) u_k(p)`.

`u_k(p) = T_k(p) − p` is the displacement of phase k's transform (reference → phase k),
and `w_k` the cardinal weights of the cubic spline through the phases in time
(`phases.py`), so `psi(·, t_k) = T_k` exactly and `psi` is C² in `t`. When every phase is
one B-spline field on a shared grid (a registration run with one setting), the phases'
coefficients are blended first and one spatial sum serves them all; J and its derivatives
come from the basis (`bspline.py`).
"""

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._custom_types import Point, ScalarLike
from .._errors import InputError, as_numbers
from .._tissue import AbstractMap
from .bspline import value
from .phases import PhaseSpline
from .transforms import Affine, SplineField, same_grid

Transform = Affine | SplineField
Chain = tuple[Transform, ...]
"""One phase's transform: pieces composed as ITK composes them, the last applied first."""


def apply(chain: Chain, p: Point) -> Point:
    """`T(p)` for a chain of pieces, the last applied first.

    Args:
        chain: one phase's pieces.
        p: canonical point, cm.

    Returns:
        `T(p)`, cm.
    """
    for piece in reversed(chain):
        p = piece(p)
    return p


class RegisteredMap(AbstractMap):
    """A tissue map interpolated in time through the transforms of K registered phases.

    Build it with `registered_map` (from ITK files) or from pieces with
    `RegisteredMap.from_phases`. Its arrays (every coefficient, matrix and the `scale`) are
    parameters: `jax.grad` of an outcome reaches them.
    """

    costly = True  # a gather and a blend per evaluation: one for all of a point's derivatives

    phases: PhaseSpline
    """When each phase is, and the spline through them in time."""
    blended: SplineField | None
    """All phases' B-spline coefficients on their shared grid, stacked `(K, *grid, d)`;
    `None` when the phases are not all one such field."""
    chains: tuple[Chain, ...]
    """Each phase's transform when not blended (else empty)."""
    scale: Float[Array, ""] = eqx.field(converter=as_numbers("RegisteredMap.scale"))
    """Multiplies every displacement (dimensionless): registration error as an amplitude."""

    @classmethod
    def from_phases(cls, chains: Sequence[Chain], phases: PhaseSpline, scale: float = 1.0) -> "RegisteredMap":
        """The map through one transform per phase.

        Args:
            chains: phase k's pieces, reference → phase k, in cm.
            phases: the spline in time, with one time per chain.
            scale: multiplies every displacement.

        Returns:
            The map, blended when every phase is one `SplineField` on one grid.
        """
        chains = tuple(tuple(chain) for chain in chains)
        if len(chains) != phases.times.shape[0]:
            raise ValueError(f"expected one transform per phase time ({phases.times.shape[0]}), got {len(chains)}")
        dimensions = {_dimension(piece) for chain in chains for piece in chain}
        if len(dimensions) != 1:
            raise ValueError(f"expected every transform in one dimension, got dimensions {sorted(dimensions)}")
        fields = [chain[0] for chain in chains if len(chain) == 1 and isinstance(chain[0], SplineField)]
        if len(fields) == len(chains) and all(same_grid(fields[0], field) for field in fields):
            stacked = eqx.tree_at(
                lambda f: f.coefficients, fields[0], jnp.concatenate([f.coefficients for f in fields])
            )
            return cls(phases, stacked, (), scale)
        return cls(phases, None, chains, scale)

    @property
    def dimension(self) -> int:
        """2 or 3: the dimension of the transforms' space."""
        return self.blended.dimension if self.blended is not None else _dimension(self.chains[0][0])

    def fields(self) -> list[SplineField]:
        """Every displacement field the map evaluates (for the checks at load)."""
        if self.blended is not None:
            return [self.blended]
        return [piece for chain in self.chains for piece in chain if isinstance(piece, SplineField)]

    def displacement(self, p: Point, t: ScalarLike) -> Point:
        """The blended displacement `Σ_k w_k(t) u_k(p)`, before `scale`.

        Args:
            p: canonical point, cm.
            t: time, s.

        Returns:
            The displacement, cm.
        """
        if p.shape != (self.dimension,):
            raise ValueError(
                f"this registered map is {self.dimension}D: expected a point of shape "
                f"({self.dimension},), got shape {p.shape}"
            )
        if self.blended is not None:
            # The phases blended per interval of the spline in time: a cubic in the elapsed
            # fraction s at every node, so one spatial sum of rows (1, s, s², s³).
            field = self.blended
            i, powers = self.phases.interval(t)
            table = jnp.einsum(
                "imk,k...c->i...mc", self.phases.polynomials.astype(field.coefficients.dtype), field.coefficients
            )
            rows = table.reshape(-1, 4, table.shape[-1])
            base = i * int(np.prod(field.grid))
            x = field.continuous_index(p)
            return field.guard(x, value(rows, base, powers.astype(rows.dtype), x, field.grid))
        weights = self.phases.weights(t)
        return sum(weights[k] * (apply(chain, p) - p) for k, chain in enumerate(self.chains))

    def __call__(self, p: Point, t: ScalarLike) -> Point:
        return p + self.scale * self.displacement(p, t)

    def phase(self, k: int) -> "RegisteredMap":
        """Phase `k` alone, held for all time (for checks against its transform).

        Args:
            k: the phase, from 0.

        Returns:
            A map equal to `T_k` at every time.
        """
        if self.blended is not None:
            one = eqx.tree_at(lambda f: f.coefficients, self.blended, self.blended.coefficients[k : k + 1])
            return RegisteredMap(_held(self.phases), one, (), self.scale)
        return RegisteredMap(_held(self.phases), None, (self.chains[k],), self.scale)


def _held(phases: PhaseSpline) -> PhaseSpline:
    return PhaseSpline(phases.times[:1], jnp.asarray([[[1.0], [0.0], [0.0], [0.0]]]), phases.period)


def _dimension(piece: Transform) -> int:
    return (piece.center if isinstance(piece, Affine) else piece.origin).shape[0]


def check_inside(psi: RegisteredMap, bounds: np.ndarray, names: Sequence[str]) -> None:
    """Refuse bounds that reach outside a field's domain, naming the field and the corner.

    Args:
        psi: the map.
        bounds: `(d, 2)`, cm.
        names: what to call each of `psi.fields()` in the message.

    Raises:
        InputError: a corner of the bounds outside a field.
    """
    bounds = np.asarray(bounds, dtype=float)
    d = bounds.shape[0]
    corners = np.stack(np.meshgrid(*bounds, indexing="ij"), axis=-1).reshape(-1, d)
    for field, name in zip(psi.fields(), names, strict=False):
        outside = ~field.inside(corners)
        if outside.any():
            corner = corners[np.argmax(outside)]
            raise InputError(
                name, "bounds inside the field's domain", f"the corner {np.round(corner, 4).tolist()} cm outside it"
            )


def check_folding(psi: RegisteredMap, bounds: np.ndarray, minimum: float, unit: float) -> None:
    """Refuse a map whose `det J` drops to `minimum` or below on a grid over the bounds, at
    every phase and half-way between phases.

    Args:
        psi: the map.
        bounds: `(d, 2)`, cm.
        minimum: the least `det J` allowed.
        unit: cm per unit of the files, to name the point in their unit.

    Raises:
        InputError: a point and a time where `det J ≤ minimum`.
    """
    from .._tissue import determinant

    bounds = np.asarray(bounds, dtype=float)
    d = bounds.shape[0]
    spacing = min(field.spacing() for field in psi.fields()) if psi.fields() else np.inf
    counts = [int(np.clip(np.ceil(2 * (hi - lo) / spacing) + 1, 2, 64)) for lo, hi in bounds]
    axes = [np.linspace(lo, hi, n) for (lo, hi), n in zip(bounds, counts, strict=True)]
    points = jnp.asarray(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d))
    times = np.asarray(psi.phases.times)
    ends = np.append(times[1:], times[0] + psi.phases.period) if psi.phases.period else times[1:]
    moments = np.sort(np.concatenate([times, (times[: len(ends)] + ends) / 2]))

    @jax.jit
    def least(t):
        values = jax.lax.map(lambda p: determinant(psi, p, t), points, batch_size=4096)
        i = jnp.argmin(values)
        return values[i], i

    for t in moments:
        value, i = least(jnp.asarray(t))
        if not float(value) > minimum:
            where = np.asarray(points[int(i)]) / unit
            phase = (
                f"phase {int(np.argmin(np.abs(times - t)))}" if np.min(np.abs(times - t)) < 1e-12 else f"t = {t:g} s"
            )
            raise InputError(
                "registered_map",
                f"a motion that does not fold the tissue (det J > {minimum:g})",
                f"det J = {float(value):.3g} at {phase}, point {np.round(where, 3).tolist()} (file units)",
            )
