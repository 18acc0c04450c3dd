"""The planner in 3D (docs/model3d.md, "Planning in 3D"): the 2D planner's loop with 3D pieces.
Each invariant is a test: the planar reduction, a pure-Python 3D Algorithm 1 node for node,
and `jax.vmap` over problems (plans re-simulated and checked by NumPy: tests/test_cli.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from maps import Planar
from spatial_planners import SpatialProblem, rolls_of, spatial_reference_tree

import needlejax as nj
from needlejax import _planning as planning

LUNG = {
    "bounds": [-10.0, -6.0, -6.0, 8.0, 6.0, 8.0],
    "spheres": [{"center": [0.0, -2.5, -1.0], "radius": 1.2}],
    "capsules": [{"a": [-2.0, -6.0, 1.0], "b": [-2.0, 6.0, 1.0], "radius": 0.5}],
    "target": {"center": [3.0, 1.5, 2.5], "radius": 1.0},
}


def test_the_children_roll_by_2_pi_k_over_rolls_wrapped_to_minus_pi_pi():
    needle = nj.spatial.Needle(0.0468, 1.0, rotation_time=0.5)
    for rolls in (1, 2, 3, 4, 6):
        sides = needle.sides(rolls)
        np.testing.assert_allclose(sides, rolls_of(rolls), atol=1e-15)
        assert np.all((sides > -np.pi) & (sides <= np.pi)) and sides[0] == 0.0
    np.testing.assert_array_equal(needle.sides(2), [0.0, np.pi])  # the flip, exactly
    children = planning.children(needle, jnp.array([2.0, 4.0]), 4)
    np.testing.assert_allclose(children.side, np.repeat(rolls_of(4), 2))
    np.testing.assert_allclose(children.control.duration, [2.0, 4.0] * 4)
    np.testing.assert_array_equal(children.segment, [0, 1] * 4)
    with pytest.raises(ValueError, match="PlannerConfig.rolls"):
        nj.Needle(0.0468, 1.0).sides(4)  # the planar needle has two sides
    with pytest.raises(ValueError, match="PlannerConfig.rolls"):
        planning.PlannerConfig(rolls=0)


def _lung(**changes):
    return SpatialProblem(**{**LUNG, **changes})


@pytest.mark.slow
@pytest.mark.parametrize(
    "changes",
    [
        {"rolls": 2, "goal": "end", "iterations": 80},
        {"rolls": 4, "segment_times": [2.0, 4.0], "rotation_time": 0.5, "batch": 4, "iterations": 48},
        {"rolls": 2, "duties": [0.0, 0.5, 1.0], "rotation_time": 0.5, "iterations": 40},
    ],
    ids=["rolls-2-end", "rolls-4-segment-times-rotation-batch-4", "rolls-2-duties-rotation"],
)
def test_the_3d_tree_matches_a_python_reference(changes):
    problem = _lung(**changes)
    tree = problem.plan().tree
    samples = np.asarray(planning.samples(problem.problem(), problem.config.iterations))
    assert samples.shape == (problem.config.iterations, 3)
    nodes, drawn, stop = spatial_reference_tree(problem, samples)
    count = int(tree.count)
    assert (count, int(tree.drawn), nj.Stop(int(tree.stop)).name) == (len(nodes), drawn, stop)
    np.testing.assert_array_equal(np.asarray(tree.parent[:count]), [node["parent"] for node in nodes])
    np.testing.assert_allclose(np.asarray(tree.side[:count]), [node["side"] for node in nodes], atol=1e-15)
    np.testing.assert_allclose(np.asarray(tree.pause[:count]), [node["pause"] for node in nodes], atol=1e-15)
    np.testing.assert_array_equal(np.asarray(tree.duty[:count]), [node["duty"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.goal[:count]), [node["goal"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.expanded[:count]), [node["expanded"] for node in nodes])
    np.testing.assert_allclose(np.asarray(tree.canonical[:count]), [n["q"] for n in nodes], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(tree.time[:count]), [node["t"] for node in nodes], rtol=1e-14)
    assert count > 20 and len(set(np.round(np.asarray(tree.side[1:count]), 6))) == problem.config.rolls
    if changes.get("rotation_time"):
        assert np.any(np.asarray(tree.pause[:count]) > 0)
        root_children = np.asarray(tree.parent[:count]) == 0
        rolled = root_children & (np.asarray(tree.side[:count]) != 0)
        np.testing.assert_allclose(  # the root's children roll and pay too
            np.asarray(tree.pause[:count])[rolled], 0.5 * np.abs(np.asarray(tree.side[:count])[rolled]) / np.pi
        )


# --- the planar reduction -------------------------------------------------------------------------


def _planar_pair(steps):
    """A 2D problem and the same problem one dimension up (a map acting in x–y, the entry and
    its bevel +1 in the plane, rolls = 2, no rotation time, no obstacles, a target out of
    reach), the 3D one fed the 2D planner's samples with z = 0."""
    psi2 = nj.PeriodicStretch(amplitude=0.2, omega=np.pi / 24)
    x, y, theta = 2.0, 1.0, 0.3
    target2 = nj.rectangle([30.0, -9.0], [0.5, 0.5])
    space2 = nj.workspace([0.0, -10.0, 40.0, 10.0], [], target2)
    config2 = planning.PlannerConfig(iterations=60, steps=steps, goal="end")
    problem2 = nj.PlanningProblem(psi2, nj.Needle(0.0468, 1.0), jnp.array([x, y, theta]), space2, key=3)
    entry3 = nj.spatial.entry_state(
        jnp.array([x, y, 0.0]),
        jnp.array([np.cos(theta), np.sin(theta), 0.0]),
        jnp.array([-np.sin(theta), np.cos(theta), 0.0]),
    )
    space3 = nj.spatial_workspace(
        [0.0, -10.0, -1.0, 40.0, 10.0, 1.0], [], [], {"center": [30.0, -9.0, 0.0], "radius": 0.3}
    )
    problem3 = nj.PlanningProblem(Planar(psi2), nj.spatial.Needle(0.0468, 1.0), entry3, space3, key=3)
    config3 = planning.PlannerConfig(iterations=60, steps=steps, goal="end", rolls=2)

    def fed(problem, block, *, candidates):
        flat = planning.sample_block(problem2, block, candidates=candidates)
        return jnp.concatenate([flat, jnp.zeros((flat.shape[0], 1), flat.dtype)], axis=1)

    return (problem2, config2), (problem3, config3, fed)


def _planar_sides(tree3, count):
    """Each 3D node's planar bevel: the entry's bevel is +1, a roll of π flips it."""
    side = np.zeros(count)
    parent, roll = np.asarray(tree3.parent[:count]), np.asarray(tree3.side[:count])
    bevel = np.ones(count)  # the frame's bevel at each node
    for i in range(1, count):
        bevel[i] = bevel[parent[i]] * (-1.0 if abs(roll[i]) > 1 else 1.0)
        side[i] = bevel[i]
    return side


@pytest.mark.slow
@pytest.mark.parametrize("steps, tolerance", [(64, 1e-9), (4, 1e-5)])
def test_a_planar_3d_problem_grows_the_2d_tree(steps, tolerance):
    (problem2, config2), (problem3, config3, fed) = _planar_pair(steps)
    tree2 = nj.plan(problem2, config=config2).tree
    tree3 = nj.plan(problem3, config=config3, sample=fed).tree
    count = int(tree2.count)
    assert count == int(tree3.count) and count > 60  # every child of every expansion is in
    assert int(tree2.drawn) == int(tree3.drawn) and int(tree2.stop) == int(tree3.stop)
    # Children come in pairs, each pair one expansion: 2D orders them +1, −1; 3D keep, flip.
    # `order[i]`: the 3D node that is the 2D planner's node i.
    sides3, sides2 = _planar_sides(tree3, count), np.asarray(tree2.side[:count])
    parent2, parent3 = np.asarray(tree2.parent[:count]), np.asarray(tree3.parent[:count])
    starts = np.flatnonzero(np.diff(parent3) != 0) + 1  # each expansion's children are a block
    np.testing.assert_array_equal(starts, np.flatnonzero(np.diff(parent2) != 0) + 1)
    order = np.arange(count)
    for block in np.split(np.arange(count), starts)[1:]:
        order[block] = block[np.argsort(-sides3[block], kind="stable")]  # +1 first, as 2D
    np.testing.assert_array_equal(sides3[order], sides2)
    as_2d = np.argsort(order)  # the 2D index of each 3D node
    np.testing.assert_array_equal(as_2d[parent3[order][1:]], parent2[1:])
    np.testing.assert_array_equal(np.asarray(tree3.expanded[:count])[order], np.asarray(tree2.expanded[:count]))
    q3, q2 = np.asarray(tree3.canonical[:count])[order], np.asarray(tree2.canonical[:count])
    np.testing.assert_allclose(q3[:, :2], q2[:, :2], atol=tolerance)
    np.testing.assert_allclose(q3[:, 2], 0.0, atol=1e-12)
    heading = np.arctan2(q3[:, 4], q3[:, 3])
    assert np.max(np.abs(np.angle(np.exp(1j * (heading - q2[:, 2]))))) < 10 * tolerance
    np.testing.assert_allclose(np.asarray(tree3.time[:count])[order], np.asarray(tree2.time[:count]), rtol=1e-14)


# --- many problems in one call ----------------------------------------------------------------------
# Every plan re-simulated and checked independently: tests/test_cli.py replays the shipped
# lung plan with `simulate` and checks it by NumPy.


@pytest.mark.slow
def test_vmap_over_seeds_and_entry_times_equals_one_by_one():
    # The second reference case's settings: its compiled planner serves the single calls.
    problem = _lung(rolls=4, segment_times=[2.0, 4.0], rotation_time=0.5, batch=4, iterations=48)
    seeds, times = jnp.array([0, 1, 2]), jnp.array([0.0, 1.0, 2.5])
    config = problem.config

    @jax.jit
    def batch(seed, t0):
        return jax.vmap(lambda s, t: nj.plan(problem.problem(key=s, entry_time=t), config=config))(seed, t0)

    many = batch(seeds, times)
    for i in range(3):
        one = nj.plan(problem.problem(key=int(seeds[i]), entry_time=float(times[i])), config=config)
        count = int(one.tree.count)
        assert int(many.tree.count[i]) == count
        np.testing.assert_array_equal(np.asarray(many.tree.parent[i, :count]), np.asarray(one.tree.parent[:count]))
        np.testing.assert_allclose(np.asarray(many.tree.canonical[i, :count]), np.asarray(one.tree.canonical[:count]))
        assert bool(many.found[i]) == bool(one.found)
        # The plan's rows as floats, rolls and all (rad, not cast to an integer), one list a problem.
        rows = np.asarray(one.controls)[: int(one.count)]
        assert one.segments() == [(float(side), float(duration)) for side, duration in rows]
        np.testing.assert_allclose(many.segments()[i], one.segments(), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_capacity_grows_in_3d_and_continues_to_the_same_tree(monkeypatch):
    """Started at 128 rows, the lung tree outgrows them: the loop continues in twice the room
    and ends with the tree a planner of fixed, full capacity grows, node for node."""
    problem = _lung(rolls=4, segment_times=[2.0, 4.0], rotation_time=0.5, batch=4, iterations=48)
    fixed = problem.plan()  # 4 rolls × 2 times × 48 + 1 rows: never grows (the vmap test's planner)
    monkeypatch.setattr(planning.config, "INITIAL_CAPACITY", 128)
    grown = problem.plan()
    assert grown.tree.time.shape[0] == fixed.tree.time.shape[0] and int(grown.tree.count) > 128
    for name, a, b in zip(grown.tree._fields, grown.tree, fixed.tree):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    assert bool(grown.found) == bool(fixed.found)


def test_a_workspace_of_the_wrong_dimension_is_refused_at_trace_time():
    problem = _lung(iterations=8)
    planar = nj.workspace([-10.0, -6.0, 8.0, 6.0], [], nj.rectangle([3.0, 1.5], [0.5, 0.5]))
    with pytest.raises(ValueError, match="3-dimensional.*Workspace"):
        nj.plan(problem.problem(workspace=planar), config=problem.config)


@pytest.mark.slow
def test_a_random_3d_workspace_has_a_feasible_witness():
    w = nj.geometry.random_spatial_workspace(3)
    assert w == nj.geometry.random_spatial_workspace(3)  # seeded
    assert len(w.spheres) + len(w.capsules) >= 6
    entry = nj.spatial.entry_state(jnp.asarray(w.position), jnp.asarray(w.direction), jnp.asarray(w.bevel))
    controls = nj.spatial.controls([(roll, 0.0, duration) for roll, duration in w.witness])
    psi = nj.Breathing(amplitude=1.5, omega=np.pi / 2, width=10.0)
    path = jax.jit(lambda c: nj.simulate_path(psi, nj.spatial.Needle(0.0468, 1.0), c, entry, solver=nj.FixedStep(64)))(
        controls
    )
    problem = SpatialProblem(w.bounds, w.spheres, w.capsules, w.target, iterations=1)  # this suite's geometry
    points = np.asarray(path.position)
    assert problem.in_bounds(points) and problem.in_target(points[-1])
    assert problem.clearance_of(points) > 0.4  # the workspace keeps 0.5 cm from its own witness (8 steps a segment)
