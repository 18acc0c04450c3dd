"""What a new user met (issue: no traceback, no silently wrong answer): each case run as the
user runs it, a subprocess, checking the exit code, one line on standard error naming the
key, no traceback, a JSON error object under `--json`, and nothing written under `--out`."""

import json
from pathlib import Path

import pytest
from command import run, run_subprocess

ROOT = Path(__file__).resolve().parent.parent
BEVEL = ROOT / "scenarios" / "periodic_bevel.toml"
PLAN = ROOT / "scenarios" / "plan_single_obstacle.toml"


def refused(result, key, out=None, code=2):
    """The command failed cleanly: the exit code, one stderr line naming `key`, no
    traceback, `{"status", "error"}` on stdout, and an `--out` left empty."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == code, result.stderr
    assert "Traceback" not in result.stderr and len(lines) == 1 and key in lines[0], result.stderr
    output = json.loads(result.stdout)
    assert set(output) == {"status", "error"} and key in output["error"]
    if out is not None:
        assert not out.exists() or not any(out.iterdir())


def test_a_folder_given_as_the_scenario(tmp_path):
    refused(run("simulate", tmp_path, "--json", "--out", tmp_path / "out"), "a folder", tmp_path / "out")


def test_a_file_that_is_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes("[needle]\ncurvature = 0.0468 # κ\n".encode("latin-1", errors="replace") + b"\xff\xfe\n")
    refused(run("simulate", path, "--json"), "UTF-8")


@pytest.mark.parametrize("value", ["abc", '"abc"', "[1, 2]"])
def test_a_tissue_parameter_that_is_not_a_number(value, tmp_path):
    result = run("simulate", BEVEL, "--set", f"tissue.amplitude={value}", "--json", "--out", tmp_path / "out")
    refused(result, "tissue.amplitude", tmp_path / "out")


def test_a_string_tissue_parameter_in_the_file(tmp_path):
    path = tmp_path / "string.toml"
    path.write_text(BEVEL.read_text().replace("amplitude = 0.2", 'amplitude = "0.2"'))
    refused(run("simulate", path, "--json"), "tissue.amplitude")


def test_a_seed_too_large():
    refused(run("plan", PLAN, "--set", "planner.seed=99999999999999999999", "--json"), "planner.seed")


def test_a_callable_that_is_not_a_map_factory():
    refused(run("simulate", BEVEL, "--set", 'tissue.map="math:sqrt"', "--json"), "tissue.map")


def test_an_unimportable_map_module_says_so_plainly():
    result = run("simulate", BEVEL, "--set", 'tissue.map="no_such_module_here:make"', "--json")
    refused(result, "tissue.map")
    assert "cannot import the map's module 'no_such_module_here'" in result.stderr
    assert "expected cannot" not in result.stderr


@pytest.mark.slow
def test_a_custom_map_beside_the_scenario_needs_no_pythonpath(tmp_path):
    (tmp_path / "my_tissue.py").write_text(
        "import jax.numpy as jnp\n\n\ndef squeeze(k=0.9):\n    return lambda p, t: jnp.stack([k * p[0], p[1]])\n"
    )
    text = BEVEL.read_text().replace('map = "periodic_stretch"', 'map = "my_tissue:squeeze"')
    text = text.replace("amplitude = 0.2", "k = 0.9").replace("omega = 2.0", "")
    (tmp_path / "custom.toml").write_text(text)
    result = run_subprocess("simulate", tmp_path / "custom.toml", "--json", PYTHONPATH="", cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["status"] == "ok"


def test_nan_is_not_a_finite_number():
    result = run("simulate", BEVEL, "--set", "entry.x=nan", "--json")
    refused(result, "entry.x")
    assert "a finite number" in result.stderr


def test_out_naming_a_file_is_refused_before_any_work(tmp_path):
    target = tmp_path / "taken"
    target.write_text("keep me")
    refused(run("plan", PLAN, "--json", "--out", target), "--out")
    assert target.read_text() == "keep me"


def test_out_inside_a_file_is_refused(tmp_path):
    (tmp_path / "file").write_text("")
    refused(run("simulate", BEVEL, "--json", "--out", tmp_path / "file" / "figures"), "--out")


@pytest.mark.slow
def test_out_is_written_whole(tmp_path):
    result = run("simulate", BEVEL, "--json", "--out", tmp_path / "out")
    assert result.returncode == 0, result.stderr
    names = {p.name for p in (tmp_path / "out").iterdir()}
    assert "result.json" in names and not any(name.startswith(".") for name in names)  # no staging left


@pytest.mark.slow
def test_a_sweep_over_a_folding_map_says_so(tmp_path):
    path = tmp_path / "folding.toml"
    path.write_text(BEVEL.read_text().replace("amplitude = 0.2", "amplitude = 1.5"))
    result = run("simulate", path, "--sweep", "entry.angle=-0.5:0.5:8", "--json")
    output = json.loads(result.stdout)
    assert result.returncode == 2 and output["status"] == "singular_map"
    assert output["statuses"] == ["singular_map"] * 8 and output["status_counts"] == {"singular_map": 8}
    assert "Traceback" not in result.stderr and "singular" in result.stderr


@pytest.mark.slow
def test_a_plan_in_folding_tissue_says_why_nothing_was_found():
    result = run("plan", PLAN, "--set", "tissue.amplitude=1.5", "--json")
    output = json.loads(result.stdout)
    assert result.returncode == 0 and output["status"] == "not_found"
    assert output["reason"].startswith("singular_map at t = ")
    assert "singular_map at t = " in result.stderr and "Traceback" not in result.stderr


@pytest.mark.slow
def test_running_out_of_steps_says_which_key_to_raise():
    result = run("simulate", BEVEL, "--set", "solver.max_steps=3", "--json")
    assert result.returncode == 1 and json.loads(result.stdout)["status"] == "max_steps"
    assert "solver.max_steps" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.slow
@pytest.mark.parametrize(
    "change, key, suggestion",
    [
        ("needle.curvatur=0.05", "needle.curvatur", "did you mean 'curvature'?"),
        ("planner.iteration=10", "planner.iteration", "did you mean 'iterations'?"),
        ("insertion.segments.0.bevell=1", "insertion.segments.0.bevell", "did you mean 'bevel'?"),
    ],
)
def test_an_unknown_key_suggests_the_known_one(change, key, suggestion):
    path = PLAN if change.startswith("planner") else BEVEL
    result = run("plan" if path == PLAN else "simulate", path, "--set", change, "--json")
    refused(result, key)
    assert suggestion in result.stderr


BREATHING = ROOT / "scenarios" / "3d_breathing.toml"
HELIX = ROOT / "scenarios" / "3d_helix.toml"


@pytest.mark.slow
@pytest.mark.parametrize(
    "change, key",
    [
        ("entry.direction=[0.0, 0.0, 0.0]", "entry.direction"),
        ("entry.direction=[1.0, 0.0]", "entry.direction"),
        ("entry.bevel=[0, 0, 0]", "entry.bevel"),
        ("entry.bevel=[2.0, 0.0, 0.4]", "entry.bevel"),  # parallel to the direction
        ("entry.bevel=[0.0, nan, 1.0]", "entry.bevel"),
        ("insertion.segments.0.bevel=1", "insertion.segments.0.bevel"),
        ('insertion.segments.1.roll="a"', "insertion.segments.1.roll"),
        ("insertion.segments.2.spin=inf", "insertion.segments.2.spin"),
        ("insertion.segments.0.rol=1", "did you mean 'roll'?"),
        ('tissue.map="maps:bulge"', "tissue.map"),  # a 2D map in 3D tissue
        ("planner.rolls=0", "planner.rolls"),
    ],
)
def test_a_broken_3d_scenario_names_its_key(change, key, tmp_path):
    path = HELIX if change.startswith("tissue") else BREATHING  # the helix's map takes no parameters
    refused(run("simulate", path, "--set", change, "--json", "--out", tmp_path / "out"), key, tmp_path / "out")


def test_planning_a_3d_scenario_without_a_workspace_names_the_section():
    refused(run("plan", BREATHING, "--json"), "[workspace]")


@pytest.mark.slow
def test_a_3d_segment_key_in_a_planar_scenario_says_where_it_belongs():
    result = run("simulate", BEVEL, "--set", "insertion.segments.0.roll=1.0", "--json")
    refused(result, "insertion.segments.0.roll")
    assert "3D" in result.stderr
