"""What a user waits for: wall times of the `needlejax` command, cold (a new persistent
compilation cache) and warm (the second run on that cache), and the error of the plan
verification's fixed-step solve against the adaptive one.

    python benchmarks/cli.py              # 3 trials per command
    python benchmarks/cli.py --trials 5

Targets on the project's 2-core CPU: `plan --json` ≤ 8 s cold, ≤ 5 s warm; `simulate --json`
≤ 5 s cold, ≤ 3 s warm; `--help` and `--version` ≤ 0.5 s.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = {
    "plan --json": ["plan", str(ROOT / "scenarios" / "plan_two_obstacles_found.toml"), "--json"],
    "simulate --json": ["simulate", str(ROOT / "scenarios" / "periodic_bevel.toml"), "--json"],
    "--help": ["--help"],
    "--version": ["--version"],
}


def wall(arguments, cache) -> float:
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "needlejax", *arguments],
        check=True, capture_output=True, env={**os.environ, "NEEDLEJAX_CACHE_DIR": cache},
    )  # fmt: skip
    return time.perf_counter() - start


def verification_error() -> list[tuple[str, float]]:
    """Largest distance (cm) between the verification path (RK4, 1,024 steps a segment) and
    the adaptive solve (rtol = atol = 1e-12) at the end of every segment of every Chapter 4
    plan that is found."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import equinox as eqx
    import numpy as np

    import needlejax as nj
    from needlejax import runs
    from needlejax.scenario import load

    errors = []
    for path in sorted((ROOT / "scenarios").glob("plan_*.toml")):
        run = runs.plan_scenario(load(path))
        if not bool(run.plan.found):
            continue
        p, count = run.problem, int(run.plan.count)
        controls = run.plan.controls_used(p.needle)

        def segment_ends(solver, p=p, controls=controls, count=count):
            path = nj.simulate_path(p.tissue, p.needle, controls, p.entry, p.entry_time, solver=solver)
            return path.position[1:].reshape(count, solver.saves, 2)[:, -1]

        fixed = eqx.filter_jit(segment_ends)(nj.planning.VERIFY_SOLVER)
        adaptive = eqx.filter_jit(segment_ends)(nj.Adaptive(rtol=1e-12, atol=1e-12, saves=1))
        errors.append((path.stem, float(np.max(np.linalg.norm(np.asarray(fixed) - np.asarray(adaptive), axis=1)))))
    return errors


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=3)
    args = parser.parse_args()
    print(f"{'command':<18} {'cold s':>7} {'warm s':>7}   (median of {args.trials}; cold = a new compilation cache)")
    for name, arguments in COMMANDS.items():
        cold, warm = [], []
        for _ in range(args.trials):
            with tempfile.TemporaryDirectory() as cache:
                cold.append(wall(arguments, cache))
                warm.append(wall(arguments, cache))
        print(f"{name:<18} {statistics.median(cold):>7.2f} {statistics.median(warm):>7.2f}")
    print("\nplan verification, RK4 1,024 steps a segment, against Adaptive(rtol = atol = 1e-12), segment ends:")
    for name, error in verification_error():
        print(f"  {name:<34} {error:.1e} cm")


if __name__ == "__main__":
    main()
