"""Batched rollouts: needlejax's fast path against a hand-fused kernel, diffrax's fixed-step
solve and a SciPy loop, and the `simulate --sweep` command against the same kernel.

The case: periodic stretch A = 0.2, ω = 2 rad/s; κ = 0.0468 1/cm, v = 10 cm/s; one bevel for
4 s; RK4 with 64 steps; float64; N entry angles in [-1, 1] rad from (0, 0).

Rows:
- needlejax: `vmap(simulate_endpoint)` with `FixedStep(64)`, as a user writes it.
- hand-fused: the closed-form right-hand side of this one map, RK4 in a `lax.scan` over
  separate x, y, θ arrays: what a hand-written JAX kernel does.
- diffrax: `vmap(diffeqsolve)` with a classical RK4 Butcher tableau and `ConstantStepSize`,
  on needlejax's right-hand side: diffrax's step loop is a `while_loop` built for adaptive
  stepping.
- diffrax step: a `lax.scan` over diffrax's own `AbstractSolver.step` with the same tableau,
  the state a tuple of components as in the library's scan. Together the two diffrax rows are
  why the fast path keeps its own scan: neither comes within 1.1x of it.
- SciPy: `solve_ivp` (RK45, rtol 1e-6) over a scalar-math right-hand side, one trajectory
  at a time, as a careful NumPy user writes it.

The machine this runs on is shared and noisy, so the JAX rows are timed in interleaved
rounds: each ratio is the median over rounds of the two times measured back to back.

The 3D table: `Breathing` tissue (1.5 cm, a 4 s breath, width 10 cm), κ = 0.0468 1/cm,
v = 1 cm/s, 8 s spinning at 0.3 rad/s, RK4 with 64 steps, float64; N entry directions at
elevations in [-1, 1] rad from (-8, 0, 0). The hand-fused kernel there is the closed form of
this one map (J, J⁻¹ and D_pJ written out), RK4 in a `lax.scan` over nine separate arrays;
SciPy runs the same closed form in scalar `math`. The target is 1.5× the kernel's time
(`docs/benchmarks.md` has the figures). What stood in the way was XLA-CPU's: autodiff's J and
second derivatives feed many consumers, and XLA copies cheap work into each consumer's
fusion; the rate materialises J, the frame and its nine components once a stage instead.

    python benchmarks/rollout.py                      # N = 1,000 / 10,000 / 100,000, the sweep, 3D
    python benchmarks/rollout.py --sizes 1000 --scipy-sample 200 --no-sweep --no-3d
    python benchmarks/rollout.py --only-3d
"""

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import needlejax as nj  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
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


def _problem():
    psi = nj.PeriodicStretch(amplitude=AMPLITUDE, omega=OMEGA)
    needle = nj.Needle(curvature=CURVATURE, speed=SPEED)
    return psi, needle, nj.controls([(BEVEL, DURATION)])


def make_needlejax(steps):
    psi, needle, ctrl = _problem()
    solver = nj.FixedStep(steps=steps)

    @jax.jit
    def run(angles):
        zeros = jnp.zeros_like(angles)
        entries = jnp.stack([zeros, zeros, angles], axis=1)
        end = jax.vmap(lambda entry: nj.simulate_endpoint(psi, needle, ctrl, entry, solver=solver))(entries)
        return end.canonical

    return run


class DiffraxRK4(diffrax.AbstractERK):
    """The classical RK4 tableau for diffrax (no embedded error estimate: fixed steps only)."""

    tableau = diffrax.ButcherTableau(
        c=np.array([0.5, 0.5, 1.0]),
        b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
        b_error=np.zeros(4),
        a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    )
    interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        return 4


def make_diffrax(steps):
    psi, needle, _ = _problem()
    term = diffrax.ODETerm(lambda t, q, args: nj.planar.canonical_rate(psi, needle, BEVEL, q, t))

    @jax.jit
    def run(angles):
        def one(angle):
            sol = diffrax.diffeqsolve(
                term, DiffraxRK4(), 0.0, DURATION, DURATION / steps, jnp.stack([0.0, 0.0, angle]),
                stepsize_controller=diffrax.ConstantStepSize(), max_steps=steps, saveat=diffrax.SaveAt(t1=True),
            )  # fmt: skip
            return sol.ys[-1]

        return jax.vmap(one)(angles)

    return run


def make_diffrax_scan(steps):
    """A `lax.scan` over diffrax's own `AbstractSolver.step` with the RK4 tableau, the state a
    tuple of components (the layout the library's scan uses): diffrax's arithmetic without
    its adaptive-ready loop."""
    psi, needle, _ = _problem()
    term = diffrax.ODETerm(lambda t, y, args: tuple(nj.planar.canonical_rate(psi, needle, BEVEL, jnp.stack(y), t)))
    solver = DiffraxRK4()
    h = DURATION / steps

    @jax.jit
    def run(angles):
        def one(angle):
            y0 = (jnp.zeros_like(angle), jnp.zeros_like(angle), angle)
            state = solver.init(term, 0.0, h, y0, None)

            def step(carry, i):
                y, state = carry
                y, _, _, state, _ = solver.step(term, i * h, (i + 1) * h, y, None, state, False)
                return (y, state), None

            (y, _), _ = jax.lax.scan(step, (y0, state), jnp.arange(steps, dtype=angle.dtype))
            return jnp.stack(y)

        return jax.vmap(one)(angles)

    return run


def reference(angles):
    """Tight adaptive needlejax solve (rtol = atol = 1e-12)."""
    psi, needle, ctrl = _problem()
    solver = nj.Adaptive(rtol=1e-12, atol=1e-12)
    run = jax.jit(
        jax.vmap(lambda a: nj.simulate_endpoint(psi, needle, ctrl, jnp.stack([0.0, 0.0, a]), solver=solver).canonical)
    )
    return np.asarray(run(jnp.asarray(angles)))


def endpoint_error(ends, ref):
    return float(np.max(np.hypot(*(np.asarray(ends)[:, :2] - ref[:, :2]).T)))


def interleaved(functions: dict, argument, rounds: int):
    """Best time of each function and, per function, the median over rounds of its time over
    the first function's time measured in the same round."""
    for f in functions.values():
        jax.block_until_ready(f(argument))
    best = dict.fromkeys(functions, math.inf)
    ratios = {name: [] for name in functions}
    baseline = next(iter(functions))
    for _ in range(rounds):
        times = {}
        for name, f in functions.items():
            start = time.perf_counter()
            jax.block_until_ready(f(argument))
            times[name] = time.perf_counter() - start
            best[name] = min(best[name], times[name])
        for name in functions:
            ratios[name].append(times[name] / times[baseline])
    return best, {name: statistics.median(r) for name, r in ratios.items()}


def sweep_command(n: int, cache: str) -> tuple[float, float]:
    """`needlejax simulate --sweep` over `n` rows: its reported `seconds` and its wall time."""
    command = [
        sys.executable, "-m", "needlejax", "simulate", str(ROOT / "scenarios" / "periodic_bevel.toml"),
        "--sweep", f"entry.angle=-1:1:{n}", "--json",
    ]  # fmt: skip
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True, env={**os.environ, "NEEDLEJAX_CACHE_DIR": cache})
    wall = time.perf_counter() - start
    if result.returncode != 0:
        raise RuntimeError(result.stderr)
    return json.loads(result.stdout)["seconds"], wall


def sweep_rounds(kernel, rounds: int) -> None:
    """The command against the kernel, round by round: in each, a 1,000-row and a 101,000-row
    sweep (compilation a cache hit: the cache is warmed first) and one kernel call on the
    same 101,000 angles; medians of the per-round ratios."""
    angles = jnp.linspace(-1.0, 1.0, 101_000)
    jax.block_until_ready(kernel(angles))
    seconds_ratio, row_ratio, walls = [], [], []
    with tempfile.TemporaryDirectory() as cache:
        sweep_command(1_000, cache), sweep_command(101_000, cache)  # fill the compilation cache
        for _ in range(rounds):
            _, small_wall = sweep_command(1_000, cache)
            large_seconds, large_wall = sweep_command(101_000, cache)
            start = time.perf_counter()
            jax.block_until_ready(kernel(angles))
            kernel_seconds = time.perf_counter() - start
            seconds_ratio.append(large_seconds / kernel_seconds)
            row_ratio.append((large_wall - small_wall) / 100_000 / (kernel_seconds / 101_000))
            walls.append((small_wall, large_wall, large_seconds, kernel_seconds))
    small, large, reported, kernel_s = (statistics.median(w[i] for w in walls) for i in range(4))
    print("\nneedlejax simulate --sweep entry.angle=-1:1:N on scenarios/periodic_bevel.toml (this case, from y = 30)")
    print(f"  medians of {rounds} rounds: walls {small:.2f} s (N = 1,000) and {large:.2f} s (N = 101,000);")
    print(f"  reported seconds at N = 101,000: {reported:.3f} s; the kernel on the same rows: {kernel_s:.3f} s")
    print(f"  reported seconds / kernel: {statistics.median(seconds_ratio):.2f}x (target <= 1.1)")
    print(
        f"  wall per extra row, (T(101,000) - T(1,000)) / 100,000, / the kernel's per row: "
        f"{statistics.median(row_ratio):.2f}x (target <= 1.1)"
    )


# --- 3D: Breathing tissue ----------------------------------------------------------------

B_AMPLITUDE, B_OMEGA, B_WIDTH, B_SPEED, B_SPIN, B_DURATION = 1.5, math.pi / 2, 10.0, 1.0, 0.3, 8.0


def breathing_rate(t, q, lib):
    """The 3D model for `Breathing` in closed form, component by component, with `lib` the
    math module (`jax.numpy`, or `math` for SciPy): `psi = p + f(x, y, t) e_z`, so
    `J = I + e_z ∇fᵀ`, `J⁻¹ = I − e_z ∇fᵀ` and `D_pJ[w] u = e_z (uᵀ H w)` with `H` the Hessian
    of `f`."""
    px, py, pz, tx, ty, tz, bx, by, bz = q
    w2 = B_WIDTH * B_WIDTH
    s = lib.sin(0.5 * B_OMEGA * t)
    f = B_AMPLITUDE * s * s * lib.exp(-(px * px + py * py) / w2)
    fx, fy = -2 * px / w2 * f, -2 * py / w2 * f
    hxx, hxy, hyy = (
        (-2 / w2 + 4 * px * px / (w2 * w2)) * f,
        4 * px * py / (w2 * w2) * f,
        (-2 / w2 + 4 * py * py / (w2 * w2)) * f,
    )
    kv = CURVATURE * B_SPEED
    jtz = tz + fx * tx + fy * ty
    length = lib.sqrt(tx * tx + ty * ty + jtz * jtz)
    rx, ry, rz = tx / length, ty / length, jtz / length
    jbz = bz + fx * bx + fy * by
    along = rx * bx + ry * by + rz * jbz
    nx, ny, nz = bx - along * rx, by - along * ry, jbz - along * rz
    width = lib.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / width, ny / width, nz / width
    step = B_SPEED / length
    d_t = step * (tx * (hxx * tx + hxy * ty) + ty * (hxy * tx + hyy * ty))  # e_z (tᵀ H ṗ_c)/step·step
    d_b = step * (bx * (hxx * tx + hxy * ty) + by * (hxy * tx + hyy * ty))
    # a = J⁻¹ (|J t| κ v n_r − P⊥(t_r) D t), with D t = d_t e_z
    ux, uy, uz = (
        length * kv * nx + d_t * rz * rx,
        length * kv * ny + d_t * rz * ry,
        length * kv * nz - d_t + d_t * rz * rz,
    )
    uz = uz - fx * ux - fy * uy
    dot = tx * ux + ty * uy + tz * uz
    # ḃ = J⁻¹ (|P⊥ J b| (−κ v t_r + ω t_r × n_r) − D b), with D b = d_b e_z
    cx, cy, cz = ry * nz - rz * ny, rz * nx - rx * nz, rx * ny - ry * nx
    vx, vy = width * (-kv * rx + B_SPIN * cx), width * (-kv * ry + B_SPIN * cy)
    vz = width * (-kv * rz + B_SPIN * cz) - d_b
    vz = vz - fx * vx - fy * vy
    return (step * tx, step * ty, step * tz, ux - dot * tx, uy - dot * ty, uz - dot * tz, vx, vy, vz)


def breathing_entries(elevations):
    """Entries from (-8, 0, 0) heading at `elevations` (rad) in the x–z plane, bevel up."""
    c, s = jnp.cos(elevations), jnp.sin(elevations)
    zero = jnp.zeros_like(elevations)
    return jnp.stack([zero - 8.0, zero, zero, c, zero, s, -s, zero, c], axis=1)


def make_hand_fused_spatial(steps):
    @jax.jit
    def run(elevations):
        h = B_DURATION / steps

        def rk4(state, i):
            t = i * h
            k1 = breathing_rate(t, state, jnp)
            k2 = breathing_rate(t + h / 2, tuple(s + h / 2 * k for s, k in zip(state, k1)), jnp)
            k3 = breathing_rate(t + h / 2, tuple(s + h / 2 * k for s, k in zip(state, k2)), jnp)
            k4 = breathing_rate(t + h, tuple(s + h * k for s, k in zip(state, k3)), jnp)
            return tuple(s + h / 6 * (a + 2 * b + 2 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4)), None

        state, _ = jax.lax.scan(rk4, tuple(breathing_entries(elevations).T), jnp.arange(steps, dtype=elevations.dtype))
        return jnp.stack(state, axis=1)

    return run


def _spatial_problem():
    return (
        nj.Breathing(B_AMPLITUDE, B_OMEGA, B_WIDTH),
        nj.spatial.Needle(CURVATURE, B_SPEED),
        nj.spatial.controls([(0.0, B_SPIN, B_DURATION)]),
    )


def make_needlejax_spatial(steps, solver=None):
    psi, needle, ctrl = _spatial_problem()
    solver = solver or nj.FixedStep(steps=steps)

    @jax.jit
    def run(elevations):
        end = jax.vmap(lambda q: nj.simulate_endpoint(psi, needle, ctrl, q, solver=solver))(
            breathing_entries(elevations)
        )
        return end.canonical

    return run


def scipy_loop_spatial(elevations, rtol=1e-6):
    ends = []
    for q in np.asarray(breathing_entries(jnp.asarray(elevations))):
        sol = solve_ivp(
            lambda t, y: breathing_rate(t, y, math), (0.0, B_DURATION), q, method="RK45", rtol=rtol, atol=rtol * 1e-3
        )
        ends.append(sol.y[:, -1])
    return np.array(ends)


def three_d_table(args) -> None:
    rows = {"hand-fused": make_hand_fused_spatial(args.steps), "needlejax": make_needlejax_spatial(args.steps)}
    reference3 = make_needlejax_spatial(args.steps, nj.Adaptive(rtol=1e-12, atol=1e-12))
    print(
        f"\n3D: Breathing tissue, float64, RK4 {args.steps} steps, 8 s spinning at 0.3 rad/s (canonical end errors, cm)"
    )
    header = (
        f"{'N':>8} | {'fused /s':>9} | {'needlejax /s':>12} {'x fused':>7} {'compile s':>9} | "
        f"{'scipy /s':>8} {'nj/scipy':>8} | {'err nj':>7} {'err fused':>9} {'err scipy':>9}"
    )
    print(header)
    print("-" * len(header))
    for n in args.sizes:
        elevations = jnp.linspace(-1.0, 1.0, n)
        start = time.perf_counter()
        ours = np.asarray(jax.block_until_ready(rows["needlejax"](elevations)))
        compile_s = time.perf_counter() - start
        best, ratio = interleaved(rows, elevations, args.rounds)
        rate = {name: n / seconds for name, seconds in best.items()}
        sample = np.linspace(0, n - 1, min(n, args.scipy_sample)).astype(int)
        start = time.perf_counter()
        scipy_end = scipy_loop_spatial(np.asarray(elevations)[sample])
        rate_scipy = len(sample) / (time.perf_counter() - start)
        check = np.linspace(0, n - 1, min(n, args.error_sample)).astype(int)
        ref, ref_scipy = (np.asarray(reference3(elevations[rows_])) for rows_ in (check, sample))

        def error(ends, reference):
            return float(np.max(np.linalg.norm(np.asarray(ends)[:, :3] - reference[:, :3], axis=1)))

        fused = np.asarray(rows["hand-fused"](elevations))
        print(
            f"{n:>8} | {rate['hand-fused']:>9,.0f} | {rate['needlejax']:>12,.0f} {ratio['needlejax']:>6.2f}x "
            f"{compile_s:>9.2f} | {rate_scipy:>8,.0f} {rate['needlejax'] / rate_scipy:>7.0f}x | "
            f"{error(ours[check], ref):>7.1e} {error(fused[check], ref):>9.1e} {error(scipy_end, ref_scipy):>9.1e}"
        )
    print("x fused: time over the hand-fused kernel's, median of interleaved rounds (target for needlejax: <= 1.5;")
    print("nj/scipy target >= 50)")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    parser.add_argument("--steps", type=int, default=64, help="RK4 steps for every fixed-step row")
    parser.add_argument("--rounds", type=int, default=15, help="interleaved timing rounds per size")
    parser.add_argument("--scipy-sample", type=int, default=1_000, help="SciPy trajectories timed per size")
    parser.add_argument("--error-sample", type=int, default=2_000, help="trajectories checked against the reference")
    parser.add_argument("--no-sweep", action="store_true", help="skip the simulate --sweep measurement")
    parser.add_argument("--sweep-rounds", type=int, default=7, help="rounds of the simulate --sweep measurement")
    parser.add_argument("--no-3d", action="store_true", help="skip the 3D table")
    parser.add_argument("--only-3d", action="store_true", help="only the 3D table")
    args = parser.parse_args()
    if args.only_3d:
        three_d_table(args)
        return

    rows = {
        "hand-fused": make_hand_fused(args.steps),
        "needlejax": make_needlejax(args.steps),
        "diffrax": make_diffrax(args.steps),
        "diffrax step": make_diffrax_scan(args.steps),
    }
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}, float64, RK4 {args.steps} steps, 4 s, periodic stretch"
    )
    header = (
        f"{'N':>8} | {'fused /s':>9} | {'needlejax /s':>12} {'x fused':>7} {'compile s':>9} | "
        f"{'diffrax /s':>10} {'x fused':>7} | {'dfx step /s':>11} {'x fused':>7} | "
        f"{'scipy /s':>8} {'nj/scipy':>8} | {'err nj':>7} {'err dfx':>7} {'err scipy':>9}"
    )
    print(header)
    print("-" * len(header))
    for n in args.sizes:
        angles = jnp.linspace(-1.0, 1.0, n)
        start = time.perf_counter()
        ours = jax.block_until_ready(rows["needlejax"](angles))
        compile_s = time.perf_counter() - start
        best, ratio = interleaved(rows, angles, args.rounds)
        rate = {name: n / seconds for name, seconds in best.items()}
        sample = np.linspace(0, n - 1, min(n, args.scipy_sample)).astype(int)
        start = time.perf_counter()
        scipy_end = scipy_loop(np.asarray(angles)[sample])
        rate_scipy = len(sample) / (time.perf_counter() - start)
        check = np.linspace(0, n - 1, min(n, args.error_sample)).astype(int)
        ref = reference(np.asarray(angles)[check])
        errors = [
            endpoint_error(np.asarray(ours)[check], ref),
            endpoint_error(np.asarray(rows["diffrax"](angles))[check], ref),
            endpoint_error(scipy_end, reference(np.asarray(angles)[sample])),
        ]
        print(
            f"{n:>8} | {rate['hand-fused']:>9,.0f} | {rate['needlejax']:>12,.0f} {ratio['needlejax']:>6.2f}x {compile_s:>9.2f} | "
            f"{rate['diffrax']:>10,.0f} {ratio['diffrax']:>6.2f}x | "
            f"{rate['diffrax step']:>11,.0f} {ratio['diffrax step']:>6.2f}x | {rate_scipy:>8,.0f} {rate['needlejax'] / rate_scipy:>7.0f}x | "
            f"{errors[0]:>7.1e} {errors[1]:>7.1e} {errors[2]:>9.1e}"
        )
    print("x fused: time over the hand-fused kernel's, median of interleaved rounds (target for needlejax: <= 1.1)")

    if not args.no_sweep:
        sweep_rounds(rows["hand-fused"], args.sweep_rounds)
    if not args.no_3d:
        three_d_table(args)


if __name__ == "__main__":
    main()
