"""The baselines of `benchmarks/plan.py`, frozen as they stood when the planner's speed work
began (issue 8): a serial NumPy implementation of Algorithm 1 and OMPL's control-based RRT
with a Python propagator. Do not optimize them: the speed-ups reported against them keep
their meaning only while they stay as they are.
"""

import math
import time

import numpy as np

STEPS = 4  # RK4 steps per segment, as needlejax's planner (PlannerConfig.steps)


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
