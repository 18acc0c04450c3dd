"""Sweeps in fixed blocks over several devices, and large sweeps streamed in chunks: every
row the same, bit for bit, on 1, 2 or 4 devices (forced host devices, in subprocesses) and
in 2 processes (`jax.distributed`); a chunked sweep equal to a whole one; a million rows in
bounded memory."""

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from command import CACHE, ROOT
from command import run_subprocess as run  # devices and processes are set before JAX starts

from needlejax import runs, scenario

BEVEL = ROOT / "scenarios" / "periodic_bevel.toml"
BREATHING = ROOT / "scenarios" / "3d_breathing.toml"


def _sweep(path, spec, devices, *extra):
    result = run("simulate", path, "--sweep", spec, "--devices", str(devices), "--json", *extra)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


@pytest.mark.slow
@pytest.mark.parametrize(
    "path, spec, counts",
    [(BEVEL, "entry.angle=-1:1:2500", (1, 2, 4)), (BREATHING, "entry.direction.1=-0.3:0.3:301", (1, 4))],
    ids=["planar-2500-rows", "3d-301-rows"],
)
def test_sharded_sweeps_equal_one_device_bitwise(path, spec, counts):
    """Uneven N: the padding to whole blocks on every device never shows, and JSON floats
    print every bit, so equal text is equal arrays. 2,500 rows are 3 blocks on one device, 2
    on each of 2 and 1 on each of 4: how many blocks a device holds changes nothing."""
    outputs = [_sweep(path, spec, devices) for devices in counts]
    assert [o["devices"] for o in outputs] == list(counts)
    first = outputs[0]
    assert first["n"] == int(spec.rsplit(":", 1)[1]) == len(first["real"])
    assert {len(row) for row in first["real"]} == {9 if path == BREATHING else 3}  # 3D: position, tangent, bevel
    for other in outputs[1:]:
        assert other["real"] == first["real"] and other["statuses"] == first["statuses"]
        assert other["summary"] == first["summary"] and other["status_counts"] == first["status_counts"]


def test_more_devices_than_there_are_is_refused():
    flags = "--xla_force_host_platform_device_count=4"
    result = run("simulate", BEVEL, "--sweep", "entry.angle=-1:1:11", "--devices", "64", "--json", XLA_FLAGS=flags)
    assert result.returncode == 2 and "--devices 64" in json.loads(result.stdout)["error"]


@pytest.mark.slow
def test_a_chunked_sweep_equals_a_whole_one(tmp_path):
    """Chunks of 1,024 rows against one call, on a grid larger than the JSON shows: spooled
    to disk, the same rows, the same summary, the same sweep.npz."""
    loaded = scenario.load(BEVEL)
    specs = ["entry.angle=-1:1:101", "tissue.amplitude=0.1:0.3:111"]  # 11,211 rows
    whole = runs.sweep_scenario(loaded, specs)
    chunked = runs.sweep_scenario(loaded, specs, chunk=1024)
    assert whole.result["n"] == 11_211 and whole.result["real"] is None
    assert isinstance(chunked.real, np.memmap) and chunked.spool is not None
    np.testing.assert_array_equal(chunked.real, whole.real)
    np.testing.assert_array_equal(chunked.canonical, whole.canonical)
    np.testing.assert_array_equal(chunked.status, whole.status)
    assert chunked.result["summary"] == whole.result["summary"]
    assert chunked.result["status_counts"] == whole.result["status_counts"]
    chunked.save(tmp_path)
    saved = np.load(tmp_path / "sweep.npz")
    assert set(saved.files) == {"real", "canonical", "status", "entry.angle", "tissue.amplitude"}
    np.testing.assert_array_equal(saved["real"], whole.real)
    grid = np.meshgrid(np.linspace(-1, 1, 101), np.linspace(0.1, 0.3, 111), indexing="ij")
    np.testing.assert_array_equal(saved["tissue.amplitude"], grid[1].reshape(-1))
    assert set(saved["status"]) == {"ok"}


def _peak_memory(rows, out):
    """Peak resident memory (MB) of `simulate --sweep` over `rows` rows, in a fresh process."""
    command = [sys.executable, "-m", "needlejax", "simulate", str(BEVEL), "--sweep", f"entry.angle=-1:1:{rows}",
               "--out", str(out), "--json"]  # fmt: skip
    probe = (
        "import resource, subprocess, sys; r = subprocess.run(sys.argv[1:], capture_output=True);"
        "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_") and k != "EQX_ON_ERROR"}
    env["NEEDLEJAX_CACHE_DIR"] = str(CACHE)
    code, kilobytes = subprocess.run([sys.executable, "-c", probe, *command], capture_output=True, text=True,
                                     env=env, check=True).stdout.split()  # fmt: skip
    assert code == "0"
    return int(kilobytes) / 1024


@pytest.mark.slow
def test_a_million_row_sweep_runs_in_bounded_memory(tmp_path):
    """Its rows alone (real, canonical, angles, status names) are 108 MB; streamed, the peak
    grows by less than that over a 20,000-row sweep's."""
    small = _peak_memory(20_000, tmp_path / "small")
    large = _peak_memory(1_000_000, tmp_path / "large")
    assert large - small < 100, (small, large)
    assert np.load(tmp_path / "large" / "sweep.npz")["real"].shape == (1_000_000, 3)


PLAN = ROOT / "scenarios" / "plan_single_obstacle.toml"


@pytest.mark.slow
def test_a_plan_sweep_gives_the_same_plans_on_any_device_count(tmp_path):
    """Ten seeds × two entry angles: 20 problems, 3 blocks of 8 on one device, 1 on each of
    4. Every row's outcome (plan_sweep.npz) and the best plan are the same."""
    specs = ["--sweep", "planner.seed=0:9:10", "--sweep", "entry.angle=0:0.1:2"]
    outputs, saved = [], []
    for devices in (1, 4):
        out = tmp_path / str(devices)
        result = run("plan", PLAN, *specs, "--devices", str(devices), "--json", "--out", out)
        assert result.returncode == 0, result.stderr
        outputs.append(json.loads(result.stdout))
        saved.append(np.load(out / "plan_sweep.npz"))
        assert (out / "plan_sweep.png").is_file() and (out / "plan_sweep.json").is_file()
    one, four = outputs
    assert [one["devices"], four["devices"]] == [1, 4] and one["n"] == 20
    for key in ("found", "reach_time_quantiles", "best"):
        assert one[key] == four[key]
    for key in ("planner.seed", "entry.angle", "found", "reach_time"):
        np.testing.assert_array_equal(saved[0][key], saved[1][key])
    assert one["found"] == int(saved[0]["found"].sum()) > 0
    assert one["best"]["verified"] and one["best"]["reach_time"] == np.nanmin(saved[0]["reach_time"])


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.slow
def test_two_processes_give_the_single_process_sweep():
    """`jax.distributed` on this machine: 2 processes of 2 CPU devices each, coordinated on
    127.0.0.1 with gloo, run one sweep over all 4 devices; process 0 prints every row, the
    same bit for bit as one process prints. The other prints nothing on standard output."""
    spec = ["--sweep", "entry.angle=-1:1:3001", "--json"]
    port = _free_port()
    processes = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "needlejax",
                "simulate",
                str(BEVEL),
                *spec,
                "--devices",
                "4",
                "--processes",
                "2",
                "--process-id",
                str(index),
                "--coordinator",
                f"127.0.0.1:{port}",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env={**os.environ, "NEEDLEJAX_CACHE_DIR": str(CACHE), "NEEDLEJAX_INITIALIZATION_TIMEOUT": "120"},
        )  # fmt: skip
        for index in (0, 1)
    ]
    deadline = time.monotonic() + 300
    try:
        outputs = [process.communicate(timeout=max(1, deadline - time.monotonic())) for process in processes]
    finally:
        for process in processes:
            process.kill()
    codes = [process.returncode for process in processes]
    assert codes == [0, 0], [err[-2000:] for _, err in outputs]
    assert outputs[1][0] == ""
    distributed = json.loads(outputs[0][0])
    single = _sweep(BEVEL, spec[1], 1)
    assert distributed["devices"] == 4 and single["devices"] == 1
    assert distributed["real"] == single["real"] and distributed["statuses"] == single["statuses"]


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--processes", "2", "--process-id", "0"], "go together"),
        (["--processes", "2", "--process-id", "2", "--coordinator", "127.0.0.1:1"], "0 <= I < P"),
        (["--processes", "2", "--process-id", "0", "--coordinator", "nowhere"], "HOST:PORT"),
        (["--processes", "2", "--process-id", "0", "--coordinator", "127.0.0.1:1", "--devices", "3"], "whole number"),
    ],
)
def test_bad_distributed_arguments_exit_2_before_starting(arguments, message):
    result = run("simulate", BEVEL, "--sweep", "entry.angle=-1:1:3", "--json", *arguments)
    assert result.returncode == 2 and message in json.loads(result.stdout)["error"]
