"""Robust plan selection (docs/uncertainty.md, "Robust choices"): the earliest goal nodes in
order, every branch judged on the same draws, the most probable chosen (ties: the earliest),
and a gain that holds on fresh draws; through `plan` on 2D and 3D scenarios."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from command import run

import needlejax as nj
from needlejax import scenario

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = 2000


@pytest.fixture(scope="module")
def grazing():
    """The thesis's narrow passage planned with goal "along" until the tree is exhausted:
    its earliest plan passes close by a wall, which about one sampled needle in seven hits."""
    case = scenario.load(ROOT / "scenarios" / "robust_narrow_passage.toml")
    problem = case.planning_problem()
    return case, problem, nj.plan(problem, config=case.planner_config())


def _estimate(case, problem, planned, seed):
    """A branch's P(success), on the draws of `seed`, computed apart from the choice."""
    return nj.p_success(
        problem.tissue, problem.needle, planned.controls_used(problem.needle), problem.entry, problem.entry_time,
        problem.workspace, case.noise(), goal="along", samples=SAMPLES, seed=seed,
    )  # fmt: skip


@pytest.mark.slow
def test_goal_candidates_are_the_earliest_goal_nodes_in_order(grazing):
    _, _, planned = grazing
    tree = planned.tree
    count = int(tree.count)
    goals = [i for i in range(count) if bool(tree.goal[i])]
    expected = sorted(goals, key=lambda i: (float(tree.time[i]), i))
    assert list(nj.planning.goal_candidates(tree, 100)) == expected and len(expected) >= 16
    assert list(nj.planning.goal_candidates(tree, 1)) == [int(tree.best)]


@pytest.mark.slow
def test_the_most_probable_branch_is_chosen_and_its_gain_holds_on_fresh_draws(grazing):
    case, problem, planned = grazing
    choice = nj.robust_plan(planned, problem, case.noise(), goal="along", samples=SAMPLES, seed=0)
    assert list(choice.nodes) == list(nj.planning.goal_candidates(planned.tree))
    assert choice.chosen == int(np.argmax(choice.p_success)) and choice.estimate.p_success == choice.p_success.max()
    assert int(choice.plan.tree.best) == choice.nodes[choice.chosen]
    assert float(choice.plan.reach_time) == float(planned.tree.time[choice.nodes[choice.chosen]])
    # Each candidate judged alone: its padding (rows and steps, to share one compilation)
    # changes no outcome, and the earliest plan is candidate 0.
    chosen, earliest = (_estimate(case, problem, p, seed=0) for p in (choice.plan, planned))
    np.testing.assert_array_equal(chosen.outcome, choice.estimate.outcome)
    assert choice.p_success[0] == earliest.p_success < choice.p_success.max()
    assert chosen.failures["obstacle"] < earliest.failures["obstacle"] / 2  # it keeps off the wall
    # On draws the choice never saw, the chosen branch is at least as likely to succeed.
    assert _estimate(case, problem, choice.plan, seed=1).p_success >= _estimate(case, problem, planned, 1).p_success


@pytest.mark.filterwarnings("ignore::needlejax.uncertainty.NoiselessWarning")  # zero noise on purpose
@pytest.mark.slow
def test_without_noise_every_candidate_succeeds_and_the_earliest_is_kept(grazing):
    _, problem, planned = grazing
    choice = nj.robust_plan(planned, problem, nj.Noise(), goal="along", samples=64)
    assert np.all(choice.p_success == 1.0) and choice.chosen == 0
    assert choice.plan.segments() == planned.segments()


@pytest.mark.slow
def test_robust_plan_refuses_what_it_cannot_choose_from():
    case = scenario.load(ROOT / "scenarios" / "plan_two_obstacles_blocked.toml")
    problem = case.planning_problem()
    planned = nj.plan(problem, config=dataclasses.replace(case.planner_config(), iterations=20))
    assert not bool(planned.found)
    with pytest.raises(nj.InputError, match="reached the target"):
        nj.robust_plan(planned, problem, nj.Noise())
    with pytest.raises(nj.InputError, match="candidates"):
        nj.planning.goal_candidates(planned.tree, 0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["robust_narrow_passage", "robust_lung"])
def test_plan_with_uncertainty_returns_the_robust_choice(name, tmp_path):
    path = ROOT / "scenarios" / f"{name}.toml"
    changes = ["--set", f"uncertainty.samples={SAMPLES}"]
    result = run("plan", path, *changes, "--json")
    assert result.returncode == 0, result.stderr
    output = json.loads(result.stdout)
    assert output["status"] == "found" and output["verified"]
    assert 2 <= output["candidates_evaluated"] <= 16
    lo, hi = output["ci"]
    assert lo <= output["p_success"] <= hi and output["p_success"] > 0.5
    # Without [uncertainty], the plan's JSON is what it always was.
    plain = tmp_path / f"{name}.toml"
    plain.write_text(path.read_text().split("\n[uncertainty]")[0])
    result = run("plan", plain, "--json")
    assert result.returncode == 0, result.stderr
    output = json.loads(result.stdout)
    assert output["status"] == "found"
    assert not {"p_success", "ci", "candidates_evaluated"} & set(output)


@pytest.mark.parametrize("value", ["0", "1.5", "true"])
def test_plan_exits_2_on_bad_candidates(value):
    result = run(
        "plan", ROOT / "scenarios" / "robust_single_obstacle.toml", "--set", f"uncertainty.candidates={value}", "--json"
    )
    assert result.returncode == 2 and "uncertainty.candidates" in json.loads(result.stdout)["error"]
