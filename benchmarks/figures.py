"""What writing an insertion's animation costs: `plotting.write_gif` (the still parts drawn
once, the moved artists over them, one palette), the same with every frame drawn in full
(an `update` that returns nothing), and matplotlib's `PillowWriter`, on the same animation:
the thesis-length single-obstacle plan (40 s of tissue time, a frame a second, 650 px).

    python benchmarks/figures.py
"""

import statistics
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax import plotting, runs, scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    run = runs.plan_scenario(scenario.load(ROOT / "scenarios" / "plan_single_obstacle.toml"))
    problem, reach = run.problem, float(run.plan.reach_time)
    path = nj.planning.plan_path(run.plan, problem, config=run.config)
    ours, full, pillow = [], [], []
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(3):
            for times, returned in ((ours, True), (full, False)):
                start = time.perf_counter()
                fig, update, count = plotting.planar.animated(
                    path, problem.tissue, space=problem.workspace, end=reach, entry=problem.entry
                )
                moves = update if returned else (lambda k, update=update: update(k) and None)
                plotting.write_gif(fig, moves, count, Path(folder) / "a.gif")
                plt.close(fig)
                times.append(time.perf_counter() - start)
            start = time.perf_counter()
            fig, update, count = plotting.planar.animated(
                path, problem.tissue, space=problem.workspace, end=reach, entry=problem.entry
            )
            FuncAnimation(fig, update, frames=count).save(Path(folder) / "b.gif", writer=PillowWriter(fps=8), dpi=100)
            plt.close(fig)
            pillow.append(time.perf_counter() - start)
    print(f"insertion.gif, plan_single_obstacle ({count} frames, 650 x 650 px), median of 3, the scene included:")
    print(f"  plotting.write_gif                     {statistics.median(ours):.2f} s (target <= 3 s)")
    print(f"  plotting.write_gif, each frame in full {statistics.median(full):.2f} s")
    print(f"  matplotlib PillowWriter                {statistics.median(pillow):.2f} s")


if __name__ == "__main__":
    main()
