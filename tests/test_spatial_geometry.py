"""3D planning geometry (docs/model3d.md, "Planning in 3D") against independent NumPy code
written here: the segment–segment distance by another method, sphere and capsule clearance
of polylines by loops, the box, the target ball, and the workspace checks."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from needlejax import _geometry as g3
from needlejax._errors import InputError


def point_segment(p, a, b):
    ab = b - a
    s = 0.0 if ab @ ab == 0 else min(max((p - a) @ ab / (ab @ ab), 0.0), 1.0)
    return np.linalg.norm(p - (a + s * ab))


def reference_distance(p0, p1, q0, q1):
    """|p0 + s d1 − q0 − t d2|² is a convex quadratic on the unit square: its minimum is the
    interior critical point when that lies inside, else on an edge, where one parameter is 0
    or 1 and the distance is an endpoint's to the other segment."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    edges = [point_segment(p0, q0, q1), point_segment(p1, q0, q1), point_segment(q0, p0, p1), point_segment(q1, p0, p1)]
    matrix = np.array([[d1 @ d1, -(d1 @ d2)], [-(d1 @ d2), d2 @ d2]])
    if abs(np.linalg.det(matrix)) > 1e-12 * max(1.0, matrix[0, 0] * matrix[1, 1]):
        s, t = np.linalg.solve(matrix, [-(d1 @ r), d2 @ r])
        if 0 <= s <= 1 and 0 <= t <= 1:
            edges.append(np.linalg.norm(r + s * d1 - t * d2))
    return min(edges)


@pytest.mark.parametrize("size", [2, 3])
def test_segment_distance_matches_the_square_s_edges_and_interior(size):
    rng = np.random.default_rng(size)
    p0, p1, q0, q1 = rng.normal(size=(4, 2000, size)) * rng.uniform(0.1, 3.0, size=(4, 2000, 1))
    ours = np.asarray(jax.jit(g3.segment_segment_distance)(*(jnp.asarray(x) for x in (p0, p1, q0, q1))))
    reference = np.array([reference_distance(*rows) for rows in zip(p0, p1, q0, q1, strict=True)])
    np.testing.assert_allclose(ours, reference, rtol=1e-10, atol=1e-12)


def test_segment_distance_in_the_degenerate_cases():
    cases = {  # (p0, p1, q0, q1): distance
        "parallel, overlapping": ([0, 0, 0], [4, 0, 0], [1, 2, 0], [6, 2, 0], 2.0),
        "parallel, apart along the line": ([0, 0, 0], [1, 0, 0], [3, 1, 0], [5, 1, 0], np.hypot(2.0, 1.0)),
        "collinear, apart": ([0, 0, 0], [1, 0, 0], [3, 0, 0], [5, 0, 0], 2.0),
        "crossing": ([-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], 0.0),
        "skew": ([-1, 0, 0], [1, 0, 0], [0, -1, 3], [0, 1, 3], 3.0),
        "a point and a segment": ([0, 2, 0], [0, 2, 0], [-1, 0, 0], [1, 0, 0], 2.0),
        "a segment and a point": ([-1, 0, 0], [1, 0, 0], [3, 0, 1], [3, 0, 1], np.hypot(2.0, 1.0)),
        "two points": ([0, 0, 0], [0, 0, 0], [1, 2, 2], [1, 2, 2], 3.0),
    }
    for name, (*ends, expected) in cases.items():
        ours = float(g3.segment_segment_distance(*(jnp.asarray(e, dtype=float) for e in ends)))
        assert abs(ours - expected) < 1e-12, name
        # symmetric, and the same with either segment reversed
        p0, p1, q0, q1 = (jnp.asarray(e, dtype=float) for e in ends)
        for args in ((q0, q1, p0, p1), (p1, p0, q0, q1), (p0, p1, q1, q0)):
            assert abs(float(g3.segment_segment_distance(*args)) - expected) < 1e-12, name


WORKSPACE = {
    "bounds": [-10.0, -10.0, 0.0, 10.0, 10.0, 20.0],
    "spheres": [{"center": [0.0, 0.0, 10.0], "radius": 2.0}, {"center": [5.0, 5.0, 5.0], "radius": 1.0}],
    "capsules": [{"a": [-10.0, 4.0, 15.0], "b": [10.0, 4.0, 15.0], "radius": 0.5}],
    "target": {"center": [0.0, 0.0, 18.0], "radius": 1.0},
}


def reference_clearance(points):
    """Loops over chords and obstacles: a chord's distance to a sphere's centre, and to a
    capsule's axis by the square's edges and interior."""
    best = np.inf
    for a0, a1 in itertools.pairwise(points):
        for sphere in WORKSPACE["spheres"]:
            best = min(best, point_segment(np.asarray(sphere["center"]), a0, a1) - sphere["radius"])
        for capsule in WORKSPACE["capsules"]:
            axis = (np.asarray(capsule["a"]), np.asarray(capsule["b"]))
            best = min(best, reference_distance(a0, a1, *axis) - capsule["radius"])
    return best


def test_clearance_of_random_polylines_matches_loops():
    space = g3.spatial_workspace(**WORKSPACE)
    rng = np.random.default_rng(0)
    clearance = jax.jit(g3.spatial_path_clearance)
    for _ in range(30):
        points = np.cumsum(rng.normal(scale=1.5, size=(12, 3)), axis=0) + [0.0, 0.0, 8.0]
        assert abs(float(clearance(jnp.asarray(points), space.obstacles)) - reference_clearance(points)) < 1e-10


def test_a_chord_through_a_sphere_is_caught_though_its_ends_are_clear():
    space = g3.spatial_workspace(**WORKSPACE)
    points = jnp.array([[-4.0, 0.0, 10.0], [4.0, 0.0, 10.0]])  # both ends 2 cm outside the sphere
    assert float(g3.obstacle_distance(points, space.obstacles).min()) == pytest.approx(2.0)
    assert float(g3.spatial_path_clearance(points, space.obstacles)) == pytest.approx(-2.0)
    assert not bool(g3.spatial_path_feasible(points, space, 0.0))
    beside = jnp.array([[-4.0, -3.0, 10.0], [4.0, -3.0, 10.0]])  # 1 cm from the sphere
    assert bool(g3.spatial_path_feasible(beside, space, 0.99)) and not bool(
        g3.spatial_path_feasible(beside, space, 1.01)
    )
    vessel = jnp.array([[0.0, 3.0, 12.0], [0.0, 3.0, 18.0]])  # crosses the capsule's axis 1 cm away
    assert float(g3.spatial_path_clearance(vessel, space.obstacles)) == pytest.approx(0.5)
    outside = jnp.array([[0.0, -3.0, 10.0], [0.0, -3.0, 20.5]])  # leaves the box through zmax
    assert not bool(g3.spatial_path_feasible(outside, space, 0.0))


def test_padding_changes_nothing_and_sizes_share_compilations():
    space = g3.spatial_workspace(**WORKSPACE)
    assert space.obstacles.spheres.center.shape == (4, 3) and space.obstacles.capsules.a.shape == (4, 3)
    alone = g3.spatial_workspace(WORKSPACE["bounds"], [WORKSPACE["spheres"][0]], [], WORKSPACE["target"])
    far = jnp.array([[-4.0, -3.0, 10.0], [4.0, -3.0, 10.0]])
    assert float(g3.spatial_path_clearance(far, alone.obstacles)) == pytest.approx(1.0)
    assert float(g3.obstacle_distance(jnp.array([0.0, 0.0, 13.0]), alone.obstacles)) == pytest.approx(1.0)


def test_the_target_ball_is_closed():
    ball = g3.spatial_workspace(**WORKSPACE).target
    points = jnp.array([[0.0, 0.0, 17.0], [0.0, 0.0, 16.999], [0.6, 0.8, 18.0]])
    assert g3.in_ball(points, ball).tolist() == [True, False, True]


def test_planar_points_are_refused_by_name():
    space = g3.spatial_workspace(**WORKSPACE)
    for call, name in (
        (lambda: g3.spatial_path_clearance(jnp.zeros((3, 2)), space.obstacles), "spatial_path_clearance: points"),
        (lambda: g3.spatial_path_feasible(jnp.zeros((3, 2)), space, 0.1), "spatial_path_feasible: points"),
        (lambda: g3.obstacle_distance(jnp.zeros(2), space.obstacles), "obstacle_distance: p"),
        (lambda: g3.in_ball(jnp.zeros(2), space.target), "in_ball: p"),
    ):
        with pytest.raises(ValueError, match=f"{name} has shape .*takes points of shape"):
            call()


@pytest.mark.parametrize(
    "change, key",
    [
        ({"bounds": [0.0, 0.0, 0.0, 1.0, 1.0]}, "workspace.bounds"),
        ({"bounds": [0.0, 0.0, 5.0, 1.0, 1.0, 5.0]}, "workspace.bounds"),
        ({"spheres": [{"center": [0.0, 0.0], "radius": 1.0}]}, "workspace.spheres.0.center"),
        ({"spheres": [{"center": [0.0, 0.0, 1.0], "radius": 0.0}]}, "workspace.spheres.0.radius"),
        ({"capsules": [{"a": [0.0, 0.0, 1.0], "radius": 1.0}]}, "workspace.capsules.0.b"),
        ({"capsules": [{"a": [0, 0, 1], "b": [1, 1, 1], "radius": -1.0}]}, "workspace.capsules.0.radius"),
        ({"target": {"center": [0.0, 0.0, 19.5], "radius": 1.0}}, "target"),
        ({"target": {"center": [0.0, 0.0, 10.5], "radius": 1.0}}, "target"),
        ({"target": {"center": [0.0, 0.0, 18.0], "radius": 0.0}}, "target.radius"),
    ],
)
def test_bad_workspaces_name_the_key(change, key):
    with pytest.raises(InputError) as error:
        g3.spatial_workspace(**(WORKSPACE | change))
    assert error.value.argument == key


def test_the_clearance_residuals_of_a_3d_path_are_the_depths_inside_the_margin():
    import needlejax as nj

    space = g3.spatial_workspace(**WORKSPACE)
    entry = nj.spatial.entry_state([-6.0, -2.2, 10.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    path = nj.simulate_path(nj.Identity(), nj.spatial.Needle(0.0, 1.0), nj.spatial.controls([(0.0, 0.0, 12.0)]), entry)
    residuals = np.asarray(nj.optimize.clearance_residuals(path, space.obstacles, margin=0.5))
    points = np.asarray(path.position)
    depth = np.array([max(0.5 - (np.linalg.norm(p - [0.0, 0.0, 10.0]) - 2.0), 0.0) for p in points])
    np.testing.assert_allclose(residuals, depth / np.sqrt(len(points)), atol=1e-12)
    assert residuals.max() > 0  # the straight path passes 0.2 cm from the sphere
    with pytest.raises(ValueError, match="clearance_residuals: path.position has shape .*spatial"):
        planar = nj.simulate_path(nj.Identity(), nj.Needle(0.05, 1.0), nj.controls([(1, 5.0)]), jnp.zeros(3))
        nj.optimize.clearance_residuals(planar, space.obstacles)
