"""The planner: Algorithm 1 against a pure-Python implementation, plans re-simulated and
checked with shapely in both spaces, the thesis's pattern, success rates, many problems in
one call, no retracing, and a motion model from outside the library."""

import functools
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon
from thesis import CHAPTER_4

import needlejax as nj
from needlejax import geometry as g
from needlejax import planning, rrt
from needlejax.scenario import load
from needlejax.workspaces import random_workspace

ROOT = Path(__file__).resolve().parent.parent
PLAN_SCENARIOS = sorted((ROOT / "scenarios").glob("plan_*.toml"))
NEEDLE = nj.Needle(0.0468, 1.0)
PSI = nj.PeriodicStretch(amplitude=0.2, omega=np.pi / 24)


class Problem:
    """A planning problem as plain lists (for shapely) and as a `Workspace` (for needlejax)."""

    def __init__(
        self, bounds, obstacles, target, entry, t0=0.0, iterations=400, segment_times=(4.0,), clearance=0.05,
        goal_bias=0.1, seed=0, stop="budget", batch=1, goal="end", rotation_time=0.0,
    ):  # fmt: skip
        self.bounds, self.obstacles, self.target = (
            list(bounds),
            [list(map(list, o)) for o in obstacles],
            list(map(list, target)),
        )
        self.entry, self.t0 = np.asarray(entry, float), float(t0)
        self.space = g.workspace(self.bounds, self.obstacles, self.target)
        self.segment_times = [float(d) for d in np.atleast_1d(segment_times)]
        steps = planning.PlannerConfig().steps
        self.steps = [math.ceil(steps * d / min(self.segment_times) - 1e-9) for d in self.segment_times]
        self.config = planning.PlannerConfig(
            iterations=iterations, batch=batch, stop=stop, goal=goal,
            max_steps=max(self.steps) if len(self.steps) > 1 else None,
        )  # fmt: skip
        self.needle = nj.Needle(0.0468, 1.0, rotation_time=rotation_time)
        self.clearance, self.goal_bias, self.seed = clearance, goal_bias, seed

    @classmethod
    def from_scenario(cls, path, **changes):
        scenario = load(path)
        data, target = scenario.data, scenario.target_outline()
        settings = scenario.planner_settings()
        planner = {
            key: settings[key]
            for key in ("iterations", "segment_times", "clearance", "goal_bias", "seed", "stop", "batch", "goal")
        }
        entry = [data["entry"][k] for k in ("x", "y", "angle")]
        return cls(
            data["workspace"]["bounds"], data["workspace"]["obstacles"], target, entry, data["entry"]["time"],
            **{**planner, "rotation_time": data["needle"]["rotation_time"], **changes},
        )  # fmt: skip

    def problem(self, **changes):
        return nj.PlanningProblem(
            **{
                "tissue": PSI, "needle": self.needle, "entry": jnp.asarray(self.entry), "workspace": self.space,
                "entry_time": self.t0, "segment_times": self.segment_times, "goal_bias": self.goal_bias,
                "clearance": self.clearance, "key": self.seed, **changes,
            }
        )  # fmt: skip

    def plan(self):
        return nj.plan(self.problem(), config=self.config)

    def tree(self):
        return self.plan().tree


def from_random(seed, **changes):
    w = random_workspace(seed)
    return Problem(w.bounds, w.obstacles, w.target, w.entry, **changes)


# --- a pure-Python Algorithm 1 ----------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("steps",))
def _propagate(q, t, s, duration, count, *, steps):
    return nj.propagate(PSI, NEEDLE, (s, duration), q, t, steps=steps, count=count)


def reference_tree(problem, samples):
    """Algorithm 1 and the settings beyond it, as docs/model.md states them, one node at a
    time, feasibility and the target by shapely: goal "end" or "along", every (bevel,
    duration) child in the order (+1, d1 … dk), (−1, d1 … dk), each duration in
    ceil(steps·d/min d) steps, a rotation pause where the bevel changes, the batched
    frontier."""
    obstacles = [Polygon(o) for o in problem.obstacles]
    target = Polygon(problem.target)
    xmin, ymin, xmax, ymax = problem.bounds
    along, rotation = problem.config.goal == "along", float(problem.needle.rotation_time)
    length = max(problem.steps)
    nodes = [
        {
            "q": problem.entry, "t": problem.t0, "parent": -1, "bevel": 0.0, "pause": 0.0,
            "expanded": False, "goal": target.contains(Point(problem.entry[:2])),
        }
    ]  # fmt: skip
    n, batch, drawn = problem.config.iterations, problem.config.batch, 0

    def child(parent, bevel, duration, steps):
        pause = rotation if parent["bevel"] != 0 and bevel != parent["bevel"] else 0.0
        path = _propagate(jnp.asarray(parent["q"]), parent["t"] + pause, bevel, duration, steps, steps=length)
        points, times = np.asarray(path.canonical)[: steps + 1], np.asarray(path.t)[: steps + 1]
        inside = [target.contains(Point(p[:2])) for p in points]
        cut = inside.index(True) if along and any(inside) else steps
        prefix = points[: cut + 1, :2]
        in_bounds = np.all(
            (prefix[:, 0] >= xmin) & (prefix[:, 0] <= xmax) & (prefix[:, 1] >= ymin) & (prefix[:, 1] <= ymax)
        )
        line = LineString(prefix) if len(prefix) > 1 else Point(prefix[0])
        clear = all(line.distance(o) >= problem.clearance for o in obstacles) and not any(
            o.contains(Point(prefix[0])) for o in obstacles
        )
        if not (int(path.status) == 0 and in_bounds and clear):
            return None
        return {
            "q": points[cut], "t": float(times[cut]), "bevel": bevel, "pause": pause, "expanded": False,
            "goal": inside[cut],
        }  # fmt: skip

    while drawn < n:
        expandable = [i for i, node in enumerate(nodes) if not node["expanded"] and not node["goal"]]
        if not expandable:
            return nodes, drawn, "exhausted"
        picks = []
        for sample in samples[drawn : drawn + batch]:
            pick = min((float(np.sum((sample - nodes[i]["q"][:2]) ** 2)), i) for i in expandable)[1]
            picks.append(None if pick in picks else pick)
        children = []
        for pick in picks:
            if pick is None:
                continue
            for bevel in (1.0, -1.0):
                for duration, steps in zip(problem.segment_times, problem.steps):
                    made = child(nodes[pick], bevel, duration, steps)
                    if made is not None:
                        children.append({**made, "parent": pick})
            nodes[pick]["expanded"] = True
        nodes.extend(children)
        drawn = min(drawn + batch, n)
        if problem.config.stop == "first_solution" and any(c["goal"] for c in children):
            return nodes, drawn, "first_solution"
    return nodes, drawn, "budget"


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
    ],
    ids=[
        "exhausted", "budget", "first-solution", "batch-8", "along", "along-batch-8", "segment-times",
        "segment-times-batch-8-along", "rotation", "rotation-batch-8-along",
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
    np.testing.assert_array_equal(np.asarray(tree.bevel[:count]), [node["bevel"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.pause[:count]), [node["pause"] for node in nodes])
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


MAX_SEGMENTS = 32  # plans are padded with zero-length segments: one compilation for all


@jax.jit
def _accurate_path(bevel, duration, entry, t0):
    return nj.simulate_path(PSI, NEEDLE, nj.Controls(bevel, duration), entry, t0, solver=nj.Adaptive(saves=40))


_body = jax.jit(lambda path, t: nj.needle_body(PSI, path, t))
_moved = jax.jit(lambda outline, t: g.real_outline(PSI, outline, t))


def check_plan_independently(problem, plan):
    """Re-simulate the controls from the entry with the accurate solver; with shapely, the
    path stays in the bounds and off every obstacle, and ends in the target at reach_time.
    In real space, the needle body at any time stays off the obstacles moved by ψ_t."""
    segments = plan.segments()
    reach_time = float(plan.reach_time)
    assert reach_time == pytest.approx(problem.t0 + sum(d for _, d in segments))
    assert len(segments) == int(plan.count) and all(b in (1, -1, 0) for b, _ in segments)
    assert all(a != b for (a, _), (b, _) in zip(segments, segments[1:]))  # equal bevels merged
    rotation = float(problem.needle.rotation_time)
    for before, (bevel, duration), after in zip(segments, segments[1:], segments[2:]):
        if bevel == 0:  # a pause: rotation_time long, between two different bevels
            assert duration == pytest.approx(rotation) and before[0] == -after[0] != 0
    if rotation == 0:
        assert 0 not in [b for b, _ in segments]
    np.testing.assert_array_equal(np.asarray(plan.controls)[len(segments) :], 0.0)  # inert padding
    padding = MAX_SEGMENTS - len(segments)
    bevel = jnp.asarray([b for b, _ in segments] + [1.0] * padding)
    duration = jnp.asarray([d for _, d in segments] + [0.0] * padding)
    path = _accurate_path(bevel, duration, jnp.asarray(problem.entry), problem.t0)
    assert path.status == nj.Status.ok and bool(path.valid.all())
    paused = np.asarray(path.control.bevel) == 0
    starts = np.flatnonzero(paused & ~np.roll(paused, 1))
    for start in starts:  # each pause re-simulated as one: the canonical tip holds while time goes on
        stop = start + np.argmin(paused[start:]) if not paused[start:].all() else len(paused)
        held = np.asarray(path.canonical)[start - 1 : stop]
        assert np.ptp(held, axis=0).max() < 1e-12
        assert float(path.t[stop - 1] - path.t[start - 1]) == pytest.approx(rotation)
    points = np.asarray(path.canonical)[:, :2]
    xmin, ymin, xmax, ymax = problem.bounds
    assert np.all((points[:, 0] >= xmin) & (points[:, 0] <= xmax) & (points[:, 1] >= ymin) & (points[:, 1] <= ymax))
    line = LineString(points)
    for obstacle in problem.obstacles:
        assert line.distance(Polygon(obstacle)) > 0
    assert Polygon(problem.target).contains(Point(points[-1]))
    assert float(path.t[-1]) == pytest.approx(reach_time)
    for t in np.linspace(problem.t0, reach_time, 5)[1:]:
        body, inserted = _body(path, t)
        needle = LineString(np.asarray(body)[np.asarray(inserted)])
        for obstacle in problem.obstacles:
            moved = Polygon(np.asarray(_moved(jnp.asarray(obstacle), t)))
            assert needle.distance(moved) > 0, t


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
        plan.controls_used()
    )
    line = LineString(np.asarray(path.position))
    assert all(line.distance(Polygon(o)) > 0 for o in single.obstacles)
    assert Polygon(single.target).contains(Point(np.asarray(path.position[-1])))


# --- budgets that scale --------------------------------------------------------------------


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
