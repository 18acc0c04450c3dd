"""The `needlejax` command as a user runs it: a subprocess on files."""

import importlib.metadata
import json
import math
import subprocess
import sys

import jax
import numpy as np
import pytest
from command import ROOT, run_json, run_subprocess
from thesis import CHAPTER_4

import needlejax as nj
from needlejax.scenario import load

SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))


SIMULATE = [p for p in SCENARIOS if "insertion" in load(p).data]
PLAN = [p for p in SCENARIOS if p.stem in CHAPTER_4]  # the optimize_* files have tests of their own


@pytest.mark.slow
@pytest.mark.parametrize("path", SIMULATE, ids=[p.stem for p in SIMULATE])
def test_every_shipped_scenario_simulates(path):
    result, output = run_json("simulate", path)
    assert result.returncode == 0, result.stderr
    assert output["status"] == "ok"
    scenario = load(path)
    segments = scenario.data["insertion"]["segments"]
    duration = sum(s["duration"] for s in segments)
    if scenario.dimension == 3:  # docs/cli.md's 3D result; a roll pauses rotation_time·|φ|/π
        pauses = scenario.data["needle"]["rotation_time"] * sum(abs(s["roll"]) for s in segments) / math.pi
        for space in ("canonical", "real"):
            assert set(output[space]) == {"position", "tangent", "bevel"}
            tangent, bevel = (np.asarray(output[space][k]) for k in ("tangent", "bevel"))
            assert np.linalg.norm(tangent) == pytest.approx(1) and np.linalg.norm(bevel) == pytest.approx(1)
            assert abs(tangent @ bevel) < 1e-9
    else:
        pauses = 0.0
        assert len(output["canonical"]) == 3 and len(output["real"]) == 3
    assert output["t"] == pytest.approx(scenario.data["entry"]["time"] + duration + pauses)
    if scenario.data["tissue"]["map"] in ("identity", "scale", "identity3", "scale3"):  # a static tissue: L = v t
        assert output["insertion_length"] == pytest.approx(scenario.data["needle"]["speed"] * duration)


@pytest.mark.slow
def test_the_planar_3d_scenario_ends_where_the_planar_one_does():
    three = run_json("simulate", ROOT / "scenarios" / "3d_planar_periodic.toml")[1]
    two = run_json("simulate", ROOT / "scenarios" / "periodic_bevel.toml")[1]
    for space in ("canonical", "real"):
        np.testing.assert_allclose(three[space]["position"], [*two[space][:2], 0.0], atol=1e-8)
        tangent = three[space]["tangent"]
        assert math.atan2(tangent[1], tangent[0]) == pytest.approx(two[space][2], abs=1e-9)
    assert three["insertion_length"] == pytest.approx(two["insertion_length"], rel=1e-9)


@pytest.mark.slow
def test_3d_grad_names_list_items():
    """--grad entry.direction.1 against central differences of the command's own results
    (docs/cli.md, 3D scenarios; a 3D sweep is in tests/test_scaling.py)."""
    path, key, h = ROOT / "scenarios" / "3d_breathing.toml", "entry.direction.1", 1e-4
    fixed = ("--set", 'solver.method="fixed"')  # the fast path: the command's gradient, compiled quicker
    result, output = run_json("simulate", path, *fixed, "--grad", key, "--grad", "insertion.segments.1.roll")
    assert result.returncode == 0, result.stderr
    grad = output["grad"][key]["real"]
    assert set(grad) == {"position", "tangent"}
    ends = [run_json("simulate", path, *fixed, "--set", f"{key}={v}")[1]["real"]["position"] for v in (h, -h)]
    central = (np.asarray(ends[0]) - np.asarray(ends[1])) / (2 * h)
    np.testing.assert_allclose(grad["position"], central, rtol=1e-5, atol=1e-6)


@pytest.mark.filterwarnings("ignore::needlejax.uncertainty.NoiselessWarning")  # zero noise on purpose
@pytest.mark.slow
@pytest.mark.parametrize("path", PLAN, ids=[p.stem for p in PLAN])
def test_every_shipped_scenario_plans(path):
    """The thesis's outcome for each Chapter 4 experiment, and every plan verified."""
    result, output = run_json("plan", path)
    assert result.returncode == 0, result.stderr
    found = CHAPTER_4[path.stem][2]
    assert output["status"] == ("found" if found else "not_found")
    assert ("verified" in output) == found and output.get("verified", True) is True
    if found:  # without noise, every sampled needle of the printed plan succeeds (docs/uncertainty.md)
        loaded = load(path)
        psi, needle, entry = loaded.tissue_map(), loaded.needle(), loaded.planning_problem().entry
        bevel, duration = np.asarray(output["controls"], float).T
        estimate = nj.p_success(
            psi, needle, nj.Controls(bevel, duration), entry, loaded.planning_problem().entry_time,
            loaded.workspace(), nj.Noise(), goal=loaded.planner_settings()["goal"], samples=4,
        )  # fmt: skip
        assert estimate.p_success == 1.0, estimate.failures


@pytest.mark.slow
def test_scaled_scenarios_end_where_identity_ends():
    ends = [
        run_json("simulate", ROOT / "scenarios" / f"{name}.toml")[1]["real"]
        for name in ("identity_circle", "scale_stretched", "scale_compressed")
    ]
    np.testing.assert_allclose(ends[1], ends[0], atol=1e-8)
    np.testing.assert_allclose(ends[2], ends[0], atol=1e-8)


@pytest.mark.slow
def test_grad_matches_central_differences():
    scenario = ROOT / "scenarios" / "periodic_bevel.toml"
    keys = ["entry.angle", "tissue.amplitude", "needle.curvature", "insertion.segments.0.duration"]
    result, output = run_json("simulate", scenario, *[f"--grad={k}" for k in keys])
    assert result.returncode == 0, result.stderr
    # Central differences from one sweep, a 2⁴ factorial design of ±h on every key: the mean
    # of the rows at +h on a key minus the mean at -h, over 2h, is its derivative to O(h²),
    # the other keys' steps cancelling by symmetry. One compilation instead of four.
    values = load(scenario).parameters()
    steps = {key: 1e-4 * (abs(values[key]) or 1.0) for key in keys}
    sweeps = [f"--sweep={key}={values[key] - h}:{values[key] + h}:2" for key, h in steps.items()]
    _, sweep = run_json("simulate", scenario, "--set", 'solver.method="adaptive"', *sweeps)
    rows = np.asarray(sweep["real"]).reshape(*[2] * len(keys), 3)  # row-major: one axis a key
    for axis, (key, h) in enumerate(steps.items()):
        up, down = np.take(rows, 1, axis=axis), np.take(rows, 0, axis=axis)
        fd = (up - down).reshape(-1, 3).mean(axis=0) / (2 * h)
        grad = np.array(output["grad"][key]["real"])
        assert np.linalg.norm(grad - fd) <= 1e-6 * np.linalg.norm(fd), key
        assert len(output["grad"][key]["canonical"]) == 3


@pytest.mark.slow
def test_sweep_is_the_batched_rollout_in_row_major_order():
    scenario = ROOT / "scenarios" / "periodic_bevel.toml"
    result, output = run_json(
        "simulate", scenario, "--sweep", "entry.angle=-0.5:0.5:3", "--sweep", "tissue.amplitude=0.1:0.3:2"
    )
    assert result.returncode == 0, result.stderr
    assert output["n"] == 6 and output["status_counts"] == {"ok": 6}
    assert 0 < output["seconds"] and 0 < output["compile_seconds"]  # seconds, not milliseconds:
    assert output["seconds"] + output["compile_seconds"] < result.wall  # both inside the run
    loaded = load(scenario)

    @jax.jit
    def end(angle, amplitude):
        psi, needle, ctrl, entry, t0 = loaded.problem({"entry.angle": angle, "tissue.amplitude": amplitude})
        return nj.simulate_endpoint(psi, needle, ctrl, entry, t0, solver=nj.FixedStep()).real

    expected = [end(angle, amplitude) for angle in np.linspace(-0.5, 0.5, 3) for amplitude in np.linspace(0.1, 0.3, 2)]
    np.testing.assert_allclose(output["real"], np.array(expected), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(output["summary"]["real_min"], np.min(expected, axis=0))


@pytest.mark.slow
def test_large_sweep_goes_to_npz(tmp_path):
    scenario = ROOT / "scenarios" / "periodic_bevel.toml"
    result, output = run_json("simulate", scenario, "--sweep", "entry.angle=-1:1:10001", "--out", tmp_path)
    assert result.returncode == 0, result.stderr
    assert output["real"] is None and output["n"] == 10001
    saved = np.load(tmp_path / "sweep.npz")
    assert saved["real"].shape == (10001, 3) and saved["canonical"].shape == (10001, 3)
    np.testing.assert_allclose(saved["entry.angle"], np.linspace(-1, 1, 10001))
    assert set(saved["status"]) == {"ok"}
    result, output = run_json("simulate", scenario, "--sweep", "entry.angle=-1:1:10001")
    assert "--out" in result.stderr and output["real"] is None


@pytest.mark.slow
def test_out_writes_figures_and_result(tmp_path):
    result = run_subprocess("simulate", ROOT / "scenarios" / "identity_double_bend.toml", "--out", tmp_path / "figs")
    assert result.returncode == 0, result.stderr
    names = {p.name for p in (tmp_path / "figs").iterdir()}
    assert {"tip_trace.png", "angle_curvature.png", "needle_body.png", "insertion_length.png", "result.json"} <= names
    assert json.loads((tmp_path / "figs" / "result.json").read_text())["status"] == "ok"
    assert 'status: "ok"' in result.stdout


BROKEN = {
    "unknown_key": ("[needle]\ncurvature = 0.0468\nspeed = 1.0\nstiffness = 2.0\n", "needle.stiffness"),
    "wrong_type": ('[needle]\ncurvature = "bent"\nspeed = 1.0\n', "needle.curvature"),
    "non_positive_duration": ("[needle]\ncurvature = 0.0468\nspeed = 1.0\n", "insertion.segments.0.duration"),
}
REST = """
[tissue]
map = "identity"

[entry]
x = 0.0
y = 0.0
angle = 0.0

[insertion]
segments = [{ bevel = 1, duration = DURATION }]
"""


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_files_exit_2_naming_the_key(case, tmp_path):
    needle, key = BROKEN[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(needle + REST.replace("DURATION", "0.0" if case == "non_positive_duration" else "5.0"))
    result, output = run_json("simulate", path)
    assert result.returncode == 2
    assert output["status"] == "error" and key in output["error"] and str(path) in output["error"]
    assert key in result.stderr and len(result.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_singular_map_exits_2_with_time_and_place(tmp_path):
    path = tmp_path / "singular.toml"
    path.write_text(
        BROKEN["unknown_key"][0].replace("stiffness = 2.0\n", "")
        + REST.replace("DURATION", "5.0").replace('"identity"', '"maps:collapsing"\nrate = 0.5')
    )
    result, output = run_json("simulate", path)
    assert result.returncode == 2
    assert output["status"] == "singular_map"
    assert "tissue" in output["error"] and "t = 2 s" in output["error"] and "canonical point" in output["error"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, key",
    [
        (["--set", "needle.curvature=abc"], "needle.curvature"),
        (["--set", "insertion.segments.3.duration=1"], "insertion.segments.3"),
        (["--grad", "needle.colour"], "needle.colour"),
        (["--sweep", "entry.angle=0:1"], "--sweep"),
        (["--set", "insertion.segments.0.duty=2.0"], "insertion.segments.0.duty"),
    ],
)
def test_bad_flags_exit_2(args, key):
    result, output = run_json("simulate", ROOT / "scenarios" / "identity_circle.toml", *args)
    assert result.returncode == 2 and key in output["error"]


@pytest.mark.slow
def test_plan_found_with_figures(tmp_path):
    result, output = run_json(
        "plan", ROOT / "scenarios" / "plan_single_obstacle.toml", "--out", tmp_path, in_subprocess=True
    )
    assert result.returncode == 0, result.stderr
    assert output["status"] == "found" and output["stop"] == "budget" and output["iterations"] == 400
    assert output["verified"] is True and output["reach_time"] == sum(d for _, d in output["controls"])
    assert all(b in (1, -1) for b, _ in output["controls"]) and output["closest"] == 0.0
    assert len(output["final_canonical"]) == 3 and len(output["final_real"]) == 3
    assert output["compile_seconds"] > 0 and output["plan_seconds"] > 0 and output["nodes"] > 1
    assert output["compile_seconds"] + output["plan_seconds"] < result.wall  # seconds, inside the run
    assert {"tree.png", "snapshots.png", "insertion.gif", "plan.json"} <= {p.name for p in tmp_path.iterdir()}


@pytest.mark.slow
def test_plan_not_found_is_a_result():
    result, output = run_json(
        "plan", ROOT / "scenarios" / "plan_narrow_passage_blocked.toml", "--set", "planner.seed=4"
    )
    assert result.returncode == 0, result.stderr
    assert output["status"] == "not_found" and output["stop"] == "exhausted"
    assert output["controls"] == [] and output["reach_time"] is None and output["final_real"] is None
    assert output["closest"] > 0 and output["iterations"] < 500


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, key",
    [
        (["--set", 'planner.stop="never"'], "planner.stop"),
        (["--set", "entry.x=16", "--set", "entry.y=-10"], "workspace.obstacles.0"),  # the entry inside it
        (["--set", "target.center.0=99"], "target"),
        (["--set", 'planner.goal="middle"'], "planner.goal"),
        (["--set", "planner.segment_times=[]"], "planner.segment_times"),
        (["--set", "planner.segment_times=[2.0, -1.0]"], "planner.segment_times"),
        (["--set", "needle.rotation_time=-1.0"], "needle.rotation_time"),
        (["--set", "planner.duties=[0.5, 0.5]"], "planner.duties"),
        (["--set", 'planner.duties=["straight"]'], "planner.duties"),
    ],
)
def test_plan_bad_input_exits_2(args, key):
    result, output = run_json("plan", ROOT / "scenarios" / "plan_narrow_passage_found.toml", *args)
    assert result.returncode == 2 and key in output["error"]


def test_version_and_help_answer_without_jax():
    result = run_subprocess("--version")
    assert result.returncode == 0 and result.stdout.strip() == f"needlejax {importlib.metadata.version('needlejax')}"
    code = (
        "import sys\nfrom needlejax.cli import main\ntry:\n    main(['plan', '--help'])\nexcept SystemExit:\n    pass\n"
        "print('jax loaded' if 'jax' in sys.modules else 'no jax', file=sys.stderr)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "--out DIR" in result.stdout and result.stderr.strip() == "no jax"


@pytest.mark.slow
def test_the_library_plan_returns_what_the_command_prints(tmp_path):
    """`runs.plan_scenario` is the command: the same fields and values, times aside; and
    `save` writes what `--out` writes."""
    from needlejax import runs

    path = ROOT / "scenarios" / "plan_two_obstacles_found.toml"
    result, printed = run_json("plan", path)
    assert result.returncode == 0, result.stderr
    library = runs.plan_scenario(load(path))
    times = ("compile_seconds", "plan_seconds")
    assert {k: v for k, v in library.result.items() if k not in times} == {
        k: v for k, v in printed.items() if k not in times
    }
    assert set(library.result) == set(printed) and library.result["verified"] is True
    written = library.save(tmp_path)
    assert {p.name for p in written} == {"tree.png", "snapshots.png", "insertion.gif", "plan.json"}
    assert json.loads((tmp_path / "plan.json").read_text()) == library.result


@pytest.mark.slow
def test_the_library_simulate_returns_what_the_command_prints():
    from needlejax import runs

    path = ROOT / "scenarios" / "periodic_bevel.toml"
    result, printed = run_json("simulate", path, "--grad", "entry.angle")
    assert result.returncode == 0, result.stderr
    assert runs.simulate_scenario(load(path), grad=["entry.angle"]).result == printed


@pytest.mark.slow
def test_the_cache_can_be_turned_off(tmp_path):
    cache = tmp_path / "cache"
    fast = ("--set", 'solver.method="fixed"', "--set", "solver.steps=4")  # compiles quickly
    run_subprocess(
        "simulate", ROOT / "scenarios" / "identity_circle.toml", "--json", *fast, NEEDLEJAX_CACHE_DIR=str(cache)
    )
    assert any(cache.iterdir())  # compiled executables were written
    off = tmp_path / "off"
    result = run_subprocess(
        "simulate", ROOT / "scenarios" / "identity_circle.toml", "--json", *fast,
        NEEDLEJAX_CACHE_DIR=str(off), NEEDLEJAX_COMPILATION_CACHE="0",
    )  # fmt: skip
    assert result.returncode == 0 and not off.exists()


# --- optimize ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_optimize_chooses_when_to_enter(tmp_path):
    """At the file's entry time no plan exists; over the next breathing period one does."""
    path = ROOT / "scenarios" / "optimize_entry_time.toml"
    _, fixed = run_json("plan", path)
    assert fixed["status"] == "not_found"
    result, output = run_json("optimize", path, "--out", tmp_path)
    assert result.returncode == 0, result.stderr
    assert output["status"] == "found" and output["verified"] is True and output["mode"] == "plan"
    assert 30.0 < output["entry"]["time"] <= 78.0 and output["entry"]["angle"] == 0.3
    assert abs(output["reach_time"] - output["entry"]["time"] - sum(d for _, d in output["controls"])) < 1e-9
    assert output["candidates"] == 64 and 1 <= output["candidates_found"] <= 64
    # Levenberg–Marquardt stops once converged: one value per iteration, up to optimize.steps.
    assert 1 <= len(output["objective"]) <= 200 and output["clearance"] > 0
    assert np.all(np.isfinite(output["objective"]))
    written = {p.name for p in tmp_path.iterdir()}
    assert {"objective.png", "landscape.png", "tree.png", "snapshots.png", "insertion.gif", "optimize.json"} <= written
    assert json.loads((tmp_path / "optimize.json").read_text())["entry"] == output["entry"]


@pytest.mark.slow
def test_optimize_aims_an_insertion():
    # Adam here (the file says L-BFGS, whose compilation is the longer; tests/test_optimize.py runs it)
    args = ["--set", "optimize.starts=4", "--set", "optimize.steps=300", "--set", 'optimize.optimizer="adam"']
    args += ["--set", "optimize.learning_rate=0.05"]
    result, output = run_json("optimize", ROOT / "scenarios" / "optimize_aim.toml", *args)
    assert result.returncode == 0, result.stderr
    assert output["status"] == "found" and output["mode"] == "aim" and output["verified"] is True
    assert output["target_distance"] < 1e-4 and output["clearance"] is None
    assert [b for b, _ in output["controls"]] == [1, -1] and -1.0 <= output["entry"]["angle"] <= 1.0


def _replay_scenario(data, entry, segments, tmp_path):
    """A 3D scenario of `data`'s needle and tissue with `entry` (its `[entry]` keys) and
    `segments` (a result's, in `[insertion]` form) in `[insertion]`, solved adaptively to
    1e-10: what a user pastes to replay a result with `simulate`."""
    rows = ", ".join("{ " + ", ".join(f"{k} = {v!r}" for k, v in segment.items()) + " }" for segment in segments)
    text = "\n".join(
        [
            "[needle]", *(f"{k} = {v!r}" for k, v in data["needle"].items()),
            "[tissue]", *(f"{k} = {v!r}" for k, v in data["tissue"].items()),
            "[entry]", *(f"{k} = {entry[k]!r}" for k in ("x", "y", "z", "direction", "bevel", "time") if k in entry),
            "[insertion]", f"segments = [{rows}]",
            "[solver]", 'method = "adaptive"', "rtol = 1e-10", "atol = 1e-10",
        ]
    ).replace("'", '"')  # fmt: skip
    replay = tmp_path / "replay.toml"
    replay.write_text(text + "\n")
    return replay


def _replay_and_check(data, entry, segments, reach_time, tmp_path, *, tolerance):
    """Replay `segments` from `entry` with `simulate` (adaptive, 1e-10), as a user pastes
    them, and check the replay by NumPy: it ends at `reach_time`, and every point of a dense
    re-simulation (RK4, 1,024 steps a segment) is inside the box. Returns the replay's
    canonical end and those points."""
    replay = _replay_scenario(data, entry, segments, tmp_path)
    result, simulated = run_json("simulate", replay)
    assert result.returncode == 0, result.stderr
    assert simulated["t"] == pytest.approx(reach_time, abs=tolerance)
    psi, needle, controls, start, t0 = load(replay).problem()
    points = np.asarray(nj.simulate_path(psi, needle, controls, start, t0, solver=nj.FixedStep(1024)).position)
    bounds = np.asarray(data["workspace"]["bounds"])
    assert np.all(points >= bounds[:3]) and np.all(points <= bounds[3:])
    return np.asarray(simulated["canonical"]["position"]), points


def _sphere_and_capsule_gaps(points, workspace):
    """Each point's distance to the nearest obstacle surface, by NumPy (docs/cli.md's keys)."""
    gaps = [np.full(len(points), np.inf)]
    for sphere in workspace.get("spheres", []):
        gaps.append(np.linalg.norm(points - np.asarray(sphere["center"]), axis=1) - sphere["radius"])
    for capsule in workspace.get("capsules", []):
        a, b = np.asarray(capsule["a"]), np.asarray(capsule["b"])
        s = np.clip((points - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        gaps.append(np.linalg.norm(points - (a + s[:, None] * (b - a)), axis=1) - capsule["radius"])
    return np.min(gaps, axis=0)


@pytest.mark.slow
def test_optimize_aims_in_3d_and_simulate_replays_the_answer(tmp_path):
    path = ROOT / "scenarios" / "optimize_aim3d.toml"
    result, output = run_json("optimize", path)
    assert result.returncode == 0, result.stderr
    assert output["status"] == "found" and output["verified"] is True and output["mode"] == "aim"
    assert output["iterations"] <= 50 and output["residual"] < 1e-6 and output["target_distance"] < 1e-6
    assert set(output["entry"]) == {"x", "y", "z", "direction", "bevel", "time"}
    assert set(output["final"]) == {"canonical", "real"} and "controls" not in output
    # The answer in [insertion] form: simulate, with the file's rotation_time, replays it.
    scenario = load(path)
    entry = output["entry"]
    replay = _replay_scenario(scenario.data, entry, output["segments"], tmp_path)
    result, simulated = run_json("simulate", replay)
    assert result.returncode == 0, result.stderr
    centre = np.asarray(scenario.data["target"]["center"])
    assert np.linalg.norm(np.asarray(simulated["canonical"]["position"]) - centre) < 1e-5
    assert simulated["t"] == pytest.approx(output["reach_time"], abs=1e-9)
    # Clear of the vessel and inside the box, by NumPy on a dense replay (chords of ≤ 0.01 cm).
    psi, needle, controls, entry_state, t0 = load(replay).problem()
    path = nj.simulate_path(psi, needle, controls, entry_state, t0, solver=nj.FixedStep(2048))
    points = np.asarray(path.position)
    vessel = scenario.data["workspace"]["capsules"][0]
    a, b = np.asarray(vessel["a"]), np.asarray(vessel["b"])
    s = np.clip((points - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    gap = np.linalg.norm(points - (a + s[:, None] * (b - a)), axis=1) - vessel["radius"]
    assert gap.min() > 0 and abs(gap.min() - output["clearance"]) < 1e-3
    bounds = np.asarray(scenario.data["workspace"]["bounds"])
    assert np.all(points >= bounds[:3]) and np.all(points <= bounds[3:])


@pytest.mark.slow
def test_optimize_plans_in_3d_from_other_entry_directions(tmp_path):
    """From the file's direction the vessel blocks every plan; among 32 directions within 45°
    some plan, and the refined one replays with `simulate` to the nodule's centre, clear."""
    path = ROOT / "scenarios" / "optimize_plan3d.toml"
    _, fixed = run_json("plan", path)
    assert fixed["status"] == "not_found"
    result, output = run_json("optimize", path, "--out", tmp_path / "out")
    assert result.returncode == 0, result.stderr
    assert output["status"] == "found" and output["mode"] == "plan" and output["verified"] is True
    assert output["refined"] is True and output["target_distance"] < 1e-6
    assert output["candidates"] == 32 and 1 <= output["candidates_found"] < 32
    assert set(output["entry"]) == {"x", "y", "z", "direction", "bevel", "time"} and "controls" not in output
    direction = np.asarray(output["entry"]["direction"])
    assert 0.1 < math.acos(direction[0] / np.linalg.norm(direction)) <= math.pi / 4 + 1e-9  # turned, within the cone
    assert all(set(s) == {"roll", "spin", "duty", "duration"} for s in output["segments"])
    written = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"objective.png", "tree.png", "tip_trace.png", "insertion.gif", "optimize.json"} <= written
    data = load(path).data
    end, points = _replay_and_check(
        data, output["entry"], output["segments"], output["reach_time"], tmp_path, tolerance=1e-9
    )
    assert np.linalg.norm(end - data["target"]["center"]) < 1e-5
    gap = _sphere_and_capsule_gaps(points, data["workspace"]).min()
    assert gap > 0 and abs(gap - output["clearance"]) < 1e-3
    # Kept within 3° of the blocked direction, no candidate plans: the not-found keys of `plan`.
    _, output = run_json("optimize", path, "--set", "optimize.direction_cone=0.05")
    assert output["status"] == "not_found" and output["candidates_found"] == 0 and "reason" in output
    assert output["segments"] == [] and output["final"] is None and output["reach_time"] is None


@pytest.mark.slow
def test_an_unreachable_centre_is_not_found_with_the_closest_distance():
    # Behind the entry, with the angle kept within 1 rad of the x axis: no arc gets there.
    args = ["--set", "optimize.starts=4", "--set", "target.center=[-10.0, 0.0]", "--set", "optimize.learning_rate=0.1"]
    result, output = run_json("optimize", ROOT / "scenarios" / "optimize_aim.toml", *args)
    assert result.returncode == 0, result.stderr
    assert output["status"] == "not_found" and output["target_distance"] > 1.0
    assert f"closest: {output['target_distance']:.3g} cm" in result.stderr
    # learning_rate with Levenberg–Marquardt: one line on standard error, nothing else changes
    warnings = [line for line in result.stderr.splitlines() if "warning" in line]
    assert warnings == [
        "needlejax: warning: optimize.learning_rate is not used by optimizer 'levenberg_marquardt' "
        "(a least-squares solver needs none)"
    ]


@pytest.mark.parametrize(
    "args, key",
    [
        (["--set", 'optimize.optimizer="newton"'], "optimize.optimizer"),
        (["--set", "optimize.direction_cone=2.0"], "optimize.direction_cone"),
        (["--set", 'optimize.mode="search"'], "optimize.mode"),
        (["--set", 'optimize.free=["entry.angle"]'], "optimize.free.0"),
        (["--set", 'optimize.free=["entry.along"]'], "optimize.entry_edge"),
        (["--set", "optimize.entry_edge=[[0.0, 0.0], [1.0, 0.0]]"], "optimize.entry_edge"),
        (["--set", "target.radius=0.0"], "target.radius"),
        (["--set", "target.center=[1.0, 2.0]"], "target.center"),
        (["--set", "target.center=[3.0, 1.5, 7.8]"], "target"),  # pokes out of the box
        (["--set", "workspace.bounds=[-10.0, -6.0, -6.0, 8.0, 6.0]"], "workspace.bounds"),
        (["--set", "workspace.obstacles=[[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]]"], "workspace.obstacles"),
        (
            ["--set", "workspace.capsules=[{ a = [0.0, 0.0, 0.0], b = [1.0, 0.0, 0.0], radius = -1.0 }]"],
            "workspace.capsules.0.radius",
        ),  # fmt: skip
        (["--set", "workspace.spheres=[{ center = [-8.0, 0.0, 0.5], radius = 1.0 }]"], "entry"),
    ],
)
def test_optimize_bad_3d_input_exits_2(args, key):
    result, output = run_json("optimize", ROOT / "scenarios" / "optimize_aim3d.toml", *args)
    assert result.returncode == 2 and key in output["error"] and key in result.stderr


def test_a_2d_plan_refuses_spheres_and_rolls():
    for key, value in (
        ("workspace.spheres", "[{ center = [20.0, 10.0], radius = 1.0 }]"),
        ("planner.rolls", "4"),
    ):
        result, output = run_json("plan", ROOT / "scenarios" / "plan_single_obstacle.toml", "--set", f"{key}={value}")
        assert result.returncode == 2 and key in output["error"], output


def test_a_2d_scenario_refuses_3d_free_values():
    result, output = run_json(
        "optimize", ROOT / "scenarios" / "optimize_aim.toml", "--set", 'optimize.free=["entry.roll"]'
    )
    assert result.returncode == 2 and "optimize.free.0" in output["error"] and "3D" in output["error"]


@pytest.mark.parametrize(
    "args, key",
    [
        (["--set", "optimize.free=[]"], "optimize.free"),
        (["--set", 'optimize.free=["entry.depth"]'], "optimize.free.0"),
        (["--set", "optimize.angle_range=[1.0, 0.5]"], "optimize.angle_range"),
        (["--set", 'optimize.free=["entry.along"]'], "optimize.entry_edge"),
        (["--set", "optimize.starts=0"], "optimize.starts"),
    ],
)
def test_optimize_bad_input_exits_2(args, key):
    result, output = run_json("optimize", ROOT / "scenarios" / "plan_two_obstacles_blocked.toml", *args)
    assert result.returncode == 2 and key in output["error"] and key in result.stderr


# --- planning in 3D ---------------------------------------------------------------------------


@pytest.mark.slow
def test_plan_in_3d_and_simulate_replays_the_plan(tmp_path):
    path = ROOT / "scenarios" / "plan3d_lung.toml"
    result, output = run_json("plan", path, "--out", tmp_path / "out")
    assert result.returncode == 0, result.stderr
    assert output["status"] == "found" and output["verified"] is True and output["stop"] == "budget"
    assert {"stop", "closest", "plan_seconds", "compile_seconds", "iterations", "nodes", "clearance"} <= set(output)
    assert "controls" not in output and set(output["final"]) == {"canonical", "real"}
    assert all(set(s) == {"roll", "duty", "duration"} and -math.pi < s["roll"] <= math.pi for s in output["segments"])
    written = {p.name for p in (tmp_path / "out").iterdir()}
    assert written == {"plan.json", "tree.png", "plan.png", "snapshots.png", "insertion.gif"}
    # The plan's segments pasted into [insertion]: simulate (adaptive, the file's rotation_time) replays it.
    data = load(path).data
    end, points = _replay_and_check(
        data, data["entry"], output["segments"], output["reach_time"], tmp_path, tolerance=1e-6
    )
    assert np.linalg.norm(end - np.asarray(data["target"]["center"])) <= data["target"]["radius"]
    np.testing.assert_allclose(end, output["final"]["canonical"]["position"], atol=1e-3)  # the planner's RK4
    assert _sphere_and_capsule_gaps(points, data["workspace"]).min() >= data["planner"].get("clearance", 0.05) / 2


@pytest.mark.slow
def test_duty_cycling_threads_a_window_no_full_curvature_plan_can(tmp_path):
    """`plan3d_duty.toml`: at the full curvature alone the window stops every child; with
    straight children the plan threads it, and `simulate` replays it, checked by NumPy."""
    path = ROOT / "scenarios" / "plan3d_duty.toml"
    _, fixed = run_json("plan", path, "--set", "planner.duties=[0.0]")
    assert fixed["status"] == "not_found" and fixed["closest"] > 5.0
    result, output = run_json("plan", path, "--out", tmp_path / "out")
    assert result.returncode == 0, result.stderr
    assert output["status"] == "found" and output["verified"] is True
    duties = [s["duty"] for s in output["segments"]]
    assert 1.0 in duties and 0.0 in duties  # straight through the window, then a turn onto the nodule
    assert {"tree.png", "plan.png", "snapshots.png", "insertion.gif"} <= {p.name for p in (tmp_path / "out").iterdir()}
    data = load(path).data
    end, points = _replay_and_check(
        data, data["entry"], output["segments"], output["reach_time"], tmp_path, tolerance=1e-6
    )
    assert np.linalg.norm(end - np.asarray(data["target"]["center"])) <= data["target"]["radius"]
    assert _sphere_and_capsule_gaps(points, data["workspace"]).min() >= data["planner"].get("clearance", 0.05) / 2


@pytest.mark.slow
def test_a_blocked_3d_plan_is_not_found_with_its_closest_distance_as_a_subprocess():
    result = run_subprocess("plan", ROOT / "scenarios" / "plan3d_blocked.toml", "--json")
    assert result.returncode == 0, result.stderr
    output = json.loads(result.stdout)
    assert output["status"] == "not_found" and output["segments"] == [] and output["final"] is None
    assert output["stop"] in ("budget", "exhausted") and output["closest"] > 3.0  # the wall is at x = 0


@pytest.mark.parametrize(
    "args, key",
    [
        (["--set", "workspace.obstacles=[[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]]"], "workspace.obstacles"),
        (["--set", "workspace.spheres=[{ center = [0.0, 0.0, 0.0], radius = 0.0 }]"], "workspace.spheres.0.radius"),
        (["--set", "target.center=[4.0, 1.5, 7.8]"], "target"),  # pokes out of the box
        (["--set", "workspace.spheres=[{ center = [-8.0, 0.0, 0.5], radius = 1.0 }]"], "entry"),
        (["--set", "planner.rolls=0"], "planner.rolls"),
        (["--set", "planner.duties=[0.0, 1.5]"], "planner.duties"),
        (["--set", "planner.duties=[]"], "planner.duties"),
        (["--set", "insertion.segments.0.duty=-0.1"], "insertion.segments.0.duty"),
        (
            ["--set", "insertion.segments.0.spin=0.5", "--set", "insertion.segments.0.duty=0.5"],
            "insertion.segments.0.duty",
        ),
    ],
)
def test_plan_bad_3d_input_exits_2(args, key):
    result, output = run_json("plan", ROOT / "scenarios" / "plan3d_lung.toml", *args)
    assert result.returncode == 2 and key in output["error"] and key in result.stderr, output
