"""Rollouts against closed forms (invariants 3 and 5), batching, gradients, dtypes, statuses,
compilations, and the fixed-step method as an extension point."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from maps import MOVING, STATIC, breathing_bulge

import needlejax as nj

KAPPA = 0.0468
RADIUS = 1 / KAPPA
THESIS = nj.Needle(curvature=KAPPA, speed=1.0)


def circle_error(real, bevel=1.0):
    """Largest relative deviation of a real tip path from the circle of radius 1/κ that its
    first configuration starts on."""
    x, y, theta = real[0]
    center = np.array([x, y]) + bevel * RADIUS * np.array([-np.sin(theta), np.cos(theta)])
    return np.max(np.abs(np.hypot(*(np.asarray(real)[:, :2] - center).T) - RADIUS)) / RADIUS


@jax.jit
def thesis_identity():
    return nj.simulate(nj.Identity(), THESIS, nj.controls([(1, 30.0)]), jnp.zeros(3))


@pytest.mark.slow
def test_identity_path_is_circle_of_radius_one_over_kappa():
    trajectory = thesis_identity()
    assert trajectory.status == nj.Status.ok
    assert circle_error(trajectory.real) < 1e-9
    np.testing.assert_allclose(trajectory.real_curvature, KAPPA, rtol=1e-9)
    np.testing.assert_allclose(trajectory.canonical, trajectory.real, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("sx", [2.0, 0.5])
def test_scaled_tissue_gives_identity_real_path(sx):
    """Invariant 3: from (0, 0, 0), a ×2 or ×0.5 scaling in x gives the identity's real path."""
    trajectory = jax.jit(lambda: nj.simulate(nj.Scale(sx=sx), THESIS, nj.controls([(1, 30.0)]), jnp.zeros(3)))()
    np.testing.assert_allclose(trajectory.real, thesis_identity().real, rtol=1e-9, atol=1e-9)
    assert not np.allclose(trajectory.canonical[:, 0], trajectory.real[:, 0])  # the canonical path is squashed


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(STATIC))
@pytest.mark.parametrize("entry", [(0.0, 0.0, 0.3), (5.0, -7.0, 2.0)])
def test_static_map_real_path_is_circle(name, entry):
    """Invariant 3: any time-independent diffeomorphism gives a real arc of radius 1/κ."""
    psi = STATIC[name]
    trajectory = jax.jit(lambda e: nj.simulate(psi, THESIS, nj.controls([(-1, 25.0)]), e))(jnp.asarray(entry))
    assert trajectory.status == nj.Status.ok
    assert circle_error(trajectory.real, bevel=-1.0) < 1e-9
    np.testing.assert_allclose(trajectory.real_curvature, -KAPPA, rtol=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["linear_stretch", "periodic_stretch"])
def test_rigid_needle_in_linear_map_has_straight_body(name):
    """Invariant 5: κ = 0 and a linear map: θ_c constant, the body in real space straight —
    while the real tip trace is not straight."""
    rigid = nj.Needle(curvature=0.0, speed=10.0)
    entry = jnp.array([0.0, 0.0, np.pi / 4])
    trajectory = jax.jit(lambda: nj.simulate(MOVING[name], rigid, nj.controls([(1, 2.0)]), entry))()
    np.testing.assert_allclose(trajectory.canonical[:, 2], np.pi / 4, atol=1e-12)
    body = np.asarray(trajectory.body)
    direction = (body[-1] - body[0]) / np.linalg.norm(body[-1] - body[0])
    offsets = (body - body[0]) @ np.array([-direction[1], direction[0]])
    assert np.max(np.abs(offsets)) < 1e-9 * np.linalg.norm(body[-1] - body[0])
    np.testing.assert_allclose(trajectory.body_curvature, 0.0, atol=1e-10)
    assert np.max(np.abs(trajectory.real_curvature)) > 1e-3


@pytest.mark.slow
def test_insertion_length():
    """L(t) = v t in a static tissue; for κ = 0 in a periodic stretch the body is the segment
    from the entry to the tip, so L(t) = |psi(p_tip(t), t)|."""
    np.testing.assert_allclose(thesis_identity().insertion_length, thesis_identity().t, rtol=1e-12, atol=1e-12)
    rigid = nj.Needle(curvature=0.0, speed=10.0)
    psi = nj.PeriodicStretch(amplitude=0.2, omega=2.0)
    trajectory = jax.jit(lambda: nj.simulate(psi, rigid, nj.controls([(1, 8.0)]), jnp.array([0.0, 0.0, np.pi / 4])))()
    np.testing.assert_allclose(trajectory.insertion_length, np.hypot(*np.asarray(trajectory.real)[:, :2].T), rtol=1e-4)
    compensation = np.asarray(trajectory.insertion_length - 10.0 * trajectory.t)
    assert np.ptp(compensation) > 1.0  # the driver pushes and pulls as the tissue breathes


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MOVING))
def test_body_curvature_at_tip_is_needle_curvature(name):
    """Where it was just inserted, the body is bent at κ in the tissue of the final time."""
    trajectory = jax.jit(
        lambda: nj.simulate(MOVING[name], THESIS, nj.controls([(1, 5.0), (-1, 3.0)]), jnp.array([1.0, 2.0, 0.4]))
    )()
    assert trajectory.status == nj.Status.ok
    np.testing.assert_allclose(trajectory.body_curvature[-1], -KAPPA, rtol=1e-8)


@pytest.mark.slow
def test_double_bend_flips_curvature_and_needle_body_at_any_time():
    ctrl = nj.controls([(1, 15.0), (-1, 15.0)])
    trajectory = jax.jit(lambda: nj.simulate(nj.Identity(), THESIS, ctrl, jnp.zeros(3)))()
    first = np.asarray(trajectory.t) <= 15.0
    np.testing.assert_allclose(trajectory.real_curvature[first], KAPPA, rtol=1e-9)
    np.testing.assert_allclose(trajectory.real_curvature[~first], -KAPPA, rtol=1e-9)
    np.testing.assert_allclose(trajectory.real[-1, 2], 0.0, atol=1e-9)
    body, inserted = nj.needle_body(nj.Identity(), trajectory, 15.0)
    assert int(inserted.sum()) == int(first.sum())
    np.testing.assert_allclose(body[first], trajectory.real[first, :2])
    final_body, _ = nj.needle_body(nj.Identity(), trajectory, 30.0)
    np.testing.assert_allclose(final_body, trajectory.body)


@pytest.mark.slow
def test_fixed_step_error_against_adaptive():
    """The documented accuracy of the fast path (README): ≤ 1e-6 cm at 64 RK4 steps on the
    benchmark's periodic stretch (v = 10 cm/s, 4 s)."""
    psi = nj.PeriodicStretch(amplitude=0.2, omega=2.0)
    needle = nj.Needle(curvature=KAPPA, speed=10.0)
    ctrl = nj.controls([(1, 4.0)])
    angles = jnp.linspace(-1, 1, 64)

    def ends(solver):
        run = jax.vmap(
            lambda a: nj.simulate_endpoint(psi, needle, ctrl, jnp.stack([0.0, 0.0, a]), solver=solver).canonical
        )
        return np.asarray(jax.jit(run)(angles))

    error = np.hypot(*(ends(nj.FixedStep(64)) - ends(nj.Adaptive(rtol=1e-12, atol=1e-12)))[:, :2].T)
    assert error.max() < 1e-6
    coarse = np.hypot(*(ends(nj.FixedStep(8)) - ends(nj.Adaptive(rtol=1e-12, atol=1e-12)))[:, :2].T)
    assert coarse.max() > error.max() * 100  # fourth order: 8× fewer steps, ~4000× the error


# --- batching ----------------------------------------------------------------------------


def test_vmap_equals_loop_over_entries_controls_and_parameters():
    rng = np.random.default_rng(0)
    n = 6
    entries = jnp.asarray(np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-1, 1, n)]))
    bevels = jnp.asarray(rng.choice([-1.0, 1.0], (n, 2)))
    durations = jnp.asarray(rng.uniform(1, 3, (n, 2)))
    curvatures = jnp.asarray(rng.uniform(0.02, 0.08, n))
    amplitudes = jnp.asarray(rng.uniform(0.05, 0.3, n))
    solver = nj.FixedStep(32)

    def one(entry, bevel, duration, curvature, amplitude):
        psi = nj.PeriodicStretch(amplitude=amplitude, omega=0.9)
        end = nj.simulate_endpoint(psi, nj.Needle(curvature, 2.0), nj.Controls(bevel, duration), entry, solver=solver)
        return end.real

    batched = jax.jit(jax.vmap(one))(entries, bevels, durations, curvatures, amplitudes)
    single = jax.jit(one)
    looped = np.stack([single(entries[i], bevels[i], durations[i], curvatures[i], amplitudes[i]) for i in range(n)])
    np.testing.assert_allclose(batched, looped, rtol=1e-13, atol=1e-13)


@pytest.mark.slow
def test_vmap_equals_loop_adaptive_trajectory():
    psi = breathing_bulge()
    angles = jnp.array([-0.5, 0.1, 0.9])
    run = jax.jit(
        lambda a: nj.simulate(
            psi, THESIS, nj.controls([(1, 6.0)]), jnp.stack([0.0, 0.0, a]), solver=nj.Adaptive(saves=20)
        )
    )
    batched = jax.jit(jax.vmap(lambda a: run(a)))(angles)
    for i, angle in enumerate(angles):
        single = run(angle)
        np.testing.assert_allclose(batched.real[i], single.real, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batched.insertion_length[i], single.insertion_length, rtol=1e-9)


# --- gradients ---------------------------------------------------------------------------


def _outcome(params, solver):
    psi = nj.PeriodicStretch(amplitude=params["amplitude"], omega=params["omega"])
    needle = nj.Needle(params["curvature"], params["speed"])
    entry = jnp.stack([params["x"], 30.0, params["angle"]])
    ctrl = nj.Controls(jnp.array([1.0, -1.0]), jnp.stack([params["duration"], 1.5]))
    end = nj.simulate_endpoint(psi, needle, ctrl, entry, solver=solver)
    return end.real[0] + 0.5 * end.real[1] + 3.0 * end.real[2]


PARAMS = {"amplitude": 0.2, "omega": 2.0, "curvature": 0.0468, "speed": 10.0, "x": 0.5, "angle": 0.1, "duration": 2.5}


@pytest.mark.slow
@pytest.mark.parametrize("solver", [nj.FixedStep(64), nj.Adaptive(rtol=1e-12, atol=1e-12)], ids=["fixed", "adaptive"])
def test_grad_matches_central_differences(solver):
    params = {k: jnp.asarray(v) for k, v in PARAMS.items()}
    grad = jax.jit(jax.grad(lambda p: _outcome(p, solver)))(params)
    value = jax.jit(lambda p: _outcome(p, solver))
    for key in params:
        h = 1e-4 * (abs(PARAMS[key]) or 1.0)
        up = value({**params, key: params[key] + h})
        down = value({**params, key: params[key] - h})
        fd = (up - down) / (2 * h)
        assert abs(grad[key] - fd) <= 1e-6 * abs(fd), key


@pytest.mark.slow
def test_forward_mode_matches_reverse_mode():
    params = {k: jnp.asarray(v) for k, v in PARAMS.items()}
    solver = nj.Adaptive(adjoint=__import__("diffrax").ForwardMode())
    forward = jax.jit(jax.jacfwd(lambda p: _outcome(p, solver)))(params)
    reverse = jax.jit(jax.grad(lambda p: _outcome(p, nj.Adaptive())))(params)
    for key in params:
        np.testing.assert_allclose(forward[key], reverse[key], rtol=1e-7)


def test_other_parameter_values_do_not_retrace():
    """A filter-jitted rollout and batch called again with new map and needle values (same
    shapes) reuse their compilation."""

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def endpoint(psi, needle, entry):
        return nj.simulate_endpoint(psi, needle, nj.controls([(1, 2.0), (-1, 1.0)]), entry, solver=nj.FixedStep(16))

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def sweep(psi, needle, angles):
        entries = jnp.stack([jnp.zeros_like(angles), jnp.zeros_like(angles), angles], axis=1)
        return jax.vmap(lambda e: endpoint(psi, needle, e))(entries)

    entry = jnp.array([0.0, 1.0, 0.2])
    first = endpoint(nj.PeriodicStretch(0.2, 2.0), nj.Needle(0.0468, 10.0), entry)
    second = endpoint(nj.PeriodicStretch(0.1, 1.0), nj.Needle(0.03, 5.0), entry)
    assert not np.allclose(first.real, second.real)
    angles = jnp.linspace(-1, 1, 8)
    sweep(nj.PeriodicStretch(0.2, 2.0), nj.Needle(0.0468, 10.0), angles)
    again = sweep(nj.PeriodicStretch(0.1, 1.0), nj.Needle(0.03, 5.0), angles)
    np.testing.assert_allclose(
        again.real[5],
        endpoint(nj.PeriodicStretch(0.1, 1.0), nj.Needle(0.03, 5.0), jnp.array([0.0, 0.0, angles[5]])).real,
    )


class Heun(nj.AbstractFixedMethod):
    """Heun's second-order method: a fixed-step method from outside the library."""

    def step(self, rate, t, y, h):
        k1, d1 = rate(t, y)
        k2, d2 = rate(t + h, y + h * k1)
        return y + h / 2 * (k1 + k2), jnp.minimum(d1, d2)


@pytest.mark.slow
def test_a_fixed_step_method_plugs_in():
    """`FixedStep(method=...)` takes a user's method; Heun's converges at second order."""
    psi = nj.PeriodicStretch(amplitude=0.2, omega=2.0)
    needle = nj.Needle(curvature=KAPPA, speed=10.0)
    ctrl = nj.controls([(1, 2.0), (-1, 2.0)])
    entry = jnp.array([0.0, 30.0, 0.3])
    exact = jax.jit(
        lambda: nj.simulate_endpoint(psi, needle, ctrl, entry, solver=nj.Adaptive(rtol=1e-12, atol=1e-12))
    )()

    def error(steps):
        end = jax.jit(lambda: nj.simulate_endpoint(psi, needle, ctrl, entry, solver=nj.FixedStep(steps, Heun())))()
        return float(np.linalg.norm(end.canonical[:2] - exact.canonical[:2]))

    ratio = error(32) / error(64)
    assert 3.5 < ratio < 4.5  # second order: halve the step, quarter the error
    rk4 = jax.jit(lambda: nj.simulate_endpoint(psi, needle, ctrl, entry, solver=nj.FixedStep(64)))()
    assert float(np.linalg.norm(rk4.canonical[:2] - exact.canonical[:2])) < error(64) / 100


LAYOUTS = {
    "loop": nj.FixedStep(32, nj.RK4(loop=True)),
    "stacked": nj.FixedStep(32, stacked=True),
    "loop, stacked": nj.FixedStep(32, nj.RK4(loop=True), stacked=True),  # the command's optimizer
}


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["loop", pytest.param("stacked", marks=pytest.mark.slow), "loop, stacked"])
@pytest.mark.parametrize("dimension", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_rk4_in_a_loop_or_on_a_stacked_state_is_rk4(dimension, variant):
    """`RK4(loop=True)` and `FixedStep(stacked=True)`: the same rollouts, batched or not,
    their statuses (a singular map met at a stage included) and both modes' gradients, to
    rounding."""
    if dimension == 2:
        psi, needle = nj.PeriodicStretch(amplitude=0.2, omega=2.0), nj.Needle(curvature=KAPPA, speed=10.0)
        controls = nj.controls([(1, 2.0), (-1, 2.0)])

        def entry(angle):
            return jnp.array([0.0, 30.0, 0.0]).at[2].set(angle)

        singular = (collapsing, THESIS, nj.controls([(1, 3.0), (1, 2.0)]), jnp.array([1.0, 0.0, 0.3]))
    else:
        psi, needle = nj.Breathing(), nj.spatial.Needle(KAPPA, 1.0)
        controls = nj.spatial.controls([(0.0, 0.3, 4.0), (1.0, 0.0, 4.0)])

        def entry(angle):
            direction = jnp.array([jnp.cos(angle), 0.0, jnp.sin(angle)])
            return nj.spatial.entry_state(jnp.array([-8.0, 1.0, 0.0]), direction, jnp.array([0.0, 1.0, 0.0]))

        singular = None
    looped, unrolled = LAYOUTS[variant], nj.FixedStep(32)

    def final(solver, angle, amplitude):
        moved = eqx.tree_at(lambda m: m.amplitude, psi, amplitude)
        return nj.simulate_endpoint(moved, needle, controls, entry(angle), solver=solver).real[1]

    angles, amplitude = jnp.linspace(-0.2, 0.2, 5), jnp.asarray(0.2 if dimension == 2 else 1.5)
    # 3D: 10 s a compilation; the stacked layout is for forward mode (the optimizer's Jacobian)
    modes = (jax.jacfwd, jax.jacrev) if dimension == 2 else (jax.jacfwd if "stacked" in variant else jax.jacrev,)
    values = {}
    for name, solver in (("looped", looped), ("unrolled", unrolled)):
        values[name] = [jax.jit(jax.vmap(lambda a, s=solver: final(s, a, amplitude)))(angles)]
        for mode in modes:
            gradient = jax.jit(jax.vmap(mode(lambda a, m, s=solver: final(s, a, m), argnums=(0, 1)), (0, None)))
            values[name].extend(gradient(angles, amplitude))
    for a, b in zip(values["looped"], values["unrolled"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert float(jnp.max(jnp.abs(values["unrolled"][2]))) > 1e-3  # the amplitude matters here
    path = jax.jit(lambda: nj.simulate_path(psi, needle, controls, entry(0.1), solver=looped))()
    reference = jax.jit(lambda: nj.simulate_path(psi, needle, controls, entry(0.1), solver=unrolled))()
    np.testing.assert_allclose(path.canonical, reference.canonical, rtol=1e-12, atol=1e-12)
    if singular is not None:
        ends = [jax.jit(lambda s=solver: nj.simulate_endpoint(*singular, solver=s))() for solver in (looped, unrolled)]
        assert all(nj.Status(int(end.status)) is nj.Status.singular_map for end in ends)
        assert float(ends[0].t) == float(ends[1].t)


# --- dtypes and statuses -----------------------------------------------------------------


@pytest.mark.slow
def test_float32_rollouts():
    psi = nj.PeriodicStretch(amplitude=0.2, omega=2.0)
    needle = nj.Needle(curvature=KAPPA, speed=10.0)
    ctrl = nj.controls([(1, 4.0)])
    for solver in (nj.FixedStep(64), nj.Adaptive(rtol=1e-6, atol=1e-6)):
        end32 = jax.jit(lambda e, s=solver: nj.simulate_endpoint(psi, needle, ctrl, e, solver=s))(
            jnp.array([0.0, 30.0, 0.0], jnp.float32)
        )
        end64 = jax.jit(lambda e, s=solver: nj.simulate_endpoint(psi, needle, ctrl, e, solver=s))(
            jnp.array([0.0, 30.0, 0.0])
        )
        assert end32.real.dtype == jnp.float32 and end32.t.dtype == jnp.float32
        assert end32.status == nj.Status.ok
        np.testing.assert_allclose(end32.real, end64.real, rtol=1e-4, atol=1e-4)
    trajectory = jax.jit(
        lambda: nj.simulate(
            psi, needle, ctrl, jnp.array([0.0, 30.0, 0.0], jnp.float32), solver=nj.Adaptive(rtol=1e-6, atol=1e-6)
        )
    )()
    assert trajectory.real.dtype == jnp.float32 and np.all(np.isfinite(trajectory.insertion_length))


def collapsing(p, t):
    """det J = 1 − t/2: singular at t = 2 s, orientation-reversing after."""
    return jnp.stack([(1 - t / 2) * p[0], p[1]])


@pytest.mark.slow
@pytest.mark.parametrize("solver", [nj.FixedStep(64), nj.Adaptive()], ids=["fixed", "adaptive"])
def test_singular_map_is_a_status_with_time_and_place(solver):
    ctrl = nj.controls([(1, 3.0), (1, 2.0)])
    end = jax.jit(lambda: nj.simulate_endpoint(collapsing, THESIS, ctrl, jnp.array([1.0, 0.0, 0.3]), solver=solver))()
    assert nj.Status(int(end.status)) is nj.Status.singular_map
    assert np.all(np.isfinite(end.canonical))
    if isinstance(solver, nj.Adaptive):
        np.testing.assert_allclose(end.t, 2.0, rtol=1e-8)
    else:
        assert 2.0 - 3.0 / 64 <= float(end.t) <= 2.0
    trajectory = jax.jit(lambda: nj.simulate(collapsing, THESIS, ctrl, jnp.array([1.0, 0.0, 0.3]), solver=solver))()
    assert trajectory.status == nj.Status.singular_map
    assert not bool(trajectory.valid[-1]) and bool(trajectory.valid[0])
    assert np.all(np.isfinite(trajectory.real)) and np.all(np.asarray(trajectory.t) <= float(end.t) + 1e-12)


def test_orientation_reversing_map_is_singular_at_entry():
    def mirror(p, t):
        return jnp.stack([-p[0], p[1]])

    end = jax.jit(lambda: nj.simulate_endpoint(mirror, THESIS, nj.controls([(1, 3.0)]), jnp.array([1.0, 0.0, 0.3])))()
    assert end.status == nj.Status.singular_map and float(end.t) == 0.0
    np.testing.assert_allclose(end.canonical, [1.0, 0.0, 0.3])


def test_max_steps_is_a_status():
    end = jax.jit(
        lambda: nj.simulate_endpoint(
            nj.Identity(), THESIS, nj.controls([(1, 30.0)]), jnp.zeros(3), solver=nj.Adaptive(max_steps=3)
        )
    )()
    assert nj.Status(int(end.status)).name == "max_steps"


@pytest.mark.slow
@pytest.mark.parametrize("psi", [nj.PeriodicStretch(0.2, 2.0), collapsing], ids=["periodic", "collapsing"])
def test_propagate_is_one_segment_of_simulate_path(psi):
    """The planner's propagator has its own loop (an (n,) carry, cheaper for a handful of
    children); it must be the fixed-step rollout of that one segment, singular maps included."""
    q, t = jnp.array([1.0, 2.0, 0.4]), 0.5
    for bevel, duration in [(1.0, 4.0), (-1.0, 3.0)]:
        ours = jax.jit(lambda q, t, b=bevel, d=duration: nj.propagate(psi, THESIS, nj.Controls(b, d), q, t, steps=8))(
            q, t
        )
        theirs = jax.jit(
            lambda q, t, b=bevel, d=duration: nj.simulate_path(
                psi, THESIS, nj.controls([(b, d)]), q, t, solver=nj.FixedStep(8)
            )
        )(q, t)
        for name in ("t", "canonical", "position", "valid", "status"):
            np.testing.assert_allclose(
                np.asarray(getattr(ours, name)), np.asarray(getattr(theirs, name)), rtol=1e-13, err_msg=name
            )
        np.testing.assert_array_equal(ours.control.bevel, theirs.control.bevel)
    assert (psi is collapsing) == (int(ours.status) == nj.Status.singular_map)  # collapsing folds at t = 2 s


@pytest.mark.slow
def test_a_bevel_zero_segment_is_a_pause():
    """Bevel 0: not inserted (speed 0); the canonical tip holds while time, and the tissue, go
    on; curvatures there are 0, never NaN; the insertion length follows the tissue."""
    psi = nj.PeriodicStretch(amplitude=0.2, omega=0.5)
    ctrl = nj.controls([(1, 5.0), (0, 3.0), (-1, 4.0)])
    trajectory = jax.jit(lambda: nj.simulate(psi, THESIS, ctrl, jnp.array([1.0, 0.0, 0.3])))()
    paused = np.asarray(trajectory.bevel) == 0
    held = np.asarray(trajectory.canonical)[np.flatnonzero(paused).min() - 1 : np.flatnonzero(paused).max() + 1]
    assert np.ptp(held, axis=0).max() == 0.0 and np.ptp(np.asarray(trajectory.t)[paused]) > 2.9
    for name in ("canonical_curvature", "real_curvature", "body_curvature", "insertion_length"):
        assert np.all(np.isfinite(np.asarray(getattr(trajectory, name)))), name
    np.testing.assert_array_equal(np.asarray(trajectory.canonical_curvature)[paused], 0.0)
    np.testing.assert_array_equal(np.asarray(trajectory.real_curvature)[paused], 0.0)
    assert np.ptp(np.asarray(trajectory.real)[paused, 0]) > 0.1  # the tissue moves the held tip
    # The same insertion without the pause, its second segment shifted by 3 s, ends in the same
    # canonical configuration: the pause changed nothing relative to the tissue but time.
    without = jax.jit(
        lambda: nj.simulate_endpoint(
            nj.Identity(), THESIS, nj.controls([(1, 5.0), (-1, 4.0)]), jnp.array([1.0, 0.0, 0.3])
        )
    )()
    held_identity = jax.jit(lambda: nj.simulate_endpoint(nj.Identity(), THESIS, ctrl, jnp.array([1.0, 0.0, 0.3])))()
    np.testing.assert_allclose(held_identity.canonical, without.canonical, atol=1e-12)
    assert float(held_identity.t) == pytest.approx(float(without.t) + 3.0)
