"""The planner: Algorithm 1 against a pure-Python implementation, plans re-simulated and
checked with shapely in both spaces, the thesis's pattern, success rates, many problems in
one call, no retracing, and a motion model from outside the library."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planners import (
    PLAN_SCENARIOS,
    ROOT,
    Problem,
    check_plan_independently,
    from_random,
    reference_tree,
)
from shapely.geometry import LineString, Point, Polygon
from thesis import CHAPTER_4

import needlejax as nj
from needlejax import _planning as planning
from needlejax import scenario
from needlejax._planning import rrt


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, changes",
    [
        ("plan_two_obstacles_found", {}),  # exhausted
        ("plan_single_obstacle", {"iterations": 150}),  # budget, goal nodes as leaves
        ("plan_single_obstacle", {"iterations": 400, "stop": "first_solution"}),
        ("plan_single_obstacle", {"iterations": 150, "batch": 8}),  # the batched frontier
        ("plan_single_obstacle", {"iterations": 300, "goal": "along"}),
        ("plan_single_obstacle", {"iterations": 150, "goal": "along", "batch": 8}),
        ("plan_single_obstacle", {"iterations": 120, "segment_times": [2.0, 4.0, 8.0]}),
        ("plan_single_obstacle", {"iterations": 60, "segment_times": [2.0, 4.0, 8.0], "batch": 8, "goal": "along"}),
        ("plan_single_obstacle", {"iterations": 200, "rotation_time": 2.0}),
        ("plan_narrow_passage_found", {"iterations": 200, "rotation_time": 2.0, "batch": 8, "goal": "along"}),
        ("plan_single_obstacle", {"iterations": 100, "rotation_time": 2.0, "duties": [0.0, 0.5, 1.0], "goal": "along"}),
    ],
    ids=[
        "exhausted", "budget", "first-solution", "batch-8", "along", "along-batch-8", "segment-times",
        "segment-times-batch-8-along", "rotation", "rotation-batch-8-along", "duties-rotation-along",
    ],
)  # fmt: skip
def test_tree_matches_python_reference(name, changes):
    problem = Problem.from_scenario(ROOT / "scenarios" / f"{name}.toml", **changes)
    tree = problem.tree()
    nodes, drawn, stop = reference_tree(
        problem, np.asarray(planning.samples(problem.problem(), problem.config.iterations))
    )
    count = int(tree.count)
    assert (count, int(tree.drawn), nj.Stop(int(tree.stop)).name) == (len(nodes), drawn, stop)
    np.testing.assert_array_equal(np.asarray(tree.parent[:count]), [node["parent"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.side[:count]), [node["bevel"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.pause[:count]), [node["pause"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.duty[:count]), [node["duty"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.goal[:count]), [node["goal"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.expanded[:count]), [node["expanded"] for node in nodes])
    np.testing.assert_allclose(
        np.asarray(tree.canonical[:count]), [node["q"] for node in nodes], rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(np.asarray(tree.time[:count]), [node["t"] for node in nodes])
    goals = [i for i, node in enumerate(nodes) if node["goal"]]
    expected_best = min(goals, key=lambda i: (nodes[i]["t"], i)) if goals else -1
    assert int(tree.best) == expected_best
    assert count > 20  # a real tree


# --- plans you can trust ------------------------------------------------------------------


def test_every_chapter_4_experiment_is_shipped():
    assert sorted(CHAPTER_4) == [path.stem for path in PLAN_SCENARIOS]


@pytest.mark.slow
@pytest.mark.parametrize("path", PLAN_SCENARIOS, ids=[p.stem for p in PLAN_SCENARIOS])
def test_chapter_4_pattern_and_trustworthy_plans(path):
    """Each file runs the thesis's experiment (its entry angle and budget) and reproduces the
    thesis's outcome; every plan found is re-simulated and checked."""
    angle, iterations, found = CHAPTER_4[path.stem]
    problem = Problem.from_scenario(path)
    assert problem.entry[2] == pytest.approx(angle) and problem.config.iterations == iterations
    plan = problem.plan()
    assert bool(plan.found) == found
    if found:
        check_plan_independently(problem, plan)
    else:
        assert nj.Stop(int(plan.tree.stop)) is nj.Stop.exhausted and float(plan.tree.closest) > 0
        assert np.isnan(float(plan.reach_time)) and int(plan.count) == 0 and plan.segments() == []


@pytest.fixture(scope="module")
def random_trees():
    problems = [from_random(seed) for seed in range(100)]
    return [(problem, problem.plan()) for problem in problems]


@pytest.mark.slow
def test_plans_on_random_workspaces_are_trustworthy(random_trees):
    checked = 0
    for problem, plan in random_trees[:50]:
        if bool(plan.found):
            check_plan_independently(problem, plan)
            checked += 1
    assert checked >= 45


@pytest.mark.slow
@pytest.mark.parametrize(
    "mode",
    [{"goal": "along"}, {"goal": "along", "segment_times": [2.0, 4.0, 8.0]}, {"goal": "along", "rotation_time": 2.0}],
    ids=["along", "segment-times", "rotation"],
)
def test_plans_in_every_mode_are_trustworthy(mode):
    """Beyond the thesis too, every plan re-simulated accurately is clear and in the target;
    a goal along a segment cuts its last segment short, a pause holds the tip."""
    checked = 0
    for seed in range(12):
        problem = from_random(seed, **mode)
        plan = problem.plan()
        if bool(plan.found):
            check_plan_independently(problem, plan)
            checked += 1
    assert checked >= 10


@pytest.mark.slow
def test_success_rate_on_random_workspaces(random_trees):
    """Each random workspace has a feasible plan by construction (a witness of whole
    segments, 0.5 cm from every obstacle), so a sound planner finds nearly all at n = 400;
    measured 99/100. The threshold, 90 %, leaves room for other seeds, not for a bug: a
    broken feasibility test or nearest-neighbour search falls far below it."""
    found = sum(bool(plan.found) for _, plan in random_trees)
    assert found >= 90


# --- the loop itself ----------------------------------------------------------------------


@pytest.mark.slow
def test_no_retrace_for_another_problem_of_the_same_sizes():
    """Another workspace, entry, entry time, map amplitude and seed: the same compilation."""
    first, second = from_random(200), from_random(201)
    config = first.config

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def run(problem):
        return nj.plan(problem, config=config)

    run(first.problem())
    plan = run(second.problem(tissue=nj.PeriodicStretch(amplitude=0.15, omega=np.pi / 24), entry_time=3.0, key=7))
    assert not np.array_equal(np.asarray(first.space.obstacles.vertices), np.asarray(second.space.obstacles.vertices))
    assert int(plan.tree.count) > 1 and float(plan.tree.time[0]) == 3.0


@pytest.mark.slow
@pytest.mark.parametrize("lockstep", [False, True], ids=["in turn", "lockstep"])
def test_vmap_over_problems_equals_one_by_one(lockstep, monkeypatch):
    """Problems differing in entry angle, entry time, map amplitude and seed, planned in one
    vmapped call, in turn (a CPU's default) or in lockstep (an accelerator's): each tree is
    the single-problem tree, node for node (states to rounding: XLA fuses the batched
    arithmetic differently, at the 1e-15 level)."""
    asked = []
    monkeypatch.setattr(rrt, "_lockstep", lambda: asked.append(lockstep) or lockstep)
    # A budget of its own for each way: jit caches the batched trace, batching rule included.
    base = Problem.from_scenario(ROOT / "scenarios" / "plan_single_obstacle.toml", iterations=120 + lockstep)
    angles, times, amplitudes, seeds = [np.pi / 3, 1.0, 1.2], [0.0, 5.0, 12.0], [0.2, 0.1, 0.25], [0, 1, 2]
    problems = [
        base.problem(
            entry=jnp.array([0.0, 0.0, angle]),
            entry_time=time,
            tissue=nj.PeriodicStretch(amplitude=amplitude, omega=np.pi / 24),
            key=seed,
        )  # fmt: skip
        for angle, time, amplitude, seed in zip(angles, times, amplitudes, seeds)
    ]
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *problems)
    batched = jax.jit(jax.vmap(lambda p: nj.plan(p, config=base.config)))(stacked)
    for i, problem in enumerate(problems):
        single = nj.plan(problem, config=base.config)
        for name, a, b in zip(single.tree._fields, single.tree, jax.tree.map(lambda x, i=i: x[i], batched.tree)):
            if np.issubdtype(np.asarray(a).dtype, np.floating):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12, err_msg=name)
            else:
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
        np.testing.assert_allclose(np.asarray(single.controls), np.asarray(batched.controls[i]), rtol=1e-12)
        np.testing.assert_allclose(batched.segments()[i], single.segments(), rtol=1e-12)  # one list a problem
    assert len(batched.segments()) == len(problems)
    assert len({int(c) for c in batched.tree.count}) > 1  # the problems really differ
    assert asked  # the planner's batching rule chose the way


def test_deterministic_for_a_seed():
    problem = from_random(3)
    a, b = problem.tree(), problem.tree()
    np.testing.assert_array_equal(a.canonical, b.canonical)
    problem.seed = 1
    assert not np.array_equal(problem.tree().canonical, a.canonical)
    key = nj.plan(problem.problem(key=jax.random.key(1)), config=problem.config).tree  # a key is a seed too
    np.testing.assert_array_equal(key.canonical, problem.tree().canonical)


@pytest.mark.slow
def test_capacity_stops_instead_of_crashing():
    problem = from_random(4)
    problem.config = planning.PlannerConfig(iterations=400, capacity=50, goal="end")
    tree = problem.tree()
    assert nj.Stop(int(tree.stop)) is nj.Stop.capacity
    assert int(tree.count) <= 50 and int(tree.drawn) < problem.config.iterations


@pytest.mark.parametrize(
    "change, message",
    [
        ({"stop": "first"}, "PlannerConfig.stop: expected one of budget, first_solution, got 'first'"),
        ({"goal": "middle"}, "PlannerConfig.goal: expected one of along, end"),
        ({"iterations": 0}, "PlannerConfig.iterations: expected a positive integer"),
        ({"batch": 2.5}, "PlannerConfig.batch: expected a positive integer"),
    ],
)
def test_planner_config_rejects_unknown_settings(change, message):
    with pytest.raises(ValueError, match=message):
        planning.PlannerConfig(**change)


@pytest.mark.slow
def test_samples_follow_goal_bias_and_avoid_obstacles():
    problem = from_random(5)
    samples = np.asarray(planning.samples(problem.problem(goal_bias=0.25), 4000))
    target = Polygon(problem.target)
    in_target = np.array([target.contains(Point(p)) for p in samples])
    assert 0.22 < in_target.mean() < 0.32  # the bias, plus free samples that land there
    assert not any(Polygon(o).contains(Point(p)) for o in problem.obstacles for p in samples[::10])


@pytest.mark.slow
def test_progress_callback_reports_each_step():
    problem = from_random(6, iterations=60)
    seen = []
    tree = nj.plan(
        problem.problem(), config=problem.config, on_step=lambda drawn, nodes: seen.append((int(drawn), int(nodes)))
    ).tree
    jax.block_until_ready(tree)
    assert [d for d, _ in seen] == list(range(1, int(tree.drawn) + 1))
    assert seen[-1][1] == int(tree.count)


# --- a motion model from outside the library ------------------------------------------------


class DriftingNeedle(nj.AbstractNeedle):
    """A needle whose curvature drifts as it is inserted: state (x, y, θ, κ), κ̇ = drift, in
    tissue at rest (the map must be static: the model ignores its motion)."""

    speed: jax.Array = eqx.field(converter=jnp.asarray)
    drift: jax.Array = eqx.field(converter=jnp.asarray)

    def rate(self, psi, control, q, t):
        x, y, theta, kappa = q
        rate = jnp.stack(
            [self.speed * jnp.cos(theta), self.speed * jnp.sin(theta), kappa * self.speed * control.bevel, self.drift]
        )
        return rate, nj.determinant(psi, q[:2], t)

    def to_real(self, psi, q, t):
        return jnp.concatenate([psi(q[:2], t), q[2:]])

    def position(self, q):
        return q[:2]

    # The planar needle's control set: its two bevels, run as `nj.Controls`.
    def sides(self, rolls):
        return np.array([1.0, -1.0])

    def side_control(self, side, duration, duty=None):
        return nj.Controls(side, duration, duty)

    def continues(self, previous, side):
        return side == previous

    def plan_controls(self, side, duration, pause, duty=None):
        return nj.Controls(jnp.where(pause, 0.0, side), duration, duty)


def test_a_motion_model_that_does_not_say_how_it_is_sampled_is_refused_by_name():
    needle = DriftingNeedle(speed=1.0, drift=0.004)
    space = nj.workspace([-5, -5, 40, 40], [], nj.rectangle([20, 20], [2, 2]))
    with pytest.raises(NotImplementedError, match="DriftingNeedle does not say how a sampled needle differs"):
        nj.p_success(
            nj.Identity(), needle, nj.controls([(1, 6.0)]), jnp.array([0.0, 0.0, 1.0, 0.02]), 0.0, space,
            nj.Noise(angle_sd=0.1), samples=10,
        )  # fmt: skip


@pytest.mark.slow
def test_a_motion_model_with_another_state_plugs_into_rollouts_and_the_planner():
    needle = DriftingNeedle(speed=1.0, drift=0.004)
    entry = jnp.array([0.0, 0.0, np.pi / 3, 0.02])
    ctrl = nj.controls([(1, 6.0), (-1, 4.0)])
    end = jax.jit(lambda: nj.simulate_endpoint(nj.Identity(), needle, ctrl, entry, solver=nj.Adaptive()))()
    # Closed form of the first segment: κ(t) = κ0 + d t, θ(t) = θ0 + v (κ0 t + d t²/2).
    theta_6 = np.pi / 3 + 0.02 * 6 + 0.004 * 36 / 2
    theta_10 = theta_6 - (0.044 * 4 + 0.004 * 16 / 2)
    np.testing.assert_allclose(end.canonical[2:], [theta_10, 0.02 + 0.004 * 10], rtol=1e-9)
    assert end.canonical.shape == (4,) and end.status == nj.Status.ok

    single = Problem.from_scenario(ROOT / "scenarios" / "plan_single_obstacle.toml")
    problem = single.problem(tissue=nj.Identity(), needle=needle, entry=entry)
    plan = nj.plan(problem, config=planning.PlannerConfig(iterations=400, goal="end"))
    assert plan.tree.canonical.shape[1] == 4 and bool(plan.found)
    kappa = np.asarray(plan.tree.canonical[: int(plan.tree.count), 3])
    np.testing.assert_allclose(kappa, 0.02 + 0.004 * np.asarray(plan.tree.time[: int(plan.tree.count)]))
    # Its plan, re-simulated accurately, is clear of the obstacle and ends in the target.
    path = jax.jit(lambda c: nj.simulate_path(nj.Identity(), needle, c, entry, solver=nj.Adaptive(saves=40)))(
        plan.controls_used(needle)
    )
    line = LineString(np.asarray(path.position))
    assert all(line.distance(Polygon(o)) > 0 for o in single.obstacles)
    assert Polygon(single.target).contains(Point(np.asarray(path.position[-1])))


# --- budgets that scale --------------------------------------------------------------------


@pytest.mark.slow
def test_a_huge_budget_costs_the_tree_not_the_budget():
    """n = 10⁶ on a workspace whose tree is exhausted after a few hundred samples: the same
    tree as n = 400, in node arrays sized by the tree (1,024 rows, not 2·10⁶ + 1), samples
    drawn as needed. `benchmarks/plan.py` prints the times (1.1x in its last run)."""
    problem = Problem.from_scenario(ROOT / "scenarios" / "plan_two_obstacles_found.toml")
    small = problem.plan()
    problem.config = planning.PlannerConfig(iterations=1_000_000, goal="end")
    large = problem.plan()
    assert large.tree.time.shape[0] == planning.INITIAL_CAPACITY
    assert nj.Stop(int(large.tree.stop)) is nj.Stop.exhausted and int(large.tree.drawn) == int(small.tree.drawn)
    count = int(small.tree.count)
    assert int(large.tree.count) == count
    np.testing.assert_array_equal(np.asarray(large.tree.parent[:count]), np.asarray(small.tree.parent[:count]))
    np.testing.assert_array_equal(np.asarray(large.tree.canonical[:count]), np.asarray(small.tree.canonical[:count]))


@pytest.mark.slow
def test_capacity_grows_and_continues_to_the_same_tree():
    """A tree of 1,500 nodes outgrows the first 1,024 rows: the loop continues in 2,001 rows
    and ends with the tree a fixed 2,001-row planner grows, node for node."""
    problem = Problem.from_scenario(ROOT / "scenarios" / "plan_complex_obstacle_found.toml")
    grown = problem.plan()
    assert grown.tree.time.shape[0] == 2 * problem.config.iterations + 1 and int(grown.tree.count) > 1024
    fixed = nj.plan(problem.problem(), config=planning.PlannerConfig(iterations=1000, goal="end", capacity=2001))
    for name, a, b in zip(grown.tree._fields, grown.tree, fixed.tree):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    assert bool(grown.found) and float(grown.reach_time) == float(fixed.reach_time)


@pytest.mark.slow
def test_a_jit_that_closes_over_the_problem_plans_at_fixed_shapes(monkeypatch):
    """Under a `jit` that closes over a concrete problem, no argument is a tracer, yet every
    value is: the planner takes its fixed-shape path, not the growing one (whose Python loop
    would read a traced stop reason), and grows the same tree."""
    from needlejax._planning import config as planner_config

    monkeypatch.setattr(planner_config, "INITIAL_CAPACITY", 16)  # a budget that outgrows the first capacity
    case = scenario.load(ROOT / "scenarios" / "plan_single_obstacle.toml", ["planner.iterations=40"])
    problem, config = case.planning_problem(), case.planner_config()
    direct = nj.plan(problem, config=config)
    closed = jax.jit(lambda: nj.plan(problem, config=config))()
    count = int(direct.tree.count)
    assert int(closed.tree.count) == count
    np.testing.assert_array_equal(np.asarray(closed.tree.canonical[:count]), np.asarray(direct.tree.canonical[:count]))
