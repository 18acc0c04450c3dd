"""The extension points are open: a new workspace kind, a new solver and a new needle model,
each defined here and nowhere in the library, run through the rollouts, the planner, the
judge of sampled needles, the gradients and the figures, with no library edit."""

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest
from shapely.geometry import LineString, Point

import needlejax as nj
from needlejax import plotting

matplotlib.use("Agg")

# --- a workspace of disks, given by their implicit function |p - c| - r ---------------------


def _segment_distance(p, a, b):
    """Distance from point `p` to the segment `ab`."""
    ab = b - a
    s = jnp.clip(jnp.dot(p - a, ab) / jnp.maximum(jnp.dot(ab, ab), 1e-300), 0.0, 1.0)
    return jnp.linalg.norm(p - (a + s * ab))


def _disk_entry(a, b, center, radius):
    """The first fraction of the chord `a → b` on the circle `|p - c| = r`, from outside."""
    u, w = b - a, a - center
    qa, qb, qc = jnp.dot(u, u), 2 * jnp.dot(u, w), jnp.dot(w, w) - radius**2
    root = jnp.sqrt(jnp.maximum(qb * qb - 4 * qa * qc, 0.0))
    f = (-qb - root) / (2 * jnp.where(qa > 0, qa, 1.0))
    meets = (qb * qb - 4 * qa * qc >= 0) & (qa > 0) & (f >= 0) & (f <= 1)
    return jnp.where(meets, f, jnp.inf)


class DiskWorkspace(nj.AbstractWorkspace):
    """Disk obstacles and a disk target: a kind the library does not know."""

    bounds: jax.Array
    centers: jax.Array
    radii: jax.Array
    target_center_: jax.Array
    target_radius: jax.Array
    dimension: ClassVar[int] = 2

    def point_clearance(self, p):
        return jnp.min(jnp.linalg.norm(p - self.centers, axis=1) - self.radii)

    def clearance(self, points):
        chords = jax.vmap(
            lambda a, b: jax.vmap(_segment_distance, in_axes=(0, None, None))(self.centers, a, b) - self.radii
        )(points[:-1], points[1:])
        return jnp.min(chords)

    def target_contains(self, p):
        return jnp.linalg.norm(p - self.target_center_) <= self.target_radius

    def target_depth(self, p):
        return self.target_radius - jnp.linalg.norm(p - self.target_center_)

    def target_box(self):
        return self.target_center_ - self.target_radius, self.target_center_ + self.target_radius

    def crossings(self, a, b, *, check_start=True):
        obstacle = jnp.min(jax.vmap(lambda c, r: _disk_entry(a, b, c, r))(self.centers, self.radii))
        target = _disk_entry(a, b, self.target_center_, self.target_radius)
        if check_start:
            obstacle = jnp.where(self.point_clearance(a) < 0, 0.0, obstacle)
            target = jnp.where(self.target_contains(a), 0.0, target)
        return nj.geometry.Crossings(
            nj.geometry.bounds_exit(a, b, self.bounds, check_start=check_start), obstacle, target
        )


BOUNDS = [-5.0, -10.0, 40.0, 45.0]
CENTER, RADIUS = np.array([13.0, 17.0]), 3.5
GOAL, GOAL_RADIUS = np.array([20.0, 32.0]), 2.5
ENTRY = jnp.array([0.0, 0.0, np.pi / 3])
TISSUE = nj.PeriodicStretch(0.2, np.pi / 24)
DISKS = DiskWorkspace(
    jnp.asarray(BOUNDS), jnp.asarray([CENTER]), jnp.asarray([RADIUS]), jnp.asarray(GOAL), jnp.asarray(GOAL_RADIUS)
)


def _ngon(center, radius, count=256, *, outside=False):
    """A regular polygon inscribed in the circle, or circumscribed about it."""
    angle = np.linspace(0, 2 * np.pi, count, endpoint=False)
    scale = radius / np.cos(np.pi / count) if outside else radius
    return (center + scale * np.stack([np.cos(angle), np.sin(angle)], axis=1)).tolist()


@pytest.fixture(scope="module")
def disk_plan():
    problem = nj.PlanningProblem(TISSUE, nj.Needle(0.0468, 1.0), ENTRY, DISKS, segment_times=4.0, key=0)
    config = nj.PlannerConfig(iterations=400)
    return problem, config, nj.plan(problem, config=config)


@pytest.mark.slow
def test_a_new_workspace_kind_is_planned_around(disk_plan):
    problem, config, plan = disk_plan
    assert bool(plan.found)
    controls = plan.controls_used(problem.needle)
    path = nj.simulate_path(TISSUE, problem.needle, controls, ENTRY, solver=nj.Adaptive(saves=100))
    points = np.asarray(path.position)
    # Judged apart from the library: shapely's distance to the disk, and the end in the target.
    assert LineString(points).distance(Point(CENTER).buffer(RADIUS, 256)) > 0
    assert np.linalg.norm(points[-1] - GOAL) <= GOAL_RADIUS + 1e-9
    check = nj.check_plan(TISSUE, problem.needle, controls, ENTRY, 0.0, DISKS)
    assert bool(check.ok)


@pytest.mark.slow
def test_a_new_workspace_kind_judges_sampled_needles_between_its_polygons(disk_plan):
    """Common random numbers: a needle that succeeds past a larger obstacle into a smaller
    target succeeds past the disk into the disk target, and so on outwards."""
    problem, _, plan = disk_plan
    controls = plan.controls_used(problem.needle)
    noise = nj.Noise(curvature_sd=0.1, angle_sd=0.05, duration_sd=0.05)

    def outcomes(space):
        estimate = nj.p_success(TISSUE, problem.needle, controls, ENTRY, 0.0, space, noise, samples=400)
        return np.asarray(estimate.outcome) == nj.OUTCOMES.index("success")

    def polygons(obstacle_outside, target_outside):
        return nj.workspace(
            BOUNDS,
            [_ngon(CENTER, RADIUS, outside=obstacle_outside)],
            _ngon(GOAL, GOAL_RADIUS, outside=target_outside),
        )

    hardest, disks, easiest = outcomes(polygons(True, False)), outcomes(DISKS), outcomes(polygons(False, True))
    assert np.all(hardest <= disks) and np.all(disks <= easiest)
    assert 0.1 < disks.mean() < 1.0  # the noise moves some needles out of the target, or into the disk


@pytest.mark.slow
def test_a_new_workspace_kind_gives_clearance_gradients():
    needle = nj.Needle(0.0468, 1.0)
    controls = nj.controls([(1, 10.0), (-1, 18.0)])

    def clearance(angle):
        path = nj.simulate_path(TISSUE, needle, controls, ENTRY.at[2].set(angle))
        return DISKS.clearance(path.position), nj.optimize.clearance_penalty(path, DISKS, margin=4.0)

    angle, step = np.pi / 3, 1e-5
    gradient = jax.jacfwd(clearance)(angle)
    up, down = clearance(angle + step), clearance(angle - step)
    for exact, high, low in zip(gradient, up, down, strict=True):
        assert abs(float(exact)) > 1e-3
        np.testing.assert_allclose(float(exact), (float(high) - float(low)) / (2 * step), rtol=1e-5)


@pytest.mark.slow
def test_a_new_workspace_kind_is_drawn_from_its_signed_distance(disk_plan, tmp_path):
    problem, config, plan = disk_plan
    figure = plotting.tree_figure(plan, problem, nj.planning.edge_paths(plan.tree, problem, config=config))
    figure.savefig(tmp_path / "tree.png")
    (ax,) = figure.axes
    outlines = [path.vertices for collection in ax.collections for path in collection.get_paths() if len(path.vertices)]
    # The obstacle's fill and the target's outline follow their circles, to the grid's spacing.
    spacing = (BOUNDS[2] - BOUNDS[0]) / 120
    obstacle = np.concatenate([v for v in outlines if np.linalg.norm(v.mean(axis=0) - CENTER) < 1])
    target = np.concatenate([v for v in outlines if np.linalg.norm(v.mean(axis=0) - GOAL) < 1])
    np.testing.assert_allclose(np.linalg.norm(obstacle - CENTER, axis=1), RADIUS, atol=spacing)
    np.testing.assert_allclose(np.linalg.norm(target - GOAL, axis=1), GOAL_RADIUS, atol=spacing)
    assert (tmp_path / "tree.png").stat().st_size > 10_000


@pytest.mark.slow
def test_a_3d_workspace_kind_is_drawn_from_its_signed_distance(tmp_path):
    class BallWorkspace(nj.AbstractWorkspace):
        bounds: jax.Array
        dimension: ClassVar[int] = 3

        def point_clearance(self, p):
            return jnp.linalg.norm(p - jnp.array([0.0, 0.0, 5.0])) - 2.0

        def clearance(self, points):
            return jnp.min(jax.vmap(self.point_clearance)(points))

        def target_contains(self, p):
            return self.target_depth(p) >= 0

        def target_depth(self, p):
            return 1.0 - jnp.linalg.norm(p - jnp.array([0.0, 0.0, 12.0]))

        def target_box(self):
            return jnp.array([-1.0, -1.0, 11.0]), jnp.array([1.0, 1.0, 13.0])

        def crossings(self, a, b, *, check_start=True):
            raise NotImplementedError

    space = BallWorkspace(jnp.array([-6.0, -6.0, 0.0, 6.0, 6.0, 15.0]))
    needle = nj.spatial.Needle(0.02, 1.0)
    entry = nj.spatial.entry_state(jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.0, 0.0]))
    trajectory = nj.simulate(nj.Identity(), needle, nj.spatial.controls([(0.0, 0.0, 10.0)]), entry)
    figure = plotting.spatial.tip_trace(trajectory, psi=nj.Identity(), space=space)
    figure.savefig(tmp_path / "trace.png")
    # The wireframes' 3D points (`_segments3d`: what a 3D collection holds before projecting)
    # lie on the two spheres, in both panels; both are drawn.
    points = np.concatenate(
        [np.concatenate(c._segments3d) for ax in figure.axes for c in ax.collections if hasattr(c, "_segments3d")]
    )
    to_obstacle = np.abs(np.linalg.norm(points - [0, 0, 5], axis=1) - 2.0)
    to_target = np.abs(np.linalg.norm(points - [0, 0, 12], axis=1) - 1.0)
    spacing = 12.0 / 48
    assert np.all(np.minimum(to_obstacle, to_target) < spacing)
    assert np.any(to_obstacle < spacing) and np.any(to_target < spacing)


# --- a midpoint solver ---------------------------------------------------------------------


class Midpoint(nj.AbstractSolver):
    """The explicit midpoint method, `steps` steps a segment: a solver the library does not know."""

    steps: int = eqx.field(static=True, default=64)

    @property
    def saves(self):
        return self.steps

    def for_mode(self, mode):
        return self

    def segment(self, needle, psi, control, q, t, clock, status, min_determinant, save):
        h = control.duration / self.steps

        def step(carry, i):
            q, s, status = carry
            k1, _ = needle.rate(psi, control, q, s)
            k2, det = needle.rate(psi, control, q + h / 2 * k1, s + h / 2)
            moving = (status == nj.Status.ok) & (det > min_determinant)
            q = jnp.where(moving, q + h * k2, q)
            s = jnp.where(moving, clock + (i + 1) * h, s)
            status = jnp.where(moving | (status != nj.Status.ok), status, nj.Status.singular_map)
            return (q, s, status), (s, q, moving)

        (q, t, status), saved = jax.lax.scan(step, (q, t, status), jnp.arange(self.steps, dtype=q.dtype))
        return q, t, status.astype(jnp.int32), saved if save else None


@pytest.mark.slow
def test_a_new_solver_rolls_out_to_second_order():
    """On an arc in still tissue (radius 1/κ about a known centre) the error falls four times
    as the steps double: a second-order method, run by the library's rollouts."""
    needle = nj.Needle(0.1, 1.0)
    controls = nj.controls([(1, 5.0), (-1, 5.0)])
    entry = jnp.array([0.0, 0.0, 0.0])
    # +1 turns about (0, 10) for 5 s, then -1 about the point 10 cm beyond the tip on the other side.
    theta = 0.5
    tip = np.array([10 * np.sin(theta), 10 - 10 * np.cos(theta)])
    other = tip + 10 * np.array([np.sin(theta), -np.cos(theta)])
    exact = other + 10 * np.array([-np.sin(theta - 0.5), np.cos(theta - 0.5)])
    errors = []
    for steps in (16, 32):
        end = nj.simulate_endpoint(nj.Identity(), needle, controls, entry, solver=Midpoint(steps))
        assert end.status == nj.Status.ok
        errors.append(np.linalg.norm(np.asarray(end.real[:2]) - exact))
    assert errors[1] < 1e-3 and 3.5 < errors[0] / errors[1] < 4.5
    trajectory = nj.simulate(TISSUE, needle, controls, entry, solver=Midpoint(32))
    reference = nj.simulate(TISSUE, needle, controls, entry, solver=nj.Adaptive(saves=32))
    assert trajectory.real.shape == reference.real.shape == (65, 3)
    np.testing.assert_allclose(trajectory.real[:, :2], reference.real[:, :2], atol=1e-2)
    np.testing.assert_allclose(trajectory.insertion_length, reference.insertion_length, rtol=1e-3)


# --- a needle model: the thesis's kinematics written in canonical space alone ---------------


class Turn(NamedTuple):
    """The new model's control: a side ±1 (0: a pause) held for `duration` s."""

    side: jax.Array
    duration: jax.Array

    @property
    def inserting(self):
        return self.side != 0


class Unicycle(nj.AbstractNeedle):
    """A needle that turns at `κ v` in canonical space and ignores how the tissue moves: in
    still tissue it is the thesis's needle exactly."""

    curvature: jax.Array = eqx.field(converter=jnp.asarray)
    speed: jax.Array = eqx.field(converter=jnp.asarray)
    state_size: ClassVar[int] = 3

    def rate(self, psi, control, q, t):
        v = self.speed * jnp.abs(control.side)
        rate = jnp.stack([v * jnp.cos(q[2]), v * jnp.sin(q[2]), control.side * self.curvature * v])
        return rate, nj.determinant(psi, q[:2], t)

    def to_real(self, psi, q, t):
        return jnp.concatenate([psi(q[:2], t), q[2:]])

    def position(self, q):
        return q[:2]

    def sides(self, rolls):
        return np.array([1.0, -1.0])

    def side_control(self, side, duration, duty=None):
        return Turn(jnp.asarray(side), duration)

    def continues(self, previous, side):
        return side == previous

    def plan_controls(self, side, duration, pause, duty=None):
        return Turn(jnp.where(pause, 0.0, side), duration)

    def perturb(self, noise, draws, controls, entry):
        needle = eqx.tree_at(lambda n: n.curvature, self, self.curvature * (1 + noise.curvature_sd * draws.curvature))
        entry = jnp.concatenate([entry[:2] + noise.entry_sd * draws.entry, entry[2:] + noise.angle_sd * draws.angle])
        inserting = controls.inserting & (controls.duration > 0)
        picked = jnp.clip(jnp.cumsum(inserting) - 1, 0, draws.duration.shape[-1] - 1)
        factor = jnp.maximum(0.0, 1 + noise.duration_sd * draws.duration[picked])
        return (
            needle,
            controls._replace(duration=jnp.where(inserting, controls.duration * factor, controls.duration)),
            entry,
        )

    def trajectory(self, psi, path):
        return jax.vmap(lambda q, t: self.to_real(psi, q, t))(path.canonical, path.t)


STILL = nj.Identity()
SPACE = nj.workspace(BOUNDS, [[[6.0, 14.0], [20.0, 14.0], [20.0, 20.0], [6.0, 20.0]]], nj.rectangle([20, 32], [2, 2]))


@pytest.mark.slow
def test_a_new_needle_simulates_as_the_thesis_needle_in_still_tissue():
    unicycle, thesis = Unicycle(0.0468, 1.0), nj.Needle(0.0468, 1.0)
    real = nj.simulate(STILL, unicycle, Turn(jnp.array([1.0, -1.0]), jnp.array([12.0, 28.0])), ENTRY)
    expected = nj.simulate(STILL, thesis, nj.controls([(1, 12.0), (-1, 28.0)]), ENTRY).real
    np.testing.assert_allclose(real, expected, atol=1e-8)


@pytest.mark.slow
def test_a_new_needle_plans_and_is_judged_as_the_thesis_needle_in_still_tissue():
    unicycle, thesis = Unicycle(0.0468, 1.0), nj.Needle(0.0468, 1.0)
    config = nj.PlannerConfig(iterations=300)
    plans = [
        nj.plan(nj.PlanningProblem(STILL, needle, ENTRY, SPACE, segment_times=4.0, key=3), config=config)
        for needle in (unicycle, thesis)
    ]
    assert bool(plans[0].found)
    assert int(plans[0].tree.count) == int(plans[1].tree.count)
    np.testing.assert_allclose(plans[0].tree.canonical, plans[1].tree.canonical, atol=1e-9)
    assert plans[0].segments() == plans[1].segments()
    noise = nj.Noise(curvature_sd=0.05, angle_sd=0.03, entry_sd=0.1, duration_sd=0.02)
    estimates = [
        nj.p_success(STILL, needle, plan.controls_used(needle), ENTRY, 0.0, SPACE, noise, samples=500)
        for needle, plan in zip((unicycle, thesis), plans, strict=True)
    ]
    np.testing.assert_array_equal(estimates[0].outcome, estimates[1].outcome)
    assert 0 < estimates[0].p_success < 1
