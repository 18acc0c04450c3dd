"""The chance-constrained entry (docs/uncertainty.md, "Robust choices"): `optimize` with
`objective = "robust"` raises p̂ on fresh draws, which an independent NumPy Monte-Carlo
confirms; P̃ rises along the ascent, in 2D and 3D; the keys are checked by name."""

import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from command import run
from test_success import NOISE, OBSTACLE_BOX, SUCCESS, numpy_outcomes, numpy_polylines

import needlejax as nj
from needlejax import scenario

ROOT = Path(__file__).resolve().parent.parent
AIM = ROOT / "scenarios" / "robust_aim.toml"


def _independent(angle, controls, n=20_000, seed=11):
    """p̂ of a planar insertion of the robust-aim case by the test's own Monte-Carlo (its own
    draws, closed-form arcs in the scaled tissue, Liang–Barsky clipping)."""
    case = scenario.load(AIM)
    assert case.data["uncertainty"]["tissue_sd"] == NOISE["tissue_sd"]  # the Monte-Carlo's noise
    assert case.data["workspace"]["obstacles"][0][0] == list(OBSTACLE_BOX[0])
    bounds = np.asarray(case.data["workspace"]["bounds"])
    center, half = (np.asarray(case.data["target"][key]) for key in ("center", "half_size"))
    points = numpy_polylines(np.random.default_rng(seed), n, angle=angle, segments=[tuple(row) for row in controls])
    outcome = numpy_outcomes(points, "end", bounds, (center - half, center + half))
    return float(np.mean(outcome == SUCCESS))


@pytest.mark.slow
def test_robust_optimize_raises_p_success_on_fresh_draws_which_an_independent_estimate_confirms():
    result = run("optimize", AIM, "--set", "uncertainty.samples=4000", "--json")
    assert result.returncode == 0, result.stderr
    output = json.loads(result.stdout)
    assert output["status"] == "found" and output["verified"] and output["candidates_evaluated"] == 2
    n = 4000
    gain = output["p_success"] - output["nominal_p_success"]
    assert gain > 4 * math.sqrt(0.5 / n), output  # well beyond the two estimates' noise
    assert output["ci"][0] <= output["p_success"] <= output["ci"][1]
    # P̃ rose along the ascent (the history is P̃ per step), and the result is the highest met.
    history = output["objective"]
    assert history[-1] > history[0] and output["smooth_p_success"] >= max(history) - 1e-12
    # The nominal optimum, which the ascent started from: the aim's defaults, without it.
    nominal = json.loads(run("optimize", AIM, "--set", 'optimize.objective="nominal"', "--json").stdout)
    assert nominal["target_distance"] < 1e-6 and "p_success" not in nominal
    independent = [_independent(r["entry"]["angle"], r["controls"]) for r in (nominal, output)]
    m = 20_000
    for mine, theirs in zip((output["nominal_p_success"], output["p_success"]), independent, strict=True):
        assert abs(mine - theirs) <= 4 * math.sqrt(theirs * (1 - theirs) * (1 / n + 1 / m))
    assert independent[1] - independent[0] > 4 * math.sqrt(0.5 / m)


@pytest.mark.slow
def test_a_3d_robust_aim_raises_p_success_too():
    path = ROOT / "scenarios" / "optimize_aim3d.toml"
    changes = [
        "--set", 'optimize.objective="robust"', "--set", "uncertainty.direction_sd=0.03",
        "--set", "uncertainty.curvature_sd=0.1", "--set", "uncertainty.samples=2000",
        "--set", "optimize.robust_samples=200", "--set", "optimize.robust_steps=30",
    ]  # fmt: skip
    result = run("optimize", path, *changes, "--json")
    assert result.returncode == 0, result.stderr
    output = json.loads(result.stdout)
    assert output["status"] == "found" and output["verified"]
    assert output["objective"][-1] > output["objective"][0]
    assert output["p_success"] > output["nominal_p_success"]
    assert {"segments", "final"} <= set(output)  # the 3D form, which `simulate` replays


@pytest.mark.slow
def test_robust_plan_mode_starts_from_the_refined_plan():
    path = ROOT / "scenarios" / "robust_narrow_passage.toml"
    changes = [
        "--set", 'optimize.mode="plan"', "--set", 'optimize.objective="robust"', "--set", "optimize.starts=2",
        "--set", "uncertainty.samples=2000", "--set", "optimize.robust_samples=200",
        "--set", "optimize.robust_steps=20", "--set", 'optimize.free=["entry.angle"]',
    ]  # fmt: skip
    result = run("optimize", path, *changes, "--json")
    assert result.returncode == 0, result.stderr
    output = json.loads(result.stdout)
    assert output["mode"] == "plan" and output["status"] == "found"
    assert output["p_success"] >= output["nominal_p_success"] - 4 * math.sqrt(0.5 / 2000)
    assert output["smooth_p_success"] >= output["objective"][0]


@pytest.mark.parametrize(
    "change, key",
    [
        ('optimize.robust_optimizer="levenberg_marquardt"', "optimize.robust_optimizer"),
        ("optimize.robust_steps=0", "optimize.robust_steps"),
        ("optimize.robust_samples=1.5", "optimize.robust_samples"),
        ("optimize.robust_learning_rate=-1", "optimize.robust_learning_rate"),
        ('optimize.objective="likely"', "optimize.objective"),
    ],
)
def test_bad_robust_keys_exit_2_naming_the_key(change, key):
    result = run("optimize", AIM, "--set", change, "--json")
    assert result.returncode == 2 and key in json.loads(result.stdout)["error"]


def test_a_robust_objective_needs_uncertainty(tmp_path):
    path = tmp_path / "certain.toml"
    path.write_text(AIM.read_text().split("\n[uncertainty]")[0])
    result = run("optimize", path, "--json")
    assert result.returncode == 2 and "[uncertainty]" in json.loads(result.stdout)["error"]


def test_robust_keys_without_the_robust_objective_are_named_as_unused():
    table = {"objective": "nominal", "robust_steps": 10}
    assert any("optimize.robust_steps" in message for message in scenario.ignored_optimize_keys(table))
    assert not scenario.ignored_optimize_keys({"objective": "robust", "robust_steps": 10})


def test_robust_insertion_refuses_least_squares_and_what_is_not_an_insertion():
    case = scenario.load(AIM)
    psi, needle, controls, entry, t0 = case.problem()
    base = nj.Insertion(entry, jnp.asarray(t0, float), controls)
    freedom = nj.Freedom(entry_angle=True)
    arguments = (psi, needle, base, freedom, case.workspace(), case.noise())
    with pytest.raises(nj.InputError, match="optimizer"):
        nj.robust_insertion(*arguments, optimizer="levenberg_marquardt")
    with pytest.raises(nj.InputError, match="nominal"):
        nj.robust_insertion(psi, needle, (entry, t0, controls), *arguments[3:])
    with pytest.raises(nj.InputError, match="steps"):
        nj.robust_insertion(*arguments, steps=0)
