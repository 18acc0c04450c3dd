"""`plan --sweep` as a library call: each row is the plan of its values, the keys a plan
sweep may name, and the figure and files it writes."""

import tomllib

import numpy as np
import pytest
from command import ROOT

from needlejax import runs, scenario
from needlejax.scenario import ScenarioError

PLAN = ROOT / "scenarios" / "plan_single_obstacle.toml"


@pytest.mark.slow
def test_each_row_is_the_plan_of_its_values():
    """Three seeds × two entry angles planned in one batched call against each planned alone
    with `--set`: the same outcome, the same reach time; the best is the earliest verified."""
    swept = runs.plan_sweep_scenario(scenario.load(PLAN), ["planner.seed=0:2:3", "entry.angle=-0.1:0.1:2"])
    assert swept.result["n"] == 6 and list(swept.columns) == ["planner.seed", "entry.angle"]
    np.testing.assert_array_equal(swept.columns["planner.seed"], [0, 0, 1, 1, 2, 2])  # row-major
    for row in range(6):
        seed, angle = int(swept.columns["planner.seed"][row]), float(swept.columns["entry.angle"][row])
        alone = runs.plan_scenario(scenario.load(PLAN, [f"planner.seed={seed}", f"entry.angle={angle!r}"])).result
        assert bool(swept.found[row]) == (alone["status"] == "found")
        if alone["status"] == "found":
            assert swept.reach_time[row] == pytest.approx(alone["reach_time"], abs=1e-9)
    best = swept.result["best"]
    assert best["verified"] and best["reach_time"] == np.nanmin(swept.reach_time)
    row = np.flatnonzero(swept.reach_time == best["reach_time"])[0]
    assert best["values"] == {"planner.seed": int(swept.columns["planner.seed"][row]),
                              "entry.angle": float(swept.columns["entry.angle"][row])}  # fmt: skip
    assert swept.result["found"] == int(swept.found.sum())
    assert set(swept.result["reach_time_quantiles"]) == {"0.1", "0.5", "0.9"}


@pytest.mark.slow
def test_a_tissue_parameter_and_a_segment_time_can_be_swept():
    """A tissue map's parameter and one of several segment times (the paths' length is then
    fixed from the grid's longest child): the rows differ as their values do."""
    raw = tomllib.loads(PLAN.read_text())
    raw["planner"] = {**raw["planner"], "segment_times": [2.0, 4.0], "iterations": 150}
    del raw["planner"]["segment_time"]
    loaded = scenario.validate(raw, str(PLAN))
    swept = runs.plan_sweep_scenario(loaded, ["planner.segment_times.1=3:6:2", "tissue.amplitude=0.1:0.3:2"])
    assert swept.result["n"] == 4 and swept.found.any()
    for row in range(4):  # each row is the plan of its values, planned alone
        longest, amplitude = (
            float(swept.columns["planner.segment_times.1"][row]),
            swept.columns["tissue.amplitude"][row],
        )
        alone = dict(raw, planner={**raw["planner"], "segment_times": [2.0, longest]})
        alone["tissue"] = {**raw["tissue"], "amplitude": float(amplitude)}
        result = runs.plan_scenario(scenario.validate(alone, str(PLAN))).result
        assert bool(swept.found[row]) == (result["status"] == "found"), row
        if result["status"] == "found":
            assert swept.reach_time[row] == pytest.approx(result["reach_time"], abs=1e-9), row
    assert len({float(t) for t in swept.reach_time[swept.found]}) > 1  # the values change the plans
    with pytest.raises(runs.RunError, match="positive"):
        runs.plan_sweep_scenario(loaded, ["planner.segment_times.0=-1:2:2"])


@pytest.mark.parametrize(
    "spec, error, message",
    [
        ("planner.seed=0:1:3", runs.RunError, "whole numbers"),
        ("planner.seed=0:4294967296:2", runs.RunError, "whole numbers"),
        ("insertion.segments.0.duration=1:2:2", ScenarioError, "planning scenario scalar"),
        ("planner.iterations=1:2:2", ScenarioError, "planner.seed"),
    ],
)
def test_what_a_plan_sweep_refuses(spec, error, message):
    with pytest.raises(error, match=message):
        runs.plan_sweep_scenario(scenario.load(PLAN), [spec])


def test_the_planning_scalars():
    names = scenario.load(PLAN).planning_parameters()
    assert sorted(names) == [
        "entry.angle", "entry.time", "entry.x", "entry.y", "needle.curvature", "needle.rotation_time", "needle.speed",
        "planner.clearance", "planner.goal_bias", "planner.seed", "planner.segment_times.0", "tissue.amplitude",
        "tissue.omega",
    ]  # fmt: skip
    assert "planner.segment_times.0" in names and not any(key.startswith("insertion.") for key in names)


@pytest.mark.slow
def test_a_plan_sweep_saves_its_rows_and_figure(tmp_path):
    swept = runs.plan_sweep_scenario(scenario.load(PLAN, ["planner.iterations=100"]), ["entry.time=0:6:4"])
    written = swept.save(tmp_path)
    assert sorted(p.name for p in written) == ["plan_sweep.json", "plan_sweep.npz", "plan_sweep.png"]
    saved = np.load(tmp_path / "plan_sweep.npz")
    np.testing.assert_array_equal(saved["entry.time"], [0, 2, 4, 6])
    np.testing.assert_array_equal(saved["found"], swept.found)


@pytest.mark.slow
def test_a_3d_plan_sweep_is_each_row_planned_alone():
    """The lung scenario over two entry times and two breath amplitudes: each row's outcome
    and reach time are its own plan's, and the best is in 3D `[insertion]` form."""
    lung = scenario.load(ROOT / "scenarios" / "plan3d_lung.toml", ["planner.iterations=48"])
    swept = runs.plan_sweep_scenario(lung, ["entry.time=0:2:2", "tissue.amplitude=1.0:1.5:2"])
    assert swept.result["n"] == 4 and swept.found.any()
    for row in range(4):
        values = [f"entry.time={float(swept.columns['entry.time'][row])!r}"]
        values.append(f"tissue.amplitude={float(swept.columns['tissue.amplitude'][row])!r}")
        alone = runs.plan_scenario(
            scenario.load(ROOT / "scenarios" / "plan3d_lung.toml", ["planner.iterations=48", *values])
        )
        assert bool(swept.found[row]) == (alone.result["status"] == "found"), row
        if alone.result["status"] == "found":
            assert swept.reach_time[row] == pytest.approx(alone.result["reach_time"], abs=1e-9), row
    best = swept.result["best"]
    assert best["verified"] and all(set(s) == {"roll", "duty", "duration"} for s in best["segments"])
    assert set(best["final"]) == {"canonical", "real"} and "controls" not in best
