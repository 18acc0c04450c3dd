"""Duty cycling (docs/model.md and docs/model3d.md, "Duty cycling"): a segment of duty `u`
follows an arc of curvature κ(1 − u), in 2D and 3D; its gradient is a duration's kind; the
planner's duty-cycled children (trees against the Python references: tests/test_rrt.py and
tests/test_spatial_planner.py; the shipped scenario: tests/test_cli.py)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planners import ROOT, Problem, check_plan_independently

import needlejax as nj
from needlejax import runs, scenario

KAPPA = 0.0468
TIGHT = nj.Adaptive(rtol=1e-12, atol=1e-12)


def _arc(start, tangent, normal, curvature, length):
    """The end of an arc of `curvature` from `start` along `tangent`, turning to `normal`."""
    if curvature == 0:
        return start + length * tangent
    angle = curvature * length
    return start + (math.sin(angle) * tangent + (1 - math.cos(angle)) * normal) / curvature


@pytest.mark.parametrize("duty", [0.25, 0.5, 1.0])
@pytest.mark.parametrize("bevel", [1.0, -1.0])
def test_a_planar_duty_cycled_segment_is_an_arc_of_curvature_kappa_times_one_minus_duty(bevel, duty):
    theta, length = 0.3, 12.0
    controls = nj.controls([(bevel, length, duty)])
    end = nj.simulate_endpoint(
        nj.Identity(), nj.Needle(KAPPA, 1.0), controls, jnp.array([1.0, 2.0, theta]), solver=TIGHT
    )
    tangent, normal = (
        np.array([math.cos(theta), math.sin(theta)]),
        bevel * np.array([-math.sin(theta), math.cos(theta)]),
    )
    curvature = KAPPA * (1 - duty)
    np.testing.assert_allclose(
        end.canonical[:2], _arc(np.array([1.0, 2.0]), tangent, normal, curvature, length), atol=1e-9
    )
    assert float(end.canonical[2]) == pytest.approx(theta + bevel * curvature * length, abs=1e-12)


@pytest.mark.parametrize("duty", [0.25, 0.5, 1.0])
def test_a_3d_duty_cycled_segment_is_an_arc_of_curvature_kappa_times_one_minus_duty(duty):
    """Rolled by 0.7 rad first: the arc lies in the plane of the tangent and the rolled bevel."""
    tangent, bevel, roll, length = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 0.7, 12.0
    controls = nj.spatial.controls([(roll, 0.0, length, duty)])
    entry = nj.spatial.entry_state([1.0, 2.0, 3.0], tangent, bevel)
    end = nj.simulate_endpoint(nj.Identity(), nj.spatial.Needle(KAPPA, 1.0), controls, entry, solver=TIGHT)
    normal = math.cos(roll) * bevel + math.sin(roll) * np.cross(tangent, bevel)
    expected = _arc(np.array([1.0, 2.0, 3.0]), tangent, normal, KAPPA * (1 - duty), length)
    np.testing.assert_allclose(end.canonical[:3], expected, atol=1e-9)


def _central(f, x, h=1e-5):
    return (f(x + h) - f(x - h)) / (2 * h)


@pytest.mark.slow
@pytest.mark.parametrize("dimension", [2, pytest.param(3, marks=pytest.mark.slow)])  # 3D: 10 s of compiling
def test_the_gradient_with_respect_to_a_duty_matches_central_differences(dimension):
    """Two segments in moving tissue, the second's duty varied: reverse and forward mode
    against central differences of the same (fixed-step) rollout."""
    solver = nj.FixedStep(64)
    if dimension == 2:
        psi, needle, entry = (
            nj.PeriodicStretch(amplitude=0.2, omega=0.5),
            nj.Needle(KAPPA, 1.0),
            jnp.array([0.0, 0.0, 0.3]),
        )

        def controls(duty):
            return nj.controls([(1.0, 5.0, 0.0), (-1.0, 6.0, duty)])
    else:
        psi, needle = nj.Breathing(amplitude=1.5, omega=math.pi / 2, width=10.0), nj.spatial.Needle(KAPPA, 1.0)
        entry = nj.spatial.entry_state([-8.0, 0.0, 0.0], [1.0, 0.0, 0.2], [0.0, 0.0, 1.0])

        def controls(duty):
            return nj.spatial.controls([(0.0, 0.0, 5.0, 0.0), (1.2, 0.0, 6.0, duty)])

    @jax.jit
    def final(duty):
        end = nj.simulate_endpoint(psi, needle, controls(duty), entry, 0.5, solver=solver)
        return end.real[:dimension]

    duty = jnp.asarray(0.4)
    reverse = jax.jacrev(final)(duty)
    forward = jax.jacfwd(final)(duty)
    np.testing.assert_allclose(reverse, _central(final, duty), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(forward, reverse, rtol=1e-10, atol=1e-12)
    assert np.linalg.norm(reverse) > 0.1  # the duty moves the tip: a real test


def test_duties_outside_0_1_and_a_spinning_duty_are_refused_by_name():
    entry = jnp.array([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="controls.duty"):
        nj.simulate_endpoint(nj.Identity(), nj.Needle(KAPPA, 1.0), nj.controls([(1.0, 4.0, 1.5)]), entry)
    entry3 = nj.spatial.entry_state([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    spinning = nj.spatial.controls([(0.0, 0.5, 4.0, 0.5)])
    with pytest.raises(ValueError, match="controls.duty.*spin"):
        nj.simulate_endpoint(nj.Identity(), nj.spatial.Needle(KAPPA, 1.0), spinning, entry3)
    for duties in ((), (0.0, 0.0), (0.0, 1.5), [0.0, "a"]):
        with pytest.raises(ValueError, match="PlannerConfig.duties"):
            nj.PlannerConfig(duties=duties)
    assert nj.PlannerConfig(duties=[0.0, 1]).duties == (0.0, 1.0)  # a list is taken, as floats


@pytest.mark.slow
def test_a_planar_duty_cycled_plan_is_checked_independently_and_lists_its_duties():
    """The single-obstacle case with straight children: the plan is re-simulated and checked
    by shapely (tests/planners.py), and its JSON gives one duty per `controls` row."""
    path = ROOT / "scenarios" / "plan_single_obstacle.toml"
    changes = {"iterations": 1200, "duties": [0.0, 1.0], "goal": "along"}
    problem = Problem.from_scenario(path, **changes)
    plan = problem.plan()
    assert bool(plan.found) and 1.0 in np.asarray(plan.duty)[: int(plan.count)]
    check_plan_independently(problem, plan)
    values = ["planner.iterations=1200", "planner.duties=[0.0, 1.0]", 'planner.goal="along"']
    result = runs.plan_scenario(scenario.load(path, values)).result
    assert result["status"] == "found" and result["verified"] is True
    assert len(result["duties"]) == len(result["controls"]) and 1.0 in result["duties"]
    # Without duty cycling the JSON has no duties (docs/cli.md).
    assert "duties" not in runs.plan_scenario(scenario.load(path)).result


@pytest.mark.slow
def test_the_optimizer_chooses_a_duty_from_the_circle_through_the_target():
    """Identity tissue, one segment from the origin along +x: the circle through (10, 1)
    tangent there has radius 50.5 cm, so with κ = 0.05 the duty is 1 − 1/(50.5·0.05)."""
    base = nj.Insertion(entry=jnp.zeros(3), entry_time=jnp.asarray(0.0), controls=nj.controls([(1, 10.0, 0.3)]))
    freedom = nj.Freedom(duties=True, durations=True)
    result = nj.aim(nj.Identity(), nj.Needle(0.05, 1.0), base, jnp.array([10.0, 1.0]), freedom, starts=4)
    best = result.take(result.best())
    radius = (10.0**2 + 1.0**2) / 2.0
    assert float(best.insertion.controls.duty[0]) == pytest.approx(1 - 1 / (radius * 0.05), abs=1e-6)
    assert float(best.insertion.controls.duration[0]) == pytest.approx(radius * math.asin(10.0 / radius), abs=1e-5)
