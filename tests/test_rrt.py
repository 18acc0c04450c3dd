"""The planner: Algorithm 1 against a pure-Python implementation, plans re-simulated and
checked with shapely in both spaces, the thesis's pattern, success rates, no retracing."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

import needlejax as nj
from needlejax import geometry as g
from needlejax import rrt
from needlejax.scenario import load
from needlejax.workspaces import random_workspace

ROOT = Path(__file__).resolve().parent.parent
PLAN_SCENARIOS = sorted((ROOT / "scenarios").glob("plan_*.toml"))
NEEDLE = nj.Needle(0.0468, 1.0)
TISSUE = {"amplitude": 0.2, "omega": np.pi / 24}
PSI = nj.periodic_stretch(**TISSUE)


class Problem:
    """A planning problem as plain lists (for shapely) and as a `Workspace` (for needlejax)."""

    def __init__(
        self,
        bounds,
        obstacles,
        target,
        entry,
        t0=0.0,
        iterations=400,
        segment_time=4.0,
        clearance=0.05,
        goal_bias=0.1,
        seed=0,
        stop="budget",
        batch=1,
    ):
        self.bounds, self.obstacles, self.target = (
            list(bounds),
            [list(map(list, o)) for o in obstacles],
            list(map(list, target)),
        )
        self.entry, self.t0 = np.asarray(entry, float), float(t0)
        self.space = g.workspace(self.bounds, self.obstacles, self.target)
        self.config = rrt.PlannerConfig(iterations=iterations, batch=batch, stop=stop)
        self.segment_time, self.clearance, self.goal_bias, self.seed = segment_time, clearance, goal_bias, seed

    @classmethod
    def from_scenario(cls, path, **changes):
        scenario = load(path)
        data, target = scenario.data, scenario.target_outline()
        settings = scenario.planner_settings()
        planner = {
            key: settings[key]
            for key in ("iterations", "segment_time", "clearance", "goal_bias", "seed", "stop", "batch")
        }
        entry = [data["entry"][k] for k in ("x", "y", "angle")]
        return cls(
            data["workspace"]["bounds"],
            data["workspace"]["obstacles"],
            target,
            entry,
            data["entry"]["time"],
            **{**planner, **changes},
        )

    def tree(self):
        return rrt.plan_tree(
            nj.periodic_stretch, TISSUE, NEEDLE, jnp.asarray(self.entry), self.t0, self.space,
            self.segment_time, self.goal_bias, self.clearance, self.seed, config=self.config,
        )  # fmt: skip


def from_random(seed, **changes):
    w = random_workspace(seed)
    return Problem(w.bounds, w.obstacles, w.target, w.entry, **changes)


# --- a pure-Python Algorithm 1 ----------------------------------------------------------

_propagate = jax.jit(lambda q, t, s, duration: rrt.propagate(PSI, NEEDLE, q, t, s, duration, rrt.PlannerConfig().steps))


def reference_tree(problem, samples):
    """Algorithm 1 as model.md states it, one node at a time, feasibility by shapely."""
    obstacles = [Polygon(o) for o in problem.obstacles]
    target = Polygon(problem.target)
    xmin, ymin, xmax, ymax = problem.bounds
    nodes = [
        {
            "q": problem.entry,
            "t": problem.t0,
            "parent": -1,
            "bevel": 0.0,
            "expanded": False,
            "goal": target.contains(Point(problem.entry[:2])),
        }
    ]
    n, batch, drawn = problem.config.iterations, problem.config.batch, 0

    def feasible(path):
        points = np.asarray(path.canonical)[:, :2]
        inside = np.all(
            (points[:, 0] >= xmin) & (points[:, 0] <= xmax) & (points[:, 1] >= ymin) & (points[:, 1] <= ymax)
        )
        line = LineString(points)
        return int(path.status) == 0 and inside and all(line.distance(o) >= problem.clearance for o in obstacles)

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
            parent = nodes[pick]
            for bevel in (1.0, -1.0):
                path = _propagate(jnp.asarray(parent["q"]), parent["t"], bevel, problem.segment_time)
                if feasible(path):
                    end = np.asarray(path.canonical[-1])
                    children.append(
                        {
                            "q": end,
                            "t": parent["t"] + problem.segment_time,
                            "parent": pick,
                            "bevel": bevel,
                            "expanded": False,
                            "goal": target.contains(Point(end[:2])),
                        }
                    )
            parent["expanded"] = True
        nodes.extend(children)
        drawn = min(drawn + batch, n)
        if problem.config.stop == "first_solution" and any(c["goal"] for c in children):
            return nodes, drawn, "first_solution"
    return nodes, drawn, "budget"


@pytest.mark.parametrize(
    "name, changes",
    [
        ("plan_two_obstacles_found", {}),  # exhausted
        ("plan_single_obstacle", {"iterations": 150}),  # budget, goal nodes as leaves
        ("plan_single_obstacle", {"iterations": 400, "stop": "first_solution"}),
        ("plan_single_obstacle", {"iterations": 150, "batch": 8}),  # the batched frontier
    ],
)
def test_tree_matches_python_reference(name, changes):
    problem = Problem.from_scenario(ROOT / "scenarios" / f"{name}.toml", **changes)
    tree = problem.tree()
    nodes, drawn, stop = reference_tree(problem, np.asarray(tree.samples))
    count = int(tree.count)
    assert (count, int(tree.drawn), rrt.STOP_NAMES[int(tree.stop)]) == (len(nodes), drawn, stop)
    np.testing.assert_array_equal(np.asarray(tree.parent[:count]), [node["parent"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.bevel[:count]), [node["bevel"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.goal[:count]), [node["goal"] for node in nodes])
    np.testing.assert_array_equal(np.asarray(tree.expanded[:count]), [node["expanded"] for node in nodes])
    np.testing.assert_allclose(
        np.asarray(tree.canonical[:count]), [node["q"] for node in nodes], rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(np.asarray(tree.time[:count]), [node["t"] for node in nodes])
    goals = [i for i, node in enumerate(nodes) if node["goal"]]
    expected_best = min(goals, key=lambda i: (nodes[i]["t"], i)) if goals else -1
    assert int(tree.best) == expected_best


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
    assert plan.reach_time == pytest.approx(problem.t0 + sum(d for _, d in plan.controls))
    padding = MAX_SEGMENTS - len(plan.controls)
    bevel = jnp.asarray([b for b, _ in plan.controls] + [1.0] * padding)
    duration = jnp.asarray([d for _, d in plan.controls] + [0.0] * padding)
    path = _accurate_path(bevel, duration, jnp.asarray(problem.entry), problem.t0)
    assert int(path.status) == 0 and bool(path.valid.all())
    points = np.asarray(path.canonical)[:, :2]
    xmin, ymin, xmax, ymax = problem.bounds
    assert np.all((points[:, 0] >= xmin) & (points[:, 0] <= xmax) & (points[:, 1] >= ymin) & (points[:, 1] <= ymax))
    line = LineString(points)
    for obstacle in problem.obstacles:
        assert line.distance(Polygon(obstacle)) > 0
    assert Polygon(problem.target).contains(Point(points[-1]))
    assert float(path.t[-1]) == pytest.approx(plan.reach_time)
    for t in np.linspace(problem.t0, plan.reach_time, 5)[1:]:
        body, inserted = _body(path, t)
        needle = LineString(np.asarray(body)[np.asarray(inserted)])
        for obstacle in problem.obstacles:
            moved = Polygon(np.asarray(_moved(jnp.asarray(obstacle), t)))
            assert needle.distance(moved) > 0, t


EXPECTED = {"found": True, "blocked": False, "not_found": False, "obstacle": True}


@pytest.mark.parametrize("path", PLAN_SCENARIOS, ids=[p.stem for p in PLAN_SCENARIOS])
def test_chapter_4_pattern_and_trustworthy_plans(path):
    problem = Problem.from_scenario(path)
    tree = problem.tree()
    plan = rrt.extract_plan(tree, problem.segment_time)
    assert plan.found == EXPECTED[path.stem.rsplit("_", 1)[-1] if not path.stem.endswith("not_found") else "not_found"]
    if plan.found:
        check_plan_independently(problem, plan)
    else:
        assert rrt.STOP_NAMES[int(tree.stop)] == "exhausted" and float(tree.closest) > 0


@pytest.fixture(scope="module")
def random_trees():
    problems = [from_random(seed) for seed in range(100)]
    return [(problem, problem.tree()) for problem in problems]


def test_plans_on_random_workspaces_are_trustworthy(random_trees):
    checked = 0
    for problem, tree in random_trees[:50]:
        plan = rrt.extract_plan(tree, problem.segment_time)
        if plan.found:
            check_plan_independently(problem, plan)
            checked += 1
    assert checked >= 45


def test_success_rate_on_random_workspaces(random_trees):
    """Each random workspace has a feasible plan by construction (a witness of whole
    segments, 0.5 cm from every obstacle), so a sound planner finds nearly all at n = 400;
    measured 99/100. The threshold, 90 %, leaves room for other seeds, not for a bug: a
    broken feasibility test or nearest-neighbour search falls far below it."""
    found = sum(int(tree.best) >= 0 for _, tree in random_trees)
    assert found >= 90


# --- the loop itself ----------------------------------------------------------------------


def test_no_recompile_for_another_scenario_of_the_same_sizes():
    first, second = from_random(200), from_random(201)
    first.tree()
    before = rrt.plan_tree._cache_size()
    tree = second.tree()
    assert rrt.plan_tree._cache_size() == before
    assert not np.array_equal(np.asarray(first.space.obstacles.vertices), np.asarray(second.space.obstacles.vertices))
    assert int(tree.count) > 1


def test_deterministic_for_a_seed():
    problem = from_random(3)
    a, b = problem.tree(), problem.tree()
    np.testing.assert_array_equal(a.canonical, b.canonical)
    problem.seed = 1
    assert not np.array_equal(problem.tree().samples, a.samples)


def test_capacity_stops_instead_of_crashing():
    problem = from_random(4)
    problem.config = problem.config._replace(capacity=50)
    tree = problem.tree()
    assert rrt.STOP_NAMES[int(tree.stop)] == "capacity"
    assert int(tree.count) <= 50 and int(tree.drawn) < problem.config.iterations


def test_samples_follow_goal_bias_and_avoid_obstacles():
    problem = from_random(5)
    samples = np.asarray(rrt.draw_samples(jax.random.key(0), 4000, problem.space, 0.25))
    target = Polygon(problem.target)
    in_target = np.array([target.contains(Point(p)) for p in samples])
    assert 0.22 < in_target.mean() < 0.32  # the bias, plus free samples that land there
    assert not any(Polygon(o).contains(Point(p)) for o in problem.obstacles for p in samples[::10])


def test_progress_callback_reports_each_step():
    problem = from_random(6, iterations=60)
    seen = []
    tree = rrt.plan_tree(
        nj.periodic_stretch, TISSUE, NEEDLE, jnp.asarray(problem.entry), 0.0, problem.space,
        4.0, 0.1, 0.05, 0, config=problem.config, on_step=lambda drawn, nodes: seen.append((int(drawn), int(nodes))),
    )  # fmt: skip
    jax.block_until_ready(tree)
    assert [d for d, _ in seen] == list(range(1, int(tree.drawn) + 1))
    assert seen[-1][1] == int(tree.count)
