"""The smooth surrogate of P(success) (docs/uncertainty.md, "A differentiable surrogate"):
its gradients against central differences on fixed draws, in 2D and 3D, and its limit, as
the temperature goes to 0, against p̂ on the same draws."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_success import ANGLE, CURVATURE, NOISE, SEGMENTS, SX, SY, case_space

import needlejax as nj
from needlejax import scenario

ROOT = Path(__file__).resolve().parent.parent


def _planar(goal):
    return nj.Scale(sx=SX, sy=SY), nj.Needle(CURVATURE, 1.0), nj.controls(SEGMENTS), case_space(goal)


@pytest.mark.slow
@pytest.mark.parametrize("goal", ["along", "end"])
def test_as_the_temperature_falls_the_surrogate_is_p_hat_away_from_grazing(goal):
    psi, needle, controls, space = _planar(goal)
    noise, entry, n = nj.Noise(**NOISE), jnp.array([0.0, 0.0, ANGLE]), 2000
    estimate = nj.p_success(psi, needle, controls, entry, 0.0, space, noise, goal=goal, samples=n, seed=5)
    margins = np.asarray(
        nj.uncertainty.success_margins(
            psi, needle, controls, entry, 0.0, space, noise, goal=goal, samples=n, seed=5, temperature=1e-4
        )
    )
    # A chord strays from its end points by at most half its length (0.125 cm): points and
    # chords agree on every needle that passes farther than that from a boundary.
    clear = np.abs(margins) > 0.13
    np.testing.assert_array_equal((margins > 0)[clear], (estimate.outcome == 0)[clear])
    grazing = 1 - np.mean(clear)
    assert grazing < 0.5
    smooth = [
        float(
            nj.smooth_p_success(
                psi, needle, controls, entry, 0.0, space, noise, goal=goal, samples=n, seed=5, temperature=tau
            )
        )  # fmt: skip
        for tau in (0.05, 1e-4)
    ]
    assert abs(smooth[1] - estimate.p_success) <= grazing
    assert abs(smooth[1] - np.mean(margins > 0)) < 1e-3  # the sigmoid is a step at this temperature
    assert abs(smooth[0] - smooth[1]) < 0.05  # and the default temperature is close to it


def _central(function, x, h=1e-5):
    return (function(x + h) - function(x - h)) / (2 * h)


@pytest.mark.slow
def test_planar_gradients_match_central_differences():
    psi, needle, controls, space = _planar("along")
    noise, schedule = nj.Noise(**NOISE), nj.uncertainty.polyline_schedule(needle, controls)

    def smooth(angle, durations, t0):
        entry = jnp.array([0.0, 0.0, 0.0]).at[2].set(angle)
        moved = controls._replace(duration=durations)
        return nj.smooth_p_success(psi, needle, moved, entry, t0, space, noise, samples=64, seed=2, schedule=schedule)

    smooth = jax.jit(smooth)
    x = (jnp.asarray(ANGLE), controls.duration, jnp.asarray(0.0))
    reverse = jax.grad(smooth, argnums=(0, 1, 2))(*x)
    assert abs(float(reverse[0])) > 0.1  # the angle matters here
    assert float(reverse[0]) == pytest.approx(float(_central(lambda a: smooth(a, *x[1:]), x[0])), rel=1e-5, abs=1e-8)
    for j in range(2):
        step = jnp.zeros(2).at[j].set(1.0)
        expected = _central(lambda h, step=step: smooth(x[0], x[1] + h * step, x[2]), 0.0)
        assert float(reverse[1][j]) == pytest.approx(float(expected), rel=1e-5, abs=1e-8)
    forward = jax.jvp(lambda a: smooth(a, *x[1:]), (x[0],), (jnp.ones(()),))[1]
    assert float(forward) == pytest.approx(float(reverse[0]), rel=1e-10)
    assert float(reverse[2]) == pytest.approx(0.0, abs=1e-12)  # static tissue: the phase cannot matter


@pytest.mark.slow
def test_3d_gradients_match_central_differences():
    loaded = scenario.load(ROOT / "scenarios" / "robust_lung.toml")
    psi, needle, controls, entry, t0 = loaded.problem()
    space, noise = loaded.workspace(), loaded.noise()
    schedule = nj.uncertainty.polyline_schedule(needle, controls)

    @jax.jit
    def smooth(values):
        tilt, roll, time = values
        direction = entry[3:6] + tilt * jnp.array([0.0, 1.0, 0.0])
        moved = jnp.concatenate([entry[:3], direction / jnp.linalg.norm(direction), entry[6:]])
        rolled = controls._replace(roll=controls.roll + roll * (controls.roll != 0))
        return nj.smooth_p_success(psi, needle, rolled, moved, time, space, noise, samples=64, seed=1,
                                   schedule=schedule)  # fmt: skip

    x = jnp.array([0.0, 0.0, float(t0)])
    gradient = jax.jacfwd(smooth)(x)  # three tangents: forward mode, which compiles quicker here
    assert np.any(np.abs(np.asarray(gradient)) > 0.05)
    for i in range(3):
        step = jnp.zeros(3).at[i].set(1.0)
        expected = _central(lambda h, step=step: smooth(x + h * step), 0.0)
        assert float(gradient[i]) == pytest.approx(float(expected), rel=1e-4, abs=1e-7)


def test_the_surrogate_refuses_traced_durations_without_a_schedule():
    psi, needle, controls, space = _planar("along")

    def smooth(durations):
        moved = controls._replace(duration=durations)
        return nj.smooth_p_success(psi, needle, moved, jnp.array([0.0, 0.0, ANGLE]), 0.0, space, nj.Noise(), samples=4)

    with pytest.raises(ValueError, match="success_margins: schedule"):
        jax.grad(smooth)(controls.duration)
    with pytest.raises(ValueError, match="success_margins: temperature"):
        nj.uncertainty.success_margins(psi, needle, controls, jnp.zeros(3), 0.0, space, nj.Noise(), temperature=0.0)
