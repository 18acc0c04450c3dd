"""The scenario contract (docs/scenarios.md), table by table, in process (tests/test_errors.py runs the
command itself): every key of every section with a wrong type, NaN or infinity, every
required key missing, every section with a misspelt key — each refused with one line that
names the file and the key."""

import copy
import math

import pytest

from needlejax.runs import RunError, parse_sweep
from needlejax.scenario import ScenarioError, apply_override, validate

SOURCE = "contract.toml"
PLANAR = {
    "needle": {"curvature": 0.0468, "speed": 1.0, "rotation_time": 0.0},
    "tissue": {"map": "periodic_stretch", "amplitude": 0.2, "omega": 0.13},
    "entry": {"x": 0.0, "y": 0.0, "angle": 1.0, "time": 0.0},
    "insertion": {"segments": [{"bevel": 1, "duration": 15.0}, {"bevel": -1, "duration": 15.0}]},
    "workspace": {"bounds": [0.0, -10.0, 40.0, 40.0], "obstacles": [[[10.0, 5.0], [14.0, 5.0], [14.0, 12.0]]]},
    "target": {"center": [20.0, 25.0], "half_size": [1.5, 1.5]},
    "planner": {
        "segment_time": 4.0, "iterations": 400, "batch": 1, "goal_bias": 0.1, "clearance": 0.05,
        "stop": "budget", "seed": 0, "goal": "along", "steps": 4, "capacity": 1000,
    },
    "solver": {"method": "adaptive", "rtol": 1e-10, "atol": 1e-10, "saves": 200, "max_steps": 65536, "steps": 64},
    "optimize": {
        "mode": "plan", "free": ["entry.angle", "entry.along"], "angle_range": [-1.5, 1.5], "time_range": [0.0, 48.0],
        "entry_edge": [[0.0, -10.0], [0.0, 10.0]], "starts": 64, "steps": 200, "optimizer": "adam",
        "learning_rate": 0.01, "seed": 0,
    },
}  # fmt: skip
SPATIAL = {
    "needle": {"curvature": 0.0468, "speed": 1.0, "rotation_time": 0.5},
    "tissue": {"map": "breathing", "amplitude": 1.5, "omega": 1.57, "width": 10.0},
    "entry": {"x": -8.0, "y": 0.0, "z": 0.0, "direction": [1.0, 0.0, 0.2], "bevel": [0.0, 0.0, 1.0], "time": 0.0},
    "insertion": {"segments": [{"duration": 6.0}, {"roll": 1.57, "spin": 0.5, "duration": 4.0}]},
    "solver": {"method": "fixed", "steps": 64},
}

NUMBER = ["abc", True, [1.0], math.nan, math.inf, -math.inf]
INTEGER = [1.5, "abc", True, math.nan]
CHOICE = ["nope", 3]
PAIR = [[1.0], "x", [1.0, "a"], [math.nan, 1.0], [1.0, math.inf]]

# The documented keys (docs/scenarios.md), as a user reads them there (not from needlejax's schema, so that a key
# the schema forgets to check fails here), with values that must be refused.
PLANAR_KEYS = {
    "needle.curvature": NUMBER, "needle.speed": NUMBER + [0.0, -1.0], "needle.rotation_time": NUMBER + [-1.0],
    "tissue.map": [3, "wobble", "math:sqrt"], "tissue.amplitude": NUMBER, "tissue.omega": NUMBER,
    "entry.x": NUMBER, "entry.y": NUMBER, "entry.angle": NUMBER, "entry.time": NUMBER,
    "insertion.segments": [[], 3, "x"], "insertion.segments.0": [3, "x"],
    "insertion.segments.0.bevel": [2, 0.5, "up", True], "insertion.segments.0.duration": NUMBER + [0.0, -2.0],
    "workspace.bounds": [[0, 0, 1], "x", [0, 0, -1, 5], [0, math.nan, 40, 40], [0, 0, 40, math.inf]],
    "workspace.obstacles": [3, "x"],
    "workspace.obstacles.0": [[[0, 0], [1, 1]], [[1, 1], [5, 5], [5, 1], [1, 5]], [[0, 0], [1, math.nan], [2, 0]]],
    "target.center": PAIR + [[60.0, 25.0]], "target.half_size": PAIR + [[0.0, 1.0], [-1.0, 1.0]],
    "planner.segment_time": NUMBER + [0.0], "planner.iterations": INTEGER + [0], "planner.batch": INTEGER + [0],
    "planner.goal_bias": NUMBER + [1.5, -0.1], "planner.clearance": NUMBER + [-0.1], "planner.stop": CHOICE,
    "planner.seed": INTEGER + [-1, 2**31, 99999999999999999999], "planner.goal": CHOICE,
    "planner.steps": INTEGER + [0], "planner.capacity": INTEGER + [0],
    "solver.method": CHOICE, "solver.rtol": NUMBER + [0.0], "solver.atol": NUMBER + [0.0],
    "solver.saves": INTEGER + [0], "solver.max_steps": INTEGER + [0], "solver.steps": INTEGER + [0],
    "optimize.mode": CHOICE, "optimize.free": [[], "entry.angle", ["entry.speed"], ["entry.angle", "entry.angle"]],
    "optimize.angle_range": PAIR + [[1.0, -1.0]], "optimize.time_range": PAIR + [[5.0, 5.0]],
    "optimize.entry_edge": [[[0, 0]], "x", [[0, 0], [0, 0]], [[0, 0], [0, math.nan]]],
    "optimize.starts": INTEGER + [0], "optimize.steps": INTEGER + [0], "optimize.optimizer": CHOICE,
    "optimize.learning_rate": NUMBER + [0.0], "optimize.seed": INTEGER + [-1], "optimize.until": CHOICE,
}  # fmt: skip
SPATIAL_KEYS = {
    "entry.z": NUMBER,
    "entry.direction": [[1.0, 0.0], "x", [0.0, 0.0, 0.0], [1.0, math.nan, 0.0], [1.0, 0.0, math.inf]],
    "entry.bevel": [[0.0, 0.0, 0.0], [2.0, 0.0, 0.4], [0.0, "a", 1.0], [math.nan, 0.0, 1.0]],
    "insertion.segments.1.roll": NUMBER, "insertion.segments.1.spin": NUMBER,
    "insertion.segments.0.bevel": [1, -1],
    "tissue.width": NUMBER,
}  # fmt: skip


def _set(raw, key, value):
    *parents, last = key.split(".")
    node = raw
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node[part]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


def _refused(raw, key):
    with pytest.raises(ScenarioError) as caught:
        validate(raw, SOURCE)
    message = str(caught.value)
    assert message.startswith(f"{SOURCE}: ") and "\n" not in message, message
    return message


def _cases(base, keys):
    return [(base, key, value) for key, values in keys.items() for value in values]


CASES = _cases(PLANAR, PLANAR_KEYS) + _cases(SPATIAL, SPATIAL_KEYS)


def test_the_full_scenarios_are_valid():
    """Every documented key, set, is accepted and kept as given: validation fills defaults
    and changes no value it was given."""
    for base, dimension in ((PLANAR, 2), (SPATIAL, 3)):
        scenario = validate(copy.deepcopy(base), SOURCE)
        assert scenario.dimension == dimension and set(base) <= set(scenario.data)
        _assert_kept(base, scenario.data, "")


def _assert_kept(given, validated, where):
    """Every value given is in `validated` as given (tables may gain defaults)."""
    if isinstance(given, dict):
        for key, value in given.items():
            assert key in validated, f"{where}{key}: dropped"
            _assert_kept(value, validated[key], f"{where}{key}.")
    elif isinstance(given, list) and given and isinstance(given[0], dict):
        assert len(validated) == len(given), where
        for i, (a, b) in enumerate(zip(given, validated, strict=True)):
            _assert_kept(a, b, f"{where}{i}.")
    else:
        assert validated == given, f"{where[:-1]}: {validated!r} != {given!r}"


@pytest.mark.parametrize("base, key, value", CASES, ids=[f"{k}={v!r}" for _, k, v in CASES])
def test_every_bad_value_names_its_key(base, key, value):
    raw = copy.deepcopy(base)
    _set(raw, key, value)
    message = _refused(raw, key)
    named = key if key != "target.center" or value != [60.0, 25.0] else "target"  # outside the bounds
    assert named in message, message


REQUIRED = {
    "planar": (PLANAR, ["needle.curvature", "needle.speed", "tissue.map", "entry.x", "entry.y", "entry.angle",
                        "insertion.segments", "insertion.segments.0.duration", "insertion.segments.0.bevel",
                        "workspace.bounds"]),
    "3d": (SPATIAL, ["entry.z", "entry.direction", "entry.bevel", "insertion.segments.0.duration"]),
}  # fmt: skip


@pytest.mark.parametrize(
    "base, key",
    [(b, k) for b, keys in REQUIRED.values() for k in keys],
    ids=[k for _, ks in REQUIRED.values() for k in ks],
)
def test_every_required_key_missing_is_named(base, key):
    raw = copy.deepcopy(base)
    *parents, last = key.split(".")
    node = raw
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node[part]
    del node[last]
    assert key in _refused(raw, key)


@pytest.mark.parametrize(
    "section", ["needle", "tissue", "entry", "planner", "solver", "optimize", "target", "workspace"]
)
def test_a_misspelt_key_in_every_section_suggests_the_known_one(section):
    raw = copy.deepcopy(PLANAR)
    known = next(k for k in raw[section] if k != "map" and len(k) > 4)
    raw[section][known[:-1]] = raw[section].pop(known)
    message = _refused(raw, f"{section}.{known[:-1]}")
    if section == "tissue":  # a map's parameters are its own
        assert f"tissue.{known[:-1]}: expected a parameter of map" in message
    else:
        assert f"did you mean {known!r}?" in message, message


def test_an_entry_inside_an_obstacle_or_outside_the_bounds():
    for change, named in (({"x": 12.0, "y": 6.0}, "workspace.obstacles.0"), ({"x": -5.0}, "workspace.bounds")):
        raw = copy.deepcopy(PLANAR)
        raw["entry"].update(change)
        assert named in _refused(raw, "entry")


def test_nan_and_infinity_through_set_and_sweep_bounds():
    from needlejax.scenario import Scenario

    for text in ("nan", "inf", "-inf"):
        raw = copy.deepcopy(PLANAR)
        apply_override(raw, f"entry.angle={text}", SOURCE)
        assert "entry.angle: expected a finite number" in _refused(raw, "entry.angle")
    scenario = validate(copy.deepcopy(PLANAR), SOURCE)
    assert isinstance(scenario, Scenario)
    for spec in (
        "entry.angle=nan:1:5",
        "entry.angle=0:inf:5",
        "entry.angle=0:1:0",
        "entry.angle=0:1",
        "entry.angle=a:1:5",
    ):
        with pytest.raises(RunError, match="--sweep"):
            parse_sweep(scenario, spec)
    with pytest.raises(ScenarioError, match="entry.speed: not a differentiable scenario scalar"):
        parse_sweep(scenario, "entry.speed=0:1:5")
