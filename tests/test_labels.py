"""Obstacles and targets from a label image (docs/images.md): φ at the voxel centres against
brute-force distances, within one voxel of the shape drawn, chords against dense sampling
of φ, the polyline clearance a lower bound, a cropped read the same as a whole one, the
refusals, and (slow) p̂ and plans against the analytic workspace the labels were drawn from,
in 2D and 3D."""

import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import SimpleITK as sitk
from shapely.geometry import LineString, box

import needlejax as nj

ROOT = Path(__file__).resolve().parent.parent


def _image(labels, spacing, origin, direction=None):
    """A SimpleITK image of a `(x, y[, z])`-indexed array, spacing and origin in mm."""
    image = sitk.GetImageFromArray(np.ascontiguousarray(np.asarray(labels).T))
    image.SetSpacing(tuple(float(s) for s in spacing))
    image.SetOrigin(tuple(float(o) for o in origin))
    if direction is not None:
        image.SetDirection(tuple(np.asarray(direction, float).ravel()))
    return image


def _centres(shape, spacing, origin, direction=None):
    """The voxel centres, cm, shape `(*shape, d)`."""
    d = len(shape)
    direction = np.eye(d) if direction is None else np.asarray(direction, float)
    index = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    return (np.asarray(origin) + index @ (direction * np.asarray(spacing)).T) / 10


def _brute_force(mask, centres, spacing):
    """φ by its definition: outside, the distance to the nearest inside centre less s/2;
    inside, minus the distance to the nearest outside centre plus s/2 (cm)."""
    points, inside = centres.reshape(-1, centres.shape[-1]), mask.ravel()
    gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
    half = min(spacing) / 20
    to_inside = np.min(np.where(inside[None], gaps, np.inf), axis=1)
    to_outside = np.min(np.where(~inside[None], gaps, np.inf), axis=1)
    return np.where(inside, half - to_outside, to_inside - half).reshape(mask.shape)


ROTATION = [[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]]


@pytest.mark.parametrize(
    "shape, spacing, origin, direction",
    [((36, 28), (0.5, 0.8), (-3.0, 2.0), ROTATION), ((13, 11, 9), (1.0, 0.7, 1.2), (5.0, -2.0, 1.0), None)],
    ids=["2D rotated", "3D anisotropic"],
)
def test_distance_at_the_voxel_centres_is_its_definition(shape, spacing, origin, direction):
    """The B-spline interpolates: at every voxel centre in the bounds φ is the brute-force
    distance, for an irregular blob, anisotropic voxels and a rotated grid."""
    rng = np.random.default_rng(len(shape))
    centres = _centres(shape, spacing, origin, direction)
    middle = centres.reshape(-1, len(shape)).mean(axis=0)
    wobble = 1 + 0.3 * np.sin(3 * np.arctan2(centres[..., 1] - middle[1], centres[..., 0] - middle[0]))
    extent = np.ptp(centres.reshape(-1, len(shape)), axis=0)
    mask = np.linalg.norm((centres - middle) / extent, axis=-1) < 0.2 * wobble
    labels = np.where(mask, 7, np.where(rng.uniform(size=shape) < 0.1, 3, 0)).astype(np.int16)
    d = len(shape)
    half = 0.3 * np.min(extent)  # inside the grid however it is turned
    bounds = np.concatenate([middle - half, middle + half])
    space = nj.label_workspace(_image(labels, spacing, origin, direction), obstacles=[7], target=3, bounds=bounds)
    assert space.dimension == d
    inside = np.all((centres >= bounds[:d]) & (centres <= bounds[d:]), axis=-1)
    got = _each(space, "point_clearance", jnp.asarray(centres[inside]))
    np.testing.assert_allclose(np.asarray(got), _brute_force(mask, centres, spacing)[inside], atol=1e-9)


def _disc_workspace(d, spacing_mm=0.5):
    """A ball (radius 1 cm at 3 cm on every axis) labelled 1 and a smaller one (0.5 cm, 2 cm
    on along x) labelled 2, on a grid over [0, 6] cm per axis (coarser in 3D)."""
    count = int(round(60 / spacing_mm)) + 1
    centres = _centres((count,) * d, (spacing_mm,) * d, (0.0,) * d)
    obstacle, target = np.full(d, 3.0), np.full(d, 3.0) + np.eye(d)[0] * 2.0
    labels = np.zeros((count,) * d, np.uint8)
    labels[np.linalg.norm(centres - obstacle, axis=-1) <= 1.0] = 1
    labels[np.linalg.norm(centres - target, axis=-1) <= 0.5] = 2
    space = nj.label_workspace(_image(labels, (spacing_mm,) * d, (0.0,) * d), obstacles=1, target=2)
    return space, obstacle, target


@pytest.mark.parametrize("d, spacing", [(2, 0.5), (3, 1.0)])
def test_zero_set_is_within_one_voxel_of_the_shape_drawn(d, spacing):
    space, obstacle, target = _disc_workspace(d, spacing)
    np.testing.assert_allclose(np.asarray(space.bounds), [spacing / 10] * d + [6 - spacing / 10] * d)
    points = jnp.asarray(np.random.default_rng(d).uniform(0.2, 5.8, (3000, d)))
    clearance = _each(space, "point_clearance", points)
    depth = _each(space, "target_depth", points)
    h = spacing / 10
    assert np.max(np.abs(clearance - (np.linalg.norm(points - obstacle, axis=1) - 1.0))) <= h
    assert np.max(np.abs(depth - (0.5 - np.linalg.norm(points - target, axis=1)))) <= h
    np.testing.assert_allclose(np.asarray(space.target_center()), target, atol=1e-12)
    lower, upper = space.target_box()
    np.testing.assert_allclose(np.asarray(lower), target - 0.5 - h / 2, atol=h)
    np.testing.assert_allclose(np.asarray(upper), target + 0.5 + h / 2, atol=h)


@jax.jit
def _along(field, points):
    return jax.vmap(field)(points)


@eqx.filter_jit
def _each(space, method: str, points):
    """`space.method` at each point, as one program (eagerly, `vmap` runs and compiles each
    operation alone)."""
    return jax.vmap(getattr(space, method))(points)


@eqx.filter_jit
def _at(space, method: str, *args):
    """`space.method(*args)` as one program."""
    return getattr(space, method)(*args)


def _first_sampled(field, a, b, inclusive, count=100_001):
    f = np.linspace(0.0, 1.0, count)
    values = np.asarray(_along(field, jnp.asarray(a + f[:, None] * (b - a))))
    hits = np.nonzero(values <= 0 if inclusive else values < 0)[0]
    return f[hits[0]] if hits.size else np.inf


@pytest.mark.parametrize("d", [2, 3])
def test_crossings_are_the_first_sampled_ones_even_grazing(d):
    """Sphere tracing finds the first zero of φ along a chord, to the dense sampling's
    resolution (1e-5 of the chord), on random chords and on chords that dip into the ball by
    1 mm down to 10 µm between their ends."""
    space, obstacle, target = _disc_workspace(d, 0.5 if d == 2 else 1.0)
    rng = np.random.default_rng(10 + d)
    chords = [rng.uniform(0.2, 5.8, (2, d)) for _ in range(6)]
    across = np.eye(d)[1]
    radius = 1.0 + float(space.obstacles(jnp.asarray(obstacle + across)))  # the zero set's
    for dip in (0.1, 0.01, 0.001):
        level = obstacle + across * (radius - dip)
        chords.append(np.stack([level - 2.5 * np.eye(d)[0], level + 1.5 * np.eye(d)[0]]))
    chords.append(np.stack([obstacle, obstacle + 2 * across]))  # starts inside: 0
    a, b = (jnp.asarray(np.stack(c)) for c in zip(*chords, strict=True))
    got = jax.jit(jax.vmap(space.crossings))(a, b)
    for k in range(len(chords)):
        ak, bk = np.asarray(a[k]), np.asarray(b[k])
        for kind, field, inclusive in (("obstacle", space.obstacles, False), ("target", space.target, True)):
            sampled = _first_sampled(field, ak, bk, inclusive)
            value = float(getattr(got, kind)[k])
            assert (math.isinf(value) and math.isinf(sampled)) or abs(value - sampled) <= 2e-5, (k, kind)
    assert all(float(got.obstacle[k]) < 1 for k in range(6, 9))  # the grazing chords are caught
    assert float(got.obstacle[-1]) == 0.0


@pytest.mark.parametrize("d", [2, 3])
def test_polyline_clearance_is_a_lower_bound_within_its_slack(d):
    space, obstacle, _ = _disc_workspace(d, 0.5 if d == 2 else 1.0)
    rng = np.random.default_rng(20 + d)
    field = space.obstacles
    for _ in range(4):
        points = np.cumsum(rng.normal(0.0, 0.6, (6, d)), axis=0) + obstacle - 1.5
        bound = float(_at(space, "clearance", jnp.asarray(points)))
        f = np.linspace(0, 1, 2001)[:, None, None]
        dense = (points[:-1] + f * (points[1:] - points[:-1])).reshape(-1, d)
        least = float(jnp.min(_along(field, jnp.asarray(dense))))
        slack = float(field.lipschitz) * np.max(np.linalg.norm(np.diff(points, axis=0), axis=1)) / 7 / 2
        assert bound <= least + 1e-12
        assert least - bound <= slack


def test_a_file_read_over_the_bounds_is_the_whole_image_read(tmp_path):
    """Only the bounds and the margin are read from the file: distances up to the margin are
    those of the whole image; the file's path and a `SimpleITK.Image` give the same field."""
    rng = np.random.default_rng(5)
    shape, spacing = (90, 80, 40), (1.0, 1.0, 1.5)
    labels = (rng.uniform(size=shape) < 0.002).astype(np.uint8) * 4
    labels[10:20, 12:30, 5:25] = 9
    labels[30:34, 60:70, 10:14] = 9
    image = _image(labels, spacing, (0.0, 0.0, 0.0))
    path = tmp_path / "labels.mha"
    sitk.WriteImage(image, str(path))
    bounds = [0.8, 1.2, 0.9, 2.6, 2.4, 3.0]
    part = nj.label_workspace(path, obstacles=[9], target=4, bounds=bounds, margin=0.5)
    whole = nj.label_workspace(image, obstacles=[9], target=4, bounds=bounds, margin=10.0)
    points = jnp.asarray(rng.uniform(bounds[:3], bounds[3:], (2000, 3)))
    near, far = _each(part, "point_clearance", points), _each(whole, "point_clearance", points)
    close = np.abs(np.asarray(far)) < 0.5 - 0.3
    assert close.sum() > 500
    np.testing.assert_allclose(np.asarray(near)[close], np.asarray(far)[close], atol=1e-6)
    assert part.obstacles.spline.coefficients.size < whole.obstacles.spline.coefficients.size / 2


def test_analytic_obstacles_and_target_beside_the_labels():
    """With `workspace`, its obstacles count beside the labels' and, without `target`, its
    target is the target."""
    space, obstacle, _ = _disc_workspace(2)
    analytic = nj.workspace(
        [0.0, 0.0, 6.0, 6.0], [nj.rectangle([1.0, 1.0], [0.3, 0.3])], nj.rectangle([5, 5], [0.4, 0.4])
    )
    centres = _centres((121, 121), (0.5, 0.5), (0.0, 0.0))
    array = (np.linalg.norm(centres - obstacle, axis=-1) <= 1.0).astype(np.uint8)
    labels = _image(array, (0.5, 0.5), (0.0, 0.0))
    both = nj.label_workspace(labels, obstacles=[1], workspace=analytic)
    np.testing.assert_array_equal(np.asarray(both.bounds), np.asarray(analytic.bounds))
    points = jnp.asarray([[1.0, 1.0], [3.0, 3.0], [4.0, 1.0]])
    expected = np.minimum(_each(analytic, "point_clearance", points), _each(space, "point_clearance", points))
    np.testing.assert_allclose(_each(both, "point_clearance", points), expected, atol=1e-12)
    points = jnp.asarray([[5.0, 5.0], [5.3, 4.7], [3.0, 3.0]])
    inside = _each(both, "target_contains", points)
    np.testing.assert_array_equal(inside, _each(analytic, "target_contains", points))
    assert bool(inside[0]) and not bool(inside[2])
    np.testing.assert_array_equal(np.asarray(both.target_center()), np.asarray(analytic.target_center()))
    chord = both.crossings(jnp.asarray([0.2, 0.2]), jnp.asarray([5.0, 5.0]))
    assert float(chord.obstacle) == pytest.approx(
        float(analytic.crossings(jnp.asarray([0.2, 0.2]), jnp.asarray([5.0, 5.0])).obstacle)
    )


def test_the_field_is_differentiable():
    """φ is C² inside the grid: its gradient against central differences."""
    space, _, _ = _disc_workspace(3, 1.0)
    p = jnp.asarray([3.9, 3.3, 2.4])
    gradient = jax.grad(space.point_clearance)(p)
    step = 1e-5
    numeric = [
        (space.point_clearance(p + step * e) - space.point_clearance(p - step * e)) / (2 * step) for e in jnp.eye(3)
    ]
    np.testing.assert_allclose(np.asarray(gradient), np.asarray(numeric), rtol=1e-6, atol=1e-8)
    assert float(jnp.linalg.norm(gradient)) == pytest.approx(1.0, abs=0.1)


def _refused(tmp_path):
    labels = np.zeros((20, 20), np.uint8)
    labels[5:9, 5:9], labels[12:15, 12:15] = 1, 2
    image = _image(labels, (1.0, 1.0), (0.0, 0.0))
    text = tmp_path / "notes.mha"
    text.write_text("not an image")
    floats = sitk.Cast(image, sitk.sitkFloat32)
    planar = nj.workspace([0.2, 0.2, 1.8, 1.8], [], nj.rectangle([1.0, 1.0], [0.2, 0.2]))
    spatial = nj.spatial_workspace([0.0] * 3 + [1.0] * 3, [], [], {"center": [0.5] * 3, "radius": 0.1})
    return [
        ("labels", dict(labels=tmp_path / "absent.nii.gz", obstacles=[1], target=2)),
        ("labels", dict(labels=text, obstacles=[1], target=2)),
        ("labels", dict(labels=floats, obstacles=[1], target=2)),
        ("labels", dict(labels=image, obstacles=[1], workspace=spatial)),
        ("obstacles", dict(labels=image, obstacles=[5], target=2)),
        ("obstacles", dict(labels=image, obstacles=["1"], target=2)),
        ("obstacles", dict(labels=image, obstacles=[True], target=2)),
        ("target", dict(labels=image, obstacles=[1], target=1)),
        ("target", dict(labels=image, obstacles=[1])),
        ("target", dict(labels=image, obstacles=[1], target=2, bounds=[0.2, 0.2, 1.0, 1.0])),
        ("bounds", dict(labels=image, obstacles=[1], target=2, bounds=[-1.0, 0.2, 1.8, 1.8])),
        ("bounds", dict(labels=image, obstacles=[1], target=2, bounds=[0.2, 0.2, 1.8])),
        ("bounds", dict(labels=image, obstacles=[1], target=2, bounds=[1.8, 0.2, 0.2, 1.8])),
        ("unit", dict(labels=image, obstacles=[1], target=2, unit="inch")),
        ("margin", dict(labels=image, obstacles=[1], workspace=planar, margin=-1.0)),
    ]


def test_refusals_name_the_argument(tmp_path):
    for key, kwargs in _refused(tmp_path):
        with pytest.raises(nj.InputError, match=f"label_workspace: {key}") as caught:
            nj.label_workspace(**kwargs)
        assert "expected" in str(caught.value).lower() or "got" in str(caught.value).lower(), str(caught.value)


# --- against the analytic workspace the labels were drawn from -------------------------------


def _drawn(space, spacing_mm, origin_cm, count):
    """A label image of an analytic workspace: 1 where a voxel centre is in an obstacle, 2
    where it is in the target."""
    d = space.dimension
    centres = _centres(count, (spacing_mm,) * d, np.asarray(origin_cm) * 10)
    points = jnp.asarray(centres.reshape(-1, d))
    labels = np.zeros(len(points), np.uint8)
    labels[np.asarray(_each(space, "point_clearance", points)) < 0] = 1
    labels[np.asarray(_each(space, "target_contains", points))] = 2
    return _image(labels.reshape(count), (spacing_mm,) * d, np.asarray(origin_cm) * 10)


@pytest.mark.slow
def test_p_success_is_the_analytic_workspaces_but_within_a_voxel():
    """The mixed case of tests/test_composition.py, its rectangles drawn on a 0.5 mm grid
    whose voxel faces fall on their edges: a sample's outcome differs from the analytic
    workspace's only where its path passes within a voxel of an edge (by a corner, which the
    labels round)."""
    psi, needle = nj.PeriodicStretch(amplitude=0.2, omega=np.pi / 24), nj.Needle(0.0468, 1.0)
    controls, entry = nj.controls([(1, 6.0), (0, 5.0), (1, 6.0)]), jnp.array([0.0, 0.0, 0.3])
    bounds = [-2.0, -4.0, 22.0, 14.0]
    obstacle, target = nj.rectangle([6.0, 4.2], [0.8, 0.5]), nj.rectangle([9.0, 6.0], [0.4, 0.4])
    analytic = nj.workspace(bounds, [obstacle], target)
    h = 0.05
    labels = nj.label_workspace(
        _drawn(analytic, 10 * h, [-2.125, -4.125], (486, 366)), obstacles=[1], target=2, bounds=bounds
    )
    noise = nj.Noise(curvature_sd=0.005, angle_sd=0.03, time_sd=0.5, tissue_sd={"amplitude": 0.05})
    args = (psi, needle, controls, entry, 0.0)
    exact = nj.p_success(*args, analytic, noise, samples=1000, seed=4)
    drawn = nj.p_success(*args, labels, noise, samples=1000, seed=4, paths=1000)
    assert 0.2 < exact.p_success < 0.8
    differ = np.nonzero(exact.outcome != drawn.outcome)[0]
    assert len(differ) < 40
    edges = [box(*np.min(r, axis=0), *np.max(r, axis=0)).boundary for r in (np.asarray(obstacle), np.asarray(target))]
    for i in differ:
        path = LineString(np.asarray(drawn.paths.canonical[i]))
        assert min(path.distance(edge) for edge in edges) < h, i
        assert drawn.outcome[i] in (0, 1, 4) and exact.outcome[i] in (0, 1, 4)


@pytest.mark.slow
@pytest.mark.parametrize("name, spacing", [("plan_single_obstacle", 1.0), ("plan3d_lung", 1.0)])
def test_a_plan_among_labels_is_feasible_among_the_shapes_drawn(name, spacing):
    """A shipped planning scenario's obstacles and target drawn as labels (1 mm voxels): the
    planner finds a plan, and the accurate rollout of it stays clear of the analytic
    obstacles and ends in the analytic target."""

    from needlejax.scenario import load

    scenario = load(f"{ROOT}/scenarios/{name}.toml")
    problem, config = scenario.planning_problem(), scenario.planner_config()
    analytic = problem.workspace
    d, h = analytic.dimension, spacing / 10
    bounds = np.asarray(analytic.bounds)
    count = tuple(int(n) for n in np.ceil((bounds[d:] - bounds[:d]) / h).astype(int) + 5)
    image = _drawn(analytic, spacing, bounds[:d] - 2 * h, count)
    labels = nj.label_workspace(image, obstacles=[1], target=2, bounds=bounds)
    plan = nj.plan(eqx.tree_at(lambda p: p.workspace, problem, labels), config=config)
    assert bool(plan.found)
    check = nj.check_plan(
        problem.tissue, problem.needle, plan.controls_used(problem.needle), problem.entry, problem.entry_time, analytic
    )
    assert bool(check.inside_bounds) and bool(check.in_target)
    assert float(check.clearance) > 0
