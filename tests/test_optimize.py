"""Differentiable outcomes against finite differences, the optimizer against a known optimum,
and the entry chosen where a fixed entry fails (docs/model.md, "Choosing the entry")."""

import math
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
import pytest
import shapely

import needlejax as nj
from needlejax import runs, scenario
from needlejax._random_workspace.planar import block_entry, random_workspace, scenario_data

ROOT = Path(__file__).resolve().parent.parent
OBSTACLES = nj.workspace([0, 0, 1, 1], [[[6.0, 3.0], [9.0, 3.0], [9.0, 6.0], [6.0, 6.0]]], [[0, 0], [1, 0], [1, 1]])
BOUNDS = jnp.array([-1.0, -1.0, 12.0, 5.0])
CENTER = jnp.array([14.0, 4.0])

# Every parameter family an outcome is differentiated by, at values where the path runs into
# the obstacle's margin and out of the bounds, so that every penalty is active.
PARAMETERS = {
    "entry.x": 0.1, "entry.y": -0.2, "entry.angle": 0.35, "entry.time": 3.0, "needle.curvature": 0.06,
    "needle.speed": 1.1, "duration.0": 6.0, "duration.1": 7.0, "tissue.amplitude": 0.2, "tissue.omega": 0.4,
}  # fmt: skip


def outcomes(values, solver=nj.FixedStep(64)):
    psi = nj.PeriodicStretch(values["tissue.amplitude"], values["tissue.omega"])
    needle = nj.Needle(values["needle.curvature"], values["needle.speed"])
    controls = nj.Controls(jnp.array([1.0, -1.0]), jnp.stack([values["duration.0"], values["duration.1"]]))
    start = jnp.stack([values["entry.x"], values["entry.y"], values["entry.angle"]])
    path = nj.simulate_path(psi, needle, controls, start, values["entry.time"], solver=solver)
    return jnp.stack(
        [
            nj.final_distance_squared(path, CENTER),
            nj.closest_approach(path, CENTER, sharpness=2.0),
            nj.optimize.clearance_penalty(path, OBSTACLES.obstacles, margin=1.5),
            nj.optimize.bounds_penalty(path, BOUNDS),
            nj.path_length(path),
            nj.insertion_length(psi, needle, path, path.t[-1]),
        ]
    )


NAMES = [
    "final_distance_squared",
    "closest_approach",
    "clearance_penalty",
    "bounds_penalty",
    "path_length",
    "insertion_length",
]


@pytest.fixture(scope="module")
def derivatives():
    values = {k: jnp.asarray(v) for k, v in PARAMETERS.items()}
    forward = jax.jit(outcomes)
    reverse = jax.jit(jax.jacrev(outcomes))(values)
    tangent = jax.jit(jax.jacfwd(outcomes))(values)
    central = {}
    for key, value in PARAMETERS.items():
        # The fourth-order central difference: truncation h⁴ and rounding ε|f|/h both far
        # below the tolerance, even where a derivative is small beside the value.
        h = 1e-5 * abs(value)
        f = {k: forward({**values, key: jnp.asarray(value + k * h)}) for k in (-2, -1, 1, 2)}
        central[key] = (8 * (f[1] - f[-1]) - (f[2] - f[-2])) / (12 * h)
    return forward(values), reverse, tangent, central


@pytest.mark.slow
def test_every_penalty_is_active_at_the_test_point(derivatives):
    value = np.asarray(derivatives[0])
    assert value[2] > 0 and value[3] > 0  # inside the obstacle's margin, outside the bounds


@pytest.mark.slow
@pytest.mark.parametrize("key", list(PARAMETERS))
def test_gradients_match_central_differences(derivatives, key):
    _, reverse, tangent, central = derivatives
    for index, name in enumerate(NAMES):
        fd, ad, fwd = float(central[key][index]), float(reverse[key][index]), float(tangent[key][index])
        assert abs(ad - fd) <= 1e-6 * abs(fd) + 1e-10, (name, key, ad, fd)
        assert abs(fwd - ad) <= 1e-12 * max(1.0, abs(ad)), (name, key, fwd, ad)


@pytest.mark.slow
def test_adaptive_gradient_matches_the_fixed_step_one():
    values = {k: jnp.asarray(v) for k, v in PARAMETERS.items()}

    def final(values, solver):  # the final distance alone: the other outcomes depend on the saves
        psi = nj.PeriodicStretch(values["tissue.amplitude"], values["tissue.omega"])
        needle = nj.Needle(values["needle.curvature"], values["needle.speed"])
        controls = nj.Controls(jnp.array([1.0, -1.0]), jnp.stack([values["duration.0"], values["duration.1"]]))
        start = jnp.stack([values["entry.x"], values["entry.y"], values["entry.angle"]])
        end = nj.simulate_endpoint(psi, needle, controls, start, values["entry.time"], solver=solver)
        return jnp.sum((end.canonical[:2] - CENTER) ** 2)

    fixed = jax.jit(jax.grad(lambda v: final(v, nj.FixedStep(256))))(values)
    for adaptive, derivative in (
        (nj.Adaptive(saves=1), jax.grad),
        (nj.Adaptive(saves=1, adjoint=diffrax.ForwardMode()), jax.jacfwd),
    ):
        accurate = jax.jit(derivative(lambda v, a=adaptive: final(v, a)))(values)
        for key in PARAMETERS:
            assert abs(float(accurate[key]) - float(fixed[key])) <= 1e-5 * max(1.0, abs(float(fixed[key]))), key


def test_gradient_mode_follows_the_parameter_count():
    assert nj.optimize.gradient_mode(1) == "forward" and nj.optimize.gradient_mode(1000) == "reverse"
    f = lambda z: jnp.sum(jnp.sin(z["a"]) * z["b"])  # noqa: E731
    z = {"a": jnp.arange(3.0), "b": jnp.array(2.0)}
    for mode in ("forward", "reverse", "auto"):
        value, gradient = nj.optimize.value_and_gradient(f, mode=mode)(z)
        assert np.isclose(value, f(z))
        np.testing.assert_allclose(gradient["a"], 2.0 * np.cos(np.arange(3.0)), rtol=1e-12)


# --- a known optimum --------------------------------------------------------------------------

CURVATURE = 0.05


@eqx.filter_jit
def _aim(target, angle_range):
    base = nj.Insertion(jnp.zeros(3), jnp.asarray(0.0), nj.controls([(1, 10.0)]))
    freedom = nj.Freedom(entry_angle=True, durations=True, angle_range=angle_range)
    return nj.optimize_insertion(
        nj.Identity(), nj.Needle(CURVATURE, 1.0), base, nj.Objective(target), freedom,
        starts=4, steps=40, optimizer=optax.lbfgs(),
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("target", [(10.0, 5.0), (15.0, -3.0), (6.0, 8.0), (3.0, 0.5)])
def test_lbfgs_finds_the_known_optimum(target):
    """Identity tissue, one bevel +1 segment: the tip reaches T at θ = atan2(T) − arcsin(κ|T|/2)
    after 2·arcsin(κ|T|/2)/(κv) s. The range holds the minor arc only."""
    target = jnp.asarray(target)
    half = math.asin(CURVATURE * float(jnp.linalg.norm(target)) / 2)
    angle, duration = math.atan2(target[1], target[0]) - half, 2 * half / CURVATURE
    result = _aim(target, jnp.array([angle - 0.8, angle + 0.8]))
    best = int(jnp.argmin(result.value))
    insertion = jax.tree.map(lambda leaf: leaf[best], result.insertion)
    assert abs(float(insertion.entry[2]) - angle) < 1e-5
    assert abs(float(insertion.controls.duration[0]) - duration) < 1e-4
    end = nj.simulate_endpoint(nj.Identity(), nj.Needle(CURVATURE, 1.0), insertion.controls, insertion.entry)
    assert float(jnp.linalg.norm(end.canonical[:2] - target)) < 1e-5
    assert bool(jnp.all(result.finite))


@pytest.mark.slow
def test_ranges_are_kept_without_clipping():
    freedom = nj.Freedom(entry_angle=True, entry_time=True, durations=True, angle_range=(-0.5, 0.25), time_range=(2, 3))
    base = nj.Insertion(jnp.zeros(3), jnp.asarray(2.5), nj.controls([(1, 4.0), (0, 2.0), (-1, 3.0)]))
    z = freedom.draw(jax.random.key(1), base, 256)
    z = jax.tree.map(lambda leaf: 40.0 * leaf, z)  # far out in every direction
    values = jax.vmap(lambda z: freedom.apply(z, base))(z)
    assert bool(jnp.all((values.entry[:, 2] >= -0.5) & (values.entry[:, 2] <= 0.25)))
    assert bool(jnp.all((values.entry_time >= 2) & (values.entry_time <= 3)))
    assert bool(jnp.all(values.controls.duration[:, 1] == 2.0))  # a pause keeps its rotation time
    assert bool(jnp.all(values.controls.duration >= 0))
    back = freedom.apply(freedom.unconstrained(base), base)
    np.testing.assert_allclose(back.controls.duration, base.controls.duration, rtol=1e-9)
    assert abs(float(back.entry_time) - 2.5) < 1e-9


# --- entries chosen where the fixed one fails ------------------------------------------------


def accurate_and_clear(run):
    """The returned insertion re-simulated adaptively, and checked with shapely."""
    insertion, sc = run.insertion, run.scenario
    psi, needle = sc.tissue_map(), sc.planning_problem().needle
    path = nj.simulate_path(
        psi, needle, insertion.controls, insertion.entry, insertion.entry_time, solver=nj.Adaptive()
    )
    points = np.asarray(path.position)[np.asarray(path.valid)]
    xmin, ymin, xmax, ymax = sc.data["workspace"]["bounds"]
    inside = np.all((points[:, 0] >= xmin) & (points[:, 0] <= xmax) & (points[:, 1] >= ymin) & (points[:, 1] <= ymax))
    line = shapely.LineString(points)
    clear = not any(line.intersects(shapely.Polygon(o)) for o in sc.data["workspace"]["obstacles"])
    target = shapely.Polygon(sc.target_outline())
    return int(path.status) == nj.Status.ok and inside and clear and target.contains(shapely.Point(points[-1]))


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", ["plan_two_obstacles_blocked", "plan_narrow_passage_blocked", "plan_complex_obstacle_not_found"]
)
def test_the_thesis_failures_come_out_as_verified_plans(name):
    sc = scenario.load(ROOT / "scenarios" / f"{name}.toml", ["optimize.steps=20", "optimize.starts=32"])
    assert not bool(nj.plan(sc.planning_problem(), config=sc.planner_config()).found)  # the thesis's failure
    run = runs.optimize_scenario(sc)
    assert run.result["status"] == "found" and run.result["verified"]
    assert accurate_and_clear(run)
    assert run.result["candidates_found"] >= 1
    assert (
        sc.data["optimize"]["angle_range"][0] <= run.result["entry"]["angle"] <= sc.data["optimize"]["angle_range"][1]
    )


def blocked_workspace(seed):
    """A random workspace with a bar across the entry's heading: the fixed angle cannot pass."""
    w = block_entry(random_workspace(seed, obstacles=7))  # with the bar, 8 or fewer: one compilation
    tables = scenario_data(w, planner={"iterations": 400}, optimize={"starts": 16, "steps": 10})
    return scenario.validate(tables, f"random workspace {seed}")


@pytest.mark.slow
def test_optimized_entries_succeed_where_the_fixed_entry_fails():
    """On 10 random workspaces whose fixed entry finds nothing, the optimizer finds verified
    plans for at least 70 % (`benchmarks/optimize.py` prints the same over 30, with 64
    candidate entries)."""
    tried = found = 0
    for seed in range(40):  # bounded, with room: the first 10 blocked workspaces come well before
        if tried == 10:
            break
        try:
            sc = blocked_workspace(seed)
        except scenario.ScenarioError:  # a random target that pokes out of the bounds
            continue
        if bool(nj.plan(sc.planning_problem(), config=sc.planner_config()).found):
            continue
        tried += 1
        run = runs.optimize_scenario(sc)
        if run.result["status"] == "found":
            assert run.result["verified"] and accurate_and_clear(run)
            found += 1
    assert tried == 10 and found >= 0.7 * tried, (found, tried)


@pytest.mark.parametrize(
    "change, key",
    [
        ("optimize.free=[]", "optimize.free"),
        ('optimize.free=["entry.depth"]', "optimize.free.0"),
        ("optimize.angle_range=[1.0, 1.0]", "optimize.angle_range"),
        ("optimize.time_range=[5.0, 2.0]", "optimize.time_range"),
        ('optimize.free=["entry.along"]', "optimize.entry_edge"),
        ("optimize.starts=0", "optimize.starts"),
        ('optimize.optimizer="sgd"', "optimize.optimizer"),
        ('optimize.mode="guess"', "optimize.mode"),
        ('optimize.until="never"', "optimize.until"),
    ],
)
def test_bad_optimize_settings_name_the_key(change, key):
    with pytest.raises(scenario.ScenarioError, match=key.replace(".", r"\.")):
        scenario.load(ROOT / "scenarios" / "optimize_aim.toml", [change])


def test_until_first_needs_a_least_squares_optimizer_and_mode_plan_ignores_it():
    with pytest.raises(scenario.ScenarioError, match=r"optimize\.until: expected 'all' for optimizer 'adam'"):
        scenario.load(ROOT / "scenarios" / "optimize_aim.toml", ['optimize.optimizer="adam"', 'optimize.until="first"'])
    assert scenario.ignored_optimize_keys({"mode": "plan", "until": "all"}) == [
        'optimize.until is not used: it ends mode "aim"\'s batch of starts'
    ]
    assert scenario.ignored_optimize_keys({"mode": "aim", "until": "all"}) == []


# --- the mode follows the solver ------------------------------------------------------------

ADAPTIVE = nj.Adaptive(rtol=1e-9, atol=1e-9, saves=4, max_steps=256)
AIM = {
    "psi": nj.PeriodicStretch(0.1, 0.3),
    "needle": nj.Needle(CURVATURE, 1.0),
    "base": nj.Insertion(jnp.zeros(3), jnp.asarray(0.0), nj.controls([(1, 12.0)])),
    "objective": nj.Objective(jnp.array([10.0, 3.0])),
    "freedom": nj.Freedom(entry_angle=True, durations=True, angle_range=(-1.0, 1.0)),
}


@eqx.filter_jit
def _adaptive_aim(mode, optimizer):
    return nj.optimize_insertion(**AIM, starts=2, steps=3, optimizer=optimizer, solver=ADAPTIVE, mode=mode)


@pytest.mark.slow
@pytest.mark.slow  # the adaptive solve compiles afresh in each mode (Equinox's callbacks are never cached)
def test_optimize_insertion_through_the_adaptive_solver_in_every_mode():
    """`auto` picks forward mode for 2 parameters; with the default adjoint it used to fail
    ("can't apply forward-mode autodiff (jvp) to a custom_vjp function"). Now every mode
    descends the same way: the forward-mode and reverse-mode gradients through the adaptive
    solver agree (as `test_adaptive_gradient_matches_the_fixed_step_one` checks directly)."""
    assert nj.optimize.resolve_mode("auto", AIM["freedom"].unconstrained(AIM["base"])) == "forward"
    auto, reverse = (_adaptive_aim(mode, optax.adam(0.05)) for mode in ("auto", "reverse"))
    np.testing.assert_allclose(auto.history, reverse.history, rtol=1e-7)
    np.testing.assert_allclose(auto.value, reverse.value, rtol=1e-7)
    assert np.all(np.asarray(reverse.finite)) and float(jnp.min(reverse.value)) < float(jnp.min(reverse.history[:, 0]))


def test_a_line_search_differentiates_a_forward_only_loss():
    """In forward mode `descend` hands the optimizer a loss whose reverse-mode derivative is
    taken in forward mode, so L-BFGS's line search (which calls `jax.value_and_grad`) works
    through a rollout that has forward mode only."""

    def forward_only(x):  # a while loop, as a solve with ForwardMode: jvp yes, vjp no
        body = lambda carry: (carry[0] + 1, jnp.sum((x - 3.0) ** 2))  # noqa: E731
        return jax.lax.while_loop(lambda carry: carry[0] < 1, body, (0, jnp.zeros(())))[1]

    z = jnp.array([0.5, -1.0])
    with pytest.raises(ValueError, match="Reverse-mode differentiation does not work"):
        jax.grad(forward_only)(z)
    result = nj.optimize.descend(forward_only, z, optimizer=optax.lbfgs(), steps=8, mode="forward")
    np.testing.assert_allclose(result.z, [3.0, 3.0], atol=1e-8)


def test_forward_mode_through_the_default_adjoint_names_the_fix():
    def tip(angle, solver):
        entry = jnp.stack([0.0, 0.0, angle])
        return nj.simulate_endpoint(AIM["psi"], AIM["needle"], AIM["base"].controls, entry, solver=solver).canonical

    with pytest.raises(TypeError, match=r"diffrax\.ForwardMode\(\)"):
        jax.jacfwd(lambda a: tip(a, nj.Adaptive()))(0.2)


def test_for_mode_swaps_only_what_the_mode_needs():
    forward = nj.Adaptive().for_mode("forward")
    assert isinstance(forward.adjoint, diffrax.ForwardMode)
    # Back to the default, None: diffrax's RecursiveCheckpointAdjoint, named as the solve is traced.
    assert forward.for_mode("reverse").adjoint is None and forward.for_mode("reverse") == nj.Adaptive()
    custom = nj.Adaptive(adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=8))
    assert custom.for_mode("reverse") is custom
    assert nj.FixedStep().for_mode("forward") == nj.FixedStep()
    with pytest.raises(ValueError, match="mode"):
        nj.Adaptive().for_mode("sideways")


@pytest.mark.parametrize("name", ["levenberg_marquardt", "gauss_newton"])
def test_the_least_squares_loop_reads_optimistix_as_optimistix_runs(name):
    """`least_squares` steps an optimistix solver itself (`init`, `step`, `terminate`) and
    reads its state's residuals (`state.f_info.residual`), which optimistix does not promise
    to keep: on Rosenbrock's residuals it must take optimistix's own loop's steps to the
    same point, and record the sum of squares of the residuals it stopped at. A release
    that changes those internals fails here (pyproject.toml pins the range tested)."""
    from needlejax._optimize import least_squares_solver

    def residuals(z):
        return jnp.array([z[0] - 1.0, 10 * (z[1] - z[0] ** 2)])

    start = jnp.array([-1.2, 1.0])
    ours = nj.optimize.least_squares(residuals, start, optimizer=name, steps=200)
    theirs = optx.least_squares(lambda y, args: residuals(y), least_squares_solver(name), start, max_steps=200)
    assert int(ours.iterations) == int(theirs.stats["num_steps"]) > 1
    np.testing.assert_allclose(ours.z, theirs.value, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ours.z, [1.0, 1.0], atol=1e-9)
    last = np.asarray(ours.history)[int(ours.iterations) - 1]
    assert float(ours.value) == last == pytest.approx(float(jnp.sum(residuals(ours.z) ** 2)), abs=1e-20)
