"""The Python API refuses bad input as the command line does: one `InputError` naming the
argument, before anything compiles; what only shows under `jit` is a status, never an ok NaN;
the command exits 2 on it, and 130 on Ctrl-C with nothing left behind."""

import os
import signal
import subprocess
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from command import COMMAND, ROOT, run, run_json
from hypothesis import given, settings
from hypothesis import strategies as st

import needlejax as nj
import needlejax._planning.rrt

PSI = nj.PeriodicStretch(0.2, 2.0)
NEEDLE = nj.Needle(0.0468, 1.0)
CTRL = nj.controls([(1, 2.0)])
ENTRY = jnp.array([0.0, 0.0, 0.3])
BEVEL = ROOT / "scenarios" / "periodic_bevel.toml"
SPACE = nj.workspace([0, -20, 30, 40], [], nj.rectangle([14, 30], [2, 2]))


def refused(argument, call):
    with pytest.raises(nj.InputError, match=f"^{argument}: expected") as caught:
        call()
    assert isinstance(caught.value, ValueError) and "\n" not in str(caught.value)
    return str(caught.value)


# --- what used to give a wrong answer with status ok ------------------------------------------


@pytest.mark.parametrize(
    "argument, call",
    [
        ("FixedStep.steps", lambda: nj.FixedStep(0)),
        ("FixedStep.steps", lambda: nj.FixedStep(2.5)),
        ("Adaptive.rtol", lambda: nj.Adaptive(rtol=-1.0)),
        ("Adaptive.saves", lambda: nj.Adaptive(saves=0)),
        ("Needle.speed", lambda: nj.Needle(0.05, 0.0)),
        ("Needle.curvature", lambda: nj.Needle(float("nan"), 1.0)),
        ("Needle.rotation_time", lambda: nj.Needle(0.05, 1.0, rotation_time=-1.0)),
        ("Needle.speed", lambda: nj.spatial.Needle(0.05, -1.0)),
        ("PlannerConfig.iterations", lambda: nj.PlannerConfig(iterations=2**31)),
        ("PlannerConfig.batch", lambda: nj.PlannerConfig(iterations=10, batch=11)),
        ("PlannerConfig.capacity", lambda: nj.PlannerConfig(capacity=0)),
        ("Freedom.angle_range", lambda: nj.Freedom(entry_angle=True, angle_range=(1.0, -1.0))),
        ("Freedom.time_range", lambda: nj.Freedom(entry_time=True, time_range=(0.0, float("inf")))),
        ("workspace.bounds", lambda: nj.workspace([1, 0, 0, 1], [], nj.rectangle([0.5, 0.5], [0.1, 0.1]))),
        ("workspace.obstacles.0", lambda: nj.workspace([0, 0, 9, 9], [[[0, 0], [2, 2], [2, 0], [0, 2]]], nj.rectangle([5, 5], [1, 1]))),
        ("workspace.target", lambda: nj.workspace([0, 0, 9, 9], [], nj.rectangle([20, 5], [1, 1]))),
        ("workspace.target", lambda: nj.workspace([0, 0, 9, 9], [nj.rectangle([5, 5], [3, 3])], nj.rectangle([5, 5], [1, 1]))),
        ("rectangle: half_size", lambda: nj.workspace([0, 0, 9, 9], [], nj.rectangle([5, 5], [-1, 1]))),
        ("simulate_endpoint: controls.duration", lambda: nj.simulate_endpoint(PSI, NEEDLE, nj.controls([(1, -2.0)]), ENTRY)),
        ("simulate_endpoint: controls.bevel", lambda: nj.simulate_endpoint(PSI, NEEDLE, nj.controls([(2, 2.0)]), ENTRY)),
        ("simulate_endpoint: controls.bevel", lambda: nj.simulate_endpoint(PSI, NEEDLE, nj.controls([(0.5, 2.0)]), ENTRY)),
        ("simulate_path: entry", lambda: nj.simulate_path(PSI, NEEDLE, CTRL, jnp.array([0.0, jnp.nan, 0.0]))),
        ("simulate_path: entry", lambda: nj.simulate_path(PSI, NEEDLE, CTRL, jnp.zeros(2))),
        ("simulate_path: entry", lambda: nj.simulate_path(PSI, nj.spatial.Needle(0.05, 1.0), nj.spatial.controls([(0, 0, 1.0)]), ENTRY)),
        ("simulate_path: psi", lambda: nj.simulate_path(lambda p, t: p[:1], NEEDLE, CTRL, ENTRY)),
        ("simulate_path: controls", lambda: nj.simulate_path(PSI, NEEDLE, nj.spatial.controls([(0, 0, 1.0)]), ENTRY)),
        ("simulate_path: t0", lambda: nj.simulate_path(PSI, NEEDLE, CTRL, ENTRY, float("nan"))),
        ("simulate: min_determinant", lambda: nj.simulate(PSI, NEEDLE, CTRL, ENTRY, min_determinant=float("nan"))),
        ("PlanningProblem.entry", lambda: nj.PlanningProblem(PSI, NEEDLE, jnp.array([0.0, jnp.inf, 0.0]), SPACE)),
        ("PlanningProblem.entry_time", lambda: nj.PlanningProblem(PSI, NEEDLE, ENTRY, SPACE, entry_time=jnp.nan)),
        ("PlanningProblem.segment_times", lambda: nj.PlanningProblem(PSI, NEEDLE, ENTRY, SPACE, segment_times=[4.0, 0.0])),
        ("PlanningProblem.goal_bias", lambda: nj.PlanningProblem(PSI, NEEDLE, ENTRY, SPACE, goal_bias=1.5)),
        ("PlanningProblem.clearance", lambda: nj.PlanningProblem(PSI, NEEDLE, ENTRY, SPACE, clearance=-0.1)),
        ("PlanningProblem.needle", lambda: nj.PlanningProblem(PSI, "needle", ENTRY, SPACE)),
    ],
)  # fmt: skip
def test_bad_input_is_refused_by_name(argument, call):
    refused(argument, call)


def test_an_integer_entry_is_a_float_entry():
    """`jacfwd requires real-valued inputs` no more: integers are converted."""
    ints = nj.simulate_endpoint(PSI, NEEDLE, CTRL, jnp.array([0, 0, 0]))
    floats = nj.simulate_endpoint(PSI, NEEDLE, CTRL, jnp.zeros(3))
    np.testing.assert_array_equal(ints.real, floats.real)
    assert int(ints.status) == nj.Status.ok


def test_optimize_insertion_refuses_no_starts():
    base = nj.Insertion(entry=jnp.zeros(3), entry_time=jnp.asarray(0.0), controls=nj.controls([(1, 10.0)]))
    freedom, objective = nj.Freedom(entry_angle=True), nj.Objective(center=jnp.array([10.0, 5.0]))
    for name in ("starts", "steps"):
        refused(f"optimize_insertion: {name}", lambda n=name: nj.optimize_insertion(
            nj.Identity(), NEEDLE, base, objective, freedom, **{n: 0}))  # fmt: skip


def test_nan_under_jit_is_the_status_nonfinite():
    """A traced NaN entry, or a map that returns NaN, ends as `nonfinite`, never as ok (and
    a NaN map is not called singular)."""
    import jax

    traced = jax.jit(lambda e: nj.simulate_endpoint(PSI, NEEDLE, CTRL, e).status)(jnp.array([0.0, jnp.nan, 0.0]))
    assert int(traced) == nj.Status.nonfinite
    nan_map = nj.simulate_endpoint(lambda p, t: p * jnp.nan, NEEDLE, CTRL, ENTRY)
    assert int(nan_map.status) == nj.Status.nonfinite
    fine = nj.simulate_endpoint(PSI, NEEDLE, CTRL, ENTRY)
    assert int(fine.status) == nj.Status.ok


@settings(max_examples=40, deadline=None)
@given(
    field=st.sampled_from(["iterations", "batch", "steps", "capacity"]),
    value=st.one_of(st.integers(max_value=0), st.integers(min_value=2**31), st.floats(allow_nan=True), st.booleans()),
)
def test_random_bad_counts_name_their_field(field, value):
    with pytest.raises(nj.InputError, match=f"PlannerConfig.{field}"):
        nj.PlannerConfig(**{field: value})


@settings(max_examples=40, deadline=None)
@given(
    iterations=st.integers(1, 2**30),
    steps=st.integers(1, 64),
    speed=st.floats(1e-6, 1e3),
    curvature=st.floats(-10, 10),
    rotation_time=st.floats(0, 100),
)
def test_random_good_settings_are_accepted(iterations, steps, speed, curvature, rotation_time):
    """Accepted, and kept as given."""
    config = nj.PlannerConfig(iterations=iterations, batch=min(iterations, 8), steps=steps)
    assert (config.iterations, config.batch, config.steps) == (iterations, min(iterations, 8), steps)
    assert nj.FixedStep(steps).steps == steps
    for model in (nj.Needle, nj.spatial.Needle):
        needle = model(curvature, speed, rotation_time=rotation_time)
        assert (float(needle.curvature), float(needle.speed), float(needle.rotation_time)) == (
            curvature, speed, rotation_time,
        )  # fmt: skip


@settings(max_examples=30, deadline=None)
@given(speed=st.one_of(st.floats(max_value=0.0), st.just(float("nan")), st.just(float("inf"))))
def test_random_bad_speeds_name_the_field(speed):
    with pytest.raises(nj.InputError, match="Needle.speed"):
        nj.Needle(0.05, speed)


# --- the command line ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "path, change, key",
    [
        (ROOT / "scenarios" / "plan_single_obstacle.toml", "planner.iterations=2147483648", "planner.iterations"),
        (ROOT / "scenarios" / "plan_single_obstacle.toml", "planner.batch=500", "planner.batch"),
        (
            ROOT / "scenarios" / "plan_single_obstacle.toml",
            "target.center=[13.0, 17.0]",
            "target",
        ),  # inside the obstacle
    ],
)
@pytest.mark.slow
def test_the_command_refuses_what_the_api_refuses(path, change, key):
    """As a user meets it: a subprocess, its exit status and its one line."""
    result, output = run_json("plan", path, "--set", change, in_subprocess=True)
    assert result.returncode == 2 and key in output["error"] and "Traceback" not in result.stderr


@pytest.mark.slow
def test_setting_segment_times_replaces_segment_time():
    """`--set planner.segment_times=[...]` on a file that sets `segment_time`."""
    path = ROOT / "scenarios" / "plan_single_obstacle.toml"
    result, output = run_json("plan", path, "--set", "planner.segment_times=[2.0, 4.0]")
    assert result.returncode == 0, result.stderr
    assert {duration for _, duration in output["controls"]} <= {2.0, 4.0}


@pytest.mark.slow
def test_a_map_module_that_raises_on_import_is_one_line(tmp_path):
    (tmp_path / "raising_map.py").write_text("raise RuntimeError('broken on purpose')\n")
    scenario = tmp_path / "s.toml"
    scenario.write_text(BEVEL.read_text().replace('map = "periodic_stretch"', 'map = "raising_map:make"'))
    result, output = run_json("simulate", scenario, in_subprocess=True)
    assert result.returncode == 2 and "RuntimeError: broken on purpose" in output["error"]
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_a_map_that_returns_nan_is_reported_as_nan(tmp_path):
    (tmp_path / "nan_map.py").write_text("def make():\n    return lambda p, t: p * float('nan')\n")
    scenario = tmp_path / "s.toml"
    text = BEVEL.read_text().replace('map = "periodic_stretch"', 'map = "nan_map:make"')
    scenario.write_text("\n".join(line for line in text.splitlines() if not line.startswith(("amplitude", "omega"))))
    result, output = run_json("simulate", scenario)
    assert result.returncode == 2 and output["status"] == "nonfinite" and "NaN" in output["error"]


@pytest.mark.slow
def test_ctrl_c_ends_a_sweep_cleanly(tmp_path):
    """SIGINT during a spooled sweep: exit 130, one line, no traceback, no spool folder left
    and nothing in `--out`."""
    spool = tmp_path / "tmp"
    spool.mkdir()
    out = tmp_path / "out"
    env = {**os.environ, "TMPDIR": str(spool), "PYTHONPATH": str(Path(__file__).parent)}
    process = subprocess.Popen(
        [*COMMAND, "simulate", str(BEVEL), "--sweep", "entry.angle=-1:1:5000000", "--out", str(out), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip

    def spooled() -> bool:  # rows written past the files' headers: mid-sweep
        return any(f.stat().st_size > 4096 for f in spool.glob("needlejax-sweep-*/*.npy"))

    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None and not spooled():
        time.sleep(0.05)  # polling, not a race: the signal waits for the condition
    assert spooled(), "the sweep never spooled a row"
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "needlejax: interrupted" and "Traceback" not in stderr
    # Nothing left behind: the spool folder is empty, and the test's own folder holds it alone.
    assert not any(spool.iterdir()) and sorted(p.name for p in tmp_path.iterdir()) == ["tmp"]


def _cpu_seconds(pid: int) -> float:
    """The CPU time a process has used, s (Linux's /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.slow
def test_ctrl_c_ends_a_long_plan_at_once(tmp_path):
    """SIGINT while a plan of millions of samples runs (or compiles) in XLA: the command
    ends within a few seconds, not at the plan's end, with exit 130 and one line (no
    traceback, no crash of the abandoned computation at exit)."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    # Planned to its budget, this tree grows to 85,899 nodes (7 s of planning, 35 s with the
    # compilation of each capacity it grows into): the signal lands in one or the other.
    path = ROOT / "scenarios" / "plan_complex_obstacle_found.toml"
    process = subprocess.Popen(
        [*COMMAND, "plan", str(path), "--set", "planner.iterations=3000000", "--set", 'planner.stop="budget"',
         "--out", str(tmp_path / "out")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    # Signalled once it has worked 5 s of CPU (JAX imported, compiling or planning), not after
    # a wall-clock sleep that a busy machine can spend before the import. How fast it then
    # ends is a measurement: `benchmarks/check.py` times it.
    while process.poll() is None and _cpu_seconds(process.pid) < 5:
        time.sleep(0.05)
    assert process.poll() is None, "the plan ended before the signal"
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)  # not at the plan's end, minutes away
    assert process.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "needlejax: interrupted" and "Traceback" not in stderr
    assert not (tmp_path / "out").exists()


def test_a_file_with_both_segment_keys_is_refused(tmp_path):
    """`--set` replaces one exclusive key by the other; a file that writes both is a mistake."""
    from needlejax.scenario import ScenarioError, load

    path = tmp_path / "both.toml"
    text = (ROOT / "scenarios" / "plan_single_obstacle.toml").read_text()
    path.write_text(text.replace("[planner]\n", "[planner]\nsegment_times = [2.0, 4.0]\n"))
    with pytest.raises(ScenarioError, match="either segment_time or segment_times, not both"):
        load(path)


def test_settings_that_cannot_fit_in_memory_are_refused_before_allocating(monkeypatch):
    """A capacity, batch or starts × steps whose arrays exceed the machine's memory: one
    `InputError` saying how much, at once (not `RESOURCE_EXHAUSTED` after a compile)."""
    from needlejax._errors import available_memory

    assert available_memory() is not None and available_memory() < 2**30 * 400
    space = nj.workspace([0, -20, 30, 40], [[[4, 12], [14, 12], [14, 16], [4, 16]]], nj.rectangle([14, 30], [2, 2]))
    problem = nj.PlanningProblem(tissue=PSI, needle=NEEDLE, entry=ENTRY, workspace=space)
    built = []  # the node arrays are made by `_begin`: refused before it, nothing was allocated
    rrt = needlejax._planning.rrt
    begin = rrt._begin
    monkeypatch.setattr(rrt, "_begin", lambda *args: built.append(args) or begin(*args))
    message = refused(
        "PlannerConfig.capacity and batch", lambda: nj.plan(problem, config=nj.PlannerConfig(capacity=2**30))
    )
    assert "GB available" in message and built == []
    base = nj.Insertion(entry=jnp.zeros(3), entry_time=jnp.asarray(0.0), controls=nj.controls([(1, 10.0)]))
    freedom, objective = nj.Freedom(entry_angle=True), nj.Objective(center=jnp.array([10.0, 5.0]))
    refused("optimize_insertion: starts and steps", lambda: nj.optimize_insertion(
        nj.Identity(), NEEDLE, base, objective, freedom, starts=2**20, steps=2**20))  # fmt: skip
    result, output = run_json(
        "plan", ROOT / "scenarios" / "plan_single_obstacle.toml", "--set", "planner.capacity=1073741824"
    )
    assert result.returncode == 2 and "GB available" in output["error"]


def test_an_interrupt_whose_exception_was_lost_still_ends_the_command(monkeypatch, tmp_path):
    """Ctrl-C raised inside a garbage-collection callback is printed and lost by Python; the
    flag the command's handler sets is checked at every wait, and before `--out` is filled:
    the run ends as interrupted, with nothing written."""
    import threading

    from needlejax.runs import _interrupts, _io

    flag = threading.Event()
    flag.set()  # as the handler leaves it
    monkeypatch.setattr(_interrupts, "_INTERRUPTED", flag)
    with pytest.raises(KeyboardInterrupt):
        _io.interruptible(lambda: 1)  # the work finished; the interrupt still counts
    result = run("simulate", BEVEL, "--out", tmp_path / "out")
    assert result.returncode == 130 and result.stderr.strip().splitlines()[-1] == "needlejax: interrupted"
    assert not (tmp_path / "out").exists()
