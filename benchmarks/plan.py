"""Planning: needlejax's jitted RRT against the frozen baselines of `baselines.py` (a serial
NumPy Algorithm 1 and OMPL's control-based RRT), on the thesis's Chapter 4 scenarios and on
random workspaces; the cost of one step; many problems in one vmapped call against one by
one; a budget of a million samples; the command's `plan_seconds` against the library; the
3D table of `benchmarks/spatial_plan.py`; and duty cycling's success rates (`benchmarks/duty.py`).

    pip install '.[bench]' && python benchmarks/plan.py
    python benchmarks/plan.py --random 20 --ompl-limit 2 --no-vmap

For each problem: needlejax's compile time, plan time to the full budget (median of 5),
microseconds per step (per sample drawn), nodes per second, success and reach time; the
serial implementation (fed needlejax's sample sequence, so the trees must agree) to the full
budget; and, to the first solution, needlejax with `stop = "first_solution"` against OMPL's
`oc.RRT` with a Python state propagator running the same model over the same segment and the
same validity test. The thesis's goal test (`goal = "end"`) throughout.
"""

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from baselines import SerialNumpy, ompl_first_solution  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax import _geometry as g  # noqa: E402
from needlejax import _planning as planning  # noqa: E402
from needlejax._planning import rrt  # noqa: E402
from needlejax._random_workspace.planar import random_workspace  # noqa: E402
from needlejax.scenario import load  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


class Problem:
    def __init__(
        self, name, bounds, obstacles, target, entry, iterations, needle, amplitude, omega,
        segment_time=4.0, clearance=0.05, goal_bias=0.1,
    ):  # fmt: skip
        self.name, self.bounds, self.obstacles, self.target = (
            name,
            np.asarray(bounds, float),
            [np.asarray(o, float) for o in obstacles],
            np.asarray(target, float),
        )
        self.entry, self.iterations = np.asarray(entry, float), iterations
        # Python floats: the serial implementation and OMPL's propagator do scalar math on them.
        self.curvature, self.speed = float(needle.curvature), float(needle.speed)
        self.amplitude, self.omega = float(amplitude), float(omega)
        self.segment_time, self.clearance, self.goal_bias = segment_time, clearance, goal_bias
        self.space = g.workspace(bounds, obstacles, target)

    @classmethod
    def from_file(cls, path):
        s = load(path)
        d, settings = s.data, s.planner_settings()
        return cls(
            path.stem.removeprefix("plan_"), d["workspace"]["bounds"], d["workspace"]["obstacles"], s.target_outline(),
            [d["entry"][k] for k in ("x", "y", "angle")], settings["iterations"],
            nj.Needle(d["needle"]["curvature"], d["needle"]["speed"]), d["tissue"]["amplitude"], d["tissue"]["omega"],
            settings["segment_times"][0], settings["clearance"], settings["goal_bias"],
        )  # fmt: skip

    def problem(self, key=0, segment_times=None, rotation_time=0.0):
        return nj.PlanningProblem(
            tissue=nj.PeriodicStretch(amplitude=self.amplitude, omega=self.omega),
            needle=nj.Needle(self.curvature, self.speed, rotation_time=rotation_time), entry=jnp.asarray(self.entry),
            workspace=self.space, entry_time=0.0, segment_times=segment_times or self.segment_time,
            goal_bias=self.goal_bias, clearance=self.clearance, key=key,
        )  # fmt: skip

    def config(self, stop="budget", batch=1, iterations=None, goal="end"):
        return planning.PlannerConfig(iterations=iterations or self.iterations, stop=stop, batch=batch, goal=goal)

    def needlejax(self, stop="budget", batch=1, repeat=5):
        """Compile seconds (the first capacity), median plan seconds, and the plan."""
        problem, config = self.problem(), self.config(stop, batch)
        start = time.perf_counter()
        rrt.grow.lower(problem, config=config, capacity=config.first_capacity(problem.segment_times.shape[0])).compile()
        compile_s = time.perf_counter() - start
        jax.block_until_ready(nj.plan(problem, config=config))
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            plan = jax.block_until_ready(nj.plan(problem, config=config))
            times.append(time.perf_counter() - start)
        return compile_s, statistics.median(times), plan


def random_problem(seed: int, iterations: int) -> Problem:
    w = random_workspace(seed)
    return Problem(
        f"random {seed}",
        w.bounds,
        w.obstacles,
        w.target,
        w.entry,
        iterations,
        nj.Needle(0.0468, 1.0),
        0.2,
        math.pi / 24,
    )


def row(problem, args):
    compile_s, budget_s, plan = problem.needlejax()
    _, first_s, first_plan = problem.needlejax(stop="first_solution")
    tree = plan.tree
    serial = SerialNumpy(problem)
    samples = np.asarray(planning.samples(problem.problem(), problem.iterations))
    start = time.perf_counter()
    serial_nodes, serial_drawn, serial_reach = serial.plan(samples)
    serial_s = time.perf_counter() - start
    ompl = (
        [] if args.no_ompl else [ompl_first_solution(problem, serial, args.ompl_limit) for _ in range(args.ompl_runs)]
    )
    ompl_found = [t for t in ompl if t is not None]
    drawn = int(tree.drawn)
    return {
        "name": problem.name, "n": problem.iterations, "compile": compile_s, "budget_ms": budget_s * 1e3,
        "us_per_step": budget_s / max(drawn, 1) * 1e6, "drawn": drawn,
        "nodes": int(tree.count), "nodes_per_s": int(tree.count) / budget_s, "found": bool(plan.found),
        "reach": float(plan.reach_time) if bool(plan.found) else None,
        "serial_ms": serial_s * 1e3, "serial_nodes": serial_nodes, "serial_reach": serial_reach,
        "first_ms": first_s * 1e3, "first_found": bool(first_plan.found),
        "ompl_ms": statistics.median(ompl_found) * 1e3 if ompl_found else None, "ompl_found": f"{len(ompl_found)}/{len(ompl)}",
    }  # fmt: skip


def fmt(value, spec):
    return "—" if value is None else format(value, spec)


def print_rows(rows):
    header = (
        f"{'problem':<26} {'n':>5} {'compile s':>9} {'plan ms':>8} {'us/step':>7} {'nodes':>6} {'found':>5} {'reach s':>7} | "
        f"{'serial ms':>9} {'same tree':>9} {'speedup':>7} | {'1st ms':>7} {'OMPL 1st ms':>11} {'OMPL ok':>7} {'speedup':>7}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        same = r["serial_nodes"] == r["nodes"] and r["serial_reach"] == r["reach"]
        speedup_ompl = r["ompl_ms"] / r["first_ms"] if r["ompl_ms"] is not None and r["first_found"] else None
        print(
            f"{r['name']:<26} {r['n']:>5} {r['compile']:>9.2f} {r['budget_ms']:>8.1f} {r['us_per_step']:>7.1f} {r['nodes']:>6} "
            f"{'yes' if r['found'] else 'no':>5} {fmt(r['reach'], '7.0f')} | {r['serial_ms']:>9.0f} {'yes' if same else 'NO':>9} "
            f"{r['serial_ms'] / r['budget_ms']:>6.0f}x | {r['first_ms']:>7.1f} {fmt(r['ompl_ms'], '11.1f')} {r['ompl_found']:>7} "
            f"{fmt(speedup_ompl, '6.0f')}{'x' if speedup_ompl else ''}"
        )


def step_cost(repeat: int) -> None:
    """µs per step on plan_single_obstacle.toml, batch 1, 4 steps, goal "end", float64."""
    problem = Problem.from_file(ROOT / "scenarios" / "plan_single_obstacle.toml")
    p, c = problem.problem(), problem.config()
    jax.block_until_ready(nj.plan(p, config=c))
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        plan = jax.block_until_ready(nj.plan(p, config=c))
        times.append(time.perf_counter() - start)
    drawn = int(plan.tree.drawn)
    print(
        f"\none step, plan_single_obstacle, n = {drawn}, batch 1, 4 RK4 steps, goal = end, float64 (of {repeat} runs):"
        f"\n  median {statistics.median(times) * 1e3:.2f} ms = {statistics.median(times) / drawn * 1e6:.1f} us/step; "
        f"best {min(times) * 1e3:.2f} ms = {min(times) / drawn * 1e6:.1f} us/step (target <= 10 us/step, about 4 ms a plan)"
    )


def serial_ratio(rounds: int) -> None:
    ratios, serial_s, needlejax_s, same = serial_rounds(rounds)
    print(
        f"\nthe single-obstacle plan (n = 400) against the frozen serial implementation, {rounds} interleaved rounds:"
        f"\n  serial median {statistics.median(serial_s) * 1e3:.0f} ms, needlejax median {statistics.median(needlejax_s) * 1e3:.2f} ms; "
        f"ratio median {statistics.median(ratios):.0f}x (rounds {min(ratios):.0f}-{max(ratios):.0f}x; target >= 60x); "
        f"same tree: {'yes' if same else 'NO'}"
    )


def serial_rounds(rounds: int):
    """The headline target: the full single-obstacle plan (n = 400) against the frozen
    serial implementation. The machine is shared and its speed drifts by 2x within a minute,
    so the two are timed in interleaved rounds (the serial plan once, needlejax's 11 times
    and its median) and the ratio is the median over rounds of each round's ratio.

    Returns `(ratios, serial seconds, needlejax seconds, same tree)`, per round."""
    problem = Problem.from_file(ROOT / "scenarios" / "plan_single_obstacle.toml")
    p, c = problem.problem(), problem.config()
    plan = jax.block_until_ready(nj.plan(p, config=c))
    serial = SerialNumpy(problem)
    samples = np.asarray(planning.samples(p, problem.iterations))
    ratios, serial_s, needlejax_s = [], [], []
    for _ in range(rounds):
        start = time.perf_counter()
        nodes, _, _ = serial.plan(samples)
        serial_s.append(time.perf_counter() - start)
        times = []
        for _ in range(11):
            start = time.perf_counter()
            jax.block_until_ready(nj.plan(p, config=c))
            times.append(time.perf_counter() - start)
        needlejax_s.append(statistics.median(times))
        ratios.append(serial_s[-1] / needlejax_s[-1])
    return ratios, serial_s, needlejax_s, nodes == int(plan.tree.count)


def vmapped(repeat: int) -> None:
    """K seeds of plan_single_obstacle in one vmapped call against K single calls: in turn (a
    CPU's way), and in lockstep (an accelerator's, forced here) for comparison."""
    problem = Problem.from_file(ROOT / "scenarios" / "plan_single_obstacle.toml")
    print("\nmany problems per call: K seeds of plan_single_obstacle, one jax.vmap call against K single calls")
    default = rrt._lockstep
    try:
        for lockstep in (False, True):
            rrt._lockstep = lambda lockstep=lockstep: lockstep
            jax.clear_caches()  # the batched traces hold the batching rule's choice
            for stop in ("budget", "first_solution"):
                config = problem.config(stop=stop)
                for K in (8, 64):
                    batched_s, singles_s, ratio = _vmap_against_singles(problem, config, K, repeat)
                    note = "target <= 1.0" if stop == "budget" else "trees stop at different steps: reported only"
                    print(
                        f"  {'lockstep' if lockstep else 'in turn':<8} stop = {stop:<15} K = {K:>2}: one call "
                        f"{batched_s * 1e3:7.1f} ms, {K} calls {singles_s * 1e3:7.1f} ms, ratio {ratio:.2f} ({note})"
                    )
    finally:
        rrt._lockstep = default


def _vmap_against_singles(problem: "Problem", config, K: int, repeat: int) -> tuple[float, float, float]:
    """Median seconds of one vmapped call over K seeds and of K single calls, and the median
    of their ratios (interleaved: the machine is noisy)."""
    problems = [problem.problem(key=seed) for seed in range(K)]
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *problems)
    batched = eqx.filter_jit(jax.vmap(lambda p: nj.plan(p, config=config)))

    def singles():
        return [jax.block_until_ready(nj.plan(p, config=config)) for p in problems]

    jax.block_until_ready(batched(stacked))
    singles()
    ratios, batched_s, singles_s = [], [], []
    for _ in range(repeat):
        start = time.perf_counter()
        jax.block_until_ready(batched(stacked))
        batched_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        singles()
        singles_s.append(time.perf_counter() - start)
        ratios.append(batched_s[-1] / singles_s[-1])
    return statistics.median(batched_s), statistics.median(singles_s), statistics.median(ratios)


def budgets(repeat: int) -> None:
    """iterations = 10^6 against 400 on a workspace whose tree is exhausted early."""
    problem = Problem.from_file(ROOT / "scenarios" / "plan_two_obstacles_found.toml")
    p = problem.problem()
    results = {}
    for n in (400, 1_000_000):
        config = problem.config(iterations=n)
        jax.block_until_ready(nj.plan(p, config=config))
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            plan = jax.block_until_ready(nj.plan(p, config=config))
            times.append(time.perf_counter() - start)
        results[n] = (statistics.median(times), plan)
    (small_s, small), (large_s, large) = results[400], results[1_000_000]
    count = int(small.tree.count)
    same = int(large.tree.count) == count and np.array_equal(
        np.asarray(small.tree.parent[:count]), np.asarray(large.tree.parent[:count])
    )
    print(
        f"\nbudgets that scale, plan_two_obstacles_found (exhausted after {int(small.tree.drawn)} samples):"
        f"\n  iterations = 400: {small_s * 1e3:.2f} ms; iterations = 1,000,000: {large_s * 1e3:.2f} ms "
        f"({large_s / small_s:.2f}x, target <= 3x); node arrays {large.tree.time.shape[0]}; same tree: {'yes' if same else 'NO'}"
    )


def command_rows(repeat: int, paths=None) -> list[tuple[str, float, float]]:
    """`needlejax plan ... --json`'s `plan_seconds` (a fresh process each, medians of
    `repeat`) and the library's `nj.plan` time on the same scenario, warm (median of
    `repeat`): `(scenario, command s, library s)` for every shipped planning scenario."""
    rows = []
    for path in paths or sorted((ROOT / "scenarios").glob("plan_*.toml")):
        reported = []
        for _ in range(repeat):
            result = subprocess.run(
                [sys.executable, "-m", "needlejax", "plan", str(path), "--json"], capture_output=True, text=True
            )
            reported.append(json.loads(result.stdout)["plan_seconds"])
        loaded = nj.scenario.load(path)
        problem, config = loaded.planning_problem(), loaded.planner_config()
        jax.block_until_ready(nj.plan(problem, config=config))
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            jax.block_until_ready(nj.plan(problem, config=config))
            times.append(time.perf_counter() - start)
        rows.append((path.stem, statistics.median(reported), statistics.median(times)))
    return rows


def command_passes(command_s: float, library_s: float) -> bool:
    """The target: within 1.2x of the library's time, or within 5 ms of it."""
    return command_s <= 1.2 * library_s or command_s - library_s <= 0.005


def command(repeat: int) -> None:
    print(
        f"\nthe command's plan_seconds against the library's plan time (medians of {repeat}; target <= 1.2x or +5 ms)"
    )
    for name, command_s, library_s in command_rows(repeat):
        print(
            f"  {name:<34} command {command_s * 1e3:7.2f} ms, library {library_s * 1e3:7.2f} ms: "
            f"{command_s / library_s:5.2f}x {'pass' if command_passes(command_s, library_s) else 'FAIL'}"
        )


SETTINGS = {
    "thesis (goal end, 4 s, no pause)": {},
    'goal = "along"': {"goal": "along"},
    "segment_times = [2, 4, 8]": {"segment_times": [2.0, 4.0, 8.0]},
    "rotation_time = 2 s": {"rotation_time": 2.0},
}


def settings_table(problems) -> None:
    """Success, median reach time and median plan time of each setting beyond the thesis,
    one setting changed at a time from the thesis's."""
    print(f"\n{'setting':<34} {'found':>9} {'median reach s':>15} {'median plan ms':>15}")
    for name, change in SETTINGS.items():
        found, reach, seconds = 0, [], []
        for problem in problems:
            p = problem.problem(
                segment_times=change.get("segment_times"), rotation_time=change.get("rotation_time", 0.0)
            )
            config = problem.config(goal=change.get("goal", "end"))
            jax.block_until_ready(nj.plan(p, config=config))  # compile (once a shape) and warm
            start = time.perf_counter()
            plan = jax.block_until_ready(nj.plan(p, config=config))
            seconds.append(time.perf_counter() - start)
            if bool(plan.found):
                found += 1
                reach.append(float(plan.reach_time))
        print(
            f"{name:<34} {found:>4}/{len(problems):<4} {fmt(statistics.median(reach) if reach else None, '15.1f')} "
            f"{statistics.median(seconds) * 1e3:>15.1f}"
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--random", type=int, default=100, help="random workspaces (seeds 0..N-1)")
    parser.add_argument("--random-iterations", type=int, default=400)
    parser.add_argument("--ompl-limit", type=float, default=3.0, help="seconds OMPL may search per run")
    parser.add_argument(
        "--ompl-runs", type=int, default=3, help="OMPL runs (seeds) per Chapter 4 problem; 1 per random one"
    )
    parser.add_argument("--no-ompl", action="store_true")
    parser.add_argument("--no-vmap", action="store_true", help="skip the vmapped-K measurement")
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per measurement")
    parser.add_argument("--no-3d", action="store_true", help="skip the 3D table (benchmarks/spatial_plan.py)")
    parser.add_argument("--no-duty", action="store_true", help="skip the duty-cycling table (benchmarks/duty.py)")
    args = parser.parse_args()
    if not args.no_ompl:
        from ompl import util as ou

        ou.setLogLevel(ou.LOG_WARN)
        ou.RNG.setSeed(1)  # once, before any sampling: the OMPL runs are repeatable
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}; needlejax batch = 1, 4 RK4 steps a segment, goal = end"
    )
    step_cost(max(args.repeat, 21))
    serial_ratio(max(args.repeat, 15))
    budgets(args.repeat)
    command(args.repeat)
    if not args.no_vmap:
        vmapped(args.repeat)
    print("\nChapter 4 scenarios (plan ms: full budget after compile, median of 5; 1st ms: stop = first_solution)")
    rows = [row(Problem.from_file(path), args) for path in sorted((ROOT / "scenarios").glob("plan_*.toml"))]
    print_rows(rows)
    print("\nbeyond the thesis, on the Chapter 4 scenarios (each file's budget):")
    settings_table([Problem.from_file(path) for path in sorted((ROOT / "scenarios").glob("plan_*.toml"))])
    if args.random:
        print(f"\nbeyond the thesis, on {args.random} random workspaces, n = {args.random_iterations}:")
        settings_table([random_problem(seed, args.random_iterations) for seed in range(args.random)])
    if args.random:
        print(
            f"\n{args.random} random workspaces (nj.geometry.random_workspace, seeds 0..{args.random - 1}), n = {args.random_iterations}"
        )
        single = argparse.Namespace(**{**vars(args), "ompl_runs": 1})
        random_rows = []
        for seed in range(args.random):
            random_rows.append(row(random_problem(seed, args.random_iterations), single))
        found = [r for r in random_rows if r["found"]]
        serial_found = [r for r in random_rows if r["serial_reach"] is not None]
        ompl_times = [r["ompl_ms"] for r in random_rows if r["ompl_ms"] is not None]
        both = [r for r in random_rows if r["ompl_ms"] is not None and r["first_found"]]
        print(
            f"  needlejax: success {len(found)}/{len(random_rows)}, median reach {statistics.median([r['reach'] for r in found]) if found else None} s, "
            f"median plan {statistics.median([r['budget_ms'] for r in random_rows]):.1f} ms, "
            f"median {statistics.median([r['us_per_step'] for r in random_rows]):.1f} us/step"
        )
        print(
            f"  serial:    success {len(serial_found)}/{len(random_rows)}, median reach {statistics.median([r['serial_reach'] for r in serial_found]) if serial_found else None} s, "
            f"median {statistics.median([r['serial_ms'] for r in random_rows]):.0f} ms; same tree as needlejax in "
            f"{sum(r['serial_nodes'] == r['nodes'] and r['serial_reach'] == r['reach'] for r in random_rows)}/{len(random_rows)}; "
            f"median speedup {statistics.median([r['serial_ms'] / r['budget_ms'] for r in random_rows]):.0f}x"
        )
        if not args.no_ompl:
            fast = [r for r in both if r["ompl_ms"] < 1000]
            print(
                f"  first solution: needlejax median {statistics.median([r['first_ms'] for r in random_rows]):.1f} ms; OMPL found {len(ompl_times)}/{len(random_rows)} "
                f"within {args.ompl_limit} s, median {statistics.median(ompl_times) if ompl_times else float('nan'):.0f} ms; "
                f"median speedup where both found {statistics.median([r['ompl_ms'] / r['first_ms'] for r in both]) if both else float('nan'):.0f}x"
            )
            if fast:
                ratios = sorted(r["ompl_ms"] / r["first_ms"] for r in fast)
                low, middle, high = np.quantile(ratios, [0.1, 0.5, 0.9])
                slowest = sorted(fast, key=lambda r: r["ompl_ms"] / r["first_ms"])[:3]
                worst = ", ".join(f"OMPL {r['ompl_ms']:.0f} ms, needlejax {r['first_ms']:.1f} ms" for r in slowest)
                print(
                    f"  where OMPL took under 1 s ({len(fast)} workspaces, one OMPL run each): speedup 10/50/90 % "
                    f"{low:.0f}x / {middle:.0f}x / {high:.0f}x; at least 50x on {sum(x >= 50 for x in ratios)}/"
                    f"{len(fast)} (target: all); the three lowest: {worst}"
                )
    if not args.no_3d:
        import spatial_plan

        spatial_plan.main(["--repeat", str(args.repeat), "--random", str(min(args.random, 20))])
    if not args.no_duty:
        import duty

        duty.main(["--random", str(min(args.random, 20))])
    os._exit(0)  # skip OMPL's nanobind leak report at interpreter exit


if __name__ == "__main__":
    main()
