"""The guard: each headline ratio measured in one run and printed next to its target, pass
or fail. Not a test (the machines are noisy): run it before you stop, and read a fail as a
bug to find.

- rollouts: `vmap(simulate_endpoint)` on the fast path against the hand-fused kernel of
  `rollout.py`, 2D (periodic stretch) and 3D (`Breathing`); target <= 1.1x and <= 1.5x;
- the planner: the single-obstacle plan against the frozen serial implementation of
  `baselines.py`, interleaved rounds; target >= 60x;
- the 3D planner: one step of the lung case at rolls = 2 against one planar step
  (`spatial_plan.py`), interleaved rounds; target <= 3x;
- gradients, 2D (periodic stretch) and 3D (`Breathing`), at N = 10⁴, against a forward
  pass: one forward-mode tangent (the entry angle), target <= 3x; the reverse-mode gradient
  of the final tip's x (2D) or z (3D) by the entry angle and the map's amplitude together,
  target <= 5x;
- P(success): `p_success` on the shipped `robust_*.toml` (2D and 3D) against a sweep of as
  many rollouts with as many RK4 steps (`robust.py`); target <= 2x;
- the command: `needlejax plan --json`'s `plan_seconds` (a fresh process) against the
  library's `nj.plan` on the same scenario; target <= 1.2x or within 5 ms;
- Ctrl-C (the full run only): seconds from SIGINT to the exit of a plan of millions of
  samples, signalled once it has worked 5 s of CPU; target <= 3 s, exit 130;
- first calls (`first_call.py`), each in a fresh process with no persistent cache: 2D
  `simulate` against the anchor, diffrax's own solve of the same vector field, target <=
  1.5x; 3D `simulate`, target <= 5 s.

The ratios are of warm programs, so this process keeps its compilations in JAX's persistent
cache (`runs.use_compilation_cache`; `--no-cache` compiles everything): a second run
compiles little. The first-call rows never read it.

    python benchmarks/check.py            # ~4 minutes on two cores
    python benchmarks/check.py --quick    # N = 10⁴, few rounds, two scenarios
"""

import argparse
import contextlib
import io
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

# As the command runs (and before equinox is imported): equinox's runtime checks as NaNs, so
# that the programs holding them can be cached; the rollouts report failures as statuses.
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import first_call  # noqa: E402
import plan  # noqa: E402
import robust  # noqa: E402
import rollout  # noqa: E402
import spatial_plan  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax import runs  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ROWS: list[tuple[str, float, str, bool]] = []


def report(name: str, value: float, target: str, passes: bool, unit: str = "x") -> None:
    ROWS.append((name, value, target, passes))
    print(f"{name:<70} {value:>8.2f}{unit:<1}   {target:<16} {'pass' if passes else 'FAIL'}", flush=True)


def rollouts(sizes, rounds: int) -> None:
    for dimension, kernel, library, target in (
        ("2D", rollout.make_hand_fused, rollout.make_needlejax, 1.1),
        ("3D", rollout.make_hand_fused_spatial, rollout.make_needlejax_spatial, 1.5),
    ):
        rows = {"kernel": kernel(64), "needlejax": library(64)}
        for n in sizes:
            _, ratio = rollout.interleaved(rows, jnp.linspace(-1.0, 1.0, n), rounds)
            value = ratio["needlejax"]
            report(f"rollouts {dimension}, N = {n:,}: time / hand-fused kernel", value, f"<= {target}", value <= target)


def planner(rounds: int) -> None:
    ratios, _, _, same = plan.serial_rounds(rounds)
    value = statistics.median(ratios)
    report("planner, single obstacle: serial time / needlejax time", value, ">= 60 (same tree)", value >= 60 and same)


def spatial_planner(rounds: int) -> None:
    with contextlib.redirect_stdout(io.StringIO()):  # its own table: the ratio alone here
        ratios = spatial_plan.steps(rounds)
    report("planner 3D, one step at rolls = 2: 3D lung / 2D single obstacle", ratios[2], "<= 3", ratios[2] <= 3)


def success(n: int, rounds: int) -> None:
    for name, path in robust.SCENARIOS.items():
        value = robust.in_process(path, n, rounds)
        report(f"P(success) {name}, N = {n:,}: p_success / a sweep of as many rollouts", value, "<= 2", value <= 2)


def _final_planar(angles, amplitude):
    """The final real x of insertions from (0, 30) at `angles`, periodic stretch of `amplitude`."""
    needle, controls = nj.Needle(0.0468, 10.0), nj.controls([(1, 2.0), (-1, 2.0)])
    psi = nj.PeriodicStretch(amplitude, 2.0)
    entries = jnp.stack([jnp.zeros_like(angles), jnp.full_like(angles, 30.0), angles], axis=1)
    return jax.vmap(lambda q: nj.simulate_endpoint(psi, needle, controls, q).real[0])(entries)


def _final_spatial(elevations, amplitude):
    """The final real z of `rollout.py`'s 3D case at `elevations`, breathing of `amplitude`."""
    _, needle, controls = rollout._spatial_problem()
    psi = nj.Breathing(amplitude, rollout.B_OMEGA, rollout.B_WIDTH)
    entries = rollout.breathing_entries(elevations)
    return jax.vmap(lambda q: nj.simulate_endpoint(psi, needle, controls, q).real[2])(entries)


def gradients(n: int, repeat: int) -> None:
    for dimension, final, amplitude in (("2D", _final_planar, 0.2), ("3D", _final_spatial, rollout.B_AMPLITUDE)):
        amplitude = jnp.asarray(amplitude)
        forward = jax.jit(final)
        tangent = jax.jit(lambda a, f=final, m=amplitude: jax.jvp(lambda b: f(b, m), (a,), (jnp.ones_like(a),))[1])
        reverse = jax.jit(jax.grad(lambda a, m, f=final: jnp.sum(f(a, m)), argnums=(0, 1)))
        rows = {
            "forward": lambda a, f=forward, m=amplitude: f(a, m),
            "tangent": tangent,
            "reverse": lambda a, f=reverse, m=amplitude: f(a, m),
        }
        _, ratio = rollout.interleaved(rows, jnp.linspace(-0.5, 0.5, n), repeat)
        name = f"gradients {dimension}, N = {n:,}"
        report(f"{name}: forward mode (one tangent) / forward pass", ratio["tangent"], "<= 3", ratio["tangent"] <= 3)
        report(f"{name}: reverse (angle + amplitude) / forward pass", ratio["reverse"], "<= 5", ratio["reverse"] <= 5)


def command(repeat: int, paths) -> None:
    for name, command_s, library_s in plan.command_rows(repeat, paths):
        value = command_s / library_s
        passes = plan.command_passes(command_s, library_s)
        report(f"command / library, {name} ({(command_s - library_s) * 1e3:+.1f} ms)", value, "<= 1.2 or +5 ms", passes)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def interrupt() -> None:
    path = ROOT / "scenarios" / "plan_complex_obstacle_found.toml"
    arguments = ["plan", str(path), "--set", "planner.iterations=3000000", "--set", 'planner.stop="budget"', "--json"]
    process = subprocess.Popen(
        [sys.executable, "-m", "needlejax", *arguments], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    while process.poll() is None and _cpu_seconds(process.pid) < 5:
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    start = time.perf_counter()
    process.communicate(timeout=120)
    seconds = time.perf_counter() - start
    report(
        "Ctrl-C during a long plan: seconds to exit",
        seconds,
        "<= 3 (exit 130)",
        seconds <= 3 and process.returncode == 130,
    )


def first_calls() -> None:
    rows = {row[0]: row for row in first_call.ROWS}
    given = os.environ.pop("EQX_ON_ERROR")  # a new user's process: equinox's checks as they come
    try:
        anchor, planar, spatial = (
            first_call.run_child(first_call.child_code(rows[name]))[0]
            for name in ("anchor solve", "simulate 2D", "simulate 3D")
        )
    finally:
        os.environ["EQX_ON_ERROR"] = given
    report(
        f"first call, simulate 2D ({planar:.1f} s) / diffrax's solve ({anchor:.1f} s)",
        planar / anchor, "<= 1.5", planar / anchor <= 1.5,
    )  # fmt: skip
    report("first call, simulate 3D", spatial, "<= 5 s", spatial <= 5, unit="s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small N, few rounds, two scenarios")
    parser.add_argument("--no-cache", action="store_true", help="compile everything (no persistent cache)")
    args = parser.parse_args()
    start = time.perf_counter()
    if not args.no_cache:
        runs.use_compilation_cache()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, float64{' (quick)' if args.quick else ''}")
    print(f"{'ratio':<70} {'measured':>9}   {'target':<16} result")
    if args.quick:
        scenarios = [
            ROOT / "scenarios" / f"{name}.toml" for name in ("plan_single_obstacle", "plan_complex_obstacle_found")
        ]
        rollouts([10_000], 3)
        planner(3)
        spatial_planner(9)
        gradients(10_000, 3)
        success(10_240, 3)
        command(1, scenarios)
        first_calls()
    else:
        rollouts([10_000, 100_000], 5)
        planner(7)
        spatial_planner(21)
        gradients(10_000, 7)
        success(10_240, 5)
        command(3, None)
        interrupt()
        first_calls()
    failed = [name for name, _, _, passes in ROWS if not passes]
    print(f"{len(ROWS) - len(failed)}/{len(ROWS)} pass in {time.perf_counter() - start:.0f} s")
    if failed:
        print("failing: " + "; ".join(failed))


if __name__ == "__main__":
    main()
