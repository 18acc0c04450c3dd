"""Property-based tests (hypothesis): random smooth diffeomorphisms keep the model's
invariants (docs/model.md), feasibility on random polygons agrees with shapely, plans on
random workspaces re-simulate as feasible, and a seed gives the same plan in every process.

Every random map is one `equinox.Module` whose parameters are arrays of fixed shapes, and
every random polygon set is padded to the same shapes: the examples reuse one compilation.
Shrinking is off: a failure reports the first failing example instead of minutes spent
simplifying it (the suite has a time budget).
"""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from command import ROOT, run
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from planners import check_plan_independently, from_random
from shapely.geometry import LineString, Point, Polygon

import needlejax as nj
from needlejax import _geometry as g

NEEDLE = nj.Needle(curvature=0.0468, speed=10.0)
PHASES = [Phase.explicit, Phase.reuse, Phase.generate]
BUMPS = 3


class RandomDiffeomorphism(eqx.Module):
    """Three Gaussian bumps pulsing in time, then a shear, then a rotation, all varying as
    `sin(omega·t)`. Each bump's amplitude is at most a fifth of its width, so the bumps'
    displacement gradient has norm below 1 and the map stays a diffeomorphism."""

    centres: jax.Array  # (BUMPS, 2), cm
    amplitudes: jax.Array  # (BUMPS, 2), cm
    widths: jax.Array  # (BUMPS,), cm
    shear: jax.Array  # (2,): s0 + s1 sin(ωt)
    rotation: jax.Array  # (2,): a0 + a1 sin(ωt), rad
    omega: jax.Array  # rad/s

    def __call__(self, p, t):
        wave = jnp.sin(self.omega * t)
        d2 = jnp.sum((p - self.centres) ** 2, axis=1)
        bumps = (1 + 0.5 * wave) * jnp.exp(-d2 / self.widths**2)[:, None] * self.amplitudes
        q = p + jnp.sum(bumps, axis=0)
        s = self.shear[0] + self.shear[1] * wave
        q = jnp.stack([q[0] + s * q[1], q[1]])
        a = self.rotation[0] + self.rotation[1] * wave
        return jnp.stack([jnp.cos(a) * q[0] - jnp.sin(a) * q[1], jnp.sin(a) * q[0] + jnp.cos(a) * q[1]])


def _floats(low, high, shape):
    count = int(np.prod(shape))
    return st.lists(st.floats(low, high), min_size=count, max_size=count).map(
        lambda v: jnp.asarray(v, dtype=float).reshape(shape)
    )


@st.composite
def diffeomorphisms(draw, static=False):
    widths = draw(_floats(2.0, 10.0, (BUMPS,)))
    directions = draw(_floats(-1.0, 1.0, (BUMPS, 2)))
    # |amplitude| <= widths/5 · (1.5 at the pulse's peak) · 0.86/width (the bump's steepest
    # slope) sums to 0.77 < 1 over three bumps.
    amplitudes = 0.2 * widths[:, None] * directions / jnp.sqrt(2.0)
    return RandomDiffeomorphism(
        centres=draw(_floats(-20.0, 20.0, (BUMPS, 2))),
        amplitudes=amplitudes,
        widths=widths,
        shear=draw(_floats(-0.8, 0.8, (2,))),
        rotation=draw(_floats(-1.0, 1.0, (2,))),
        omega=jnp.asarray(0.0 if static else draw(st.floats(0.1, 3.0))),
    )


STATES = _floats(-1.0, 1.0, (16, 3)).map(lambda u: u * jnp.array([25.0, 25.0, jnp.pi]))


@eqx.filter_jit
def _invariants(psi, states, t, bevel):
    """Per state: det J, `|J ṗ_c|`, and `θ̇_r − g·(∂J/∂t w_c)`."""

    def one(q):
        det = nj.determinant(psi, q[:2], t)
        speed = nj.planar.relative_speed(psi, NEEDLE, bevel, q, t)
        turn = nj.planar.real_rate(psi, NEEDLE, bevel, q, t)[2] - nj.planar.tissue_turn_rate(psi, q, t)
        return det, speed, turn

    return jax.vmap(one)(states)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], phases=PHASES)
@given(psi=diffeomorphisms(), states=STATES, t=st.floats(0.0, 30.0), bevel=st.sampled_from([-1.0, 1.0]))
def test_random_diffeomorphisms_keep_the_model_invariants(psi, states, t, bevel):
    """model.md 1 and 2: relative to the tissue the tip moves at v and turns at κ v s."""
    # Arrays, not Python floats: filter_jit would make those static and compile per example.
    det, speed, turn = (np.asarray(a) for a in _invariants(psi, states, jnp.asarray(t), jnp.asarray(bevel)))
    assert np.all(det > 0)  # the generator makes diffeomorphisms
    np.testing.assert_allclose(speed, NEEDLE.speed, rtol=1e-10)
    np.testing.assert_allclose(turn, float(NEEDLE.curvature * NEEDLE.speed) * bevel, rtol=1e-9, atol=1e-12)


@eqx.filter_jit
def _static_rollout(psi, angle):
    ctrl = nj.controls([(1, 2.0), (-1, 2.0)])
    return nj.simulate(psi, NEEDLE, ctrl, jnp.stack([0.0, 0.0, angle]), solver=nj.FixedStep(32))


@pytest.mark.slow
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow], phases=PHASES)
@given(psi=diffeomorphisms(static=True), angle=st.floats(-np.pi, np.pi))
def test_any_static_diffeomorphism_gives_a_real_circle_of_curvature_kappa(psi, angle):
    """model.md 3: in static tissue the real trace has curvature κ, whatever the map, and
    the body's length is v·t."""
    trajectory = _static_rollout(psi, jnp.asarray(angle))
    assert trajectory.status == nj.Status.ok
    # Signed: the bevel +1 turns counter-clockwise, −1 clockwise.
    np.testing.assert_allclose(np.abs(trajectory.real_curvature[1:]), float(NEEDLE.curvature), rtol=1e-8)
    np.testing.assert_allclose(trajectory.insertion_length, NEEDLE.speed * np.asarray(trajectory.t), rtol=1e-6)


# --- feasibility against shapely -------------------------------------------------------------


@st.composite
def star_polygons(draw):
    """A simple polygon: 3–8 vertices around a centre, at increasing angles (gaps below π)."""
    count = draw(st.integers(3, 8))
    centre = draw(st.tuples(st.floats(-10, 10), st.floats(-10, 10)))
    gaps = draw(st.lists(st.floats(0.2, 1.0), min_size=count, max_size=count))
    angles = np.cumsum(gaps) / np.sum(gaps) * 2 * np.pi
    radii = np.asarray(draw(st.lists(st.floats(1.0, 6.0), min_size=count, max_size=count)))
    return np.column_stack([centre[0] + radii * np.cos(angles), centre[1] + radii * np.sin(angles)])


@eqx.filter_jit
def _feasibility(points, lines, packed, clearance):
    inside = jax.vmap(lambda p: g.inside(p, packed))(points)
    clear = jax.vmap(lambda line: g.path_clear(line, packed, clearance))(lines)
    return inside, clear


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], phases=PHASES)
@given(
    outlines=st.lists(star_polygons(), min_size=1, max_size=3),
    seed=st.integers(0, 2**31 - 1),
    clearance=st.floats(0.0, 1.0),
)
def test_feasibility_on_random_polygons_agrees_with_shapely(outlines, seed, clearance):
    shapes = [Polygon(o) for o in outlines]
    if not all(s.is_valid and s.area > 0.5 for s in shapes):
        return  # a degenerate draw (vertices nearly on one line): nothing to compare
    rng = np.random.default_rng(seed)
    points = rng.uniform(-17, 17, (64, 2))
    lines = rng.uniform(-17, 17, (1, 2))[:, None] + np.cumsum(rng.normal(0, 2.0, (64, 6, 2)), axis=1)
    # Padded to 3 polygons of 8 vertices: one compilation for every draw.
    packed = g.polygons(outlines, count=3, vertices=8)
    inside, clear = _feasibility(jnp.asarray(points), jnp.asarray(lines), packed, jnp.asarray(clearance))
    inside, clear = np.asarray(inside), np.asarray(clear)
    union = shapely.union_all(shapes)
    for p, ours in zip(points, inside[:, : len(shapes)].any(axis=1), strict=True):
        if union.boundary.distance(Point(p)) > 1e-9:  # on the boundary either answer is fine
            assert ours == union.contains(Point(p))
    for line, ours in zip(lines, clear, strict=True):
        distance = LineString(line).distance(union)
        if abs(distance - clearance) > 1e-9:
            assert ours == (distance > clearance), (distance, clearance)


# --- plans on random workspaces ---------------------------------------------------------------


@pytest.mark.slow
@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow], phases=PHASES)
@given(seed=st.integers(1_000, 10**6))
def test_plans_on_random_workspaces_re_simulate_as_feasible(seed):
    """Whatever the workspace, a plan found is clear, in bounds and in the target when re-run
    by the accurate solver and checked by shapely."""
    problem = from_random(seed)
    plan = problem.plan()
    if bool(plan.found):
        check_plan_independently(problem, plan)
    else:  # the tree says how near it came (checked by shapely), and that it tried
        tree, count = plan.tree, int(plan.tree.count)
        target = Polygon(problem.target)
        nearest = min(target.exterior.distance(Point(p)) for p in np.asarray(tree.canonical)[:count, :2])
        assert int(tree.count) > 1 and float(tree.closest) == pytest.approx(nearest, abs=1e-9) and nearest > 0


# --- reproducibility --------------------------------------------------------------------------


@pytest.mark.slow
def test_a_seed_gives_the_same_plan_in_every_process():
    """Two runs of the command, two processes: the same tree and plan to the last bit (only
    the timings differ); another seed, another tree."""
    path = ROOT / "scenarios" / "plan_single_obstacle.toml"  # stops on its budget: the seed matters
    outputs = [json.loads(run("plan", path, "--json").stdout) for _ in range(2)]
    other = json.loads(run("plan", path, "--set", "planner.seed=1", "--json").stdout)
    for output in (*outputs, other):
        output.pop("compile_seconds"), output.pop("plan_seconds")
    assert outputs[0] == outputs[1]
    assert other != outputs[0]
