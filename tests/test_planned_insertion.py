"""Plan -> verify -> refine -> accept as a library call (`nj.plan_insertion`): candidate 0 plans
what `nj.plan` plans, the accepted insertion verifies and ends no farther from the target's
centre than the plan it came from, and with no candidate verified nothing is accepted."""

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import needlejax as nj
from needlejax import scenario

ROOT = Path(__file__).resolve().parent.parent


def _setup():
    loaded = scenario.load(ROOT / "scenarios" / "plan_single_obstacle.toml")
    problem, config = loaded.planning_problem(), loaded.planner_config()
    space = problem.workspace
    objective = nj.Objective(
        center=loaded.target_center(), obstacles=space.obstacles, bounds=space.bounds, margin=2 * problem.clearance
    )
    return problem, config, objective


@pytest.mark.slow
def test_the_accepted_insertion_verifies_and_is_no_farther_than_its_plan():
    problem, config, objective = _setup()
    draw = nj.Freedom(entry_angle=True, angle_range=(0.8, 1.3))
    candidates = nj.optimize.candidate_entries(problem, 3, draw=draw, seed=1)
    assert candidates.entry.shape == (3, 3) and jnp.array_equal(candidates.key[0], problem.key)
    refine = nj.Freedom(entry_angle=True, durations=True, angle_range=(0.8, 1.3))
    phases = []
    found = nj.plan_insertion(problem, objective, refine, candidates, config=config, steps=20, on_phase=phases.append)
    assert phases == ["plan", "verify", "refine"]
    assert found.insertion is not None and bool(found.check.ok) and found.verified[found.best]
    # The chosen plan is the verified one that reaches the target first.
    reach = np.where(found.verified, np.asarray(found.plans.reach_time), np.inf)
    assert found.best == int(np.argmin(reach))
    planned = nj.optimize.check_insertions(
        problem.tissue,
        problem.needle,
        nj.optimize.plan_insertions(problem.needle, found.plans, candidates),
        problem.workspace,
    )
    center = np.asarray(objective.center)
    before = np.linalg.norm(np.asarray(planned.final_canonical)[found.best, :2] - center)
    after = np.linalg.norm(np.asarray(found.check.final_canonical)[:2] - center)
    assert after < before if found.refined else after == pytest.approx(before, abs=0)
    # Candidate 0 is the problem itself: its tree is `nj.plan`'s.
    alone = nj.plan(problem, config=config)
    count = int(alone.tree.count)
    assert int(found.plans.tree.count[0]) == count
    np.testing.assert_array_equal(found.plans.tree.parent[0, :count], alone.tree.parent[:count])


@pytest.mark.slow
def test_with_no_candidate_verified_nothing_is_accepted():
    problem, config, objective = _setup()
    # A target the budget cannot reach: every tree stops short; the closest is reported.
    config = dataclasses.replace(config, iterations=3)
    found = nj.plan_insertion(problem, objective, nj.Freedom(durations=True), config=config, steps=5)
    assert found.insertion is None and not found.refined and found.descent is None
    assert not found.verified.any() and found.best == int(np.argmin(np.asarray(found.plans.tree.closest)))


def test_plan_insertion_refuses_what_it_cannot_use():
    problem, config, objective = _setup()
    with pytest.raises(nj.InputError, match="plan_insertion: refine"):
        nj.plan_insertion(problem, objective, ("entry.angle",))
    with pytest.raises(nj.InputError, match="plan_insertion: candidates"):
        nj.plan_insertion(problem, objective, nj.Freedom(entry_angle=True), candidates=[problem.entry])
    with pytest.raises(nj.InputError, match="candidate_entries: count"):
        nj.optimize.candidate_entries(problem, 0)
