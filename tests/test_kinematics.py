"""Invariants 1, 2 and 4 of model.md on many random states, and the motion model against an
independent NumPy implementation with hand-derived Jacobians."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from maps import ALL, breathing_bulge

import needlejax as nj

NEEDLE = nj.Needle(curvature=0.0468, speed=3.0)


def random_states(n=400, seed=0):
    rng = np.random.default_rng(seed)
    q = np.column_stack([rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), rng.uniform(-np.pi, np.pi, n)])
    return jnp.asarray(q), jnp.asarray(rng.uniform(0, 8, n)), jnp.asarray(rng.choice([-1.0, 1.0], n))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(ALL))
def test_relative_speed_is_v(name):
    """Invariant 1: |J ṗ_c| = v at every state."""
    psi = ALL[name]
    q, t, s = random_states()
    speed = jax.vmap(lambda q_, t_, s_: nj.planar.relative_speed(psi, NEEDLE, s_, q_, t_))(q, t, s)
    np.testing.assert_allclose(speed, NEEDLE.speed, rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(ALL))
def test_relative_turn_rate_is_kappa_v(name):
    """Invariant 2: θ̇_r − g·(∂J/∂t w_c) = κ v s, with θ̇_r the true derivative of ψ̄."""
    psi = ALL[name]
    q, t, s = random_states(seed=1)
    theta_r_rate = jax.vmap(lambda q_, t_, s_: nj.planar.real_rate(psi, NEEDLE, s_, q_, t_)[2])(q, t, s)
    tissue = jax.vmap(lambda q_, t_: nj.planar.tissue_turn_rate(psi, q_, t_))(q, t)
    np.testing.assert_allclose(theta_r_rate - tissue, NEEDLE.curvature * NEEDLE.speed * s, rtol=1e-10, atol=1e-12)


def test_identity_is_webster_unicycle():
    """Invariant 4: with the identity map, ṗ = v (cos θ, sin θ), θ̇ = κ v s."""
    q, t, s = random_states(seed=2)
    rate = jax.vmap(lambda q_, t_, s_: nj.planar.canonical_rate(nj.Identity(), NEEDLE, s_, q_, t_))(q, t, s)
    v, kappa = NEEDLE.speed, NEEDLE.curvature
    expected = np.column_stack([v * np.cos(q[:, 2]), v * np.sin(q[:, 2]), kappa * v * np.asarray(s)])
    np.testing.assert_allclose(rate, expected, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name", ["linear_stretch", "periodic_stretch", "scale"])
def test_rigid_needle_in_linear_map_keeps_canonical_angle(name):
    """Invariant 5 (rates): κ = 0 and a map linear in p give θ̇_c = 0."""
    q, t, s = random_states(seed=3)
    rigid = nj.Needle(curvature=0.0, speed=5.0)
    rate = jax.vmap(lambda q_, t_, s_: nj.planar.canonical_rate(ALL[name], rigid, s_, q_, t_))(q, t, s)
    np.testing.assert_allclose(rate[:, 2], 0.0, atol=1e-13)


# --- an independent implementation -------------------------------------------------------

A, B, W = 2.0, 1.5, 1.3  # breathing_bulge's defaults


def numpy_jacobians(x, y, t):
    """Hand-derived J, ∂J/∂x, ∂J/∂y for breathing_bulge."""
    s = np.sin(W * t)
    J = np.array([[1 + 0.2 * s, A * s * np.cos(y / 6) / 6], [B * s * np.cos(x / 5) / 5, 1.0]])
    dJ_dx = np.array([[0.0, 0.0], [-B * s * np.sin(x / 5) / 25, 0.0]])
    dJ_dy = np.array([[0.0, -A * s * np.sin(y / 6) / 36], [0.0, 0.0]])
    return J, dJ_dx, dJ_dy


def numpy_rate(q, t, kappa, v, bevel):
    """Thesis 3.13 and 3.24 in NumPy, with a linear solve for J⁻¹ as the thesis writes it."""
    x, y, theta = q
    J, dJ_dx, dJ_dy = numpy_jacobians(x, y, t)
    w_c = np.array([np.cos(theta), np.sin(theta)])
    w_r = J @ w_c
    theta_r = np.arctan2(w_r[1], w_r[0])
    p_dot = np.linalg.solve(J, v * np.array([np.cos(theta_r), np.sin(theta_r)]))
    grad_atan = np.array([-w_r[1], w_r[0]]) / (w_r @ w_r)
    u = np.array([-np.sin(theta), np.cos(theta)])
    k12 = grad_atan @ ((dJ_dx * p_dot[0] + dJ_dy * p_dot[1]) @ w_c)
    k3 = grad_atan @ (J @ u)
    return np.array([p_dot[0], p_dot[1], (kappa * v * bevel - k12) / k3])


@pytest.mark.slow
def test_canonical_rate_matches_numpy():
    psi = breathing_bulge()
    q, t, s = random_states(n=200, seed=4)
    ours = jax.vmap(lambda q_, t_, s_: nj.planar.canonical_rate(psi, NEEDLE, s_, q_, t_))(q, t, s)
    theirs = np.array(
        [numpy_rate(np.asarray(a), float(b), NEEDLE.curvature, NEEDLE.speed, float(c)) for a, b, c in zip(q, t, s)]
    )
    np.testing.assert_allclose(ours, theirs, rtol=1e-11, atol=1e-12)


def test_rollout_matches_scipy():
    from scipy.integrate import solve_ivp

    psi = breathing_bulge()
    entry = np.array([1.0, -2.0, 0.6])
    ctrl = nj.controls([(1, 3.0), (-1, 4.0)])
    ours = jax.jit(lambda: nj.simulate_endpoint(psi, NEEDLE, ctrl, jnp.asarray(entry), solver=nj.Adaptive()))()
    state, t = entry, 0.0
    for bevel, duration in [(1, 3.0), (-1, 4.0)]:
        sol = solve_ivp(
            lambda t_, q_, b=bevel: numpy_rate(q_, t_, NEEDLE.curvature, NEEDLE.speed, b),
            (t, t + duration), state, method="DOP853", rtol=1e-12, atol=1e-12,
        )  # fmt: skip
        state, t = sol.y[:, -1], t + duration
    assert ours.status == nj.Status.ok
    np.testing.assert_allclose(ours.canonical, state, rtol=1e-8, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-30, 30),
    y=st.floats(-30, 30),
    theta=st.floats(-np.pi, np.pi),
    t=st.floats(0, 20),
    bevel=st.sampled_from([-1.0, 1.0]),
)
def test_real_rate_formula(x, y, theta, t, bevel):
    """ṗ_r = ∂psi/∂t + J ṗ_c and θ̇_r = g·(∂J/∂t w_c) + κ v s (model.md), against real_rate."""
    ours, formula = np.asarray(_real_rate_and_formula(jnp.array([x, y, theta]), t, bevel))
    np.testing.assert_allclose(ours, formula, rtol=1e-10, atol=1e-10)


@jax.jit
def _real_rate_and_formula(q, t, bevel):
    psi = breathing_bulge()
    pdot = nj.planar.canonical_rate(psi, NEEDLE, bevel, q, t)
    jet = nj.jet(psi, q[:2], t)
    formula = jnp.concatenate(
        [
            jet.velocity + jet.jacobian @ pdot[:2],
            (nj.planar.tissue_turn_rate(psi, q, t) + NEEDLE.curvature * NEEDLE.speed * bevel)[None],
        ]
    )
    return jnp.stack([nj.planar.real_rate(psi, NEEDLE, bevel, q, t), formula])


def test_a_planar_trajectory_holds_its_controls_as_the_spatial_one_does():
    psi = nj.PeriodicStretch(0.2, 2.0)
    ctrl = nj.controls([(1, 1.0), (0, 0.5), (-1, 1.0)])
    trajectory = nj.simulate(psi, nj.Needle(0.05, 1.0), ctrl, jnp.zeros(3), solver=nj.FixedStep(4))
    assert isinstance(trajectory.control, nj.Controls)
    np.testing.assert_array_equal(trajectory.bevel, trajectory.control.bevel)
    np.testing.assert_array_equal(trajectory.control.bevel, [1, 1, 1, 1, 1, 0, 0, 0, 0, -1, -1, -1, -1])
    assert trajectory.control.inserting.tolist() == (np.asarray(trajectory.bevel) != 0).tolist()
