"""Batched rollouts: needlejax's fast path against a SciPy loop and a hand-fused kernel.

Periodic stretch A=0.2, ω=2 rad/s; κ=0.0468 1/cm, v=10 cm/s; one bevel for 4 s; float64;
N entry angles in [-1, 1] rad from (0, 0). Prints trajectories per second side by side, each
one's endpoint error against a tight reference, and needlejax's compile time.

    python benchmarks/rollout.py              # N = 1,000 / 10,000 / 100,000
    python benchmarks/rollout.py --sizes 1000 --scipy-sample 200
"""

import argparse
import math
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import needlejax as nj  # noqa: E402

AMPLITUDE, OMEGA, CURVATURE, SPEED, DURATION, BEVEL = 0.2, 2.0, 0.0468, 10.0, 4.0, 1.0


def scipy_rhs(t, q):
    """The model for this map in plain scalar math, as a careful user would write it."""
    x, y, theta = q
    a = 1.0 + AMPLITUDE * math.sin(OMEGA * t)  # J = diag(a, 1), constant in p: k12 = 0
    c, s = math.cos(theta), math.sin(theta)
    norm2 = a * a * c * c + s * s
    step = SPEED / math.sqrt(norm2)
    return [step * c, step * s, CURVATURE * SPEED * BEVEL * norm2 / a]


def scipy_loop(angles, rtol=1e-6):
    ends = []
    for angle in angles:
        sol = solve_ivp(scipy_rhs, (0.0, DURATION), [0.0, 0.0, angle], method="RK45", rtol=rtol, atol=rtol * 1e-3)
        ends.append(sol.y[:, -1])
    return np.array(ends)


def make_hand_fused(steps):
    """Closed-form right-hand side, RK4 in a lax.scan over separate x, y, θ arrays."""

    def rate(t, x, y, theta):
        a = 1.0 + AMPLITUDE * jnp.sin(OMEGA * t)
        c, s = jnp.cos(theta), jnp.sin(theta)
        norm2 = a * a * c * c + s * s
        step = SPEED / jnp.sqrt(norm2)
        return step * c, step * s, CURVATURE * SPEED * BEVEL * norm2 / a

    @jax.jit
    def run(angles):
        h = DURATION / steps

        def rk4(state, i):
            t = i * h
            k1 = rate(t, *state)
            k2 = rate(t + h / 2, *(s + h / 2 * k for s, k in zip(state, k1)))
            k3 = rate(t + h / 2, *(s + h / 2 * k for s, k in zip(state, k2)))
            k4 = rate(t + h, *(s + h * k for s, k in zip(state, k3)))
            return tuple(s + h / 6 * (a + 2 * b + 2 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4)), None

        zeros = jnp.zeros_like(angles)
        state, _ = jax.lax.scan(rk4, (zeros, zeros, angles), jnp.arange(steps, dtype=angles.dtype))
        return jnp.stack(state, axis=1)

    return run


def make_needlejax(steps):
    psi = nj.PeriodicStretch(amplitude=AMPLITUDE, omega=OMEGA)
    needle = nj.Needle(curvature=CURVATURE, speed=SPEED)
    ctrl = nj.controls([(BEVEL, DURATION)])
    solver = nj.FixedStep(steps=steps)

    @jax.jit
    def run(angles):
        zeros = jnp.zeros_like(angles)
        entries = jnp.stack([zeros, zeros, angles], axis=1)
        end = jax.vmap(lambda entry: nj.simulate_endpoint(psi, needle, ctrl, entry, solver=solver))(entries)
        return end.canonical

    return run


def reference(angles):
    """Tight adaptive needlejax solve (rtol = atol = 1e-12), checked against SciPy's DOP853."""
    psi = nj.PeriodicStretch(amplitude=AMPLITUDE, omega=OMEGA)
    needle = nj.Needle(curvature=CURVATURE, speed=SPEED)
    ctrl = nj.controls([(BEVEL, DURATION)])
    solver = nj.Adaptive(rtol=1e-12, atol=1e-12)
    run = jax.jit(
        jax.vmap(lambda a: nj.simulate_endpoint(psi, needle, ctrl, jnp.stack([0.0, 0.0, a]), solver=solver).canonical)
    )
    return np.asarray(run(jnp.asarray(angles)))


def timed(fn, *args, repeat=3):
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best, out


def endpoint_error(ends, ref):
    return float(np.max(np.hypot(*(np.asarray(ends)[:, :2] - ref[:, :2]).T)))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    parser.add_argument("--steps", type=int, default=64, help="RK4 steps for needlejax and the hand-fused kernel")
    parser.add_argument("--scipy-sample", type=int, default=1_000, help="SciPy trajectories timed per size")
    parser.add_argument("--error-sample", type=int, default=2_000, help="trajectories checked against the reference")
    args = parser.parse_args()

    ours, fused = make_needlejax(args.steps), make_hand_fused(args.steps)
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}, float64, RK4 {args.steps} steps, 4 s, periodic stretch"
    )
    header = f"{'N':>8} | {'needlejax /s':>12} {'compile s':>9} {'err cm':>8} | {'fused /s':>10} {'err cm':>8} | {'scipy /s':>8} {'err cm':>8} | {'vs fused':>8} {'vs scipy':>8}"
    print(header)
    print("-" * len(header))
    for n in args.sizes:
        angles = jnp.linspace(-1.0, 1.0, n)
        start = time.perf_counter()
        jax.block_until_ready(ours(angles))
        compile_s = time.perf_counter() - start
        jax.block_until_ready(fused(angles))
        ours_s, ours_end = timed(ours, angles)
        fused_s, fused_end = timed(fused, angles)
        sample = np.linspace(0, n - 1, min(n, args.scipy_sample)).astype(int)
        scipy_s, scipy_end = timed(scipy_loop, np.asarray(angles)[sample], repeat=1)
        check = np.linspace(0, n - 1, min(n, args.error_sample)).astype(int)
        ref = reference(np.asarray(angles)[check])
        scipy_ref = (
            ref[np.searchsorted(check, sample)] if set(sample) <= set(check) else reference(np.asarray(angles)[sample])
        )
        rate_ours, rate_fused, rate_scipy = n / ours_s, n / fused_s, len(sample) / scipy_s
        print(
            f"{n:>8} | {rate_ours:>12,.0f} {compile_s:>9.2f} {endpoint_error(np.asarray(ours_end)[check], ref):>8.1e} | "
            f"{rate_fused:>10,.0f} {endpoint_error(np.asarray(fused_end)[check], ref):>8.1e} | "
            f"{rate_scipy:>8,.0f} {endpoint_error(scipy_end, scipy_ref):>8.1e} | "
            f"{rate_fused / rate_ours:>7.2f}x {rate_ours / rate_scipy:>7.0f}x"
        )
    print("vs fused: hand-fused rate / needlejax rate (target ≤ 2, aim 1.5); vs scipy: needlejax / SciPy (target ≥ 80)")


if __name__ == "__main__":
    main()
