"""Hand-made tissue maps for the tests, beside the built-ins: nonlinear, spatially varying,
static and time-varying. Some are plain-function factories, one an `equinox.Module`: both
kinds are maps."""

import equinox as eqx
import jax
import jax.numpy as jnp

import needlejax as nj


def bulge(a=2.0, b=1.5):
    """Static, nonlinear: (x + a sin(y/6), y + b sin(x/5)); det J ≥ 1 − ab/30 > 0."""

    def psi(p, t):
        return jnp.stack([p[0] + a * jnp.sin(p[1] / 6), p[1] + b * jnp.sin(p[0] / 5)])

    return psi


def breathing_bulge(a=2.0, b=1.5, omega=1.3):
    """Time-varying, nonlinear: the bulge pulsing with sin(ωt), on a periodic stretch."""

    def psi(p, t):
        s = jnp.sin(omega * t)
        return jnp.stack([(1 + 0.2 * s) * p[0] + a * s * jnp.sin(p[1] / 6), p[1] + b * s * jnp.sin(p[0] / 5)])

    return psi


class Swirl(eqx.Module):
    """Time-varying, nonlinear: rotation by an angle decaying with radius (a diffeomorphism
    for every t: it maps each circle about the origin onto itself)."""

    strength: jax.Array = eqx.field(converter=jnp.asarray, default=0.4)
    omega: jax.Array = eqx.field(converter=jnp.asarray, default=0.7)
    width: jax.Array = eqx.field(converter=jnp.asarray, default=15.0)

    def __call__(self, p, t):
        angle = self.strength * jnp.sin(self.omega * t) * jnp.exp(-(p[0] ** 2 + p[1] ** 2) / self.width**2)
        c, s = jnp.cos(angle), jnp.sin(angle)
        return jnp.stack([c * p[0] - s * p[1], s * p[0] + c * p[1]])


STATIC = {
    "identity": nj.Identity(),
    "scale": nj.Scale(sx=2.0, sy=0.7),
    "bulge": bulge(),
}
MOVING = {
    "linear_stretch": nj.LinearStretch(),
    "periodic_stretch": nj.PeriodicStretch(amplitude=0.2, omega=2.0),
    "breathing_bulge": breathing_bulge(),
    "swirl": Swirl(),
}
ALL = {**STATIC, **MOVING}


def collapsing(rate=0.5):
    """det J = 1 − rate·t: singular at t = 1/rate, orientation-reversing after. For the
    command-line tests, as `map = "maps:collapsing"`."""

    def psi(p, t):
        return jnp.stack([(1 - rate * t) * p[0], p[1]])

    return psi


class Planar(eqx.Module):
    """A 2D map acting in the x–y plane of 3D tissue: `(psi₂(x, y, t), z)`."""

    inner: eqx.Module

    def __call__(self, p, t):
        return jnp.concatenate([self.inner(p[:2], t), p[2:]])
