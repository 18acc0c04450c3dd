"""Planning: needlejax's jitted RRT against a serial NumPy implementation of Algorithm 1 and
OMPL's control-based RRT, on the thesis's Chapter 4 scenarios and on random workspaces.

    pip install '.[bench]' && python benchmarks/plan.py
    python benchmarks/plan.py --random 20 --ompl-limit 2

For each problem: needlejax's compile time, plan time after compile to the full budget, nodes
per second, success and reach time; the serial implementation (batch = 1 semantics, fed
needlejax's sample sequence, so the trees must agree) to the full budget; and, to the first
solution, needlejax with `stop = "first_solution"` against OMPL's `oc.RRT` with a Python
state propagator running the same model over the same segment and the same validity test.
"""

import argparse
import math
import os
import statistics
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import needlejax as nj  # noqa: E402
from needlejax import geometry as g  # noqa: E402
from needlejax import rrt  # noqa: E402
from needlejax.scenario import load  # noqa: E402
from needlejax.workspaces import random_workspace  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
STEPS = rrt.PlannerConfig().steps  # RK4 steps per segment, as needlejax's planner


class Problem:
    def __init__(
        self,
        name,
        bounds,
        obstacles,
        target,
        entry,
        iterations,
        needle,
        amplitude,
        omega,
        segment_time=4.0,
        clearance=0.05,
        goal_bias=0.1,
    ):
        self.name, self.bounds, self.obstacles, self.target = (
            name,
            np.asarray(bounds, float),
            [np.asarray(o, float) for o in obstacles],
            np.asarray(target, float),
        )
        self.entry, self.iterations = np.asarray(entry, float), iterations
        # Python floats: the serial implementation and OMPL's propagator do scalar math on them.
        self.curvature, self.speed = float(needle.curvature), float(needle.speed)
        self.amplitude, self.omega = float(amplitude), float(omega)
        self.segment_time, self.clearance, self.goal_bias = segment_time, clearance, goal_bias
        self.space = g.workspace(bounds, obstacles, target)

    @classmethod
    def from_file(cls, path):
        s = load(path)
        d, settings = s.data, s.planner_settings()
        return cls(
            path.stem.removeprefix("plan_"), d["workspace"]["bounds"], d["workspace"]["obstacles"], s.target_outline(),
            [d["entry"][k] for k in ("x", "y", "angle")], settings["iterations"],
            nj.Needle(d["needle"]["curvature"], d["needle"]["speed"]), d["tissue"]["amplitude"], d["tissue"]["omega"],
            settings["segment_time"], settings["clearance"], settings["goal_bias"],
        )  # fmt: skip

    def needlejax(self, stop="budget", batch=1):
        config = rrt.PlannerConfig(iterations=self.iterations, stop=stop, batch=batch, goal="end")
        problem = nj.PlanningProblem(
            tissue=nj.PeriodicStretch(amplitude=self.amplitude, omega=self.omega),
            needle=nj.Needle(self.curvature, self.speed), entry=jnp.asarray(self.entry), workspace=self.space,
            entry_time=0.0, segment_times=self.segment_time, goal_bias=self.goal_bias, clearance=self.clearance, key=0,
        )  # fmt: skip
        start = time.perf_counter()
        compiled = nj.plan.lower(problem, config=config).compile()
        compile_s = time.perf_counter() - start
        times = []
        for _ in range(5):
            start = time.perf_counter()
            plan = jax.block_until_ready(compiled(problem, config=config))
            times.append(time.perf_counter() - start)
        return compile_s, statistics.median(times), plan


# --- the serial NumPy implementation ------------------------------------------------------


class SerialNumpy:
    """Algorithm 1 with batch = 1, in NumPy: closed-form right-hand side of the periodic
    stretch (J = diag(a, 1) is constant in p, so k12 = 0), RK4 with the same steps, NumPy
    chord-against-edge distances, a linear nearest-node scan."""

    def __init__(self, problem):
        self.p = problem
        edges = [(o, np.roll(o, -1, axis=0)) for o in problem.obstacles]
        self.a = np.concatenate([a for a, _ in edges]) if edges else np.zeros((0, 2))
        self.b = np.concatenate([b for _, b in edges]) if edges else np.zeros((0, 2))

    def rate(self, t, x, y, theta, bevel):
        p = self.p
        a = 1.0 + p.amplitude * math.sin(p.omega * t)
        c, s = math.cos(theta), math.sin(theta)
        norm2 = a * a * c * c + s * s
        step = p.speed / math.sqrt(norm2)
        return step * c, step * s, p.curvature * p.speed * bevel * norm2 / a

    def propagate(self, q, t, bevel):
        h = self.p.segment_time / STEPS
        x, y, theta = q
        points = [(x, y)]
        for i in range(STEPS):
            s = t + i * h
            k1 = self.rate(s, x, y, theta, bevel)
            k2 = self.rate(s + h / 2, x + h / 2 * k1[0], y + h / 2 * k1[1], theta + h / 2 * k1[2], bevel)
            k3 = self.rate(s + h / 2, x + h / 2 * k2[0], y + h / 2 * k2[1], theta + h / 2 * k2[2], bevel)
            k4 = self.rate(s + h, x + h * k3[0], y + h * k3[1], theta + h * k3[2], bevel)
            x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            y += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            theta += h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            points.append((x, y))
        return np.array([x, y, theta]), np.array(points)

    @staticmethod
    def _point_segment(p, a, b):
        ab = b - a
        length2 = np.sum(ab * ab, axis=-1)
        s = np.clip(np.sum((p - a) * ab, axis=-1) / np.where(length2 > 0, length2, 1.0), 0, 1)
        return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)

    def inside(self, points, polygon):
        a, b = polygon, np.roll(polygon, -1, axis=0)
        px, py = points[:, None, 0], points[:, None, 1]
        crosses = (a[:, 1] > py) != (b[:, 1] > py)
        x_at = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / np.where(crosses, b[:, 1] - a[:, 1], 1.0)
        return np.sum(crosses & (px < x_at), axis=1) % 2 == 1

    def feasible(self, points):
        xmin, ymin, xmax, ymax = self.p.bounds
        if not np.all(
            (points[:, 0] >= xmin) & (points[:, 0] <= xmax) & (points[:, 1] >= ymin) & (points[:, 1] <= ymax)
        ):
            return False
        if len(self.a) == 0:
            return True
        if any(self.inside(points, o).any() for o in self.p.obstacles):
            return False
        p0, p1 = points[:-1, None, :], points[1:, None, :]
        a, b = self.a[None], self.b[None]

        def orient(u, v, w):
            return np.sign(
                (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])
            )

        if np.any((orient(p0, p1, a) * orient(p0, p1, b) < 0) & (orient(a, b, p0) * orient(a, b, p1) < 0)):
            return False
        d = np.minimum(
            np.minimum(self._point_segment(p0, a, b), self._point_segment(p1, a, b)),
            np.minimum(self._point_segment(a, p0, p1), self._point_segment(b, p0, p1)),
        )
        return d.min() >= self.p.clearance

    def in_target(self, point):
        return bool(self.inside(point[None], self.p.target)[0])

    def plan(self, samples):
        q = [self.p.entry]
        times, parents, expanded, goal = [0.0], [-1], [False], [self.in_target(self.p.entry[:2])]
        drawn = 0
        for sample in samples[: self.p.iterations]:
            open_nodes = np.flatnonzero(~np.array(expanded) & ~np.array(goal))
            if len(open_nodes) == 0:
                break
            positions = np.array(q)[open_nodes, :2]
            near = int(open_nodes[np.argmin(np.sum((positions - sample) ** 2, axis=1))])
            for bevel in (1.0, -1.0):
                end, points = self.propagate(q[near], times[near], bevel)
                if self.feasible(points):
                    q.append(end)
                    times.append(times[near] + self.p.segment_time)
                    parents.append(near)
                    expanded.append(False)
                    goal.append(self.in_target(end[:2]))
            expanded[near] = True
            drawn += 1
        reach = [t for t, is_goal in zip(times, goal) if is_goal]
        return len(q), drawn, (min(reach) if reach else None)


# --- OMPL -----------------------------------------------------------------------------------


def ompl_first_solution(problem, serial, limit):
    """Seconds to OMPL's first valid node in the target, or None within `limit` s."""
    from ompl import base as ob
    from ompl import control as oc

    space = ob.RealVectorStateSpace(4)  # x_c, y_c, θ_c, t
    bounds = ob.RealVectorBounds(4)
    xmin, ymin, xmax, ymax = problem.bounds
    for i, (low, high) in enumerate(
        [(xmin, xmax), (ymin, ymax), (-4 * math.pi, 4 * math.pi), (0.0, 4 * problem.iterations * problem.segment_time)]
    ):
        bounds.setLow(i, low)
        bounds.setHigh(i, high)
    space.setBounds(bounds)
    controls = oc.RealVectorControlSpace(space, 1)
    control_bounds = ob.RealVectorBounds(1)
    control_bounds.setLow(-1.0)
    control_bounds.setHigh(1.0)
    controls.setBounds(control_bounds)
    setup = oc.SimpleSetup(controls)

    def propagate(start, control, duration, result):
        # The whole segment is tested here, as needlejax tests it; a failed one ends off-limits.
        end, points = serial.propagate(
            np.array([start[0], start[1], start[2]]), start[3], 1.0 if control[0] >= 0 else -1.0
        )
        feasible = serial.feasible(points)
        result[0], result[1], result[2] = (end[0], end[1], end[2]) if feasible else (math.nan, math.nan, math.nan)
        result[3] = start[3] + duration

    def valid(state):
        return not math.isnan(state[0])

    setup.setStatePropagator(propagate)
    setup.setStateValidityChecker(valid)
    info = setup.getSpaceInformation()
    info.setPropagationStepSize(problem.segment_time)
    info.setMinMaxControlDuration(1, 1)
    start = space.allocState()
    for i, value in enumerate([*problem.entry, 0.0]):
        start[i] = value
    first = {}

    class Target(ob.Goal):
        def isSatisfied(self, state, *args):
            hit = not math.isnan(state[0]) and serial.in_target(np.array([state[0], state[1]]))
            if hit and "t" not in first:
                first["t"] = time.perf_counter()
            return hit

    setup.setStartState(start)
    setup.setGoal(Target(info))
    setup.setPlanner(oc.RRT(info))
    began = time.perf_counter()
    setup.solve(limit)
    return first["t"] - began if "t" in first else None


def row(problem, args):
    compile_s, budget_s, plan = problem.needlejax()
    _, first_s, first_plan = problem.needlejax(stop="first_solution")
    tree, first_tree = plan.tree, first_plan.tree
    serial = SerialNumpy(problem)
    start = time.perf_counter()
    serial_nodes, serial_drawn, serial_reach = serial.plan(np.asarray(tree.samples))
    serial_s = time.perf_counter() - start
    ompl = (
        [ompl_first_solution(problem, serial, args.ompl_limit) for _ in range(args.ompl_runs)]
        if not args.no_ompl
        else []
    )
    ompl_found = [t for t in ompl if t is not None]
    return {
        "name": problem.name, "n": problem.iterations, "compile": compile_s, "budget_ms": budget_s * 1e3,
        "nodes": int(tree.count), "nodes_per_s": int(tree.count) / budget_s, "found": bool(plan.found),
        "reach": float(plan.reach_time) if bool(plan.found) else None,
        "serial_ms": serial_s * 1e3, "serial_nodes": serial_nodes, "serial_reach": serial_reach,
        "first_ms": first_s * 1e3, "first_found": int(first_tree.best) >= 0,
        "ompl_ms": statistics.median(ompl_found) * 1e3 if ompl_found else None, "ompl_found": f"{len(ompl_found)}/{len(ompl)}",
    }  # fmt: skip


def fmt(value, spec):
    return "—" if value is None else format(value, spec)


def print_rows(rows):
    header = (
        f"{'problem':<26} {'n':>5} {'compile s':>9} {'plan ms':>8} {'nodes':>6} {'nodes/s':>9} {'found':>5} {'reach s':>7} | "
        f"{'serial ms':>9} {'same tree':>9} {'speedup':>7} | {'1st ms':>7} {'OMPL 1st ms':>11} {'OMPL ok':>7} {'speedup':>7}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        same = r["serial_nodes"] == r["nodes"] and r["serial_reach"] == r["reach"]
        speedup_ompl = r["ompl_ms"] / r["first_ms"] if r["ompl_ms"] is not None and r["first_found"] else None
        print(
            f"{r['name']:<26} {r['n']:>5} {r['compile']:>9.2f} {r['budget_ms']:>8.1f} {r['nodes']:>6} {r['nodes_per_s']:>9,.0f} "
            f"{'yes' if r['found'] else 'no':>5} {fmt(r['reach'], '7.0f')} | {r['serial_ms']:>9.0f} {'yes' if same else 'NO':>9} "
            f"{r['serial_ms'] / r['budget_ms']:>6.0f}x | {r['first_ms']:>7.1f} {fmt(r['ompl_ms'], '11.1f')} {r['ompl_found']:>7} {fmt(speedup_ompl, '6.0f')}{'x' if speedup_ompl else ''}"
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--random", type=int, default=100, help="random workspaces (seeds 0..N-1)")
    parser.add_argument("--random-iterations", type=int, default=400)
    parser.add_argument("--ompl-limit", type=float, default=3.0, help="seconds OMPL may search per run")
    parser.add_argument(
        "--ompl-runs", type=int, default=3, help="OMPL runs (seeds) per Chapter 4 problem; 1 per random one"
    )
    parser.add_argument("--no-ompl", action="store_true")
    args = parser.parse_args()
    if not args.no_ompl:
        from ompl import util as ou

        ou.setLogLevel(ou.LOG_WARN)
        ou.RNG.setSeed(1)  # once, before any sampling: the OMPL runs are repeatable
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}; needlejax batch = {rrt.PlannerConfig().batch}, {STEPS} RK4 steps a segment"
    )
    print("\nChapter 4 scenarios (plan ms: full budget after compile, median of 5; 1st ms: stop = first_solution)")
    rows = [row(Problem.from_file(path), args) for path in sorted((ROOT / "scenarios").glob("plan_*.toml"))]
    print_rows(rows)
    if args.random:
        print(
            f"\n{args.random} random workspaces (needlejax.workspaces.random_workspace, seeds 0..{args.random - 1}), n = {args.random_iterations}"
        )
        single = argparse.Namespace(**{**vars(args), "ompl_runs": 1})
        needle = nj.Needle(0.0468, 1.0)
        random_rows = []
        for seed in range(args.random):
            w = random_workspace(seed)
            problem = Problem(
                f"random {seed}",
                w.bounds,
                w.obstacles,
                w.target,
                w.entry,
                args.random_iterations,
                needle,
                0.2,
                math.pi / 24,
            )
            random_rows.append(row(problem, single))
        found = [r for r in random_rows if r["found"]]
        serial_found = [r for r in random_rows if r["serial_reach"] is not None]
        ompl_times = [r["ompl_ms"] for r in random_rows if r["ompl_ms"] is not None]
        both = [r for r in random_rows if r["ompl_ms"] is not None and r["first_found"]]
        print(
            f"  needlejax: success {len(found)}/{len(random_rows)}, median reach {statistics.median([r['reach'] for r in found]) if found else None} s, "
            f"median plan {statistics.median([r['budget_ms'] for r in random_rows]):.1f} ms (compile {random_rows[0]['compile']:.2f} s once, then reused), "
            f"median nodes/s {statistics.median([r['nodes_per_s'] for r in random_rows]):,.0f}"
        )
        print(
            f"  serial:    success {len(serial_found)}/{len(random_rows)}, median reach {statistics.median([r['serial_reach'] for r in serial_found]) if serial_found else None} s, "
            f"median {statistics.median([r['serial_ms'] for r in random_rows]):.0f} ms; same tree as needlejax in "
            f"{sum(r['serial_nodes'] == r['nodes'] and r['serial_reach'] == r['reach'] for r in random_rows)}/{len(random_rows)}; "
            f"median speedup {statistics.median([r['serial_ms'] / r['budget_ms'] for r in random_rows]):.0f}x"
        )
        if not args.no_ompl:
            print(
                f"  first solution: needlejax median {statistics.median([r['first_ms'] for r in random_rows]):.1f} ms; OMPL found {len(ompl_times)}/{len(random_rows)} "
                f"within {args.ompl_limit} s, median {statistics.median(ompl_times) if ompl_times else float('nan'):.0f} ms; "
                f"median speedup where both found {statistics.median([r['ompl_ms'] / r['first_ms'] for r in both]) if both else float('nan'):.0f}x"
            )
    os._exit(0)  # skip OMPL's nanobind leak report at interpreter exit


if __name__ == "__main__":
    main()
