"""Planning in 3D (docs/model3d.md, "Planning in 3D"): one step of the 3D planner against one
step of the planar one in the same run; the lung-like scenario's first-solution and
full-budget times (compile excluded); the pure-Python 3D reference (tests/spatial_planners.py) as
the serial baseline; and the success rate on random 3D workspaces. `benchmarks/plan.py`
runs it too.

    python benchmarks/spatial_plan.py
    python benchmarks/spatial_plan.py --random 20 --seeds 10
"""

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax import _planning as planning  # noqa: E402
from needlejax._random_workspace.spatial import workspace_of  # noqa: E402
from needlejax.scenario import load  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
from spatial_planners import SpatialProblem, spatial_reference_tree  # noqa: E402


def _timed(problem, config, repeat: int) -> tuple[float, object]:
    """Median seconds of `nj.plan` after one compiling call, and the last plan."""
    plan = jax.block_until_ready(nj.plan(problem, config=config))
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        plan = jax.block_until_ready(nj.plan(problem, config=config))
        times.append(time.perf_counter() - start)
    return statistics.median(times), plan


def _lung():
    scenario = load(ROOT / "scenarios" / "plan3d_lung.toml")
    return scenario.planning_problem(), scenario.planner_config()


def steps(repeat: int) -> dict[int, float]:
    """µs per step: the planar single-obstacle plan against the lung case with one segment
    time (2 children an expansion at rolls = 2, as the planar planner's), goal "end". The
    rows are timed in interleaved rounds (the machine's speed drifts): each ratio is the
    median over rounds of that round's 3D time over its 2D time. Returns them by rolls."""
    flat = load(ROOT / "scenarios" / "plan_single_obstacle.toml")
    planar = flat.planning_problem()
    planar_config = dataclasses.replace(flat.planner_config(), goal="end")
    lung, config = _lung()
    lung = dataclasses.replace(lung, segment_times=jnp.array([2.0]))
    print(
        "\none step (µs per sample drawn), goal = end, batch 1, 4 RK4 steps a segment, float64, "
        f"median of {repeat} interleaved rounds:"
    )
    rows = {"2D plan_single_obstacle": (planar, planar_config)}
    for rolls in (2, 4):
        rows[f"3D lung, rolls = {rolls}"] = (lung, dataclasses.replace(config, goal="end", rolls=rolls, iterations=400))
    plans = {name: jax.block_until_ready(nj.plan(problem, config=cfg)) for name, (problem, cfg) in rows.items()}
    per_step = {name: [] for name in rows}
    for _ in range(repeat):
        for name, (problem, cfg) in rows.items():
            start = time.perf_counter()
            jax.block_until_ready(nj.plan(problem, config=cfg))
            per_step[name].append((time.perf_counter() - start) / int(plans[name].tree.drawn) * 1e6)
    for name, times in per_step.items():
        tree = plans[name].tree
        print(
            f"  {name:<26} {statistics.median(times):8.1f} µs/step ({int(tree.drawn)} samples, {int(tree.count)} nodes)"
        )
    base = per_step["2D plan_single_obstacle"]
    ratios = {}
    for rolls in (2, 4):
        ratios[rolls] = statistics.median(
            a / b for a, b in zip(per_step[f"3D lung, rolls = {rolls}"], base, strict=True)
        )
        target = " (target <= 3x)" if rolls == 2 else ""
        print(f"  3D rolls = {rolls} / 2D: {ratios[rolls]:.1f}x{target}")
    return ratios


def lung_times(seeds: int, repeat: int) -> None:
    """The shipped lung case: first solution over seeds, full budget, and the Python reference."""
    problem, config = _lung()
    first = dataclasses.replace(config, stop="first_solution")
    nj.plan(problem, config=first)  # compile
    found, firsts = 0, []
    for seed in range(seeds):
        p = dataclasses.replace(problem, key=jax.random.key(seed))
        seconds, plan = _timed(p, first, 3)
        firsts.append(seconds)
        found += bool(plan.found)
    full_s, plan = _timed(problem, config, repeat)
    print(
        f"\nplan3d_lung.toml (rolls 4, segment times 2 and 4 s, rotation 0.5 s, n = {config.iterations}), compile excluded:"
        f"\n  first solution: median {statistics.median(firsts) * 1e3:.1f} ms over {seeds} seeds, found {found}/{seeds} "
        f"(target <= 100 ms)"
        f"\n  full budget: {full_s * 1e3:.1f} ms, {int(plan.tree.count)} nodes, found {bool(plan.found)}"
    )
    data = load(ROOT / "scenarios" / "plan3d_lung.toml").data
    entry = data["entry"]
    reference = SpatialProblem(
        data["workspace"]["bounds"], data["workspace"]["spheres"], data["workspace"]["capsules"], data["target"],
        position=[entry["x"], entry["y"], entry["z"]], direction=entry["direction"], bevel=entry["bevel"],
        iterations=config.iterations, segment_times=data["planner"]["segment_times"], goal=config.goal,
        rotation_time=data["needle"]["rotation_time"], rolls=4,
    )  # fmt: skip
    samples = np.asarray(planning.samples(reference.problem(), config.iterations))
    spatial_reference_tree(reference, samples[:8])  # compile its propagator
    start = time.perf_counter()
    nodes, _, _ = spatial_reference_tree(reference, samples)
    serial_s = time.perf_counter() - start
    same = len(nodes) == int(plan.tree.count)
    print(
        f"  pure-Python 3D reference, full budget: {serial_s * 1e3:.0f} ms ({len(nodes)} nodes, same tree: "
        f"{'yes' if same else 'NO'}); needlejax {serial_s / full_s:.1f}x faster (target >= 50x)"
    )


def random_rate(count: int, iterations: int) -> None:
    """Success on random 3D workspaces (`random_spatial_workspace`, seeds 0..count-1)."""
    needle = nj.spatial.Needle(0.0468, 1.0)
    psi = nj.Breathing(amplitude=1.5, omega=np.pi / 2, width=10.0)
    config = planning.PlannerConfig(iterations=iterations, rolls=4, stop="first_solution")
    found, times, spheres, capsules = 0, [], [], []
    for seed in range(count):
        w = nj.geometry.random_spatial_workspace(seed)
        spheres.append(len(w.spheres))
        capsules.append(len(w.capsules))
        entry = nj.spatial.entry_state(jnp.asarray(w.position), jnp.asarray(w.direction), jnp.asarray(w.bevel))
        problem = nj.PlanningProblem(psi, needle, entry, workspace_of(w), segment_times=[2.0], key=seed)
        seconds, plan = _timed(problem, config, 1)
        found += bool(plan.found)
        times.append(seconds)
    print(
        f"\n{count} random 3D workspaces (nj.geometry.random_spatial_workspace, seeds 0..{count - 1}: {np.mean(spheres):.1f} spheres, "
        f"{np.mean(capsules):.1f} capsules on average, each around a witness), rolls 4, segment time 2 s, n <= {iterations}, "
        f"stop = first_solution:\n  success {found}/{count}; median plan {statistics.median(times) * 1e3:.0f} ms"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=10, help="seeds for the first-solution time")
    parser.add_argument("--random", type=int, default=20, help="random 3D workspaces")
    parser.add_argument("--random-iterations", type=int, default=2000)
    args = parser.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; 3D planning")
    steps(max(args.repeat, 15))
    lung_times(args.seeds, args.repeat)
    if args.random:
        random_rate(args.random, args.random_iterations)


if __name__ == "__main__":
    main()
