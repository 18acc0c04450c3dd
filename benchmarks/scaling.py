"""Sweeps at scale, through the command as users run it (`needlejax simulate --sweep`,
`needlejax plan --sweep`), each configuration in a fresh process:

- rollouts per second against the sweep's size, 10³ … 10⁷ rows, with each run's peak
  resident memory and the memory a million more rows cost;
- rollouts and plans per second against the device count: 1, 2 and 4 forced host devices
  in one process, and 2 processes × 2 devices (`jax.distributed` on 127.0.0.1);
- the scaling efficiency, throughput(N devices) / (N × throughput(1 device)).

    python benchmarks/scaling.py                 # up to 10⁷ rows (about 3 minutes here)
    python benchmarks/scaling.py --largest 1e6   # quicker

Throughput is the result's `seconds` (the compiled calls, with their transfers, without
compilation); wall time adds starting Python, importing JAX, compiling (from the persistent
cache after the first run) and, for 10⁴ rows and more, writing `sweep.npz`.

Forced host devices are not more hardware: on CPU, XLA already spreads one device's work
over every core, and N host devices share the same cores. So on this 2-core machine more
devices cannot run faster; what the device table measures is the cost of sharding (the
padding to whole blocks on every device, and the gathering across processes), which is what
a run on N real accelerators or hosts pays on top of its N-fold hardware.
"""

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEVEL = ROOT / "scenarios" / "periodic_bevel.toml"
PLAN = ROOT / "scenarios" / "plan_single_obstacle.toml"
PROBE = (
    "import resource, subprocess, sys; r = subprocess.run(sys.argv[1:], capture_output=True, text=True);"
    "sys.stderr.write(r.stderr[-3000:] if r.returncode else '');"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); print(r.stdout)"
)


def command(arguments, env=None) -> tuple[dict, float]:
    """The command's JSON result and its peak resident memory, MB."""
    probe = subprocess.run(
        [sys.executable, "-c", PROBE, sys.executable, "-m", "needlejax", *map(str, arguments), "--json"],
        capture_output=True, text=True, check=True, env={**os.environ, **(env or {})},
    )  # fmt: skip
    kilobytes, output = probe.stdout.split("\n", 1)
    return json.loads(output), int(kilobytes) / 1024


def processes(arguments, count: int = 2) -> dict:
    """The command in `count` processes over 127.0.0.1; process 0's result."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    running = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "needlejax",
                *map(str, arguments),
                "--json",
                "--processes",
                str(count),
                "--process-id",
                str(index),
                "--coordinator",
                f"127.0.0.1:{port}",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for index in range(count)
    ]
    outputs = [process.communicate(timeout=1800) for process in running]
    if any(process.returncode for process in running):
        raise RuntimeError(outputs[0][1][-3000:])
    return json.loads(outputs[0][0])


def by_size(largest: int) -> None:
    print("## simulate --sweep against its size (periodic_bevel.toml, fast path, 1 device)\n")
    print("| rows | rollouts/s | seconds | peak memory | written |")
    print("|---|---|---|---|---|")
    peaks = {}
    size = 1000
    while size <= largest:
        with tempfile.TemporaryDirectory() as out:
            extra = ["--out", out] if size > 10_000 else []
            result, peak = command(["simulate", BEVEL, "--sweep", f"entry.angle=-1:1:{size}", "--devices", 1, *extra])
            written = sum(f.stat().st_size for f in Path(out).glob("*")) / 1e6 if extra else 0
        peaks[size] = peak
        print(
            f"| {size:,} | {size / result['seconds']:,.0f} | {result['seconds']:.2f} | {peak:.0f} MB | "
            f"{f'{written:,.0f} MB sweep.npz' if written else 'JSON'} |",
            flush=True,
        )
        size *= 10
    # From a million rows on, every call has the same chunk of rows: what grows is the sweep.
    sizes = sorted(s for s in peaks if s >= 1_000_000) or sorted(s for s in peaks if s >= 100_000)
    if len(sizes) >= 2:
        low, high = sizes[0], sizes[-1]
        per_million = (peaks[high] - peaks[low]) / ((high - low) / 1e6)
        print(f"\nmemory per million more rows ({low:,} → {high:,}): {per_million:.1f} MB")
        row = 8 * 3 + 8 * 3 + 8 + 1  # real, canonical, the angle (float64) and a one-byte status code
        print(f"(the rows themselves, on disk: {row} MB a million; none of them stays in memory)\n")


def by_devices(rows: int, plans: int) -> None:
    simulate = ["simulate", BEVEL, "--sweep", f"entry.angle=-1:1:{rows}"]
    plan = ["plan", PLAN, "--sweep", f"planner.seed=0:{plans - 1}:{plans}"]
    print(f"## against the device count ({rows:,} rollouts; {plans} plans of plan_single_obstacle.toml)\n")
    print("| devices | rollouts/s | efficiency | plans/s | efficiency |")
    print("|---|---|---|---|---|")
    base = None
    for label, devices in (("1", 1), ("2 host devices", 2), ("4 host devices", 4), ("2 processes × 2", None)):
        with tempfile.TemporaryDirectory() as out:
            if devices is None:
                sim = processes([*simulate, "--devices", 4, "--out", out])
                planned = processes([*plan, "--devices", 4])
                count = 4
            else:
                sim, _ = command([*simulate, "--devices", devices, "--out", out])
                planned, _ = command([*plan, "--devices", devices])
                count = devices
        throughput = rows / sim["seconds"], plans / planned["seconds"]
        base = base or throughput
        efficiency = [t / (count * b) for t, b in zip(throughput, base, strict=True)]
        print(
            f"| {label} | {throughput[0]:,.0f} | {efficiency[0]:.2f} | {throughput[1]:,.0f} | {efficiency[1]:.2f} |",
            flush=True,
        )
    print("\nefficiency = throughput / (devices × one device's): 1 is perfect scaling on N real devices; here")
    print("the N host devices share 2 cores, so 2/N is what the hardware allows at best.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--largest", type=float, default=1e7, help="the largest sweep, rows (a power of 10)")
    parser.add_argument("--rows", type=int, default=1_000_000, help="rollouts in the device table")
    parser.add_argument("--plans", type=int, default=256, help="plans in the device table")
    args = parser.parse_args()
    by_size(int(args.largest))
    by_devices(args.rows, args.plans)


if __name__ == "__main__":
    main()
