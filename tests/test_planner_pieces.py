"""The planner's extension contracts, as `planning.py` writes them down: a propagator and a
goal test from outside the package, the pause as a needle method, goal tests that say
whether they cut, and replay that propagates each edge again exactly as the planner did."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planners import from_random

import needlejax as nj

# The modes of tests/test_rrt.py's planners (the same compilations, from the shared cache),
# and segment times whose ratio is not whole, with rotation pauses.
MODES = {
    "end": {"goal": "end"},
    "along": {"goal": "along"},
    "segment-times": {"goal": "along", "segment_times": [2.0, 4.0, 8.0]},
    "rotation": {"goal": "along", "rotation_time": 2.0},
    "uneven-times-rotation": {"goal": "along", "rotation_time": 1.5, "segment_times": [3.0, 4.0]},
}


@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES.values(), ids=MODES.keys())
def test_replayed_edges_end_at_the_tree_nodes(mode):
    """Every edge propagated again (`edge_paths`) ends, at the point the node was made from,
    on the node's state and time to 1e-12; the plan's path (`plan_path`) passes through
    every node of the plan."""
    for seed in range(2):
        problem = from_random(seed, **mode)
        planning_problem = problem.problem()
        plan = nj.plan(planning_problem, config=problem.config)
        tree, count = plan.tree, int(plan.tree.count)
        edges = nj.planning.edge_paths(tree, planning_problem, config=problem.config)
        rows, cut = np.arange(count), np.asarray(tree.cut)[:count]
        np.testing.assert_allclose(
            np.asarray(edges.canonical)[rows, cut], np.asarray(tree.canonical)[:count], atol=1e-12
        )
        np.testing.assert_allclose(np.asarray(edges.t)[rows, cut], np.asarray(tree.time)[:count], atol=1e-12)
        # As `plan` does, replay works max_steps out from the segment times when not given.
        unresolved = nj.planning.edge_paths(
            tree, planning_problem, config=dataclasses.replace(problem.config, max_steps=None)
        )
        np.testing.assert_array_equal(unresolved.canonical, edges.canonical)
        # Past each cut nothing is valid (the point a node was made from may itself be a
        # shorter segment's padding, which repeats its end).
        after = np.arange(edges.t.shape[1])[None, :] > cut[:, None]
        assert not np.any(np.asarray(edges.valid)[:count] & after)
        if bool(plan.found):
            path = nj.planning.plan_path(plan, planning_problem, config=problem.config)
            nodes = [n for n in np.asarray(plan.nodes) if n >= 0]
            points = np.asarray(path.canonical)[np.asarray(path.valid)]
            for node in nodes[1:]:
                assert np.min(np.abs(points - np.asarray(tree.canonical)[node]).max(axis=1)) < 1e-12


@pytest.mark.slow
def test_a_truncating_goal_cuts_segments_at_their_hits():
    """With goal "along" and several segment times some goal nodes are made before their
    segment's end, at a step end of it; the others from the path's last point."""
    problem = from_random(1, goal="along", segment_times=[2.0, 4.0, 8.0])
    tree = problem.tree()
    count = int(tree.count)
    length = problem.config.max_steps  # 16: the 8 s segment's ceil(4·8/2)
    goal, cut = np.asarray(tree.goal)[:count], np.asarray(tree.cut)[:count]
    segments = np.asarray(tree.segment)[:count]
    ends = np.asarray([min(length, [4, 8, 16][s]) for s in segments])
    assert np.all(cut[goal] <= ends[goal]) and np.all(cut[1:][~goal[1:]] == length)
    assert np.any(goal) and np.any(cut[goal] < ends[goal])


# --- a propagator and a goal test from outside the package ---------------------------------

CALLS = []


def midpoint_propagate(psi, needle, control, q, t, *, steps, count):
    """The documented contract: `steps` static, `count` the steps taken (an int for one
    segment time, traced for several). Explicit midpoint steps instead of RK4."""
    CALLS.append((steps, type(count).__name__, isinstance(count, jax.core.Tracer)))
    return nj.propagate(psi, needle, control, q, t, steps=steps, count=count, method=Midpoint())


class Midpoint(nj.AbstractFixedMethod):
    def step(self, rate, t, y, h):
        k1, d1 = rate(t, y)
        k2, d2 = rate(t + h / 2, y + h / 2 * k1)
        return y + h * k2, jnp.minimum(d1, d2)


@nj.planning.goal_test(truncates=True)
def near_centre(path, problem):
    """A hit at the first valid point within 1 cm of the target's centre (not its outline)."""
    centre = jnp.mean(problem.workspace.target.vertices[0, :-1], axis=0)
    close = (jnp.sum((path.position - centre) ** 2, axis=1) < 1.0) & path.valid
    last = path.t.shape[0] - 1
    return jnp.any(close), jnp.where(jnp.any(close), jnp.argmax(close), last).astype(jnp.int32)


@pytest.mark.slow
def test_a_custom_propagator_and_goal_test_with_several_segment_times():
    CALLS.clear()
    problem = from_random(3, goal="along", segment_times=[2.0, 4.0, 8.0])
    planning_problem = problem.problem()
    plan = nj.plan(planning_problem, config=problem.config, propagate=midpoint_propagate, goal=near_centre)
    assert CALLS and all(steps == problem.config.max_steps and traced for steps, _, traced in CALLS)
    assert bool(plan.found)
    tree, count = plan.tree, int(plan.tree.count)
    centre = np.mean(np.asarray(problem.space.target.vertices)[0, :-1], axis=0)
    goals = np.asarray(tree.goal)[:count]
    distances = np.linalg.norm(np.asarray(tree.canonical)[:count, :2] - centre, axis=1)
    assert np.all(distances[goals] < 1.0) and np.all(distances[~goals] >= 1.0)
    # Replay with the same propagator lands on the nodes; with RK4 it would not.
    edges = nj.planning.edge_paths(tree, planning_problem, config=problem.config, propagate=midpoint_propagate)
    ends = np.asarray(edges.canonical)[np.arange(count), np.asarray(tree.cut)[:count]]
    np.testing.assert_allclose(ends, np.asarray(tree.canonical)[:count], atol=1e-12)
    rk4 = nj.planning.edge_paths(tree, planning_problem, config=problem.config)
    assert np.max(np.abs(np.asarray(rk4.canonical)[np.arange(count), np.asarray(tree.cut)[:count]] - ends)) > 1e-6


def recording_propagate(psi, needle, control, q, t, *, steps, count):
    """The library's propagator, recording what it is given."""
    CALLS.append((steps, type(count).__name__, isinstance(count, jax.core.Tracer)))
    return nj.propagate(psi, needle, control, q, t, steps=steps, count=count)


@pytest.mark.slow
def test_one_segment_time_passes_count_as_the_step_count():
    CALLS.clear()
    problem = from_random(4)
    tree = nj.plan(problem.problem(), config=problem.config, propagate=recording_propagate).tree
    assert CALLS and all(count == "int" and steps == problem.config.steps for steps, count, _ in CALLS)
    for a, b in zip(jax.tree.leaves(tree), jax.tree.leaves(problem.tree()), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_goal_test_that_does_not_say_whether_it_cuts_is_refused():
    def unmarked(path, problem):
        return jnp.array(False), jnp.int32(0)

    problem = from_random(0, iterations=8)
    with pytest.raises(TypeError, match="truncates"):
        nj.plan(problem.problem(), config=problem.config, goal=unmarked)
    with pytest.raises(TypeError, match="truncates"):
        nj.planning.goal_test(truncates=1)
    assert nj.planning.goal_along.truncates is True and nj.planning.goal_at_end.truncates is False


@pytest.mark.slow
def test_the_planner_reads_the_goal_tests_attribute_not_its_identity():
    """The built-in "along" test copied outside the package: marked as cutting, it grows the
    built-in's tree; marked as keeping the whole segment, another tree."""

    def copy(path, problem):
        return nj.planning.goal_along(path, problem)

    problem = from_random(5, goal="along")
    built_in = nj.plan(problem.problem(), config=problem.config).tree
    cutting = nj.plan(problem.problem(), config=problem.config, goal=nj.planning.goal_test(truncates=True)(copy)).tree
    for a, b in zip(jax.tree.leaves(built_in), jax.tree.leaves(cutting), strict=True):
        np.testing.assert_array_equal(a, b)

    def whole(path, problem):
        return nj.planning.goal_along(path, problem)

    keeping = nj.plan(problem.problem(), config=problem.config, goal=nj.planning.goal_test(truncates=False)(whole)).tree
    count = int(keeping.count)
    same = count == int(built_in.count) and np.array_equal(
        np.asarray(keeping.parent)[:count], np.asarray(built_in.parent)[:count]
    )
    assert not same  # a segment that reaches the target and then meets an obstacle is refused whole


# --- the pause is the needle's --------------------------------------------------------------


class SlowTurner(nj.Needle):
    """A planar needle that pauses 0.75 s before every segment, whatever its bevel."""

    def rotation_pause(self, previous, control):
        """Always 0.75 s.

        Args:
            previous: the previous control (unused).
            control: the next control (unused).

        Returns:
            The pause, s.
        """
        return jnp.asarray(0.75)


@pytest.mark.slow
def test_the_planner_takes_the_pause_from_the_needle():
    problem = from_random(6)
    planning_problem = problem.problem(needle=SlowTurner(0.0468, 1.0))
    tree = nj.plan(planning_problem, config=problem.config).tree
    count = int(tree.count)
    pause, parent, time = np.asarray(tree.pause)[:count], np.asarray(tree.parent)[:count], np.asarray(tree.time)[:count]
    np.testing.assert_array_equal(pause[1:], 0.75)
    np.testing.assert_allclose(time[1:] - time[parent[1:]], 0.75 + 4.0, atol=1e-12)
    edges = nj.planning.edge_paths(tree, planning_problem, config=problem.config)
    np.testing.assert_allclose(
        np.asarray(edges.canonical)[np.arange(count), -1], np.asarray(tree.canonical)[:count], atol=1e-12
    )


def test_the_built_in_needles_pause_as_documented():
    planar = nj.Needle(0.05, 1.0, rotation_time=2.0)
    before = nj.Controls(jnp.array(1.0), jnp.array(4.0))
    assert float(planar.rotation_pause(before, nj.Controls(jnp.array(-1.0), jnp.array(4.0)))) == 2.0
    assert float(planar.rotation_pause(before, before)) == 0.0
    entry = nj.Controls(jnp.array(0.0), jnp.array(0.0))
    assert float(planar.rotation_pause(entry, before)) == 0.0
    assert float(nj.Needle(0.05, 1.0).rotation_pause(before, nj.Controls(jnp.array(-1.0), jnp.array(4.0)))) == 0.0
    spatial = nj.spatial.Needle(0.05, 1.0, rotation_time=2.0)
    roll = nj.spatial.controls([(jnp.pi / 2, 0.0, 3.0)])
    assert abs(float(spatial.rotation_pause(None, jax.tree.map(lambda x: x[0], roll))) - 1.0) < 1e-15
    assert float(nj.spatial.Needle(0.05, 1.0).rotation_pause(None, jax.tree.map(lambda x: x[0], roll))) == 0.0


def test_the_planar_pause_is_paid_where_the_bevel_changes():
    for seed in (7, 8):
        tree = from_random(seed, goal="along", rotation_time=2.0).tree()
        count = int(tree.count)
        bevel, parent = np.asarray(tree.side)[:count], np.asarray(tree.parent)[:count]
        changed = (bevel[parent[1:]] != 0) & (bevel[1:] != bevel[parent[1:]])
        np.testing.assert_array_equal(np.asarray(tree.pause)[1:count], np.where(changed, 2.0, 0.0))
