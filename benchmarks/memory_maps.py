"""A long session's memory maps: compile many different executables in one process and count
the maps (`/proc/self/maps`) as they go, twice, each in a fresh process:

- as a library user would, every executable kept alive by JAX's caches (a new function each
  time, all kept, as a long notebook keeps what its cells define): the count climbs three
  maps an executable (`--program tiny`, which JAX's own bound levels off) or eight
  (`--program solver`, which it does not) towards Linux's 65,530
  (`needlejax/_memory_maps.py` warns once past 40,000);
- through the command's `runs.compiled`, which keeps at most `KEPT` executables and clears
  JAX's caches past `CLEAR_AT` maps: the count stays bounded, and the table shows what the
  bound costs per compilation.

    python benchmarks/memory_maps.py                  # 30,000 executables each (about 1.5 h each)
    python benchmarks/memory_maps.py --count 3000 --clear-at 4000   # quicker, the bound reached
    python benchmarks/memory_maps.py --program solver --count 9000   # diffrax-shaped programs (~40 min each)
"""

import argparse
import json
import subprocess
import sys
import time

CHILD = r"""
import json, sys, time, warnings
import equinox as eqx
import jax
import numpy as np
from needlejax._memory_maps import memory_maps, check_memory_maps, MemoryMapsWarning
from needlejax.runs import _compiled

count, bounded, clear_at = int(sys.argv[1]), sys.argv[2] == "bounded", int(sys.argv[3])
program = sys.argv[4]
_compiled.CLEAR_AT = clear_at

def new_function():
    # A new function each time, kept, as a long notebook keeps what its cells define: JAX
    # bounds the executables it keeps per function (one function over 30,000 shapes levels
    # off near 25,000 maps), not over a session's functions.
    if program == "tiny":
        @eqx.filter_jit
        def bump(x, k):
            return x * 2.0 + k
    else:
        # A solver's shape: a while loop with a runtime check (a host callback), as diffrax's
        # solves are: XLA maps about eight regions for each, against three for a tiny program.
        @eqx.filter_jit
        def bump(x, k):
            def step(carry):
                y, n = carry
                return eqx.error_if(jax.numpy.sin(y) * k, n > 1_000, "diverged"), n + 1

            return jax.lax.while_loop(lambda carry: carry[1] < 10, step, (x, 0))[0]

    return bump

functions = []

# Each row is printed as it comes (a process that dies at the limit keeps what it printed).
warned, start = None, time.perf_counter()
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always", MemoryMapsWarning)
    for i in range(1, count + 1):
        x = np.ones(i, np.float32)  # a new shape too (NumPy's: no JAX program)
        bump = new_function()
        functions.append(bump)
        if bounded:
            executable, _ = _compiled.compiled(bump, x, 1.0)
            executable(x, 1.0)
        else:
            bump(x, 1.0).block_until_ready()
            check_memory_maps()
        if warned is None and caught:
            warned = i
            print(json.dumps({"warned": i}), flush=True)
        if i % max(count // 10, 1) == 0:
            print(json.dumps({"row": (i, memory_maps(), time.perf_counter() - start)}), flush=True)
"""


def run(count: int, mode: str, clear_at: int, program: str) -> dict:
    result = subprocess.run(
        [sys.executable, "-c", CHILD, str(count), mode, str(clear_at), program],
        capture_output=True, text=True, timeout=4 * 3600,
    )  # fmt: skip
    lines = [json.loads(line) for line in result.stdout.splitlines() if line.startswith("{")]
    outcome = {
        "rows": [line["row"] for line in lines if "row" in line],
        "warned": next((line["warned"] for line in lines if "warned" in line), None),
    }
    if result.returncode != 0:  # killed at the limit (or before): the rows it printed stay
        stderr = [line for line in result.stderr.strip().splitlines() if "JAX_TRACEBACK_FILTERING" not in line]
        errors = [line for line in stderr if "Error" in line or "error" in line]
        outcome["error"] = (errors or stderr or [f"exit status {result.returncode}"])[-1]
    return outcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=30_000, help="executables to compile (default 30,000)")
    parser.add_argument("--clear-at", type=int, default=30_000, help="the command's CLEAR_AT (default 30,000)")
    parser.add_argument(
        "--program", choices=("tiny", "solver"), default="tiny",
        help="tiny: one multiply-add; solver: a while loop with a runtime check, as a diffrax solve (default tiny)",
    )  # fmt: skip
    parser.add_argument("--mode", choices=("unbounded", "bounded"), help="only this child (default both)")
    args = parser.parse_args()
    count = args.count
    print(
        f"{count:,} different {args.program} executables in one process (float32, CPU); "
        f"the bound clears at {args.clear_at:,} maps"
    )
    for mode in (args.mode,) if args.mode else ("unbounded", "bounded"):
        start = time.perf_counter()
        outcome = run(count, mode, args.clear_at, args.program)
        label = "kept by JAX (a library session)" if mode == "unbounded" else "runs.compiled (the command's bound)"
        print(f"\n{label}: {time.perf_counter() - start:.0f} s in all; warned at executable {outcome['warned']}")
        if "error" in outcome:
            print(f"  died: {outcome['error']}")
        print(f"  {'compiled':>9} {'memory maps':>12} {'ms / compile':>13}")
        previous_i, previous_s = 0, 0.0
        for i, maps, seconds in outcome["rows"]:
            per = (seconds - previous_s) / (i - previous_i) * 1e3
            print(f"  {i:>9,} {maps if maps is not None else '?':>12} {per:>13.2f}")
            previous_i, previous_s = i, seconds


if __name__ == "__main__":
    main()
