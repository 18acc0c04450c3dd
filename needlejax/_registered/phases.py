"""The phases of a cycle as a cubic spline in time: its cardinal weights `w_k(t)`.

The registered map blends K phases' displacements, `Σ_k w_k(t) u_k(p)`, with the weights of
the cubic spline that interpolates the phases at their times: periodic (C² everywhere, of
period `period`) or clamped (zero rate at both ends, held at the end values outside them).
The spline of values `y` is linear in `y`, so its second derivatives at the nodes are
`M = S y` for one K×K matrix `S`, solved once at construction; on each interval the weights
are then a cubic in the elapsed fraction `s`, whose coefficients are kept: the registered
map blends its phases' coefficients with them once, and evaluates one spatial sum of four
terms in `s`.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._custom_types import ScalarLike


def _second_derivatives(times: np.ndarray, period: float | None) -> np.ndarray:
    """`S` with `M = S y`: the nodes' second derivatives of the interpolating cubic."""
    K = len(times)
    if K == 1:
        return np.zeros((1, 1))
    left, right = np.zeros((K, K)), np.zeros((K, K))  # left · M = right · y
    if period is not None:
        h = np.diff(np.append(times, times[0] + period))
        for i in range(K):
            before, after = (i - 1) % K, (i + 1) % K
            left[i, before] += h[i - 1]
            left[i, i] += 2.0 * (h[i - 1] + h[i])
            left[i, after] += h[i]
            right[i, after] += 6.0 / h[i]
            right[i, i] -= 6.0 / h[i] + 6.0 / h[i - 1]
            right[i, before] += 6.0 / h[i - 1]
        return np.linalg.solve(left, right)
    h = np.diff(times)
    # Clamped: zero rate at both ends.
    left[0, :2] = 2.0 * h[0], h[0]
    right[0, :2] = -6.0 / h[0], 6.0 / h[0]
    left[-1, -2:] = h[-1], 2.0 * h[-1]
    right[-1, -2:] = 6.0 / h[-1], -6.0 / h[-1]
    for i in range(1, K - 1):
        left[i, i - 1 : i + 2] = h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i]
        right[i, i - 1 : i + 2] = 6.0 / h[i - 1], -6.0 / h[i - 1] - 6.0 / h[i], 6.0 / h[i]
    return np.linalg.solve(left, right)


def _polynomials(times: np.ndarray, period: float | None, second: np.ndarray) -> np.ndarray:
    """`P` with `w(t) = Σ_m P[i, m] s^m` on interval i, `s = (t − t_i) / h_i ∈ [0, 1]`."""
    K = len(times)
    if K == 1:
        return np.array([[[1.0], [0.0], [0.0], [0.0]]])
    ends = np.append(times[1:], times[0] + period) if period is not None else times[1:]
    P = np.zeros((len(ends), 4, K))
    for i, h in enumerate(ends - times[: len(ends)]):
        j = (i + 1) % K
        c = h * h / 6.0
        # (1 − s) e_i + s e_j + c ((a³ − a) S_i + (b³ − b) S_j), a = 1 − s, b = s
        P[i, 0, i] = 1.0
        P[i, 1, i] -= 1.0
        P[i, 1, j] += 1.0
        P[i, 1] += c * (-2.0 * second[i] - second[j])
        P[i, 2] += c * 3.0 * second[i]
        P[i, 3] += c * (second[j] - second[i])
    return P


class PhaseSpline(eqx.Module):
    """The cardinal weights of the cubic spline through K phases at `times`.

    Build it with `phase_spline`.
    """

    times: Float[Array, " K"]
    """The phases' times, s, increasing."""
    polynomials: Float[Array, "I 4 K"]
    """On interval i, the weights' coefficients of `1, s, s², s³` (dimensionless), `s` the
    fraction of the interval elapsed."""
    period: float | None = eqx.field(static=True)
    """The cycle, s; `None` for the clamped spline."""

    def interval(self, t: ScalarLike) -> tuple[Array, Array]:
        """The interval `i` holding `t` and the powers `(1, s, s², s³)` of its elapsed fraction.

        Args:
            t: time, s.

        Returns:
            `i` (an integer) and the `(4,)` powers.
        """
        K = self.times.shape[0]
        if K == 1:
            one = jnp.ones((), jnp.result_type(t, self.times))
            return jnp.zeros((), jnp.int32), jnp.stack([one, 0 * one, 0 * one, 0 * one])
        if self.period is not None:
            t0 = self.times[0]
            tau = t0 + jnp.mod(t - t0, self.period)
            knots = jnp.append(self.times, t0 + self.period)
            i = jnp.clip(jnp.searchsorted(knots, tau, side="right") - 1, 0, K - 1)
        else:
            tau = jnp.clip(t, self.times[0], self.times[-1])
            knots = self.times
            i = jnp.clip(jnp.searchsorted(knots, tau, side="right") - 1, 0, K - 2)
        s = (tau - knots[i]) / (knots[i + 1] - knots[i])
        return i.astype(jnp.int32), jnp.stack([jnp.ones_like(s), s, s * s, s * s * s])

    def weights(self, t: ScalarLike) -> Float[Array, " K"]:
        """`w_k(t)`, one per phase: `Σ_k w_k(t) y_k` is the spline through the `y_k`.

        Args:
            t: time, s.

        Returns:
            `(K,)` weights (dimensionless), summing to 1.
        """
        i, powers = self.interval(t)
        return powers @ self.polynomials[i]


def phase_spline(times, period: float | None) -> PhaseSpline:
    """The spline through phases at `times`: periodic of `period`, or clamped if `None`.

    Args:
        times: the phases' times, s, strictly increasing (and, if periodic, spanning less
            than one period).
        period: the cycle, s, or `None` for the clamped spline.

    Returns:
        The `PhaseSpline`.

    Raises:
        ValueError: times that do not increase, or do not fit in one period.
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"expected one time per phase, got shape {times.shape}")
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"expected strictly increasing times, got {times.tolist()}")
    if period is not None:
        if not period > 0:
            raise ValueError(f"expected a positive period, got {period}")
        if times[-1] - times[0] >= period:
            raise ValueError(f"expected the times within one period ({period} s), got {times.tolist()}")
    period = None if period is None else float(period)
    polynomials = _polynomials(times, period, _second_derivatives(times, period))
    return PhaseSpline(jnp.asarray(times), jnp.asarray(polynomials), period)
