"""What a notebook user waits for: the first call of each of the library's main functions, each
in a fresh process with no persistent compilation cache (what importing needlejax gives),
beside the anchor: `diffrax.diffeqsolve` of the library's own vector field (`Needle.rate`),
called directly with the same segments, saves, tolerances and determinant event (a
`lax.scan` over the segments, as a diffrax user would write it).

For each call it prints the first call's seconds, the second's, the ratio of the first to the
anchor's (the solve's first call, or its first `jax.grad` / `jax.jacfwd` for a derivative),
and the size of the programs the first call hands to XLA: HLO instructions before XLA's
passes, summed over the modules it compiles, and their count (a second process, with
`--xla_dump_to`; the setup's own small modules are left out).

    python benchmarks/first_call.py            # every row (about 3 minutes on two cores)
    python benchmarks/first_call.py simulate   # the rows whose name starts so
    python benchmarks/first_call.py --json out.json
    python benchmarks/first_call.py --cached   # and a next session's, through runs.use_compilation_cache
"""

import argparse
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]

SETUP = r"""
import time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import needlejax as nj

psi2, needle2 = nj.PeriodicStretch(0.2, jnp.pi / 24), nj.Needle(0.0468, 10.0)
controls2, entry2 = nj.controls([(1, 2.0), (-1, 2.0)]), jnp.array([0.0, 30.0, 0.0])
psi3, needle3 = nj.Breathing(1.5, jnp.pi / 2, 10.0), nj.spatial.Needle(0.0468, 1.0)
controls3 = nj.spatial.controls([(0.0, 0.0, 6.0), (jnp.pi / 2, 0.5, 4.0)])
entry3 = nj.spatial.entry_state(jnp.array([-8.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.2]), jnp.array([0.0, 0.0, 1.0]))
space2 = nj.workspace([-2.0, -4.0, 22.0, 14.0], [nj.rectangle([12.5, 7.0], [1.0, 0.5])], nj.rectangle([13.8, 9.2], [0.6, 0.6]))
noise2 = nj.Noise(curvature_sd=0.05, angle_sd=0.02, tissue_sd={"amplitude": 0.1})
"""

# Each row: (name, the anchor it is compared with, the setup of its arguments, the call).
ROWS = [
    ("anchor solve", None, "", "anchor(entry2)"),
    ("anchor grad", None, "", "jax.grad(lambda a: anchor(entry2.at[2].set(a))[0])(0.0)"),
    ("anchor jacfwd", None, "", "jax.jacfwd(lambda e: anchor(e, forward=True))(entry2)"),
    ("simulate 2D", "anchor solve", "", "nj.simulate(psi2, needle2, controls2, entry2)"),
    (
        "simulate 2D grad",
        "anchor grad",
        "",
        "jax.grad(lambda a: nj.simulate_endpoint(psi2, needle2, controls2, entry2.at[2].set(a),"
        " solver=nj.Adaptive()).canonical[0])(0.0)",
    ),
    (
        "simulate 2D jacfwd",
        "anchor jacfwd",
        "",
        "jax.jacfwd(lambda e: nj.simulate_endpoint(psi2, needle2, controls2, e,"
        " solver=nj.Adaptive().for_mode('forward')).canonical)(entry2)",
    ),
    ("simulate 3D", "anchor solve", "", "nj.simulate(psi3, needle3, controls3, entry3)"),
    (
        "aim 2D",
        "anchor solve",
        "base = nj.Insertion(entry=jnp.zeros(3), entry_time=jnp.asarray(0.0), controls=nj.controls([(1, 10.0)]))\n"
        "freedom = nj.Freedom(entry_angle=True, durations=True, angle_range=(-1.0, 0.5))",
        "nj.aim(nj.Identity(), nj.Needle(0.05, 1.0), base, jnp.array([10.0, 5.0]), freedom, starts=8)",
    ),
    (
        "aim 3D",
        "anchor solve",
        "n3 = nj.spatial.Needle(0.0468, 1.0, rotation_time=0.5)\n"
        "c3 = n3.with_pauses(nj.spatial.controls([(0.0, 0.0, 6.0), (1.5, 0.0, 6.0)]), where=[False, True])\n"
        "base = nj.Insertion(nj.spatial.entry_state([-8.0, 0, 0], [1.0, 0, 0], [0, 0, 1.0]), jnp.asarray(0.0), c3)\n"
        "freedom = nj.Freedom(entry_direction=True, rolls=True, durations=True, direction_cone=0.5)",
        "nj.aim(psi3, n3, base, jnp.array([3.0, 1.5, 2.5]), freedom, starts=16)",
    ),
    (
        "p_success 2D",
        "anchor solve",
        "c = nj.controls([(1, 10.0), (-1, 8.0)])",
        "nj.p_success(psi2, nj.Needle(0.0468, 1.0), c, jnp.array([0.0, 0.0, 0.3]), 0.0, space2, noise2, samples=2000)",
    ),
    (
        "smooth_p_success grad",
        "anchor grad",
        "n = nj.Needle(0.0468, 1.0)\nc = nj.controls([(1, 10.0), (-1, 8.0)])\n"
        "schedule = nj.uncertainty.polyline_schedule(n, c)",
        "jax.value_and_grad(lambda a: nj.smooth_p_success(psi2, n, c, jnp.array([0.0, 0.0, a]), 0.0, space2, noise2,"
        " samples=500, schedule=schedule))(0.3)",
    ),
    (
        "robust_plan",
        "anchor solve",
        "from needlejax import scenario\n"
        "case = scenario.load('scenarios/robust_narrow_passage.toml')\n"
        "problem = case.planning_problem()\n"
        "planned = nj.plan(problem, config=case.planner_config())\n"
        "jax.block_until_ready(planned)",
        "nj.robust_plan(planned, problem, case.noise(), goal='along', samples=2000)",
    ),
    (
        "optimize robust_aim",
        "anchor solve",
        "from needlejax import runs, scenario\ncase = scenario.load('scenarios/robust_aim.toml')",
        "runs.optimize_scenario(case)",
    ),
]

ANCHOR = r"""
import diffrax, optimistix as optx

def anchor(entry, forward=False):
    # diffrax on the library's vector field, one solve a segment, as a user would write it.
    def margin(t, y, args, **kwargs):
        return needle2.determinant(psi2, y, t) - 1e-9

    def segment(carry, control):
        q, t = carry
        ts = t + control.duration * jnp.arange(1, 201) / 200
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(lambda s, y, args: needle2.rate(psi2, args, y, s)[0]), diffrax.Tsit5(),
            t, t + control.duration, None, q, args=control, saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-10),
            event=diffrax.Event(margin, optx.Newton(rtol=1e-10, atol=1e-10), direction=False),
            max_steps=65536, throw=False,
            adjoint=diffrax.ForwardMode() if forward else diffrax.RecursiveCheckpointAdjoint(),
        )
        return (sol.ys[-1], sol.ts[-1]), sol.ys

    (q, _), ys = jax.lax.scan(segment, (entry, jnp.asarray(0.0)), controls2)
    return q

anchor = jax.jit(anchor, static_argnames="forward")
"""

CHILD = r"""
import os, sys
if os.environ.get("FIRST_CALL_CACHE"):  # a notebook's opt-in: JAX's persistent cache
    from needlejax import runs
    runs.use_compilation_cache(os.environ["FIRST_CALL_CACHE"])
{setup}
{anchor}
{row_setup}
dump = os.environ.get("FIRST_CALL_DUMP")
before = set(os.listdir(dump)) if dump else set()
start = time.perf_counter()
jax.block_until_ready({call})
first = time.perf_counter() - start
if dump:  # only the modules the first call compiled
    for name in set(os.listdir(dump)) - before:
        os.rename(os.path.join(dump, name), os.path.join(dump, "first-" + name))
start = time.perf_counter()
jax.block_until_ready({call})
second = time.perf_counter() - start
print("RESULT", first, second)
"""


def child_code(row: tuple) -> str:
    _, _, row_setup, call = row
    return CHILD.format(setup=SETUP, anchor=ANCHOR, row_setup=row_setup, call=call)


def run_child(code: str, dump: str | None = None, cache: str | None = None) -> tuple[float, float]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["JAX_PLATFORMS"] = "cpu"
    if cache is not None:  # as notebook 01 opts in: equinox's checks as NaNs, which JAX can cache
        env["FIRST_CALL_CACHE"], env["EQX_ON_ERROR"] = cache, "nan"
    if dump is not None:
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_dump_to={dump}".strip()
        env["FIRST_CALL_DUMP"] = dump
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(result.stderr.strip().splitlines()[-1])
    line = next(line for line in result.stdout.splitlines() if line.startswith("RESULT"))
    first, second = map(float, line.split()[1:])
    return first, second


def instructions(folder: str) -> tuple[int, int]:
    """HLO instructions before XLA's passes, and modules, over the modules the first call compiled."""
    count, modules = 0, 0
    for path in pathlib.Path(folder).glob("first-*.before_optimizations.txt"):
        modules += 1
        count += sum(1 for line in path.read_text().splitlines() if re.match(r"\s+(ROOT )?%?[\w.\-]+ = ", line))
    return count, modules


def measure(row: tuple, cached: bool) -> dict:
    code = child_code(row)
    first, second = run_child(code)
    with tempfile.TemporaryDirectory() as dump:
        run_child(code, dump)
        size, modules = instructions(dump)
    result = {"first": first, "second": second, "instructions": size, "modules": modules}
    if cached:  # one session fills a fresh cache, the next one's first call reads it
        with tempfile.TemporaryDirectory() as cache:
            run_child(code, cache=cache)
            result["next_session"] = run_child(code, cache=cache)[0]
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("only", nargs="*", help="rows whose name starts with one of these (default all)")
    parser.add_argument("--json", help="also write the table to this file")
    parser.add_argument(
        "--cached",
        action="store_true",
        help="also time a second session's first call through runs.use_compilation_cache",
    )
    args = parser.parse_args()
    rows = [row for row in ROWS if not args.only or row[1] is None or any(row[0].startswith(o) for o in args.only)]
    print(f"first calls, each in a fresh process, no persistent cache ({os.cpu_count()} CPUs, float64)")
    columns = f"{'call':24} {'first s':>8} {'second s':>9} {'× anchor':>9} {'HLO instr.':>11} {'modules':>8}"
    print(columns + (f" {'next session s':>15}" if args.cached else ""))
    table = {}
    for row in rows:
        name, anchor = row[0], row[1]
        result = measure(row, args.cached)
        table[name] = result
        ratio = "" if anchor is None else f"{result['first'] / table[anchor]['first']:.2f}"
        print(
            f"{name:24} {result['first']:8.2f} {result['second']:9.3f} {ratio:>9} "
            f"{result['instructions']:11,} {result['modules']:8}"
            + (f" {result['next_session']:15.2f}" if args.cached else ""),
            flush=True,
        )
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(table, indent=2) + "\n")


if __name__ == "__main__":
    main()
