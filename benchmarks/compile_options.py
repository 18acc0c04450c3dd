"""What XLA's elemental emitters trade, program by program: each program of the table lowered
once, then compiled twice in the same process, with XLA's default (the fusion emitters) and
with `needlejax._first_call.COMPILER_OPTIONS`, and each executable run warm (the median of
nine calls, the two ways in turn). The library compiles one needle's top-level rollout the
second way (`docs/rollouts.md`); the `aim` rows show why its starts keep the default.

    python benchmarks/compile_options.py            # every row (about 3 minutes on two cores)
    python benchmarks/compile_options.py aim        # the rows whose name starts so
"""

import argparse
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)  # every compilation a cold one

import jax.numpy as jnp  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax._first_call import COMPILER_OPTIONS  # noqa: E402
from needlejax._optimize import multistart  # noqa: E402
from needlejax._rollout import rollout  # noqa: E402

PSI3 = nj.Breathing(1.5, jnp.pi / 2, 10.0)


def simulate_2d():
    psi, needle = nj.PeriodicStretch(0.2, jnp.pi / 24), nj.Needle(0.0468, 10.0)
    controls, entry = nj.controls([(1, 2.0), (-1, 2.0)]), jnp.array([0.0, 30.0, 0.0])
    return rollout._trajectory, (psi, needle, controls, entry, jnp.asarray(0.0), nj.Adaptive(), jnp.asarray(1e-9))


def simulate_3d():
    needle, controls = nj.spatial.Needle(0.0468, 1.0), nj.spatial.controls([(0.0, 0.0, 6.0), (jnp.pi / 2, 0.5, 4.0)])
    entry = nj.spatial.entry_state(jnp.array([-8.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.2]), jnp.array([0.0, 0.0, 1.0]))
    return rollout._trajectory, (PSI3, needle, controls, entry, jnp.asarray(0.0), nj.Adaptive(), jnp.asarray(1e-9))


def _aim_arguments(aim) -> tuple:
    """The arguments `aim` hands its compiled starts: caught on their way in, not run."""
    caught = []

    class Caught(Exception):
        pass

    def catch(*args):
        caught.append(args)
        raise Caught

    kept = multistart._optimize_insertion
    multistart._optimize_insertion = catch
    try:
        aim()
    except Caught:
        pass
    finally:
        multistart._optimize_insertion = kept
    return _Plain(kept), caught[0]


class _Plain:
    """An `eqx.filter_jit` function as `measure` takes it (`.plain`)."""

    def __init__(self, function):
        self.plain = function


def aim_2d(starts: int):
    def run():
        base = nj.Insertion(entry=jnp.zeros(3), entry_time=jnp.asarray(0.0), controls=nj.controls([(1, 10.0)]))
        freedom = nj.Freedom(entry_angle=True, durations=True, angle_range=(-1.0, 0.5))
        nj.aim(nj.Identity(), nj.Needle(0.05, 1.0), base, jnp.array([10.0, 5.0]), freedom, starts=starts)

    return _aim_arguments(run)


def aim_3d(starts: int):
    def run():
        needle = nj.spatial.Needle(0.0468, 1.0, rotation_time=0.5)
        controls = needle.with_pauses(nj.spatial.controls([(0.0, 0.0, 6.0), (1.5, 0.0, 6.0)]), where=[False, True])
        entry = nj.spatial.entry_state([-8.0, 0, 0], [1.0, 0, 0], [0, 0, 1.0])
        freedom = nj.Freedom(entry_direction=True, rolls=True, durations=True, direction_cone=0.5)
        base = nj.Insertion(entry, jnp.asarray(0.0), controls)
        nj.aim(PSI3, needle, base, jnp.array([3.0, 1.5, 2.5]), freedom, starts=starts)

    return _aim_arguments(run)


ROWS = {
    "simulate 2D": simulate_2d,
    "simulate 3D": simulate_3d,
    "aim 2D, 8 starts": lambda: aim_2d(8),
    "aim 2D, 64 starts": lambda: aim_2d(64),
    "aim 2D, 512 starts": lambda: aim_2d(512),
    "aim 3D, 16 starts": lambda: aim_3d(16),
}


def measure(function, args, rounds: int = 9) -> dict:
    """Compile seconds and the median warm run of each way, the runs interleaved."""
    lowered = function.plain.lower(*args)
    executables, row = {}, {}
    for name, options in (("default", None), ("elemental", COMPILER_OPTIONS)):
        start = time.perf_counter()
        executables[name] = lowered.compile(options)
        row[name] = [time.perf_counter() - start, []]
        jax.block_until_ready(executables[name](*args))
    for _ in range(rounds):
        for name, executable in executables.items():
            start = time.perf_counter()
            jax.block_until_ready(executable(*args))
            row[name][1].append(time.perf_counter() - start)
    return {name: (compile_s, statistics.median(runs)) for name, (compile_s, runs) in row.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rows", nargs="*", help="only the rows whose name starts with one of these")
    args = parser.parse_args()
    print(f"XLA's default against {COMPILER_OPTIONS}, one process, {jax.device_count()} CPU device")
    for options in (None, COMPILER_OPTIONS):  # XLA's one-time start-up, paid by neither row
        jax.jit(lambda x: jnp.sin(x) * 2.0).lower(1.0).compile(options)
    print(f"{'program':<22} {'compile s':>16} {'run ms':>18}")
    print(f"{'':<22} {'default  elem.':>16} {'default   elem.':>18}")
    for name, setup in ROWS.items():
        if args.rows and not any(name.startswith(prefix) for prefix in args.rows):
            continue
        row = measure(*setup())
        (cd, rd), (ce, re_) = row["default"], row["elemental"]
        print(f"{name:<22} {cd:>7.2f} {ce:>7.2f}   {rd * 1e3:>8.1f} {re_ * 1e3:>8.1f}", flush=True)


if __name__ == "__main__":
    main()
