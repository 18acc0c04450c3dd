"""3D planning problems for the tests: a problem as plain lists (for the NumPy geometry here)
and as a `SpatialWorkspace` (for needlejax), a pure-Python 3D Algorithm 1, and point- and
segment-distance code of its own (Ericson's closest points, with its branches), independent
of the library's branch-free version."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from planners import grow_reference, side_duties

import needlejax as nj
from needlejax import _planning as planning

PSI3 = nj.Breathing(amplitude=1.5, omega=np.pi / 2, width=10.0)
"""A 4 s breath, 1.5 cm at its peak: the lung-like tissue."""


def point_segment(p, a, b) -> float:
    """The distance from point `p` to the segment `a`–`b`."""
    ab = b - a
    length2 = float(ab @ ab)
    u = 0.0 if length2 == 0.0 else min(max(float((p - a) @ ab) / length2, 0.0), 1.0)
    return float(np.linalg.norm(p - (a + u * ab)))


def segment_segment(p0, p1, q0, q1) -> float:
    """The distance between the segments `p0`–`p1` and `q0`–`q1` (Ericson, Real-Time Collision
    Detection, 5.1.9)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    tiny = 1e-300
    if a <= tiny and e <= tiny:
        return float(np.linalg.norm(r))
    if a <= tiny:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = float(d1 @ r)
        if e <= tiny:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = float(d1 @ d2)
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 0 else 0.0
            t = (b * s + f) / e
            if t < 0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    return float(np.linalg.norm(p0 + s * d1 - (q0 + t * d2)))


class SpatialProblem:
    """A 3D planning problem as plain lists and as needlejax's `PlanningProblem`."""

    def __init__(
        self, bounds, spheres=(), capsules=(), target=None, position=(-8.0, 0.0, 0.0), direction=(1.0, 0.0, 0.0),
        bevel=(0.0, 0.0, 1.0), t0=0.0, iterations=100, segment_times=(2.0,), clearance=0.05, goal_bias=0.1,
        seed=0, stop="budget", batch=1, goal="along", rotation_time=0.0, rolls=4, steps=4, tissue=PSI3,
        duties=(0.0,),
    ):  # fmt: skip
        self.bounds = [float(v) for v in bounds]
        self.spheres = [{"center": list(map(float, s["center"])), "radius": float(s["radius"])} for s in spheres]
        self.capsules = [
            {"a": list(map(float, c["a"])), "b": list(map(float, c["b"])), "radius": float(c["radius"])}
            for c in capsules
        ]
        self.target = {"center": list(map(float, target["center"])), "radius": float(target["radius"])}
        self.space = nj.spatial_workspace(self.bounds, self.spheres, self.capsules, self.target)
        self.entry = np.asarray(
            nj.spatial.entry_state(
                jnp.asarray(position, float), jnp.asarray(direction, float), jnp.asarray(bevel, float)
            )
        )
        self.t0, self.tissue = float(t0), tissue
        self.segment_times = [float(d) for d in np.atleast_1d(segment_times)]
        self.steps = [math.ceil(steps * d / min(self.segment_times) - 1e-9) for d in self.segment_times]
        self.config = planning.PlannerConfig(
            iterations=iterations, batch=batch, stop=stop, goal=goal, steps=steps, rolls=rolls, duties=tuple(duties),
            max_steps=max(self.steps) if len(self.steps) > 1 else None,
        )  # fmt: skip
        self.needle = nj.spatial.Needle(0.0468, 1.0, rotation_time=rotation_time)
        self.clearance, self.goal_bias, self.seed = clearance, goal_bias, seed

    def problem(self, **changes):
        return nj.PlanningProblem(
            **{
                "tissue": self.tissue, "needle": self.needle, "entry": jnp.asarray(self.entry),
                "workspace": self.space, "entry_time": self.t0, "segment_times": self.segment_times,
                "goal_bias": self.goal_bias, "clearance": self.clearance, "key": self.seed, **changes,
            }
        )  # fmt: skip

    def plan(self, **pieces):
        return nj.plan(self.problem(), config=self.config, **pieces)

    # --- geometry of its own -------------------------------------------------------------

    def in_target(self, p) -> bool:
        return float(np.linalg.norm(p - np.asarray(self.target["center"]))) <= self.target["radius"]

    def in_bounds(self, points) -> bool:
        lower, upper = np.asarray(self.bounds[:3]), np.asarray(self.bounds[3:])
        return bool(np.all((points >= lower) & (points <= upper)))

    def clearance_of(self, points) -> float:
        """The least distance from the polyline (points and chords) to any obstacle's surface."""
        chords = [(points[0], points[0])] if len(points) == 1 else list(zip(points[:-1], points[1:]))
        gaps = [np.inf]
        for a, b in chords:
            for s in self.spheres:
                gaps.append(point_segment(np.asarray(s["center"]), a, b) - s["radius"])
            for c in self.capsules:
                gaps.append(segment_segment(a, b, np.asarray(c["a"]), np.asarray(c["b"])) - c["radius"])
        return min(gaps)


def rolls_of(count: int) -> list[float]:
    """`2πk/count` wrapped to (−π, π], written out."""
    out = []
    for k in range(count):
        phi = 2 * math.pi * k / count
        out.append(phi - 2 * math.pi if phi > math.pi else phi)
    return out


@functools.partial(jax.jit, static_argnames=("steps",))
def _propagate(psi, needle, q, t, roll, duration, duty, count, *, steps):
    control = nj.spatial.Controls(roll, jnp.zeros_like(roll), duration, jnp.ones_like(roll), duty)
    return nj.propagate(psi, needle, control, q, t, steps=steps, count=count)


def spatial_reference_tree(problem: SpatialProblem, samples):
    """The 3D Algorithm 1 of docs/model3d.md, one node at a time, with the geometry of this
    module: children (φ_k, u, d) in the order φ₀ u₁ d₁ … d_m, φ₀ u₂ d₁ …, φ₁ …, … (a duty
    u = 1 on φ₀ alone); a pause of `rotation_time·|φ|/π` before each rolled child (the
    root's too); goal "along" or "end";
    the batched frontier (`planners.grow_reference`, the planar reference's); nearest by
    the canonical position."""
    along, rotation = problem.config.goal == "along", float(problem.needle.rotation_time)
    length = max(problem.steps)
    phis = rolls_of(problem.config.rolls)
    root = np.asarray(problem.entry)
    nodes = [
        {"q": root, "t": problem.t0, "parent": -1, "side": 0.0, "pause": 0.0, "duty": 0.0, "expanded": False,
         "goal": problem.in_target(root[:3])}
    ]  # fmt: skip

    def child(parent, side, duration, steps):
        phi, duty = side
        pause = rotation * abs(phi) / math.pi
        path = _propagate(
            problem.tissue, problem.needle, jnp.asarray(parent["q"]), parent["t"] + pause, jnp.asarray(phi),
            jnp.asarray(duration), jnp.asarray(duty), steps, steps=length,
        )  # fmt: skip
        states, times = np.asarray(path.canonical)[: steps + 1], np.asarray(path.t)[: steps + 1]
        inside = [problem.in_target(p[:3]) for p in states]
        cut = inside.index(True) if along and any(inside) else steps
        prefix = states[: cut + 1, :3]
        if int(path.status) != 0 or not problem.in_bounds(prefix) or problem.clearance_of(prefix) < problem.clearance:
            return None
        return {"q": states[cut], "t": float(times[cut]), "side": phi, "pause": pause, "duty": duty,
                "expanded": False, "goal": inside[cut]}  # fmt: skip

    return grow_reference(problem, samples, nodes, side_duties(phis, problem.config.duties), child, size=3)
