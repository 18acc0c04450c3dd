"""Planning problems for the tests: a problem as plain lists (for shapely) and as a
`Workspace` (for needlejax), random workspaces, a pure-Python Algorithm 1, and a plan
checked independently in both spaces. Shared by the planner's tests."""

import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

import needlejax as nj
from needlejax import _geometry as g
from needlejax import _planning as planning
from needlejax._random_workspace.planar import random_workspace
from needlejax.scenario import load

ROOT = Path(__file__).resolve().parent.parent
PLAN_SCENARIOS = sorted((ROOT / "scenarios").glob("plan_*.toml"))
NEEDLE = nj.Needle(0.0468, 1.0)
PSI = nj.PeriodicStretch(amplitude=0.2, omega=np.pi / 24)


class Problem:
    """A planning problem as plain lists (for shapely) and as a `Workspace` (for needlejax)."""

    def __init__(
        self, bounds, obstacles, target, entry, t0=0.0, iterations=400, segment_times=(4.0,), clearance=0.05,
        goal_bias=0.1, seed=0, stop="budget", batch=1, goal="end", rotation_time=0.0, duties=(0.0,),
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
            iterations=iterations, batch=batch, stop=stop, goal=goal, duties=tuple(duties),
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
def _propagate(q, t, s, duration, duty, count, *, steps):
    return nj.propagate(PSI, NEEDLE, nj.Controls(s, duration, duty), q, t, steps=steps, count=count)


def side_duties(sides, duties):
    """Every (side, duty) pair of an expansion, side then duty, written out: a duty of 1 is
    straight whatever the side, so only the first side takes it."""
    pairs = []
    for k, side in enumerate(sides):
        for duty in duties:
            if duty < 1 or k == 0:
                pairs.append((side, duty))
    return pairs


def reference_tree(problem, samples):
    """Algorithm 1 and the settings beyond it, as docs/model.md states them, one node at a
    time, feasibility and the target by shapely: goal "end" or "along", every (bevel, duty,
    duration) child in the order (+1, u1, d1 … dk), (+1, u2, d1 … dk), …, (−1, …) (a duty of
    1 on +1 alone), each duration in ceil(steps·d/min d) steps, a rotation pause where the
    bevel changes (none before a straight child), the batched frontier."""
    obstacles = [Polygon(o) for o in problem.obstacles]
    target = Polygon(problem.target)
    xmin, ymin, xmax, ymax = problem.bounds
    along, rotation = problem.config.goal == "along", float(problem.needle.rotation_time)
    length = max(problem.steps)
    nodes = [
        {
            "q": problem.entry, "t": problem.t0, "parent": -1, "bevel": 0.0, "pause": 0.0, "duty": 0.0,
            "expanded": False, "goal": target.contains(Point(problem.entry[:2])),
        }
    ]  # fmt: skip

    def child(parent, side, duration, steps):
        bevel, duty = side
        turns = parent["bevel"] != 0 and bevel != parent["bevel"] and duty < 1
        pause = rotation if turns else 0.0
        path = _propagate(jnp.asarray(parent["q"]), parent["t"] + pause, bevel, duration, duty, steps, steps=length)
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
            "q": points[cut], "t": float(times[cut]), "bevel": bevel, "pause": pause, "duty": duty,
            "expanded": False, "goal": inside[cut],
        }  # fmt: skip

    return grow_reference(problem, samples, nodes, side_duties((1.0, -1.0), problem.config.duties), child, size=2)


def grow_reference(problem, samples, nodes, sides, child, *, size):
    """Algorithm 1's frontier, one sample at a time, over `nodes` (the root first): each
    sample picks its nearest node by the first `size` coordinates of `q` among those neither
    expanded nor goals (a pick an earlier sample of the batch took is spent), and each pick
    adds `child(parent, side, duration, steps)` for every side and segment time, in that
    order, where it is not `None`. Returns `(nodes, drawn, stop)`."""
    n, batch, drawn = problem.config.iterations, problem.config.batch, 0
    while drawn < n:
        expandable = [i for i, node in enumerate(nodes) if not node["expanded"] and not node["goal"]]
        if not expandable:
            return nodes, drawn, "exhausted"
        picks = []
        for sample in samples[drawn : drawn + batch]:
            pick = min((float(np.sum((sample - nodes[i]["q"][:size]) ** 2)), i) for i in expandable)[1]
            picks.append(None if pick in picks else pick)
        children = []
        for pick in picks:
            if pick is None:
                continue
            for side in sides:
                for duration, steps in zip(problem.segment_times, problem.steps):
                    made = child(nodes[pick], side, duration, steps)
                    if made is not None:
                        children.append({**made, "parent": pick})
            nodes[pick]["expanded"] = True
        nodes.extend(children)
        drawn = min(drawn + batch, n)
        if problem.config.stop == "first_solution" and any(c["goal"] for c in children):
            return nodes, drawn, "first_solution"
    return nodes, drawn, "budget"


MAX_SEGMENTS = 32  # plans are padded with zero-length segments: one compilation for all


@jax.jit
def _accurate_path(bevel, duration, duty, entry, t0):
    return nj.simulate_path(PSI, NEEDLE, nj.Controls(bevel, duration, duty), entry, t0, solver=nj.Adaptive(saves=40))


_body = jax.jit(lambda path, t: nj.needle_body(PSI, path, t))
_moved = jax.jit(lambda outline, t: g.real_outline(PSI, outline, t))


def check_plan_independently(problem, plan):
    """Re-simulate the controls from the entry with the accurate solver; with shapely, the
    path stays in the bounds and off every obstacle, and ends in the target at reach_time.
    In real space, the needle body at any time stays off the obstacles moved by ψ_t."""
    segments = plan.segments()
    duties = [float(u) for u in np.asarray(plan.duty)[: len(segments)]]
    reach_time = float(plan.reach_time)
    assert reach_time == pytest.approx(problem.t0 + sum(d for _, d in segments))
    assert len(segments) == int(plan.count) and all(b in (1, -1, 0) for b, _ in segments)
    assert set(duties) <= {0.0, *problem.config.duties}
    sides = [(b, u) for (b, _), u in zip(segments, duties)]
    assert all(a != b for a, b in zip(sides, sides[1:]))  # equal bevels and duties merged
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
    duty = jnp.asarray(duties + [0.0] * padding)
    path = _accurate_path(bevel, duration, duty, jnp.asarray(problem.entry), problem.t0)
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
