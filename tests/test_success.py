"""P(success) from sampled needles (docs/uncertainty.md): the chord crossings against dense
sampling, the tie rules on constructed paths, p̂ against an independent NumPy Monte-Carlo,
zero noise on the shipped plans, a source that cannot matter, chunks and devices."""

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from command import run, run_subprocess

import needlejax as nj
from needlejax import runs, scenario
from needlejax._success import estimate as _success

ROOT = Path(__file__).resolve().parent.parent
SUCCESS, OBSTACLE, BOUNDS, SINGULAR, MISSED = range(5)


# --- crossings: the first fraction of a chord, against dense sampling -------------------------


def _first_sampled(a, b, inside, count=200_001):
    """The first fraction of `a → b` where `inside(points)` holds, on a dense grid (or inf)."""
    f = np.linspace(0.0, 1.0, count)
    hits = np.nonzero(inside(a + f[:, None] * (b - a)))[0]
    return f[hits[0]] if hits.size else np.inf


def _agree(exact, sampled, tolerance=2e-5):
    exact = float(exact)
    return (math.isinf(exact) and math.isinf(sampled)) or abs(exact - sampled) <= tolerance


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_planar_crossings_are_the_first_sampled_ones(seed):
    rng = np.random.default_rng(seed)
    low, high = rng.uniform(-2.0, 0.0, 2), rng.uniform(1.0, 3.0, 2)
    triangle = rng.uniform(-1.0, 2.0, (3, 2))
    space = nj.workspace([*low - 1, *high + 1], [triangle.tolist()], nj.rectangle(rng.uniform(0, 1, 2), [0.4, 0.3]))
    target = np.asarray(space.target.vertices[0][:4])

    def in_triangle(p):  # strictly inside, by the signs of three cross products
        edges = [(triangle[(i + 1) % 3] - triangle[i], p - triangle[i]) for i in range(3)]
        signs = [e[0] * w[..., 1] - e[1] * w[..., 0] for e, w in edges]
        return (np.all(np.stack(signs) > 0, axis=0)) | (np.all(np.stack(signs) < 0, axis=0))

    def in_box(p, lo, hi):
        return np.all((p >= lo) & (p <= hi), axis=-1)

    for _ in range(20):
        a, b = rng.uniform(low - 1.5, high + 1.5, (2, 2))
        got = space.crossings(jnp.asarray(a), jnp.asarray(b))
        assert _agree(got.bounds, _first_sampled(a, b, lambda p: ~in_box(p, low - 1, high + 1)))
        assert _agree(got.obstacle, _first_sampled(a, b, in_triangle))
        assert _agree(got.target, _first_sampled(a, b, lambda p: in_box(p, target.min(0), target.max(0))))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_3d_crossings_are_the_first_sampled_ones(seed):
    rng = np.random.default_rng(100 + seed)
    sphere = {"center": rng.uniform(-1, 1, 3).tolist(), "radius": 0.8}
    capsule = {"a": rng.uniform(-2, 2, 3).tolist(), "b": rng.uniform(-2, 2, 3).tolist(), "radius": 0.5}
    ball = {"center": [2.2, 2.2, 2.2], "radius": 0.6}
    space = nj.spatial_workspace([-3.0] * 3 + [3.0] * 3, [sphere], [capsule], ball)

    def near_segment(p, a, b, r):
        a, b = np.asarray(a), np.asarray(b)
        s = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        return np.linalg.norm(p - (a + s[:, None] * (b - a)), axis=1) < r

    def in_obstacle(p):
        return (np.linalg.norm(p - sphere["center"], axis=1) < 0.8) | near_segment(p, capsule["a"], capsule["b"], 0.5)

    for _ in range(20):
        a, b = rng.uniform(-3.5, 3.5, (2, 3))
        got = space.crossings(jnp.asarray(a), jnp.asarray(b))
        assert _agree(got.bounds, _first_sampled(a, b, lambda p: np.any(np.abs(p) > 3.0, axis=1)))
        assert _agree(got.obstacle, _first_sampled(a, b, in_obstacle))
        assert _agree(got.target, _first_sampled(a, b, lambda p: np.linalg.norm(p - 2.2, axis=1) <= 0.6))


# --- the tie rules, on constructed polylines --------------------------------------------------

PLANE = nj.workspace(
    [0.0, -5.0, 10.0, 5.0],
    [nj.rectangle([4.0, 0.0], [1.0, 1.0]), nj.rectangle([11.0, 3.0], [1.0, 1.0])],
    nj.rectangle([8.0, 0.0], [1.0, 1.0]),
)


def _outcome(points, goal="along", singular=None, space=PLANE):
    return int(nj.path_outcome(jnp.asarray(points, float), space, goal=goal, singular=singular))


@pytest.mark.slow
def test_the_first_event_along_the_polyline_decides():
    assert _outcome([[0.5, 2.0], [8.0, 2.0], [8.0, 0.5]]) == SUCCESS  # round the obstacle, into the target
    assert _outcome([[0.5, 0.0], [9.0, 0.0]]) == OBSTACLE  # one chord: the obstacle (x = 3) before the target
    assert _outcome([[0.5, 3.0], [8.5, 0.5], [4.0, 0.0]]) == SUCCESS  # the target first, the obstacle after
    assert _outcome([[0.5, 3.0], [9.5, 3.0]]) == MISSED
    assert _outcome([[0.5, 3.0], [9.5, 3.0], [9.5, 6.0]]) == BOUNDS
    # A chord that only crosses the target's corner meets it (neither end is inside).
    assert _outcome([[6.5, 0.5], [7.5, 1.5]]) == SUCCESS
    assert _outcome([[-0.5, 3.0], [8.0, 0.0]]) == BOUNDS  # the entry itself is out of the bounds
    assert _outcome([[4.0, 0.5], [8.0, 0.0]]) == OBSTACLE  # ... or in an obstacle


def test_exact_ties_go_singular_map_then_bounds_then_obstacle_then_target():
    # Leaving the bounds at x = 10 exactly where the chord enters the obstacle beyond them.
    assert _outcome([[9.0, 3.0], [11.0, 3.0]]) == BOUNDS
    # An obstacle sharing the target's edge x = 7: entered at the same point.
    touching = nj.workspace([0.0, -5.0, 10.0, 5.0], [nj.rectangle([6.0, 0.0], [1.0, 1.0])], PLANE_TARGET)
    assert _outcome([[2.0, 0.5], [8.0, 0.5]], space=touching) == OBSTACLE
    # The map failing at the very point where the polyline reaches the target.
    assert _outcome([[2.0, 2.0], [7.0, 2.0], [7.0, 1.0], [7.5, 0.5]], singular=2) == SINGULAR
    assert _outcome([[2.0, 2.0], [7.0, 2.0], [7.0, 1.0], [7.5, 0.5]], singular=3) == SUCCESS
    assert _outcome([[2.0, 2.0], [7.0, 2.0], [7.5, 0.5]], singular=0) == SINGULAR


PLANE_TARGET = [[7.0, -1.0], [9.0, -1.0], [9.0, 1.0], [7.0, 1.0]]


def test_a_goal_at_the_end_needs_the_last_point_in_and_a_clear_way():
    assert _outcome([[0.5, 2.0], [8.0, 2.0], [8.0, 0.5]], goal="end") == SUCCESS
    assert _outcome([[0.5, 2.0], [8.0, 2.0], [8.0, 0.5], [8.0, -3.0]], goal="end") == MISSED  # through, out again
    assert _outcome([[0.5, 2.0], [8.0, 6.0], [8.0, 0.5]], goal="end") == BOUNDS
    assert _outcome([[0.5, 0.0], [8.0, 0.0]], goal="end") == OBSTACLE
    assert _outcome([[0.5, 2.0], [8.0, 2.0], [8.0, 0.5]], goal="end", singular=2) == SINGULAR


def test_3d_ties_and_order():
    space = nj.spatial_workspace(
        [-5.0] * 3 + [5.0] * 3,
        [{"center": [0.0, 0.0, 0.0], "radius": 1.0}],
        [{"a": [0.0, -5.0, 3.0], "b": [0.0, 5.0, 3.0], "radius": 0.5}],
        {"center": [2.0, 0.0, 0.0], "radius": 1.0},
    )
    assert _outcome([[-3.0, 0.0, 0.0], [4.0, 0.0, 0.0]], space=space) == OBSTACLE  # the sphere before the ball
    assert _outcome([[-3.0, 0.0, 1.5], [3.0, 0.0, 1.5], [2.5, 0.0, 0.0]], space=space) == SUCCESS
    assert _outcome([[-3.0, 0.0, 3.0], [3.0, 0.0, 3.0]], space=space) == OBSTACLE  # the capsule
    # The obstacle and the target touch at (1, 0, 0), and this chord touches both there:
    # touching the target meets it (a closed ball), touching an obstacle is no collision.
    assert _outcome([[1.0, -2.0, 0.0], [1.0, 2.0, 0.0]], space=space) == SUCCESS
    # Leaving the box where the capsule, running along its face, is entered: the bounds.
    face = nj.spatial_workspace(
        [-5.0] * 3 + [5.0] * 3, [], [{"a": [5.5, -5.0, 0.0], "b": [5.5, 5.0, 0.0], "radius": 0.5}],
        {"center": [-3.0, 0.0, 0.0], "radius": 1.0},
    )  # fmt: skip
    assert _outcome([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0]], space=face) == BOUNDS
    assert _outcome([[2.5, 0.0, 0.0], [4.5, 0.0, 0.0]], space=space) == SUCCESS  # starts in the target
    assert _outcome([[-3.0, 0.0, 4.0], [-3.0, 0.0, 6.0]], goal="end", space=space) == BOUNDS


def test_path_outcome_refuses_what_it_cannot_judge():
    with pytest.raises(ValueError, match="path_outcome: goal"):
        nj.path_outcome(jnp.zeros((3, 2)), PLANE, goal="near")
    with pytest.raises(ValueError, match="a workspace of 3D points"):
        nj.path_outcome(jnp.zeros((3, 3)), PLANE)


# --- p̂ against an independent Monte-Carlo ---------------------------------------------------

# Static tissue (a constant scaling), where a needle's real trace is a circular arc of
# curvature κ at speed v: the test's own rollout in closed form, its own draws and its own
# geometry (Liang–Barsky clipping of every chord against the rectangles).
SX, SY, CURVATURE, ANGLE = 1.2, 0.9, 0.0468, 1.2
SEGMENTS = ((1.0, 10.0), (-1.0, 12.0))
NOISE = {"curvature_sd": 0.1, "angle_sd": 0.04, "entry_sd": 0.2, "duration_sd": 0.03, "tissue_sd": {"sx": 0.05}}
OBSTACLE_BOX = ((2.1, 8.5), (3.9, 9.5))
CASES = {
    "along": ([-0.8, -1.0, 3.9, 30.0], ((2.05, 17.05), (2.95, 17.95))),
    "end": ([-1.0, -1.0, 5.6, 30.0], ((4.0, 22.5), (5.6, 24.1))),
}


def numpy_polylines(rng, n, noise=NOISE, angle=ANGLE, segments=SEGMENTS):
    """The canonical step ends of `n` sampled needles, by the closed form in real space, in
    the Monte-Carlo case's tissue (test_robust_entry.py's too, for other entries)."""
    z = rng.standard_normal((n, 7))
    kappa = CURVATURE * (1 + noise["curvature_sd"] * z[:, 0])
    theta = angle + noise["angle_sd"] * z[:, 1]
    start = noise["entry_sd"] * z[:, 2:4]
    sx = SX * (1 + noise["tissue_sd"]["sx"] * z[:, 4])
    scale = np.stack([sx, np.full(n, SY)], axis=1)
    position = start * scale
    heading = np.arctan2(SY * np.sin(theta), sx * np.cos(theta))
    points = [position / scale]
    for j, (bevel, duration) in enumerate(segments):
        steps = math.ceil(4 * duration)
        d = duration * np.maximum(0.0, 1 + noise["duration_sd"] * z[:, 5 + j])
        turn = bevel * kappa
        for i in range(1, steps + 1):
            s = d * i / steps
            x = position[:, 0] + (np.sin(heading + turn * s) - np.sin(heading)) / turn
            y = position[:, 1] - (np.cos(heading + turn * s) - np.cos(heading)) / turn
            points.append(np.stack([x, y], axis=1) / scale)
        position = np.stack([x, y], axis=1)
        heading = heading + turn * d
    return np.stack(points, axis=1)


def _clip(a, b, low, high):
    """Liang–Barsky: the parameter interval `[t0, t1]` of the chords `a → b` inside the box."""
    t0, t1 = np.zeros(a.shape[:-1]), np.ones(a.shape[:-1])
    u = b - a
    for i in range(2):
        for p, q in ((-u[..., i], a[..., i] - low[i]), (u[..., i], high[i] - a[..., i])):
            with np.errstate(divide="ignore", invalid="ignore"):
                r = q / p
            t0 = np.where(p < 0, np.maximum(t0, r), t0)
            t1 = np.where(p > 0, np.minimum(t1, r), t1)
            t0 = np.where((p == 0) & (q < 0), np.inf, t0)
    return t0, t1


def numpy_outcomes(points, goal, bounds, target):
    """Each polyline's outcome, by Liang–Barsky clipping against the case's boxes."""
    a, b = points[:, :-1], points[:, 1:]
    k = np.arange(a.shape[1])
    _, out = _clip(a, b, bounds[:2], bounds[2:])
    leave = np.where(out < 1, k + out, np.inf)
    t0, t1 = _clip(a, b, *OBSTACLE_BOX)
    enter = np.where(t0 <= t1, k + t0, np.inf)
    t0, t1 = _clip(a, b, *target)
    meet = np.where(t0 <= t1, k + t0, np.inf)
    firsts = [leave.min(1), enter.min(1)] + ([meet.min(1)] if goal == "along" else [])
    kinds = np.array([BOUNDS, OBSTACLE] + ([SUCCESS] if goal == "along" else []))
    stacked = np.stack(firsts, axis=1)
    first = stacked.argmin(1)  # exact ties have probability 0 here
    outcome = np.where(np.isfinite(stacked.min(1)), kinds[first], MISSED)
    if goal == "end":
        last = points[:, -1]
        inside = np.all((last > target[0]) & (last < target[1]), axis=1)
        outcome = np.where(np.isfinite(stacked.min(1)), outcome, np.where(inside, SUCCESS, MISSED))
    return outcome


@pytest.mark.slow
@pytest.mark.parametrize("goal", ["along", "end"])
def test_p_success_agrees_with_an_independent_monte_carlo(goal):
    bounds, target = CASES[goal]
    n = 4000
    space = case_space(goal)
    estimate = nj.p_success(
        nj.Scale(sx=SX, sy=SY), nj.Needle(CURVATURE, 1.0), nj.controls(SEGMENTS), jnp.array([0.0, 0.0, ANGLE]),
        0.0, space, nj.Noise(**NOISE), goal=goal, samples=n, seed=3,
    )  # fmt: skip
    independent = numpy_outcomes(numpy_polylines(np.random.default_rng(7), n), goal, np.asarray(bounds), target)
    fractions = np.bincount(estimate.outcome, minlength=5) / n, np.bincount(independent, minlength=5) / n
    assert fractions[0][SUCCESS] == estimate.p_success
    assert min(fractions[0][OBSTACLE], fractions[0][MISSED]) > 0.1  # a case where several things happen
    for reason in range(5):
        p, q = fractions[0][reason], fractions[1][reason]
        error = math.sqrt((p * (1 - p) + q * (1 - q)) / n)
        assert abs(p - q) <= 4 * max(error, 1 / n), (nj.OUTCOMES[reason], p, q)
    lo, hi = estimate.ci
    assert lo < estimate.p_success < hi


def case_space(goal):
    """The Monte-Carlo case's workspace for `goal` (test_surrogate.py's too)."""
    bounds, target = CASES[goal]
    return nj.workspace(bounds, [nj.rectangle(*_centre_half(OBSTACLE_BOX))], nj.rectangle(*_centre_half(target)))


def _centre_half(box):
    (x0, y0), (x1, y1) = box
    return [(x0 + x1) / 2, (y0 + y1) / 2], [(x1 - x0) / 2, (y1 - y0) / 2]


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::needlejax.uncertainty.NoiselessWarning")  # zero noise on purpose
def test_the_independent_rollout_is_the_library_s_without_noise():
    """The closed form the Monte-Carlo rests on, against the library's own polyline."""
    space = nj.workspace([-5.0, -5.0, 10.0, 30.0], [], nj.rectangle([8.0, 28.0], [0.5, 0.5]))
    args = nj.Scale(sx=SX, sy=SY), nj.Needle(CURVATURE, 1.0), nj.controls(SEGMENTS), jnp.array([0.0, 0.0, ANGLE])
    estimate = nj.p_success(*args, 0.0, space, nj.Noise(), samples=1, paths=1)
    quiet = dict.fromkeys(NOISE, 0.0) | {"tissue_sd": {"sx": 0.0}}
    closed = numpy_polylines(np.random.default_rng(0), 1, quiet)[0]
    np.testing.assert_allclose(estimate.paths.canonical[0], closed, atol=1e-9)


# --- sources, draws, chunks, devices ----------------------------------------------------------


def _case(noise, samples=2048, **kwargs):
    space = case_space("along")
    return nj.p_success(
        nj.Scale(sx=SX, sy=SY), nj.Needle(CURVATURE, 1.0), nj.controls(SEGMENTS), jnp.array([0.0, 0.0, ANGLE]),
        0.0, space, noise, samples=samples, **kwargs,
    )  # fmt: skip


@pytest.mark.slow
def test_a_source_that_cannot_matter_changes_nothing():
    """The entry time on static tissue, and `sz` (no planar point has a z), leave every
    sample's outcome as it was: each source only scales its own draws."""
    base = _case(nj.Noise(curvature_sd=0.1, angle_sd=0.04))
    idle = _case(nj.Noise(curvature_sd=0.1, angle_sd=0.04, time_sd=3.0, tissue_sd={"sz": 0.5}))
    np.testing.assert_array_equal(idle.outcome, base.outcome)
    np.testing.assert_array_equal(idle.final_distance, base.final_distance)
    assert 0.2 < base.p_success < 0.9


@pytest.mark.slow
def test_samples_are_the_same_in_any_chunks_and_any_count(monkeypatch):
    noise = nj.Noise(curvature_sd=0.1, angle_sd=0.04, entry_sd=0.2)
    whole = _case(noise, samples=3000, paths=5)
    monkeypatch.setattr(_success, "CHUNK", 1024)
    chunked = _case(noise, samples=3000)
    np.testing.assert_array_equal(chunked.outcome, whole.outcome)
    fewer = _case(noise, samples=1000)
    np.testing.assert_array_equal(fewer.outcome, whole.outcome[:1000])
    # The drawn paths are the first samples, judged the same way.
    np.testing.assert_array_equal(whole.paths.outcome, whole.outcome[:5])
    target = np.asarray(_centre_half(CASES["along"][1])[0])
    np.testing.assert_allclose(np.linalg.norm(whole.paths.canonical[:, -1] - target, axis=1), whole.final_distance[:5])
    draws = nj.uncertainty.draw_noise(jax.random.key(4), 6, segments=3, dimension=2)
    one = nj.uncertainty.sample_draws(jax.random.key(4), 5, segments=2, dimension=2)
    assert float(one.curvature) == float(draws.curvature[5])
    np.testing.assert_array_equal(one.duration, draws.duration[5, :2])  # segment j's draw, whatever the count


@pytest.mark.filterwarnings("ignore::needlejax.uncertainty.NoiselessWarning")  # zero noise on purpose
def test_zero_noise_succeeds_and_the_interval_is_wilson_s():
    estimate = _case(nj.Noise(), samples=16)
    assert estimate.p_success == 1.0 and estimate.failures == dict.fromkeys(nj.OUTCOMES[1:], 0)
    lo, hi = nj.uncertainty.wilson_interval(16, 16)
    assert estimate.ci == (float(lo), float(hi))


def test_p_success_refuses_bad_input_by_name():
    noise = nj.Noise()
    with pytest.raises(ValueError, match="p_success: samples"):
        _case(noise, samples=0)
    with pytest.raises(ValueError, match="p_success: paths"):
        _case(noise, samples=4, paths=5)
    with pytest.raises(ValueError, match="p_success: goal"):
        _case(noise, goal="near")
    with pytest.raises(ValueError, match="Noise.direction_sd"):
        _case(nj.Noise(direction_sd=0.1))
    with pytest.raises(ValueError, match="Noise.tissue_sd.amplitude"):
        _case(nj.Noise(tissue_sd={"amplitude": 0.1}))
    space3 = nj.spatial_workspace([-1.0] * 3 + [1.0] * 3, target={"center": [0.5, 0, 0], "radius": 0.1})
    with pytest.raises(ValueError, match="a workspace of 2D points"):
        nj.p_success(nj.Identity(), nj.Needle(0.05, 1.0), nj.controls([(1.0, 1.0)]), jnp.zeros(3), 0.0, space3, noise)


# --- shipped plans, the command, devices ------------------------------------------------------

# The planar ones are checked where tests/test_cli.py plans them.
FOUND = [p for p in sorted((ROOT / "scenarios").glob("plan3d_*.toml")) if not p.stem.endswith("blocked")]


@pytest.mark.filterwarnings("ignore::needlejax.uncertainty.NoiselessWarning")  # zero noise on purpose
@pytest.mark.slow
@pytest.mark.parametrize("path", FOUND, ids=[p.stem for p in FOUND])
def test_zero_noise_every_verified_shipped_plan_succeeds(path):
    loaded = scenario.load(path)
    planned = runs.plan_scenario(loaded)
    assert planned.result["status"] == "found" and planned.result["verified"]
    problem = planned.problem
    estimate = nj.p_success(
        problem.tissue, problem.needle, planned.plan.controls_used(problem.needle), problem.entry,
        problem.entry_time, problem.workspace, nj.Noise(), goal=loaded.planner_settings()["goal"], samples=4,
    )  # fmt: skip
    assert estimate.p_success == 1.0, estimate.failures


@pytest.mark.slow
@pytest.mark.parametrize("name", ["robust_single_obstacle", "robust_lung"])
def test_robust_prints_the_estimate_and_writes_its_figures(name, tmp_path):
    path = ROOT / "scenarios" / f"{name}.toml"
    result = run("robust", path, "--set", "uncertainty.samples=2000", "--json", "--out", tmp_path)
    assert result.returncode == 0, result.stderr
    output = json.loads(result.stdout)
    assert set(output) == {"status", "p_success", "ci", "samples", "failures", "compile_seconds", "seconds"}
    assert output["status"] == "ok" and output["samples"] == 2000
    assert set(output["failures"]) == {"obstacle", "bounds", "singular_map", "missed"}
    successes = round(output["p_success"] * 2000)
    assert successes + sum(output["failures"].values()) == 2000 and 0.3 < output["p_success"] < 1.0
    assert {p.name for p in tmp_path.iterdir()} == {"robust.json", "robust_paths.png", "robust_distance.png"}
    assert json.loads((tmp_path / "robust.json").read_text()) == output


def test_robust_needs_a_workspace_and_a_target(tmp_path):
    path = tmp_path / "free.toml"
    text = (ROOT / "scenarios" / "robust_single_obstacle.toml").read_text()
    path.write_text(text.split("[workspace]")[0] + "[planner]" + text.split("[planner]")[1])
    result = run("robust", path, "--json")
    assert result.returncode == 2 and "[workspace]" in json.loads(result.stdout)["error"]


@pytest.mark.parametrize(
    "change, key",
    [
        ("uncertainty.samples=0", "uncertainty.samples"),
        ("uncertainty.curvature_sd=-0.1", "uncertainty.curvature_sd"),
        ("uncertainty.tissue_sd={ stiffness = 0.1 }", "uncertainty.tissue_sd.stiffness"),
        ("uncertainty.direction_sd=0.1", "uncertainty.direction_sd"),
    ],
)
def test_robust_exits_2_on_bad_uncertainty_naming_the_key(change, key):
    result = run("robust", ROOT / "scenarios" / "robust_single_obstacle.toml", "--set", change, "--json")
    assert result.returncode == 2 and key in json.loads(result.stdout)["error"]


@pytest.mark.slow
def test_the_same_seed_gives_the_same_estimate_on_one_and_four_devices():
    path = ROOT / "scenarios" / "robust_single_obstacle.toml"
    outputs = []
    for devices in ("1", "4"):
        result = run_subprocess("robust", path, "--set", "uncertainty.samples=5000", "--devices", devices, "--json")
        assert result.returncode == 0, result.stderr
        outputs.append(json.loads(result.stdout))
    for key in ("p_success", "ci", "failures", "samples"):
        assert outputs[0][key] == outputs[1][key]


PERSISTENT_CACHE_PROBE = """
import os, sys
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
from needlejax import runs, scenario
case = scenario.load(os.path.join(sys.argv[2], "scenarios", "robust_single_obstacle.toml"))
case.data["uncertainty"]["samples"] = 500
print(runs.robust_scenario(case, paths=0).result["p_success"])
print(" ".join(sorted(os.listdir(sys.argv[1]))))
"""


@pytest.mark.slow
def test_the_sampled_needles_walks_are_written_to_the_persistent_cache(tmp_path):
    """A fresh process serialises the walk (`_blocks`, here the 2D one; the 3D walk is the
    same function of other pieces) into JAX's persistent cache, and a second one reads it
    back: the command compiles it once. (Test workers crashed in that serialisation when
    they had mapped too much memory: conftest.py.)"""
    import subprocess
    import sys

    def probe():
        result = subprocess.run(
            [sys.executable, "-c", PERSISTENT_CACHE_PROBE, str(tmp_path), str(ROOT)],
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr[-2000:]
        return result.stdout.strip().splitlines()

    first, second = probe(), probe()
    assert any("jit__blocks" in name for name in first[-1].split())
    assert first == second  # the same estimates from the cached executables, and nothing new written
