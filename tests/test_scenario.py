import jax.numpy as jnp
import numpy as np
import pytest

import needlejax as nj
from needlejax.scenario import ScenarioError, apply_override, load, parse_value, validate

BASE = {
    "needle": {"curvature": 0.0468, "speed": 1.0},
    "tissue": {"map": "periodic_stretch", "amplitude": 0.2, "omega": 0.5},
    "entry": {"x": 0.0, "y": 0.0, "angle": 0.3},
    "insertion": {"segments": [{"bevel": 1, "duration": 5.0}, {"bevel": -1, "duration": 2.0}]},
}


def with_change(path, value):
    import copy

    raw = copy.deepcopy(BASE)
    apply_override(raw, f"{path}={value}")
    return raw


def test_defaults_and_parameters():
    scenario = validate(BASE, "s.toml")
    assert scenario.data["entry"]["time"] == 0.0
    assert scenario.parameters() == {
        "entry.x": 0.0, "entry.y": 0.0, "entry.angle": 0.3, "entry.time": 0.0,
        "needle.curvature": 0.0468, "needle.speed": 1.0,
        "tissue.amplitude": 0.2, "tissue.omega": 0.5,
        "insertion.segments.0.duration": 5.0, "insertion.segments.1.duration": 2.0,
        "insertion.segments.0.duty": 0.0, "insertion.segments.1.duty": 0.0,
    }  # fmt: skip
    assert isinstance(scenario.solver(), nj.Adaptive) and isinstance(scenario.solver(batch=True), nj.FixedStep)


def test_problem_takes_values():
    scenario = validate(BASE, "s.toml")
    psi, needle, ctrl, entry, t0 = scenario.problem({"tissue.amplitude": 0.5, "entry.angle": 1.0})
    np.testing.assert_allclose(psi(jnp.array([2.0, 1.0]), np.pi), [2.0 * (1 + 0.5 * np.sin(0.5 * np.pi)), 1.0])
    np.testing.assert_allclose(entry, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(ctrl.bevel, [1, -1])
    np.testing.assert_allclose(ctrl.duration, [5.0, 2.0])
    assert needle.curvature == 0.0468 and t0 == 0.0


def test_overrides():
    assert parse_value("3") == 3 and parse_value("0.9") == 0.9 and parse_value("identity") == "identity"
    raw = with_change("insertion.segments.1.duration", 8)
    assert raw["insertion"]["segments"][1]["duration"] == 8
    raw = with_change("entry.time", 2.5)
    assert validate(raw).data["entry"]["time"] == 2.5
    raw = with_change("planner.seed", 3)  # a new section may be created
    assert validate(raw).data["planner"]["seed"] == 3
    with pytest.raises(ScenarioError, match="insertion.segments.5: expected a list index below 2"):
        with_change("insertion.segments.5.duration", 1)
    with pytest.raises(ScenarioError, match="expected KEY=VALUE"):
        apply_override({}, "entry.angle")


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("needle.stiffness", 3, r"needle.stiffness: expected a known key of \[needle\]"),
        ("needle.curvature", '"high"', "needle.curvature: expected a finite number, got 'high'"),
        ("needle.speed", 0, "needle.speed: expected a positive speed"),
        ("entry.angle", "true", "entry.angle: expected a finite number, got True"),
        ("insertion.segments.0.duration", 0, "insertion.segments.0.duration: expected a positive duration"),
        ("insertion.segments.0.duration", -2.0, "insertion.segments.0.duration: expected a positive duration"),
        ("insertion.segments.1.bevel", 2, "insertion.segments.1.bevel: expected 1, -1, or 0"),
        ("insertion.segments.1.speed", 3, "insertion.segments.1.speed: expected a known key of a segment"),
        ("tissue.map", '"wobble"', "tissue.map: expected a known map, not 'wobble'"),
        ("tissue.frequency", 3, "tissue.frequency: expected a parameter of map 'periodic_stretch'"),
        ("tissue.amplitude", '"big"', "tissue.amplitude: expected a finite number, got 'big'"),
        ("planner.stop", '"never"', 'planner.stop: expected "budget" or "first_solution"'),
        ("planner.iterations", 0, "planner.iterations: expected a positive integer"),
        ("solver.method", '"euler"', 'solver.method: expected "adaptive" or "fixed"'),
        ("oops.key", 1, "oops: expected a known section"),
    ],
)
def test_validation_messages_name_the_key(path, value, message):
    raw = with_change(path, value)
    with pytest.raises(ScenarioError, match=message):
        validate(raw, "bad.toml")


def test_missing_required_key():
    raw = {**BASE, "needle": {"speed": 1.0}}
    with pytest.raises(ScenarioError, match=r"needle.curvature: expected a value \(this key is required\)"):
        validate(raw)


WORKSPACE = {
    "workspace": {
        "bounds": [0.0, -10.0, 40.0, 40.0],
        "obstacles": [[[10.0, 5.0], [14.0, 5.0], [14.0, 12.0], [10.0, 12.0]]],
    },
    "target": {"center": [20.0, 25.0], "half_size": [1.5, 1.5]},
}


@pytest.mark.parametrize(
    "change, message",
    [
        ({"workspace": {"bounds": [0, 0, -1, 5]}}, "workspace.bounds: expected xmin < xmax"),
        (
            {"workspace": {"bounds": [0, -10, 40, 40], "obstacles": [[[0, 0], [1, 1]]]}},
            "workspace.obstacles.0: expected a polygon with at least 3",
        ),
        (
            {"workspace": {"bounds": [0, -10, 40, 40], "obstacles": [[[1, 1], [5, 5], [5, 1], [1, 5]]]}},
            "workspace.obstacles.0: expected a simple polygon",
        ),
        (
            {"target": {"center": [60.0, 25.0], "half_size": [1.0, 1.0]}},
            "target: expected a target inside the bounds",
        ),
        (
            {"entry": {"x": 12.0, "y": 8.0, "angle": 0.0}},
            "entry: expected an entry outside obstacle workspace.obstacles.0",
        ),
        ({"entry": {"x": -5.0, "y": 8.0, "angle": 0.0}}, "entry: expected an entry inside workspace.bounds"),
    ],
)
def test_workspace_validation(change, message):
    raw = {**BASE, **WORKSPACE, **change}
    with pytest.raises(ScenarioError, match=message):
        validate(raw)


def test_workspace_accepts_entry_on_the_edge_and_polygon_target():
    raw = {**BASE, **WORKSPACE, "target": {"polygon": [[20, 20], [25, 20], [22, 26]]}}
    scenario = validate(raw)
    assert scenario.data["target"]["polygon"] == [[20, 20], [25, 20], [22, 26]]
    assert scenario.data["entry"] | raw["entry"] == scenario.data["entry"]  # on the bounds' edge, and kept


def test_load_reports_file_problems(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[needle\ncurvature = 1")
    with pytest.raises(ScenarioError, match="broken.toml: not valid TOML"):
        load(broken)


def test_a_module_class_from_a_module_is_a_map():
    """`map = "module:Class"` with an `equinox.Module` class: its fields are the parameters."""
    from maps import Swirl

    raw = {**BASE, "tissue": {"map": "maps:Swirl", "strength": 0.3, "width": 10.0}}
    scenario = validate(raw, "s.toml")
    psi = scenario.tissue_map({"tissue.strength": 0.1})
    assert isinstance(psi, Swirl) and float(psi.strength) == 0.1 and float(psi.width) == 10.0
    assert {"tissue.strength", "tissue.width"} <= set(scenario.parameters())
    with pytest.raises(
        ScenarioError, match=r"tissue.colour: expected a parameter of map 'maps:Swirl' \(strength, omega, width\)"
    ):
        validate({**BASE, "tissue": {"map": "maps:Swirl", "colour": 1.0}}, "s.toml")


def test_polygon_validation_agrees_with_shapely_on_random_polygons():
    """Random vertex orders (mostly self-intersecting) and star polygons (simple): an
    obstacle is accepted exactly when shapely calls it a valid polygon."""
    import shapely

    rng = np.random.default_rng(11)
    accepted = rejected = 0
    for i in range(300):
        count = int(rng.integers(3, 9))
        if i % 2:
            angles = np.sort(rng.uniform(0, 2 * np.pi, count))  # a star: simple unless degenerate
        else:
            angles = rng.uniform(0, 2 * np.pi, count)  # any order: edges may cross
        radii = rng.uniform(0.5, 3.0, count)
        outline = np.column_stack([20 + radii * np.cos(angles), 20 + radii * np.sin(angles)]).round(3).tolist()
        raw = {**BASE, **WORKSPACE, "workspace": {"bounds": [0.0, -10.0, 40.0, 40.0], "obstacles": [outline]}}
        expected = shapely.Polygon(outline).is_valid
        try:
            validate(raw, "s.toml")
            assert expected, outline
            accepted += 1
        except ScenarioError as error:
            assert not expected and "workspace.obstacles.0: expected a simple polygon" in str(error), outline
            rejected += 1
    assert accepted > 100 and rejected > 50  # both kinds were tried
