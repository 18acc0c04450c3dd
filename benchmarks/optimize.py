"""Gradients and the entry optimizer: what a derivative costs beside a rollout, in forward
and reverse mode, on the fast and the adaptive path; the mode table behind
`FORWARD_MODE_MAX_PARAMETERS`; optimizing 1,024 starts in one call; the success rate of a
fixed entry against an optimized one on random workspaces whose entry is blocked; and
aiming: iterations and wall time to 1e-6 cm for Levenberg–Marquardt, Gauss–Newton, L-BFGS
and Adam on the same 2D and 3D aims, and `needlejax optimize`'s cold and warm wall time.

    python benchmarks/optimize.py                  # everything (~15 minutes on 2 cores)
    python benchmarks/optimize.py --workspaces 10  # fewer workspaces
    python benchmarks/optimize.py --aim-only       # the aiming table and the command (~7 minutes)
    python benchmarks/optimize.py --stages         # the command's solve: RK4's stages in a loop or not, stacked or not (~8 minutes)
    python benchmarks/optimize.py --command        # the command's cold and warm wall time (~3 minutes)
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
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax import runs, scenario  # noqa: E402
from needlejax._optimize import FORWARD_MODE_MAX_PARAMETERS  # noqa: E402
from needlejax._random_workspace.planar import block_entry, random_workspace, scenario_data  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PSI = nj.PeriodicStretch(0.2, 2.0)
NEEDLE = nj.Needle(0.0468, 10.0)
CONTROLS = nj.controls([(1, 2.0), (-1, 2.0)])
TARGET = jnp.array([30.0, 32.0])


def timed(function, *args, repeat=7):
    """Median wall time (s) of a compiled call, after one warm-up call."""
    jax.block_until_ready(function(*args))
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        jax.block_until_ready(function(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def final_x(angles, solver):
    """The final real x, for each entry angle (a batch): the end alone."""

    def one(angle):
        return nj.simulate_endpoint(PSI, NEEDLE, CONTROLS, jnp.stack([0.0, 30.0, angle]), solver=solver).real[0]

    return jax.vmap(one)(angles)


def final_distance_squared(angles, solver):
    """The final squared distance to a point, for each entry angle (a batch): the whole path
    saved, as the optimizer's objective needs it."""

    def one(angle):
        path = nj.simulate_path(PSI, NEEDLE, CONTROLS, jnp.stack([0.0, 30.0, angle]), solver=solver)
        return nj.final_distance_squared(path, TARGET)

    return jax.vmap(one)(angles)


def derivative_costs(count: int) -> None:
    print(f"\none derivative by the entry angle against one rollout (fast path: N = {count:,} batched; median of 7)")
    print(f"{'path':<54}{'rollout':>12}{'forward (jvp)':>16}{'reverse (grad)':>16}")
    angles = jnp.linspace(-0.5, 0.5, count)
    for name, outcome, solver, n in (
        ("fast, FixedStep(64), final x (simulate_endpoint)", final_x, nj.FixedStep(64), count),
        ("fast, FixedStep(64), final distance² (simulate_path)", final_distance_squared, nj.FixedStep(64), count),
        ("adaptive, Tsit5 rtol 1e-10, one, final x", final_x, nj.Adaptive(), 1),
    ):
        batch = angles[:n]
        forward = jax.jit(lambda a, s=solver, f=outcome: f(a, s))
        adjoint = eqx.tree_at(lambda s: s.adjoint, solver, diffrax.ForwardMode()) if n == 1 else solver
        tangent = jax.jit(lambda a, s=adjoint, f=outcome: jax.jvp(lambda b: f(b, s), (a,), (jnp.ones_like(a),))[1])
        reverse = jax.jit(lambda a, s=solver, f=outcome: jax.grad(lambda b: jnp.sum(f(b, s)))(a))
        base = timed(forward, batch)
        ratios = [timed(f, batch) / base for f in (tangent, reverse)]
        print(f"{name:<54}{base * 1e3:>9.2f} ms{ratios[0]:>15.2f}×{ratios[1]:>15.2f}×")
    print("target: forward mode of one scalar parameter on the fast path <= 3x")


def mode_table() -> None:
    """Forward against reverse mode by parameter count, one insertion, as the optimizer uses it."""
    print("\nthe gradient of one insertion's objective by P scalars (P - 1 durations and the angle), ms")
    print(f"{'P':>4}{'value':>10}{'forward':>10}{'reverse':>10}  faster")
    objective = nj.Objective(TARGET)
    for parameters in (1, 2, 4, 8, 16, 32, 64, 128):
        segments = max(parameters - 1, 1)
        base = nj.Insertion(
            jnp.array([0.0, 30.0, 0.2]), jnp.asarray(0.0), nj.controls([(1, 4.0 / segments)] * segments)
        )
        freedom = nj.Freedom(entry_angle=True, durations=parameters > 1)
        z = freedom.unconstrained(base)

        def loss(z, freedom=freedom, base=base):
            return nj.optimize.insertion_loss(PSI, NEEDLE, freedom.apply(z, base), objective)

        value = timed(jax.jit(loss), z)
        forward = timed(jax.jit(nj.optimize.value_and_gradient(loss, mode="forward")), z)
        reverse = timed(jax.jit(nj.optimize.value_and_gradient(loss, mode="reverse")), z)
        faster = "forward" if forward < reverse else "reverse"
        print(f"{parameters:>4}{value * 1e3:>10.3f}{forward * 1e3:>10.3f}{reverse * 1e3:>10.3f}  {faster}")
    print(f"needlejax uses forward mode up to {FORWARD_MODE_MAX_PARAMETERS} scalars")


def many_starts(starts: int) -> None:
    sc = scenario.load(ROOT / "scenarios" / "optimize_aim.toml")
    psi, needle, controls, start, t0 = sc.problem()
    base = nj.Insertion(start, jnp.asarray(t0), controls)
    objective = nj.Objective(jnp.asarray(sc.target_center()))
    freedom = nj.Freedom(entry_angle=True, durations=True, angle_range=(-1.0, 1.0))
    for count in (1, starts):
        run = eqx.filter_jit(
            lambda b, n=count: nj.optimize_insertion(psi, needle, b, objective, freedom, starts=n, steps=200)
        )
        begin = time.perf_counter()
        jax.block_until_ready(run(base))
        compile_and_run = time.perf_counter() - begin
        seconds = timed(run, base, repeat=3)
        result = run(base)
        best = float(jnp.min(result.value))
        print(
            f"  {count:>5} starts x 200 Adam steps (optimize_aim.toml): {seconds:.2f} s "
            f"(first call with compile {compile_and_run:.1f} s), best loss {best:.2e} cm²"
        )


def success_rate(count: int) -> None:
    print(
        f"\nrandom workspaces (7 obstacles) with a bar across the entry's heading (block_entry): "
        f"the first {count} where the fixed entry fails, as in tests/test_optimize.py"
    )
    tried = fixed_found = optimized = 0
    seconds, seed = [], 0
    while tried < count:
        tables = scenario_data(block_entry(random_workspace(seed, obstacles=7)), planner={"iterations": 400})
        seed += 1
        try:
            sc = scenario.validate(tables, f"random {seed - 1}")
        except scenario.ScenarioError:
            continue
        if bool(nj.plan(sc.planning_problem(), config=sc.planner_config()).found):
            fixed_found += 1
            continue
        tried += 1
        start = time.perf_counter()
        result = runs.optimize_scenario(sc).result
        seconds.append(time.perf_counter() - start)
        optimized += result["status"] == "found"
    print(f"  fixed entry angle: found {fixed_found}/{fixed_found + tried} (those that failed are the {tried} below)")
    print(f"  optimized entry (64 candidates, angle free in [-pi/2, pi/2]): verified plans on {optimized}/{tried}")
    print(
        f"  optimize_scenario wall time: median {statistics.median(seconds):.2f} s (compilations included on the first)"
    )


# --- aiming -----------------------------------------------------------------------------------

AIM_OPTIMIZERS = {  # name -> (optimize_insertion's options, iteration limit)
    "levenberg_marquardt": ({"optimizer": "levenberg_marquardt"}, 50),
    "gauss_newton": ({"optimizer": "gauss_newton"}, 50),
    "lbfgs": ({"optimizer": "lbfgs"}, 60),  # no early stop, and a line search each step: slow
    "adam (0.01)": ({"optimizer": "adam", "learning_rate": 0.01}, 300),
}


def aim_cases() -> dict:
    """The aims of `tests/test_aim.py`: identity tissue and one arc in 2D (answers known in
    closed form), and a 3D aim in breathing tissue (direction, roll and durations free)."""
    planar = nj.Insertion(jnp.zeros(3), jnp.asarray(0.0), nj.controls([(1, 10.0)]))
    freedom = nj.Freedom(entry_angle=True, durations=True, angle_range=(-1.2, 1.2))
    cases = {
        f"2D, target {t}": (nj.Identity(), nj.Needle(0.05, 1.0), planar, jnp.asarray(t), freedom)
        for t in ((10.0, 5.0), (15.0, -3.0), (25.0, 10.0))
    }
    needle = nj.spatial.Needle(0.0468, 1.0, rotation_time=0.5)
    controls = needle.with_pauses(nj.spatial.controls([(0.0, 0.0, 6.0), (1.5, 0.0, 6.0)]), where=[False, True])
    spatial = nj.Insertion(nj.spatial.entry_state([-8.0, 0, 0], [1.0, 0, 0.2], [0, 0, 1.0]), jnp.asarray(0.0), controls)
    free3 = nj.Freedom(entry_direction=True, rolls=True, durations=True, direction_cone=0.5)
    cases["3D breathing, target (3, 1, 2.5)"] = (
        nj.Breathing(1.5, math.pi / 2, 10.0), needle, spatial, jnp.array([3.0, 1.0, 2.5]), free3,
    )  # fmt: skip
    return cases


def aiming(starts: int = 16) -> None:
    """Per case and optimizer: how many starts reach 1e-6 cm, the best start's iterations to
    it, and the wall time of the first call (compiling) and of a second one."""
    print(f"\naiming, {starts} starts in one call: starts within 1e-6 cm, iterations to 1e-6 cm (best start), wall s")
    print(f"{'case':<36} {'optimizer':<20} {'hit':>5} {'iterations':>10} {'first':>7} {'again':>7}")
    for case, (psi, needle, base, target, freedom) in aim_cases().items():
        for name, (options, steps) in AIM_OPTIMIZERS.items():
            if name == "lbfgs" and case.startswith("3D"):
                # 60 steps, each with its line search, over 16 3D starts ran past 8 minutes.
                print(f"{case:<36} {name:<20} not run: over 8 minutes on 2 cores")
                continue
            start = time.perf_counter()
            result = jax.block_until_ready(
                nj.aim(psi, needle, base, target, freedom, starts=starts, steps=steps, **options)
            )
            first = time.perf_counter() - start
            start = time.perf_counter()
            jax.block_until_ready(nj.aim(psi, needle, base, target, freedom, starts=starts, steps=steps, **options))
            again = time.perf_counter() - start
            history = jnp.where(jnp.isnan(result.history), jnp.inf, result.history)
            reached = jnp.cumsum(history < 1e-12, axis=1) > 0  # 1e-6 cm, squared
            hits = reached[:, -1] | (result.value < 1e-12)
            to = jnp.where(reached.any(axis=1), jnp.argmax(reached, axis=1) + 1, steps + 1)
            best = int(jnp.min(to))
            shown = f"{best}" if best <= steps else f"> {steps}"
            print(f"{case:<36} {name:<20} {int(hits.sum()):>2}/{starts:<2} {shown:>10} {first:>7.2f} {again:>7.2f}")


def command_times(names=("optimize_aim", "optimize_aim3d"), warm_runs: int = 3) -> None:
    """`needlejax optimize` on the shipped aiming scenarios, wall time in a fresh process:
    cold (an empty cache), warm (the cache filled by the cold run; the median of
    `warm_runs`, whose spread the machine's noise sets), and warm with JAX's persistent
    cache alone (`NEEDLEJAX_EXECUTABLE_CACHE=0`: each process traces again; its own first
    run fills JAX's cache for it), the baseline, in the same run."""
    print(
        "\nneedlejax optimize, a fresh process: wall s (cold, an empty cache / warm, median and range"
        f" of {warm_runs} / warm, JAX's cache alone), and what the warm run reports"
    )
    for name in names:
        with tempfile.TemporaryDirectory() as cache:
            walls, results = [], []
            for ours in ("1",) * (1 + warm_runs) + ("0", "0"):
                env = {**os.environ, "NEEDLEJAX_CACHE_DIR": cache, "NEEDLEJAX_EXECUTABLE_CACHE": ours}
                start = time.perf_counter()
                command = [sys.executable, "-m", "needlejax", "optimize", str(ROOT / "scenarios" / f"{name}.toml")]
                done = subprocess.run([*command, "--json"], capture_output=True, text=True, env=env, check=True)
                walls.append(time.perf_counter() - start)
                results.append(json.loads(done.stdout))
            warm = walls[1 : 1 + warm_runs]
            result, alone = results[1], results[-1]
            print(
                f"{name + '.toml':<22} cold {walls[0]:6.2f}  warm {statistics.median(warm):6.2f}"
                f" ({min(warm):.2f}-{max(warm):.2f})  JAX's alone {walls[-1]:6.2f}"
                f" ({walls[-1] / statistics.median(warm):.2f}×)  status {result['status']}, {result['iterations']}"
                f" iterations, {result['target_distance']:.1e} cm; compile_seconds {result['compile_seconds']:.2f}"
                f" (JAX's alone {alone['compile_seconds']:.2f}), seconds {result['seconds']:.2f}"
            )


_STAGE_PROBE = """
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import needlejax as nj
import needlejax.runs._optimize as command
from needlejax import runs, scenario
loop, stacked, starts = sys.argv[2] != "unrolled", sys.argv[2].endswith("stacked"), int(sys.argv[3])
command.OPTIMIZE_SOLVER = nj.FixedStep(64, nj.RK4(loop=loop))
command.STACKED_STARTS = starts if stacked else 0
loaded = scenario.load(sys.argv[1], [f"optimize.starts={starts}"])
times = []
for _ in range(2):
    start = time.perf_counter()
    run = runs.optimize_scenario(loaded)
    times.append(time.perf_counter() - start)
print(json.dumps({"first": times[0], "second": times[1], "iterations": run.result["iterations"],
                  "distance": run.result["target_distance"]}))
"""
VARIANTS = ("unrolled", "looped", "looped, stacked")
"""The solve's rollouts: `RK4()`, `RK4(loop=True)`, and that on a stacked state
(`FixedStep(stacked=True)`), each on the verification's solver's layout as the command has it."""


def stage_loop(rounds: int = 2, cases=(("optimize_aim", 16), ("optimize_aim3d", 16), ("optimize_aim3d", 64))) -> None:
    """The command's solve compiled with RK4's stages written out (`RK4()`), in a loop
    (`RK4(loop=True)`), and in a loop on a stacked state (what the command uses for up to
    `STACKED_STARTS` starts): a fresh process each, JAX's persistent cache off, the three
    interleaved; the first call (tracing, compiling, verifying) and the second (the solve)."""
    print("\nthe optimize command's solve by its rollouts' layout: first call / second call, s (no cache)")
    for name, starts in cases:
        path = str(ROOT / "scenarios" / f"{name}.toml")
        seen = {variant: [] for variant in VARIANTS}
        for _ in range(rounds):
            for variant in seen:
                env = {**os.environ, "JAX_ENABLE_COMPILATION_CACHE": "false"}
                done = subprocess.run(
                    [sys.executable, "-c", _STAGE_PROBE, path, variant, str(starts)],
                    capture_output=True,
                    text=True,
                    env=env,
                    check=True,
                )
                seen[variant].append(json.loads(done.stdout.splitlines()[-1]))
        case = f"{name}.toml, {starts} starts"
        for variant, results in seen.items():
            firsts = ", ".join(f"{r['first']:.1f}" for r in results)
            seconds = ", ".join(f"{r['second']:.2f}" for r in results)
            last = results[-1]
            print(
                f"  {case:<30} {variant:<16} first {firsts}  second {seconds}"
                f"  ({last['iterations']} iterations, {last['distance']:.1e} cm)"
            )

        def median(variant, call, seen=seen):
            return statistics.median(r[call] for r in seen[variant])

        print(
            f"  {case:<30} first call, looped / unrolled {median('looped', 'first') / median('unrolled', 'first'):.2f}x,"
            f" stacked / looped {median('looped, stacked', 'first') / median('looped', 'first'):.2f}x;"
            f" second call, stacked / looped {median('looped, stacked', 'second') / median('looped', 'second'):.2f}x"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=10_000, help="batch of the fast-path derivative costs")
    parser.add_argument("--starts", type=int, default=1024)
    parser.add_argument("--workspaces", type=int, default=30)
    parser.add_argument("--aim-only", action="store_true", help="only the aiming table and the command's times")
    parser.add_argument(
        "--stages",
        action="store_true",
        help="only the solve's layouts: RK4's stages in a loop or not, the state stacked or not",
    )
    parser.add_argument("--command", action="store_true", help="only the command's cold and warm wall time")
    args = parser.parse_args()
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, float64")
    if args.stages:
        stage_loop()
        return
    if args.command:
        command_times()
        return
    aiming()
    command_times()
    stage_loop()
    if args.aim_only:
        return
    derivative_costs(args.count)
    mode_table()
    print("\noptimizing many starts in one call")
    many_starts(args.starts)
    success_rate(args.workspaces)


if __name__ == "__main__":
    main()
