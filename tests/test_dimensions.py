"""Correct in any dimension: the outcomes against closed forms on planar and 3D paths, the
geometry primitives in 3D, and every planar-only function refusing a 3D argument by name."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import needlejax as nj
from needlejax import _geometry as g
from needlejax import _planning as planning

STEPS = 64
LENGTH = 5.0
SHARPNESS = 100.0  # 1/cm: the soft minimum is below the exact one by at most log(m)/SHARPNESS


def straight(dimension):
    """A straight insertion of LENGTH cm at unit speed from the origin: along x in the plane,
    along z in 3D."""
    if dimension == 2:
        needle, entry, controls = nj.Needle(0.0, 1.0), jnp.zeros(3), nj.controls([(1, LENGTH)])
    else:
        needle = nj.spatial.Needle(0.0, 1.0)
        entry = nj.spatial.entry_state([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
        controls = nj.spatial.controls([(0.0, 0.0, LENGTH)])
    return nj.simulate_path(nj.Identity(), needle, controls, entry, solver=nj.FixedStep(STEPS))


def axis(dimension):
    """The straight insertion's direction."""
    return np.eye(dimension)[0 if dimension == 2 else 2]


def soft_min_gap(path):
    return math.log(path.t.shape[0]) / SHARPNESS


@pytest.fixture(scope="module", params=[2, 3], ids=["planar", "3d"])
def line(request):
    return request.param, straight(request.param)


def test_the_straight_path_runs_along_its_axis(line):
    dimension, path = line
    assert path.position.shape == (STEPS + 1, dimension)
    expected = np.linspace(0.0, LENGTH, STEPS + 1)[:, None] * axis(dimension)
    np.testing.assert_allclose(path.position, expected, atol=1e-12)


def test_path_length_and_final_distance_of_a_straight_insertion(line):
    dimension, path = line
    assert abs(float(nj.path_length(path)) - LENGTH) < 1e-9
    assert abs(float(nj.final_distance_squared(path, jnp.zeros(dimension))) - LENGTH**2) < 1e-9
    # A point 3 cm along the axis and 4 cm off it: the final tip, at 5 cm, is (5 − 3)² + 4²
    # away, squared.
    off = np.eye(dimension)[1]
    point = 3.0 * axis(dimension) + 4.0 * off
    assert abs(float(nj.final_distance_squared(path, jnp.asarray(point))) - (2.0**2 + 4.0**2)) < 1e-9


def test_closest_approach_to_a_point_off_the_line(line):
    """5 cm off the line, beside its midpoint (a saved point): the exact closest approach is
    5, and the soft minimum lies in [5 − log(m)/sharpness, 5]."""
    dimension, path = line
    point = 0.5 * LENGTH * axis(dimension) + 5.0 * np.eye(dimension)[1]
    approach = float(nj.closest_approach(path, jnp.asarray(point), sharpness=SHARPNESS))
    assert 5.0 - soft_min_gap(path) <= approach <= 5.0 + 1e-9
    # Elsewhere, beyond the end: the nearest saved point is the tip, 2 cm away along the axis.
    beyond = (LENGTH + 2.0) * axis(dimension)
    approach = float(nj.closest_approach(path, jnp.asarray(beyond), sharpness=SHARPNESS))
    assert 2.0 - soft_min_gap(path) <= approach <= 2.0 + 1e-9


def test_bounds_penalty_of_a_path_that_leaves_the_box(line):
    """The box ends at 4 cm along the axis: the penalty is the mean over the saved points of
    the squared distance past it, computed from the known grid."""
    dimension, path = line
    lower, upper = -np.ones(dimension), np.ones(dimension) * 10.0
    upper[np.argmax(axis(dimension))] = 4.0
    along = np.linspace(0.0, LENGTH, STEPS + 1)
    expected = np.mean(np.maximum(along - 4.0, 0.0) ** 2)
    penalty = float(nj.optimize.bounds_penalty(path, jnp.concatenate([lower, upper])))
    assert abs(penalty - expected) < 1e-12 and expected > 0
    inside = float(nj.optimize.bounds_penalty(path, jnp.concatenate([lower, np.full(dimension, 10.0)])))
    assert inside == 0.0


@pytest.mark.parametrize("dimension", [2, 3], ids=["planar", "3d"])
def test_closest_approach_to_the_centre_of_a_circle(dimension):
    """A whole turn in identity tissue is a circle of radius 1/κ about `entry + n/κ`: every
    saved point is 1/κ from its centre, so the soft minimum is 1/κ − log(m)/sharpness, up
    to the rollout's error."""
    curvature = 0.05
    turn = 2 * math.pi / curvature
    if dimension == 2:
        needle, entry, controls = nj.Needle(curvature, 1.0), jnp.zeros(3), nj.controls([(1, turn)])
        centre = jnp.array([0.0, 1.0 / curvature])
    else:
        needle = nj.spatial.Needle(curvature, 1.0)
        entry = nj.spatial.entry_state([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
        controls = nj.spatial.controls([(0.0, 0.0, turn)])
        centre = jnp.array([0.0, 0.0, 1.0 / curvature])
    path = nj.simulate_path(nj.Identity(), needle, controls, entry, solver=nj.FixedStep(256))
    radii = np.linalg.norm(np.asarray(path.position) - np.asarray(centre), axis=1)
    np.testing.assert_allclose(radii, 1.0 / curvature, atol=1e-6)
    approach = float(nj.closest_approach(path, centre, sharpness=SHARPNESS))
    assert abs(approach - (1.0 / curvature - soft_min_gap(path))) < 1e-6
    assert abs(float(nj.path_length(path)) - turn) < 1e-2  # chords of a 256-gon: 2πr(1 − sinc) ≈ 3e-3


# --- geometry primitives ----------------------------------------------------------------------


def test_dot_point_segment_distance_and_bounds_in_3d():
    rng = np.random.default_rng(0)
    u, v = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    np.testing.assert_allclose(g.dot(jnp.asarray(u), jnp.asarray(v)), np.sum(u * v, axis=1), rtol=1e-12)
    p, a, b = rng.normal(size=(3, 3))
    s = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
    expected = np.linalg.norm(p - (a + s * (b - a)))
    assert abs(float(g.point_segment_distance(jnp.asarray(p), jnp.asarray(a), jnp.asarray(b))) - expected) < 1e-12
    box = jnp.array([0.0, 0.0, 0.0, 1.0, 2.0, 3.0])
    points = jnp.array([[0.5, 1.0, 2.9], [0.5, 1.0, 3.1], [0.0, 2.0, 3.0], [-0.1, 1.0, 1.0]])
    assert g.in_bounds(points, box).tolist() == [True, False, True, False]


# --- planar-only functions refuse 3D arguments, naming them ---------------------------------

SPACE = g.workspace([0.0, 0.0, 10.0, 10.0], [[[4.0, 4.0], [6.0, 4.0], [6.0, 6.0]]], g.rectangle([8.0, 8.0], [1.0, 1.0]))


@pytest.mark.parametrize(
    "call, names",
    [
        (
            lambda path: nj.final_distance_squared(path, jnp.zeros(2)),
            ["final_distance_squared", "center", "(2,)", "(3,)"],
        ),
        (lambda path: nj.closest_approach(path, jnp.zeros(2)), ["closest_approach", "center"]),
        (lambda path: nj.optimize.bounds_penalty(path, jnp.zeros(4)), ["bounds_penalty", "bounds", "(4,)"]),
        (
            lambda path: nj.optimize.clearance_penalty(path, SPACE.obstacles),
            ["clearance_penalty", "path.position", "planar"],
        ),
        (lambda path: nj.optimize.bounds_residuals(path, jnp.zeros(4)), ["bounds_residuals", "bounds", "(4,)"]),
        (lambda path: nj.optimize.clearance_residuals(path, SPACE.obstacles), ["clearance_residuals", "path.position"]),
        (lambda path: g.path_feasible(path.position, SPACE, 0.05), ["path_feasible", "points", "(65, 3)"]),
        (lambda path: g.inside(path.position[0], SPACE.obstacles), ["inside", "p", "(3,)"]),
        (lambda path: g.signed_distance(path.position[0], SPACE.obstacles), ["inside", "p"]),
        (lambda path: g.path_clearance(path.position, SPACE.obstacles), ["path_clearance", "points"]),
        (lambda path: g.in_bounds(path.position, SPACE.bounds), ["in_bounds", "bounds", "(4,)"]),
        (lambda path: nj.Objective(jnp.zeros(2))(path), ["final_distance_squared", "center"]),
    ],
)
def test_a_planar_function_handed_3d_points_names_the_argument(call, names):
    path = straight(3)
    with pytest.raises(ValueError) as error:
        jax.jit(call)(path)  # at trace time, inside jit too
    for name in names:
        assert name in str(error.value), (name, str(error.value))


def test_a_3d_objective_in_the_path_dimension():
    path = straight(3)
    objective = nj.Objective(jnp.array([0.0, 0.0, 3.0]), bounds=jnp.array([-1.0, -1.0, -1.0, 1.0, 1.0, 4.0]))
    expected = 2.0**2 + float(objective.penalty) * float(nj.optimize.bounds_penalty(path, objective.bounds))
    assert abs(float(objective(path)) - expected) < 1e-9 and expected > 4.0


def test_the_planner_refuses_a_3d_needle_in_a_planar_workspace():
    problem = nj.PlanningProblem(
        tissue=nj.Identity(), needle=nj.spatial.Needle(0.05, 1.0),
        entry=nj.spatial.entry_state([1.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), workspace=SPACE,
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"3-dimensional .* workspace\.bounds has shape \(4,\)"):
        nj.plan(problem, config=nj.PlannerConfig(iterations=8))
    with pytest.raises(ValueError, match="workspace.bounds"):
        planning.samples(problem, 16)


@pytest.mark.slow
def test_the_sampler_draws_in_the_workspace_dimension():
    problem = nj.PlanningProblem(tissue=nj.Identity(), needle=nj.Needle(0.05, 1.0), entry=jnp.zeros(3), workspace=SPACE)
    points = np.asarray(planning.samples(problem, 40))
    assert points.shape == (40, 2)
    assert np.all((points >= 0.0) & (points <= 10.0))


def test_freedom_moves_any_entry_in_time_and_durations_but_only_a_planar_one_in_angle():
    needle = nj.spatial.Needle(0.05, 1.0)
    entry = nj.spatial.entry_state([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    controls = nj.spatial.Controls(jnp.zeros(3), jnp.zeros(3), jnp.array([4.0, 1.0, 6.0]), jnp.array([1.0, 0.0, 1.0]))
    base = nj.Insertion(entry, jnp.asarray(1.0), controls)
    freedom = nj.Freedom(entry_time=True, durations=True, time_range=(0.0, 10.0))
    moved = freedom.apply(jax.tree.map(lambda z: z + 0.5, freedom.unconstrained(base)), base)
    np.testing.assert_array_equal(moved.entry, entry)
    assert float(moved.entry_time) != 1.0
    durations = np.asarray(moved.controls.duration)
    assert durations[1] == 1.0 and durations[0] != 4.0 and durations[2] != 6.0  # the pause keeps its time
    with pytest.raises(ValueError, match=r"entry.angle move a planar entry .* base.entry has shape \(9,\)"):
        nj.Freedom(entry_angle=True).unconstrained(base)
    objective = nj.Objective(jnp.array([10.0, 0.0, 5.0]))
    with pytest.raises(ValueError, match="base.entry"):
        nj.optimize_insertion(nj.Identity(), needle, base, objective, nj.Freedom(entry_angle=True), starts=2, steps=2)
    with pytest.raises(ValueError, match=r"entry_edge: expected two points of the entry's dimension, shape \(2, 3\)"):
        nj.Freedom(entry_along=True, entry_edge=[[0.0, 0.0], [1.0, 0.0]]).unconstrained(base)


@pytest.mark.slow
def test_a_3d_insertion_is_optimized_in_time_and_duration():
    """Identity tissue, a straight 3D needle: the duration that brings the tip to a point on
    its line is the distance, whatever the entry time."""
    needle = nj.spatial.Needle(0.0, 1.0)
    entry = nj.spatial.entry_state([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    base = nj.Insertion(entry, jnp.asarray(0.0), nj.spatial.controls([(0.0, 0.0, 3.0)]))
    result = nj.optimize_insertion(
        nj.Identity(), needle, base, nj.Objective(jnp.array([0.0, 0.0, 7.0])), nj.Freedom(durations=True),
        starts=2, steps=60, optimizer=optax.adam(0.2), solver=nj.FixedStep(8),
    )  # fmt: skip
    best = int(jnp.argmin(result.value))
    assert abs(float(result.insertion.controls.duration[best, 0]) - 7.0) < 1e-2


# --- gradients of every outcome, planar and 3D -------------------------------------------------

GRADIENT_PARAMETERS = {"curvature": 0.06, "duration": 7.0, "amplitude": 0.3, "entry.time": 1.0}


def outcome_values(values, dimension):
    """Every dimension-generic outcome of one insertion, as a function of the needle, the
    map and the entry time: planar in a periodic stretch, 3D in breathing tissue."""
    if dimension == 2:
        psi = nj.PeriodicStretch(values["amplitude"], 0.4)
        needle, entry = nj.Needle(values["curvature"], 1.0), jnp.array([0.0, 0.0, 0.3])
        controls = nj.Controls(jnp.array([1.0]), values["duration"][None])
        centre, bounds = jnp.array([6.0, 3.0]), jnp.array([-1.0, -1.0, 5.0, 5.0])
    else:
        psi = nj.Breathing(values["amplitude"], 0.8, 6.0)
        needle = nj.spatial.Needle(values["curvature"], 1.0)
        entry = nj.spatial.entry_state([1.0, 0.0, 0.0], [1.0, 0.2, 0.3], [0.0, 0.0, 1.0])
        controls = nj.spatial.Controls(jnp.zeros(1), jnp.array([0.2]), values["duration"][None], jnp.ones(1))
        centre, bounds = jnp.array([6.0, 3.0, 2.0]), jnp.array([-1.0, -1.0, -1.0, 5.0, 5.0, 5.0])
    path = nj.simulate_path(psi, needle, controls, entry, values["entry.time"], solver=nj.FixedStep(32))
    return jnp.stack(
        [
            nj.final_distance_squared(path, centre),
            nj.closest_approach(path, centre, sharpness=2.0),
            nj.path_length(path),
            nj.optimize.bounds_penalty(path, bounds),
        ]
    )


@pytest.mark.slow
@pytest.mark.parametrize("dimension", [2, 3], ids=["planar", "3d"])
def test_outcome_gradients_match_central_differences(dimension):
    values = {k: jnp.asarray(v) for k, v in GRADIENT_PARAMETERS.items()}
    forward = jax.jit(lambda v: outcome_values(v, dimension))
    assert float(forward(values)[3]) > 0  # the path leaves the bounds: every outcome is active
    # Reverse mode against differences (forward mode equals reverse mode on both needles:
    # tests/test_optimize.py and tests/test_spatial_needle.py).
    reverse = jax.jit(jax.jacrev(lambda v: outcome_values(v, dimension)))(values)
    for key, value in GRADIENT_PARAMETERS.items():
        h = 1e-5 * abs(value)
        f = {k: forward({**values, key: jnp.asarray(value + k * h)}) for k in (-2, -1, 1, 2)}
        central = (8 * (f[1] - f[-1]) - (f[2] - f[-2])) / (12 * h)
        np.testing.assert_allclose(reverse[key], central, rtol=1e-6, atol=1e-9, err_msg=key)
