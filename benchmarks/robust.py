"""P(success) at scale (`needlejax robust`), against a plain sweep of as many rollouts, each
configuration in a fresh process, on the shipped 2D and 3D scenarios:

- samples per second at 10⁴ and 10⁶ samples, against `needlejax simulate --sweep` of the
  same number of rows (over the entry time) on the fast path, with the same RK4 steps in
  all (4 per cm of insertion: the sweep's `steps` per segment is the robust schedule's total
  divided by the segments, rounded up);
- each run's peak resident memory, and what a million samples cost over ten thousand;
- the smooth surrogate P̃'s gradient against one evaluation of it, in forward mode (one
  tangent; target <= 3x) and in reverse mode (every free value), in this process;
- robust plan selection's cost against the plain plan, warm, in this process; and the wall
  time of `needlejax optimize` with the nominal and the robust objective.

    python benchmarks/robust.py                   # about 6 minutes on two cores
    python benchmarks/robust.py --largest 1e5     # quicker
    python benchmarks/robust.py --surrogate       # only the surrogate's gradient
    python benchmarks/robust.py --choices         # only robust selection and robust optimize

Times are the results' `seconds`: the compiled calls, without compiling (from the
persistent cache after the first run) or starting Python. The robust run does more than
the sweep in every step: its needles differ in curvature and map amplitude too (the sweep's
share them), and each step's chord is tested against the bounds, the obstacles and the
target. Target: robust <= 2x the sweep.
"""

import argparse
import dataclasses
import math
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scaling import command  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = {"2D": ROOT / "scenarios" / "robust_single_obstacle.toml", "3D": ROOT / "scenarios" / "robust_lung.toml"}


def steps(path: Path) -> tuple[int, int]:
    """The robust schedule's steps (without padding) and the scenario's control rows."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import needlejax as nj
    from needlejax.scenario import load

    _, needle, controls, _, _ = load(path).problem()
    schedule = nj.uncertainty.polyline_schedule(needle, controls)
    return int(schedule.count.sum()), len(schedule.count)


def in_process(path: Path, n: int, rounds: int) -> float:
    """The median, over interleaved rounds, of `p_success`'s seconds over a jitted
    `vmap(simulate_endpoint)` of `n` entry times with as many RK4 steps: the guard's ratio
    (`check.py`), in this process."""
    import statistics
    import time

    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import needlejax as nj
    from needlejax.scenario import load

    loaded = load(path)
    psi, needle, controls, entry, t0 = loaded.problem()
    total, rows = steps(path)
    solver = nj.FixedStep(steps=math.ceil(total / rows))
    sweep = jax.jit(jax.vmap(lambda t: nj.simulate_endpoint(psi, needle, controls, entry, t, solver=solver).real))
    times = jnp.linspace(0.0, 1.0, n)
    jax.block_until_ready(sweep(times))
    arguments = psi, needle, controls, entry, t0, loaded.workspace(), loaded.noise()
    goal = loaded.planner_settings()["goal"]
    ratios = []
    for _ in range(rounds + 1):
        start = time.perf_counter()
        nj.p_success(*arguments, goal=goal, samples=n)
        robust = time.perf_counter() - start
        start = time.perf_counter()
        jax.block_until_ready(sweep(times))
        ratios.append(robust / (time.perf_counter() - start))
    return statistics.median(ratios[1:])  # the first round compiles p_success


def surrogate(samples: int, rounds: int) -> list[tuple[str, float]]:
    """P̃'s gradient against one evaluation, on the shipped scenarios: one forward-mode
    tangent, and the reverse-mode gradient over every free value (the entry's angle or
    tilt, its time, each segment's duration), medians of interleaved rounds."""
    import statistics
    import time

    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import needlejax as nj
    from needlejax.scenario import load

    print(f"\n## The surrogate's gradient ({samples:,} needles, τ = 0.05 cm)\n")
    print("| case | free values | P̃ ms | forward (1 tangent) / P̃ | reverse (all) / P̃ | reverse per free value / P̃ |")
    print("|---|---|---|---|---|---|")
    ratios = []
    for name, path in SCENARIOS.items():
        loaded = load(path)
        psi, needle, controls, entry, t0 = loaded.problem()
        space, noise, goal = loaded.workspace(), loaded.noise(), loaded.planner_settings()["goal"]
        schedule = nj.uncertainty.polyline_schedule(needle, controls)
        turn = 2 if loaded.dimension == 2 else 4  # the angle, or the direction's y (a tilt)
        free = 2 + int(controls.duration.shape[0])

        def smooth(x, entry=entry, controls=controls, psi=psi, needle=needle, space=space, noise=noise, goal=goal,
                   schedule=schedule, turn=turn):  # fmt: skip
            moved = controls._replace(duration=x[2:])
            return nj.smooth_p_success(psi, needle, moved, entry.at[turn].add(x[0]), x[1], space, noise, goal=goal,
                                       samples=samples, schedule=schedule)  # fmt: skip

        x = jnp.concatenate([jnp.zeros(1), jnp.asarray(t0, float)[None], controls.duration])
        tangent = jnp.zeros_like(x).at[0].set(1.0)
        calls = {
            "value": jax.jit(smooth),
            "forward": jax.jit(lambda x, f=smooth, v=tangent: jax.jvp(f, (x,), (v,))[1]),
            "reverse": jax.jit(jax.grad(smooth)),
        }
        for call in calls.values():
            jax.block_until_ready(call(x))
        seconds = {key: [] for key in calls}
        for _ in range(rounds):
            for key, call in calls.items():
                start = time.perf_counter()
                jax.block_until_ready(call(x))
                seconds[key].append(time.perf_counter() - start)
        median = {key: statistics.median(values) for key, values in seconds.items()}
        forward, reverse = median["forward"] / median["value"], median["reverse"] / median["value"]
        ratios.append((name, forward))
        print(f"| {name} ({path.name}) | {free} | {median['value'] * 1e3:.0f} | {forward:.2f}x | {reverse:.2f}x | "
              f"{reverse / free:.2f}x |", flush=True)  # fmt: skip
    return ratios


def selection(samples: int, rounds: int) -> None:
    """Robust plan selection against the plain plan, warm, in this process: the plan alone,
    then `robust_plan` over its earliest goal nodes (16, or as many as there are)."""
    import statistics
    import time

    import jax

    jax.config.update("jax_enable_x64", True)
    import needlejax as nj
    from needlejax.scenario import load

    print(f"\n## Robust plan selection ({samples:,} needles a candidate, warm, medians of {rounds})\n")
    print(
        "| case | plan s | robust selection s | selection / plan | candidates | p̂ earliest | p̂ chosen | first call (compiling) s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for path in (ROOT / "scenarios" / "robust_narrow_passage.toml", SCENARIOS["3D"]):
        loaded = load(path)
        problem, config = loaded.planning_problem(), loaded.planner_config()
        config = dataclasses.replace(config, capacity=config.capacity or 4096)  # one executable, as the command
        goal, noise = config.goal, loaded.noise()

        def planned(problem=problem, config=config):
            return jax.block_until_ready(nj.plan(problem, config=config))

        tree = planned()
        start = time.perf_counter()
        choice = nj.robust_plan(tree, problem, noise, goal=goal, samples=samples)
        first = time.perf_counter() - start
        plans, choices = [], []
        for _ in range(rounds):
            start = time.perf_counter()
            tree = planned()
            plans.append(time.perf_counter() - start)
            start = time.perf_counter()
            choice = nj.robust_plan(tree, problem, noise, goal=goal, samples=samples)
            choices.append(time.perf_counter() - start)
        plan_s, choice_s = statistics.median(plans), statistics.median(choices)
        print(
            f"| {loaded.dimension}D ({path.name}) | {plan_s:.3f} | {choice_s:.2f} | {choice_s / plan_s:.0f}x | "
            f"{choice.nodes.size} | {choice.p_success[0]:.3f} | {choice.estimate.p_success:.3f} | {first:.1f} |",
            flush=True,
        )


def robust_optimize() -> None:
    """`needlejax optimize` with `objective = "robust"` on its shipped scenario, a fresh
    process each: the nominal objective, then the robust one (the ascent's compile apart)."""
    print("\n## Robust optimize (`scenarios/robust_aim.toml`, a fresh process each)\n")
    print("| objective | wall s | compile s | run s | p̂ (fresh draws) | nominal p̂ (same draws) |")
    print("|---|---|---|---|---|---|")
    import time

    path = ROOT / "scenarios" / "robust_aim.toml"
    for objective in ("nominal", "robust"):
        start = time.perf_counter()
        result, _ = command(["optimize", path, "--set", f'optimize.objective="{objective}"'])
        wall = time.perf_counter() - start
        p, nominal = result.get("p_success"), result.get("nominal_p_success")
        print(
            f"| {objective} | {wall:.1f} | {result['compile_seconds']:.1f} | {result['seconds']:.1f} | "
            f"{'-' if p is None else f'{p:.3f}'} | {'-' if nominal is None else f'{nominal:.3f}'} |",
            flush=True,
        )


def table(sizes) -> list[tuple[str, int, float]]:
    print("| case | samples | robust samples/s | sweep rows/s | robust / sweep | robust peak | sweep peak |")
    print("|---|---|---|---|---|---|---|")
    ratios = []
    for name, path in SCENARIOS.items():
        total, rows = steps(path)
        per_row = math.ceil(total / rows)
        peaks = {}
        for n in sizes:
            robust, robust_peak = command(["robust", path, "--set", f"uncertainty.samples={n}"])
            with tempfile.TemporaryDirectory() as out:
                extra = ["--out", out] if n > 10_000 else []
                sweep, sweep_peak = command(
                    ["simulate", path, "--sweep", f"entry.time=0:1:{n}", "--set", 'solver.method="fixed"',
                     "--set", f"solver.steps={per_row}", *extra]
                )  # fmt: skip
            ratio = robust["seconds"] / sweep["seconds"]
            ratios.append((name, n, ratio))
            peaks[n] = robust_peak
            print(
                f"| {name} ({path.name}; {total} steps a needle, the sweep {rows}×{per_row}) | {n:,} | "
                f"{n / robust['seconds']:,.0f} | {n / sweep['seconds']:,.0f} | {ratio:.2f}x | "
                f"{robust_peak:.0f} MB | {sweep_peak:.0f} MB |",
                flush=True,
            )
        if len(peaks) > 1:
            low, high = min(peaks), max(peaks)
            print(
                f"|   {name}: peak memory at {high:,} samples − at {low:,}: {peaks[high] - peaks[low]:.0f} MB | | | | | | |"
            )
    return ratios


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--largest", type=float, default=1e6, help="the largest sample count (default 1e6)")
    parser.add_argument("--surrogate", action="store_true", help="only the surrogate's gradient table")
    parser.add_argument("--choices", action="store_true", help="only robust selection and robust optimize")
    args = parser.parse_args()
    if args.surrogate:
        surrogate(2_000, 5)
        return
    if args.choices:
        selection(10_000, 3)
        robust_optimize()
        return
    sizes = [n for n in (10_000, 100_000, 1_000_000) if n <= args.largest]
    ratios = table(sizes)
    worst = max(ratio for *_, ratio in ratios)
    print(f"\nworst robust / sweep: {worst:.2f}x (target <= 2x): {'pass' if worst <= 2 else 'FAIL'}")
    forward = max(ratio for _, ratio in surrogate(2_000, 5))
    print(f"\nworst forward tangent / P̃: {forward:.2f}x (target <= 3x): {'pass' if forward <= 3 else 'FAIL'}")
    selection(10_000, 3)
    robust_optimize()


if __name__ == "__main__":
    main()
