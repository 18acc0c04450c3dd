"""Aiming by least squares (docs/optimizer.md): closed-form aims in 2D and 3D reached to
1e-6 cm by Levenberg–Marquardt on the defaults, a 3D aim in breathing tissue replayed by the
adaptive solver, the 3D free values' maps, and the optimizer names refused."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import needlejax as nj
from needlejax._errors import InputError
from needlejax._optimize import REACHED, TOLERANCE

CURVATURE = 0.05
ANGLES = (-1.2, 1.2)


def minor_arc(target):
    """Identity tissue, one bevel +1 arc from the origin: the entry angle and duration that
    reach `target` on the minor arc, θ = atan2(T) − arcsin(κ|T|/2), 2·arcsin(κ|T|/2)/κ."""
    half = math.asin(CURVATURE * math.hypot(*target) / 2)
    return math.atan2(target[1], target[0]) - half, 2 * half / CURVATURE


# Both sides of the entry's axis, near and far; each answer at least 0.1 rad inside ANGLES,
# and the major arc's angle (θ + 2·half − π) outside them.
TARGETS = [(10.0, 5.0), (15.0, -3.0), (6.0, 8.0), (3.0, 0.5), (25.0, 10.0), (12.0, -9.0), (30.0, 2.0)]


def test_the_test_targets_have_one_answer_well_inside_the_range():
    for target in TARGETS:
        angle, duration = minor_arc(target)
        assert ANGLES[0] + 0.1 <= angle <= ANGLES[1] - 0.1, target
        major = angle + CURVATURE * duration - math.pi
        assert not ANGLES[0] <= major <= ANGLES[1], target


@pytest.mark.slow
@pytest.mark.parametrize("optimizer", [None, "gauss_newton"])
def test_closed_form_aims_in_2d_are_hit_to_a_micrometre_on_the_defaults(optimizer):
    needle = nj.Needle(CURVATURE, 1.0)
    base = nj.Insertion(jnp.zeros(3), jnp.asarray(0.0), nj.controls([(1, 10.0)]))
    freedom = nj.Freedom(entry_angle=True, durations=True, angle_range=ANGLES)
    options = {} if optimizer is None else {"optimizer": optimizer}
    for target in TARGETS:
        result = nj.aim(nj.Identity(), needle, base, jnp.asarray(target), freedom, **options)
        best = result.take(result.best())
        angle, duration = minor_arc(target)
        assert int(best.iterations) <= 50, target
        assert abs(float(best.insertion.entry[2]) - angle) < 1e-6, target
        assert abs(float(best.insertion.controls.duration[0]) - duration) < 1e-6, target
        # An independent replay: the adaptive solver, not the fast path the solver used.
        end = nj.simulate_endpoint(
            nj.Identity(), needle, best.insertion.controls, best.insertion.entry,
            solver=nj.Adaptive(rtol=1e-11, atol=1e-11),
        )  # fmt: skip
        assert float(jnp.linalg.norm(end.canonical[:2] - jnp.asarray(target))) < 1e-6, target


@pytest.mark.slow
def test_levenberg_marquardt_s_damping_falls_faster_than_optimistix_s_default():
    # The named solver lowers its damping after any step that achieves half the predicted
    # reduction (optimistix's own: 99 %), and reaches each target in fewer iterations.
    needle = nj.Needle(CURVATURE, 1.0)
    base = nj.Insertion(jnp.zeros(3), jnp.asarray(0.0), nj.controls([(1, 10.0)]))
    freedom = nj.Freedom(entry_angle=True, durations=True, angle_range=ANGLES)
    default = optx.LevenbergMarquardt(rtol=TOLERANCE, atol=TOLERANCE)
    counts = []
    for target in TARGETS:
        ours, theirs = (
            nj.aim(nj.Identity(), needle, base, jnp.asarray(target), freedom, starts=16, until="first", **options)
            for options in ({}, {"optimizer": default})
        )
        for result in (ours, theirs):
            assert float(result.take(result.best()).value) <= REACHED, target
        counts.append((int(ours.iterations[0]), int(theirs.iterations[0])))
    assert all(mine <= theirs for mine, theirs in counts), counts
    assert sum(mine for mine, _ in counts) < sum(theirs for _, theirs in counts) - len(TARGETS), counts


def test_least_squares_reports_its_iterations_and_stops_at_convergence():
    result = nj.optimize.least_squares(
        lambda z: jnp.stack([z[0] - 1.0, 10.0 * (z[1] - z[0] ** 2)]), jnp.zeros(2), steps=100
    )
    np.testing.assert_allclose(result.z, [1.0, 1.0], atol=1e-10)
    iterations = int(result.iterations)
    assert 2 <= iterations < 100 and bool(result.finite)
    assert np.all(np.isfinite(result.history[:iterations])) and np.all(np.isnan(result.history[iterations:]))
    assert float(result.history[0]) == pytest.approx(1.0)  # the start's sum of squares
    reverse = nj.optimize.least_squares(
        lambda z: jnp.stack([z[0] - 1.0, 10.0 * (z[1] - z[0] ** 2)]), jnp.zeros(2), steps=100, mode="reverse"
    )
    np.testing.assert_allclose(reverse.history, result.history, rtol=1e-12)


@pytest.mark.slow
def test_until_first_ends_every_start_with_the_first_on_the_target():
    needle = nj.Needle(CURVATURE, 1.0)
    base = nj.Insertion(jnp.zeros(3), jnp.asarray(0.0), nj.controls([(1, 10.0)]))
    freedom = nj.Freedom(entry_angle=True, durations=True, angle_range=ANGLES)
    target = jnp.asarray(TARGETS[4])
    each = nj.aim(nj.Identity(), needle, base, target, freedom, starts=16)
    first = nj.aim(nj.Identity(), needle, base, target, freedom, starts=16, until="first")
    own, together = np.asarray(each.iterations), np.asarray(first.iterations)
    reached = np.asarray(each.value) <= REACHED
    assert own.min() < own.max() and reached.any()  # the starts converge at their own pace
    # All stop at the first start's convergence on the target, which is the same start.
    assert np.all(together == own[reached].min())
    winner = int(np.argmin(np.where(reached, own, np.iinfo(own.dtype).max)))
    assert float(first.value[winner]) <= REACHED
    np.testing.assert_array_equal(np.asarray(first.history[winner]), np.asarray(each.history[winner]))
    best = first.take(first.best())
    angle, duration = minor_arc(TARGETS[4])
    assert abs(float(best.insertion.entry[2]) - angle) < 1e-6
    assert abs(float(best.insertion.controls.duration[0]) - duration) < 1e-6


# --- 3D ----------------------------------------------------------------------------------------

P0, D0, B0 = np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])


def circle_point(roll, length):
    """Identity tissue: a 3D arc from P0 along D0, its bevel rolled by `roll` from B0, after
    `length` cm, in the plane of the direction and the rolled bevel."""
    n = math.cos(roll) * B0 + math.sin(roll) * np.cross(D0, B0)
    return P0 + math.sin(CURVATURE * length) / CURVATURE * D0 + (1 - math.cos(CURVATURE * length)) / CURVATURE * n


@pytest.mark.slow
def test_a_3d_aim_finds_the_roll_and_the_duration_of_the_circle():
    needle = nj.spatial.Needle(CURVATURE, 1.0)
    base = nj.Insertion(nj.spatial.entry_state(P0, D0, B0), jnp.asarray(0.0), nj.spatial.controls([(0.0, 0.0, 10.0)]))
    freedom = nj.Freedom(entry_roll=True, durations=True)
    for roll, length in [(0.7, 12.0), (-2.0, 20.0), (2.9, 8.0)]:
        result = nj.aim(nj.Identity(), needle, base, jnp.asarray(circle_point(roll, length)), freedom, starts=16)
        best = result.take(result.best())
        found = float(best.insertion.controls.roll[0])
        assert abs(math.remainder(found - roll, 2 * math.pi)) < 1e-6
        assert abs(float(best.insertion.controls.duration[0]) - length) < 1e-6
        assert int(best.iterations) <= 50


def breathing_aim():
    psi = nj.Breathing(1.5, math.pi / 2, 10.0)
    needle = nj.spatial.Needle(0.0468, 1.0, rotation_time=0.5)
    controls = needle.with_pauses(nj.spatial.controls([(0.0, 0.0, 6.0), (1.5, 0.0, 6.0)]), where=[False, True])
    base = nj.Insertion(nj.spatial.entry_state([-8.0, 0.0, 0.0], [1.0, 0.0, 0.2], [0.0, 0.0, 1.0]), 0.0, controls)
    freedom = nj.Freedom(entry_direction=True, rolls=True, durations=True, direction_cone=0.5)
    return psi, needle, base, freedom


@pytest.mark.slow
def test_a_3d_aim_in_breathing_tissue_replays_onto_the_target():
    psi, needle, base, freedom = breathing_aim()
    target = np.array([3.0, 1.0, 2.5])
    result = nj.aim(psi, needle, base, jnp.asarray(target), freedom, starts=8)
    insertion = result.take(result.best()).insertion
    direction = np.asarray(insertion.entry[3:6])
    assert math.acos(np.clip(direction @ np.asarray(base.entry[3:6]), -1, 1)) < 0.5  # inside the cone
    # The pause before the rolled segment is the roll's: rotation_time·|φ|/π.
    roll, pause = float(insertion.controls.roll[2]), float(insertion.controls.duration[1])
    assert abs(pause - 0.5 * abs(roll) / math.pi) < 1e-12
    # Replayed independently: the adaptive solver, from the returned entry and controls.
    end = nj.simulate_endpoint(
        psi, needle, insertion.controls, insertion.entry, insertion.entry_time, solver=nj.Adaptive(rtol=1e-10, atol=1e-10)
    )  # fmt: skip
    assert int(end.status) == nj.Status.ok
    assert np.linalg.norm(np.asarray(end.canonical[:3]) - target) < 1e-5


@pytest.mark.slow
def test_3d_residual_jacobians_agree_in_forward_and_reverse_mode_and_with_differences():
    psi, needle, base, freedom = breathing_aim()
    objective = nj.Objective(jnp.array([3.0, 1.0, 2.5]))
    z0 = jax.tree.map(lambda leaf: leaf + 0.1, freedom.unconstrained(base))
    flat, unravel = jax.flatten_util.ravel_pytree(z0)

    def residuals(w):
        insertion = freedom.apply(unravel(w), base, needle)
        path = nj.simulate_path(psi, needle, insertion.controls, insertion.entry, insertion.entry_time)
        return objective.residuals(path)

    forward, reverse = jax.jit(jax.jacfwd(residuals))(flat), jax.jit(jax.jacrev(residuals))(flat)
    np.testing.assert_allclose(forward, reverse, rtol=1e-10, atol=1e-10)
    f, h = jax.jit(residuals), 1e-5
    for i in range(flat.shape[0]):
        step = jnp.zeros_like(flat).at[i].set(h)
        central = (8 * (f(flat + step) - f(flat - step)) - (f(flat + 2 * step) - f(flat - 2 * step))) / (12 * h)
        np.testing.assert_allclose(forward[:, i], central, rtol=1e-6, atol=1e-7)


@pytest.mark.slow
def test_3d_free_values_stay_in_their_ranges_and_come_back():
    _, needle, base, freedom = breathing_aim()
    z = freedom.draw(jax.random.key(0), base, 64)
    z = jax.tree.map(lambda leaf: 40.0 * leaf, z)  # far out
    moved = jax.vmap(lambda w: freedom.apply(w, base, needle))(z)
    direction, bevel = np.asarray(moved.entry[:, 3:6]), np.asarray(moved.entry[:, 6:9])
    start, start_bevel = np.asarray(base.entry[3:6]), np.asarray(base.entry[6:9])
    start = start / np.linalg.norm(start)
    np.testing.assert_allclose(np.linalg.norm(direction, axis=1), 1.0, rtol=1e-12)
    assert np.all(np.arccos(np.clip(direction @ start, -1, 1)) < 0.5)
    # The smallest rotation keeps the bevel's angle to the direction and its length.
    np.testing.assert_allclose(np.sum(direction * bevel, axis=1), start @ start_bevel, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(bevel, axis=1), np.linalg.norm(start_bevel), rtol=1e-12)
    pause = np.asarray(moved.controls.duration[:, 1])
    np.testing.assert_allclose(pause, 0.5 * np.abs(np.asarray(moved.controls.roll[:, 2])) / math.pi, rtol=1e-12)
    back = freedom.apply(freedom.unconstrained(base), base, needle)
    np.testing.assert_allclose(back.entry, base.entry, atol=1e-12)
    np.testing.assert_allclose(back.controls.duration, base.controls.duration, rtol=1e-9)


def test_a_planar_needle_refuses_the_3d_free_values():
    base = nj.Insertion(jnp.zeros(3), jnp.asarray(0.0), nj.controls([(1, 10.0)]))
    for name, flag in (
        ("entry.direction", "entry_direction"),
        ("entry.roll", "entry_roll"),
        ("insertion.rolls", "rolls"),
    ):
        with pytest.raises(ValueError, match=rf"{name} move a 3D entry .* base.entry has shape \(3,\)"):
            nj.Freedom(**{flag: True}).unconstrained(base)
    with pytest.raises(InputError, match="direction_cone"):
        nj.Freedom(entry_direction=True, direction_cone=2.0)


def test_freedom_is_typed_and_a_scenario_list_keeps_its_order():
    with pytest.raises(InputError, match="at least one free value"):
        nj.Freedom()
    with pytest.raises(InputError, match="Freedom.durations"):
        nj.Freedom(durations="yes")
    with pytest.raises(InputError, match="Freedom.names"):
        nj.Freedom.from_names(["entry.angle", "entry.angle"])
    with pytest.raises(InputError, match="Freedom.names"):
        nj.Freedom.from_names(["entry.heading"])
    typed = nj.Freedom(rolls=True, entry_direction=True, durations=True)
    listed = nj.Freedom.from_names(["entry.direction", "insertion.rolls", "insertion.durations"])
    assert typed.names == ("insertion.durations", "entry.direction", "insertion.rolls")
    assert listed.names == ("entry.direction", "insertion.rolls", "insertion.durations")
    # The same values free: the same unconstrained coordinates; only the draws' keys differ.
    base = nj.Insertion(jnp.array([0.0, 0.0, 0.0, 0, 0, 1.0, 1.0, 0, 0]), jnp.asarray(0.0),
                        nj.spatial.controls([(0.0, 0.0, 2.0), (1.0, 0.0, 3.0)]))  # fmt: skip
    assert jax.tree.structure(typed.unconstrained(base)) == jax.tree.structure(listed.unconstrained(base))


def test_optimizer_names_and_their_settings_are_checked():
    args = (nj.Identity(), nj.Needle(CURVATURE, 1.0), nj.Insertion(jnp.zeros(3), 0.0, nj.controls([(1, 10.0)])))
    freedom = nj.Freedom(entry_angle=True)
    objective = nj.Objective(jnp.array([10.0, 2.0]))
    with pytest.raises(InputError, match="optimizer"):
        nj.optimize_insertion(*args, objective, freedom, optimizer="newton")
    with pytest.raises(InputError, match="learning_rate"):
        nj.optimize_insertion(*args, objective, freedom, optimizer="levenberg_marquardt", learning_rate=0.1)
    with pytest.raises(InputError, match="residuals"):
        nj.optimize_insertion(*args, lambda path: jnp.sum(path.position[-1]), freedom, optimizer="gauss_newton")
    with pytest.raises(InputError, match="until"):
        nj.optimize_insertion(*args, objective, freedom, until="sometimes")
    with pytest.raises(InputError, match="until.*gradient optimizer"):
        nj.optimize_insertion(*args, objective, freedom, optimizer="adam", until="first")


@pytest.mark.slow
def test_an_objective_s_residuals_square_to_its_loss():
    space = nj.workspace([0, 0, 16, 5], [[[6.0, 3.0], [9.0, 3.0], [9.0, 6.0], [6.0, 6.0]]], [[13, 3], [15, 3], [15, 5]])
    bounds = jnp.array([-1.0, -1.0, 12.0, 5.0])  # the path leaves these
    objective = nj.Objective(jnp.array([14.0, 4.0]), obstacles=space.obstacles, bounds=bounds, margin=1.5)
    path = nj.simulate_path(
        nj.Identity(), nj.Needle(0.06, 1.0), nj.controls([(1, 6.0), (-1, 7.0)]), jnp.array([0.1, -0.2, 0.35])
    )
    residuals = objective.residuals(path)
    assert float(jnp.sum(residuals[2:] ** 2)) > 0  # the penalties are active here
    assert float(jnp.sum(residuals**2)) == pytest.approx(float(objective(path)), rel=1e-12)
