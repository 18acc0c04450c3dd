"""Duty cycling in the planner (docs/model.md, "Duty cycling"): the success rate on random 2D
and 3D workspaces with and without straight children (`duties = [0.0]` against
`[0.0, 1.0]`), what a step costs, and the shipped window that only duty cycling threads.
`benchmarks/plan.py` runs it too.

    python benchmarks/duty.py
    python benchmarks/duty.py --random 20 --iterations-2d 400 --iterations-3d 2000

Each workspace is planned to `stop = "first_solution"` within the budget; "plan ms" is the
median time of a compiled plan, "µs/sample" the median plan time per sample drawn (one step:
an expansion rolls out 2 children a segment time in 2D, 4 rolls in 3D, plus one straight
child with duty 1).
"""

import argparse
import dataclasses
import math
import statistics
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax._random_workspace.spatial import workspace_of  # noqa: E402
from needlejax.scenario import load  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

DUTIES = {"duties = [0.0]": (0.0,), "duties = [0.0, 1.0]": (0.0, 1.0)}


def _timed(problem, config) -> tuple[float, object]:
    """Seconds of a compiled `nj.plan` (after one compiling call), and the plan."""
    plan = jax.block_until_ready(nj.plan(problem, config=config))
    start = time.perf_counter()
    plan = jax.block_until_ready(nj.plan(problem, config=config))
    return time.perf_counter() - start, plan


def _planar(seed: int):
    w = nj.geometry.random_workspace(seed)
    psi = nj.PeriodicStretch(amplitude=0.2, omega=math.pi / 24)
    space = nj.workspace(w.bounds, w.obstacles, w.target)
    return nj.PlanningProblem(psi, nj.Needle(0.0468, 1.0), jnp.asarray(w.entry, float), space, key=seed), 2


def _spatial(seed: int):
    w = nj.geometry.random_spatial_workspace(seed)
    psi = nj.Breathing(amplitude=1.5, omega=np.pi / 2, width=10.0)
    entry = nj.spatial.entry_state(jnp.asarray(w.position), jnp.asarray(w.direction), jnp.asarray(w.bevel))
    problem = nj.PlanningProblem(
        psi, nj.spatial.Needle(0.0468, 1.0), entry, workspace_of(w), segment_times=[2.0], key=seed
    )
    return problem, 4


def table(name: str, make, count: int, iterations: int) -> None:
    """One row per duty setting: success, median reach time, plan ms and µs per sample."""
    print(f"\n{name}: {count} random workspaces (seeds 0..{count - 1}), n <= {iterations}, stop = first_solution")
    print(f"  {'setting':<22} {'found':>7} {'median reach s':>15} {'median plan ms':>15} {'median µs/sample':>17}")
    problems = [make(seed) for seed in range(count)]
    for label, duties in DUTIES.items():
        found, reach, millis, per_sample = 0, [], [], []
        for problem, rolls in problems:
            config = nj.PlannerConfig(iterations=iterations, stop="first_solution", rolls=rolls, duties=duties)
            seconds, plan = _timed(problem, config)
            found += bool(plan.found)
            if bool(plan.found):
                reach.append(float(plan.reach_time))
            millis.append(seconds * 1e3)
            per_sample.append(seconds * 1e6 / max(int(plan.tree.drawn), 1))
        median_reach = f"{statistics.median(reach):15.1f}" if reach else f"{'-':>15}"
        print(
            f"  {label:<22} {found:>3}/{count:<3} {median_reach} {statistics.median(millis):15.1f} "
            f"{statistics.median(per_sample):17.1f}"
        )


def shipped() -> None:
    """`scenarios/plan3d_duty.toml`, a window no full-curvature plan threads, both ways."""
    window = load(ROOT / "scenarios" / "plan3d_duty.toml")
    problem = window.planning_problem()
    print("\nscenarios/plan3d_duty.toml (its budget, stop = budget):")
    for label, duties in DUTIES.items():
        config = dataclasses.replace(window.planner_config(), duties=duties)
        seconds, plan = _timed(problem, config)
        reach = f"reach {float(plan.reach_time):.2f} s" if bool(plan.found) else "not found"
        print(f"  {label:<22} {reach}, {int(plan.tree.count)} nodes, {seconds * 1e3:.1f} ms")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--random", type=int, default=20, help="random workspaces per dimension")
    parser.add_argument("--iterations-2d", type=int, default=400)
    parser.add_argument("--iterations-3d", type=int, default=2000)
    args = parser.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; duty cycling in the planner, float64")
    table("2D (nj.geometry.random_workspace, periodic stretch)", _planar, args.random, args.iterations_2d)
    table(
        "3D (nj.geometry.random_spatial_workspace, breathing, segment time 2 s)",
        _spatial,
        args.random,
        args.iterations_3d,
    )
    shipped()


if __name__ == "__main__":
    main()
