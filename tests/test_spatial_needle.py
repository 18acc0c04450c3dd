"""The 3D needle (docs/model3d.md): each invariant, and the model against an independent
real-space (Eulerian) reference written here in NumPy and integrated by SciPy."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from maps import Planar, Swirl

import needlejax as nj
from needlejax._layout import laid_out

KAPPA, SPEED = 0.0468, 10.0
NEEDLE = nj.spatial.Needle(KAPPA, SPEED)
TIGHT = nj.Adaptive(rtol=1e-12, atol=1e-12)


class TwistedBulge(eqx.Module):
    """Static, nonlinear: a twist about z by `twist·z` then a Gaussian bulge (det J near 1)."""

    amplitude: jax.Array = eqx.field(converter=jnp.asarray, default=0.6)
    width: jax.Array = eqx.field(converter=jnp.asarray, default=6.0)
    twist: jax.Array = eqx.field(converter=jnp.asarray, default=0.03)

    def __call__(self, p, t):
        c, s = jnp.cos(self.twist * p[2]), jnp.sin(self.twist * p[2])
        q = jnp.stack([c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]])
        bump = self.amplitude * jnp.exp(-jnp.sum((p - jnp.array([4.0, 1.0, 0.0])) ** 2) / self.width**2)
        return q + bump * jnp.array([1.0, 0.5, -0.3])


class Rigid(eqx.Module):
    """A rigid motion: rotation about the axis (1, 1, 1)/√3 by `omega·t`, then a drift."""

    omega: jax.Array = eqx.field(converter=jnp.asarray, default=0.3)

    def rotation(self, t):
        axis = jnp.ones(3) / jnp.sqrt(3.0)
        K = jnp.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        angle = self.omega * t
        return jnp.eye(3) + jnp.sin(angle) * K + (1 - jnp.cos(angle)) * K @ K

    def __call__(self, p, t):
        return self.rotation(t) @ p + jnp.array([0.5 * t, jnp.sin(t), -0.2 * t])


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


# --- 1. the planar case ---------------------------------------------------------------------


@eqx.filter_jit
def _planar_pair(psi2, x, y, theta, bevel, t0):
    """The 3D end and the planar end of the same insertion (bevel ±1, a flip halfway)."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    entry = nj.spatial.entry_state(jnp.stack([x, y, 0.0]), jnp.stack([c, s, 0.0]), bevel * jnp.stack([-s, c, 0.0]))
    three = nj.simulate_endpoint(
        Planar(psi2), NEEDLE, nj.spatial.controls([(0.0, 0.0, 2.0), (jnp.pi, 0.0, 1.5)]), entry, t0, solver=TIGHT
    )
    ctrl = nj.Controls(jnp.stack([bevel, -bevel]), jnp.array([2.0, 1.5]))
    two = nj.simulate_endpoint(psi2, nj.Needle(KAPPA, SPEED), ctrl, jnp.stack([x, y, theta]), t0, solver=TIGHT)
    return three, two


@pytest.mark.slow
@pytest.mark.parametrize("name", ["periodic_stretch", "swirl"])
@pytest.mark.parametrize("bevel", [1.0, -1.0])
def test_the_planar_case_is_the_planar_model(name, bevel):
    psi2 = {"periodic_stretch": nj.PeriodicStretch(0.2, 2.0), "swirl": Swirl()}[name]
    # Arrays, not Python floats: filter_jit would make those static and compile per bevel.
    three, two = _planar_pair(psi2, *(jnp.asarray(v) for v in (1.5, -2.0, 0.4, bevel, 0.7)))
    assert three.status == two.status == nj.Status.ok
    for space in ("canonical", "real"):
        q3, q2 = np.asarray(getattr(three, space)), np.asarray(getattr(two, space))
        np.testing.assert_allclose(q3[:2], q2[:2], atol=1e-10)
        assert abs(q3[2]) < 1e-12  # z stays 0
        tangent = q3[3:6]
        angle = np.arctan2(tangent[1], tangent[0])
        assert abs(np.angle(np.exp(1j * (angle - q2[2])))) < 1e-10
        # The bevel side is the planar bevel: +1 is the tangent turned counter-clockwise.
        if space == "real":
            side = np.cross(q3[3:6], q3[6:9])[2]
            assert side == pytest.approx(-bevel, abs=1e-9)  # flipped by the roll of π


# --- 2, 3. circle and helix; any static map gives speed v and curvature κ -------------------


@eqx.filter_jit
def _trajectory(psi, spin, direction, bevel, duration):
    entry = nj.spatial.entry_state(jnp.array([1.0, -0.5, 0.3]), direction, bevel)
    # The fast path: curvature and torsion are taken from the flow's jet at each saved state.
    return nj.simulate(psi, NEEDLE, nj.spatial.controls([(0.0, spin, duration)]), entry, 0.0, solver=nj.FixedStep(200))


@pytest.mark.slow
def test_identity_tissue_gives_a_circle_without_spin():
    identity = TwistedBulge(amplitude=0.0, twist=0.0)  # one compilation with the bulge's tests
    # Spin and duration as arrays (traced): a Python float would be static to filter_jit.
    start = (jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]), jnp.asarray(6.0))
    trajectory = _trajectory(identity, jnp.asarray(0.0), *start)
    s = np.asarray(trajectory.t) * SPEED
    circle = np.stack([np.sin(KAPPA * s) / KAPPA, (1 - np.cos(KAPPA * s)) / KAPPA, 0 * s], axis=1)
    np.testing.assert_allclose(np.asarray(trajectory.real_position) - [1.0, -0.5, 0.3], circle, atol=1e-8)
    np.testing.assert_allclose(trajectory.real_torsion, 0.0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(
    "psi", [TwistedBulge(amplitude=0.0, twist=0.0), TwistedBulge()], ids=["identity", "twisted_bulge"]
)
def test_a_spinning_needle_traces_a_helix_of_curvature_kappa_and_torsion_omega_over_v(psi):
    """Identity tissue, and any static nonlinear map: the real trace has speed v, curvature κ
    and torsion ω/v (a Frenet frame turning as the model says)."""
    spin = 0.05
    trajectory = _trajectory(
        psi, jnp.asarray(spin), jnp.array([0.6, 0.8, 0.0]), jnp.array([0.0, 0.3, 1.0]), jnp.asarray(6.0)
    )
    assert trajectory.status == nj.Status.ok
    np.testing.assert_allclose(trajectory.real_curvature, KAPPA, rtol=1e-7)
    np.testing.assert_allclose(trajectory.real_torsion, spin / SPEED, rtol=1e-6, atol=1e-9)
    # Static tissue: the body's length is the distance pushed, v·t.
    np.testing.assert_allclose(trajectory.insertion_length, SPEED * np.asarray(trajectory.t), rtol=1e-7)
    # Real speed v: the saved real points are v·Δt apart along an arc of small curvature.
    real = np.asarray(trajectory.real_position)
    chords = np.linalg.norm(np.diff(real, axis=0), axis=1)
    arcs = SPEED * np.diff(np.asarray(trajectory.t))
    np.testing.assert_allclose(chords, 2 / KAPPA * np.sin(KAPPA * arcs / 2), rtol=1e-6)


# --- 4. rigid motion -------------------------------------------------------------------------


@pytest.mark.slow
def test_a_rigid_motion_of_the_tissue_leaves_the_canonical_path_unchanged():
    entry = nj.spatial.entry_state(jnp.array([0.5, 0.2, -0.4]), jnp.array([0.2, 1.0, 0.3]), jnp.array([1.0, 0.0, 0.0]))
    ctrl = nj.spatial.controls([(0.0, 0.1, 2.0), (1.0, -0.2, 2.0)])
    solver = nj.FixedStep(200)
    moving = eqx.filter_jit(nj.simulate_path)(Rigid(), NEEDLE, ctrl, entry, 1.0, solver=solver)
    still = eqx.filter_jit(nj.simulate_path)(nj.Identity(), NEEDLE, ctrl, entry, 1.0, solver=solver)
    np.testing.assert_allclose(moving.position, still.position, atol=1e-10)
    rigid = Rigid()
    real = jax.vmap(lambda q, t: NEEDLE.to_real(rigid, q, t))(moving.canonical, moving.t)
    rotations = jax.vmap(rigid.rotation)(moving.t)
    np.testing.assert_allclose(real[:, :3], jax.vmap(rigid)(still.position, still.t), atol=1e-10)
    # The real tangent is the identity's tangent rotated.
    np.testing.assert_allclose(real[:, 3:6], jnp.einsum("mij,mj->mi", rotations, still.canonical[:, 3:6]), atol=1e-9)


# --- 5. batch equals loop; gradients against central differences -----------------------------


@eqx.filter_jit
def _end(psi, direction_y, roll, t0):
    entry = nj.spatial.entry_state(
        jnp.array([-8.0, 0.0, 0.0]), jnp.stack([1.0, direction_y, 0.2]), jnp.array([0.0, 0.0, 1.0])
    )
    ctrl = nj.spatial.controls([(0.0, 0.0, 3.0), (roll, 0.5, 2.0)])
    return nj.simulate_endpoint(psi, nj.spatial.Needle(KAPPA, 1.0), ctrl, entry, t0, solver=nj.FixedStep(128))


@pytest.mark.slow
def test_batched_equals_looped():
    psi = nj.Breathing(1.5, jnp.pi / 2, 10.0)
    ys, rolls = jnp.linspace(-0.3, 0.3, 5), jnp.linspace(0.0, 2.0, 5)
    batch = jax.vmap(lambda y, r: _end(psi, y, r, 0.5))(ys, rolls)
    for i in range(5):
        one = _end(psi, ys[i], rolls[i], 0.5)
        np.testing.assert_allclose(batch.real[i], one.real, rtol=1e-13, atol=1e-13)
        assert batch.status[i] == one.status == nj.Status.ok


@pytest.mark.slow
def test_gradients_match_central_differences():
    """Entry direction, a segment's roll, the entry time (the tissue's phase) and the map's
    amplitude, forward mode."""
    args = [nj.Breathing(1.5, jnp.pi / 2, 10.0), jnp.asarray(0.1), jnp.asarray(0.7), jnp.asarray(0.5)]

    def real(*a):
        return _end(*a).real

    derivatives = eqx.filter_jit(jax.jacfwd(real, argnums=(0, 1, 2, 3)))(*args)
    derivatives = (derivatives[0].amplitude, *derivatives[1:])
    h = 1e-5

    def moved(argument, step):
        changed = list(args)
        if argument == 0:
            changed[0] = nj.Breathing(1.5 + step, jnp.pi / 2, 10.0)
        else:
            changed[argument] = args[argument] + step
        return real(*changed)

    for argument, derivative in enumerate(derivatives):
        central = (moved(argument, h) - moved(argument, -h)) / (2 * h)
        np.testing.assert_allclose(derivative, central, rtol=1e-5, atol=1e-7)
        assert np.max(np.abs(derivative)) > 1e-2  # each moves the end


# --- 6. a folding map ------------------------------------------------------------------------


class Folding(eqx.Module):
    """det J = 1 − t/2: singular at t = 2 s everywhere."""

    def __call__(self, p, t):
        return jnp.stack([p[0], p[1], (1 - 0.5 * t) * p[2]])


@pytest.mark.slow
@pytest.mark.parametrize("solver", [nj.Adaptive(), nj.FixedStep(64)], ids=["adaptive", "fixed"])
def test_a_folding_map_stops_with_singular_map_at_its_time_and_place(solver):
    entry = nj.spatial.entry_state(jnp.zeros(3), jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    end = eqx.filter_jit(nj.simulate_endpoint)(
        Folding(), NEEDLE, nj.spatial.controls([(0.0, 0.0, 4.0)]), entry, solver=solver
    )
    assert end.status == nj.Status.singular_map
    assert float(end.t) == pytest.approx(2.0, abs=4.0 / 64)  # the fixed path stops a step short
    assert nj.determinant(Folding(), end.canonical[:3], end.t) >= 0
    # Where it stopped is on the insertion: a circle's point at time t.
    s = SPEED * float(end.t)
    np.testing.assert_allclose(
        end.canonical[:2], [np.sin(KAPPA * s) / KAPPA, (1 - np.cos(KAPPA * s)) / KAPPA], rtol=1e-6
    )


# --- the pause a roll takes ------------------------------------------------------------------


@pytest.mark.slow
def test_a_roll_with_rotation_time_pauses_the_needle_in_moving_tissue():
    needle = nj.spatial.Needle(KAPPA, 1.0, rotation_time=0.5)
    ctrl = needle.with_pauses(nj.spatial.controls([(0.0, 0.0, 3.0), (jnp.pi / 2, 0.0, 2.0)]), where=[False, True])
    np.testing.assert_allclose(ctrl.duration, [3.0, 0.25, 2.0])
    np.testing.assert_allclose(ctrl.insert, [1.0, 0.0, 1.0])
    psi = nj.Breathing(1.5, jnp.pi / 2, 10.0)
    entry = nj.spatial.entry_state(jnp.array([-8.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.2]), jnp.array([0.0, 0.0, 1.0]))
    path = eqx.filter_jit(nj.simulate_path)(psi, needle, ctrl, entry, 0.0, solver=nj.FixedStep(16))
    paused = np.asarray((path.t >= 3.0) & (path.t <= 3.25))
    held = np.asarray(path.canonical)[paused]
    # Position and tangent held; the bevel vector is reset once at the pause's start (the same
    # real bevel in another gauge), then held.
    np.testing.assert_array_equal(held[:, :6], np.broadcast_to(held[0, :6], held[:, :6].shape))
    np.testing.assert_array_equal(held[1:, 6:], np.broadcast_to(held[1, 6:], held[1:, 6:].shape))
    assert paused.sum() == 17
    assert float(path.t[-1]) == pytest.approx(5.25)


# --- the independent reference: the model written in real space, by hand -----------------------


def _breathing_reference(entry_p, direction, bevel, segments, amplitude, omega, width, t0):
    """The same insertion integrated in real space with the Breathing map's Eulerian velocity
    `u` and velocity gradient `L` (derived by hand): the tip moves with the tissue plus `v t_r`;
    `t_r` turns with `P⊥(t_r) L t_r + κ v n_r`; the bevel vector `B` is convected (`L B`)
    and turned by the model (`|P⊥B| (−κ v t_r + ω t_r × n_r)`)."""
    from scipy.integrate import solve_ivp

    def lift_rate_gradient(x, y, t):
        g = np.exp(-(x * x + y * y) / width**2)
        rate = 0.5 * amplitude * omega * np.sin(omega * t)  # d/dt of A sin²(ωt/2)
        return rate * g, rate * g * np.array([-2 * x / width**2, -2 * y / width**2, 0.0])

    def rhs(t, state, spin):
        p, tangent, b = state[:3], state[3:6], state[6:9]
        u_z, grad = lift_rate_gradient(p[0], p[1], t)
        L = np.zeros((3, 3))
        L[2] = grad
        tangent = tangent / np.linalg.norm(tangent)
        perp = b - (b @ tangent) * tangent
        n = perp / np.linalg.norm(perp)
        pdot = SPEED_B * tangent + np.array([0.0, 0.0, u_z])
        lt = L @ tangent
        tdot = lt - (tangent @ lt) * tangent + KAPPA * SPEED_B * n
        bdot = L @ b + np.linalg.norm(perp) * (-KAPPA * SPEED_B * tangent + spin * np.cross(tangent, n))
        return np.concatenate([pdot, tdot, bdot])

    # At the entry the real frame is the canonical one moved by J (the map at t0).
    lift = amplitude * np.sin(omega * t0 / 2) ** 2
    g = np.exp(-(entry_p[0] ** 2 + entry_p[1] ** 2) / width**2)
    J = np.eye(3)
    J[2, :2] = lift * g * np.array([-2 * entry_p[0], -2 * entry_p[1]]) / width**2
    p = np.array(entry_p, float) + np.array([0.0, 0.0, lift * g])
    tangent = _unit(J @ _unit(direction))
    b = J @ np.asarray(bevel, float)
    state, t = np.concatenate([p, tangent, b]), t0
    for roll, spin, duration in segments:
        tangent = _unit(state[3:6])
        n = _unit(state[6:9] - (state[6:9] @ tangent) * tangent)
        state[3:6], state[6:9] = tangent, np.cos(roll) * n + np.sin(roll) * np.cross(tangent, n)
        sol = solve_ivp(rhs, (t, t + duration), state, args=(spin,), method="DOP853", rtol=1e-12, atol=1e-12)
        state, t = sol.y[:, -1], t + duration
    tangent = _unit(state[3:6])
    return state[:3], tangent, _unit(state[6:9] - (state[6:9] @ tangent) * tangent)


SPEED_B = 1.0


def test_the_model_matches_an_independent_real_space_reference():
    amplitude, omega, width, t0 = 1.5, np.pi / 2, 10.0, 0.3
    entry_p, direction, bevel = [-8.0, 1.0, 0.0], [1.0, -0.1, 0.2], [0.0, 0.2, 1.0]
    segments = [(0.0, 0.0, 3.0), (1.2, 0.0, 2.0), (0.0, 0.5, 2.5)]
    ours = eqx.filter_jit(nj.simulate_endpoint)(
        nj.Breathing(amplitude, omega, width), nj.spatial.Needle(KAPPA, SPEED_B), nj.spatial.controls(segments),
        nj.spatial.entry_state(jnp.asarray(entry_p), jnp.asarray(direction), jnp.asarray(bevel)), t0, solver=TIGHT,
    )  # fmt: skip
    position, tangent, bevel_r = _breathing_reference(entry_p, direction, bevel, segments, amplitude, omega, width, t0)
    assert ours.status == nj.Status.ok
    np.testing.assert_allclose(ours.real[:3], position, atol=1e-8)
    np.testing.assert_allclose(ours.real[3:6], tangent, atol=1e-8)
    np.testing.assert_allclose(ours.real[6:9], bevel_r, atol=1e-8)
    # The reference is not a trivial one: the tissue moved the tip.
    assert abs(position[2] - 0.0) > 0.1


def test_breathing_is_a_shear_with_unit_determinant():
    psi = nj.Breathing(1.5, np.pi / 2, 10.0)
    points = jnp.asarray(np.random.default_rng(0).normal(scale=6.0, size=(20, 3)))
    dets = jax.vmap(lambda p: nj.determinant(psi, p, 1.3))(points)
    np.testing.assert_allclose(dets, 1.0, atol=1e-14)
    np.testing.assert_allclose(psi(jnp.array([0.0, 0.0, 0.0]), 2.0), [0.0, 0.0, 1.5], atol=1e-14)


@pytest.mark.slow
def test_insertion_length_across_pauses_is_what_was_pushed():
    """Still tissue: L is v times the time spent inserting, pauses excluded, to rounding (the
    trapezoid rule is exact when each piece's two ends move under its own segment)."""
    needle = nj.spatial.Needle(KAPPA, 1.0, rotation_time=1.0)
    ctrl = needle.with_pauses(nj.spatial.controls([(0.0, 0.0, 3.0), (jnp.pi, 0.2, 2.0)]), where=[False, True])
    entry = nj.spatial.entry_state(jnp.zeros(3), jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    path = eqx.filter_jit(nj.simulate_path)(nj.Identity(), needle, ctrl, entry, solver=nj.FixedStep(8))
    assert float(path.t[-1]) == pytest.approx(6.0)  # 3 s, a 1 s pause for the half turn, 2 s
    assert float(nj.insertion_length(nj.Identity(), needle, path, path.t[-1])) == pytest.approx(5.0, rel=1e-12)
    planar = nj.Needle(KAPPA, 1.0)
    path2 = eqx.filter_jit(nj.simulate_path)(
        nj.Identity(), planar, nj.controls([(1, 3.0), (0, 1.0), (-1, 2.0)]), jnp.zeros(3), solver=nj.FixedStep(8)
    )
    assert float(nj.insertion_length(nj.Identity(), planar, path2, path2.t[-1])) == pytest.approx(5.0, rel=1e-12)


def test_reverse_mode_equals_forward_mode():
    """Reverse mode through the 3D rate (its optimization barriers included) equals forward
    mode, with respect to the state and the map's parameters (one rate: rollouts are scans
    of it, which JAX differentiates the same way in 2D)."""
    ctrl = jax.tree.map(lambda c: c[0], nj.spatial.controls([(0.7, 0.5, 1.0)]))
    q = nj.spatial.entry_state(jnp.array([-3.0, 1.0, 0.5]), jnp.array([1.0, 0.1, 0.2]), jnp.array([0.0, 0.3, 1.0]))
    weights = jnp.arange(1.0, 10.0)

    def weighted(q, amplitude):
        rate, det = nj.spatial.Needle(KAPPA, 1.0).rate(nj.Breathing(amplitude, jnp.pi / 2, 10.0), ctrl, q, 0.7)
        return weights @ rate + det

    reverse = jax.jit(jax.grad(weighted, argnums=(0, 1)))(q, 1.5)
    forward = jax.jit(jax.jacfwd(weighted, argnums=(0, 1)))(q, 1.5)
    for r, f in zip(reverse, forward, strict=True):
        np.testing.assert_allclose(r, f, rtol=1e-12, atol=1e-14)
    assert abs(float(reverse[1])) > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize(
    "psi",
    [nj.Breathing(1.5, 1.3, 8.0), TwistedBulge(), Rigid(), lambda p, t: p + 0.2 * jnp.sin(p[::-1] + t)],
    ids=["breathing", "twisted_bulge", "rigid", "function"],
)
def test_every_layout_of_the_rate_gives_its_numbers(psi):
    """The rate laid out for a few states (the planner's: one nested derivative, one stacked
    grid) and plain (no barriers) gives the default layout's numbers, spin and duty included,
    alone and vmapped over states; `position_rate` its first three, in a pause too."""
    rng = np.random.default_rng(3)
    states = []
    for _ in range(5):
        tangent = _unit(rng.normal(size=3))
        bevel = _unit(np.cross(tangent, rng.normal(size=3)))
        states.append(np.concatenate([rng.normal(size=3) * 2, tangent, bevel]))
    states = jnp.asarray(np.array(states))

    def rates():  # new functions for each layout (traced under it): jit's cache does not know it
        def rate(c, q, t):
            return NEEDLE.rate(psi, c, q, t)

        return jax.jit(jax.vmap(rate, in_axes=(None, 0, None))), jax.jit(rate)

    # The control and time as arguments: one compilation for each layout and kind of control
    # (with a duty or without), not one for each value.
    (rate, _), (few, few_one), (plain, plain_one) = rates(), rates(), rates()
    position = jax.jit(jax.vmap(lambda c, q, t: NEEDLE.position_rate(psi, c, q, t), in_axes=(None, 0, None)))
    for spin, duty in ((0.0, None), (0.4, None), (0.0, 0.3)):
        control = nj.spatial.Controls(
            jnp.asarray(0.0),
            jnp.asarray(spin),
            jnp.asarray(2.0),
            jnp.asarray(1.0),
            None if duty is None else jnp.asarray(duty),
        )
        for t in (jnp.asarray(0.0), jnp.asarray(0.7)):
            expected = rate(control, states, t)
            for kind, batched, alone in (("few", few, few_one), ("plain", plain, plain_one)):
                with laid_out(kind):
                    fused, one = batched(control, states, t), alone(control, states[0], t)[0]
                np.testing.assert_allclose(np.asarray(fused[0]), np.asarray(expected[0]), rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(np.asarray(fused[1]), np.asarray(expected[1]), rtol=1e-12, atol=1e-14)
                np.testing.assert_allclose(np.asarray(one), np.asarray(expected[0][0]), rtol=1e-12, atol=1e-12)
            # The position's rate alone (the trajectory's jets, from J only) is the rate's first three.
            np.testing.assert_allclose(
                np.asarray(position(control, states, t)), np.asarray(expected[0][:, :3]), rtol=1e-14, atol=1e-14
            )
    pause = nj.spatial.Controls(*(jnp.asarray(v) for v in (0.0, 0.0, 2.0, 0.0)))
    np.testing.assert_array_equal(np.asarray(NEEDLE.position_rate(psi, pause, states[0], 0.3)), np.zeros(3))


def test_the_planar_needle_s_rate_is_the_same_in_every_layout():
    """The planar rate laid out for a few states (the heading's cosine and sine left to XLA,
    not given a kernel of their own) or plain gives the default's numbers, alone and jitted
    over states."""
    needle, psi = nj.Needle(KAPPA, SPEED), nj.PeriodicStretch(0.2, 0.5)
    control = nj.Controls(jnp.asarray(-1.0), jnp.asarray(2.0))
    q = jnp.array([1.0, 2.0, 0.4])
    states = jnp.stack([q, q + jnp.array([0.5, -1.0, 2.0]), -q])
    rate = jax.jit(jax.vmap(lambda q_: needle.rate(psi, control, q_, 0.3)))(states)
    for kind in ("few", "plain"):
        with laid_out(kind):
            one = needle.rate(psi, control, q, 0.3)
            laid = jax.jit(jax.vmap(lambda q_: needle.rate(psi, control, q_, 0.3)))(states)
        for a, b in zip(one, needle.rate(psi, control, q, 0.3), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(laid, rate, strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14, atol=1e-15)
