"""`[tissue] map = "registered"` in scenario files: the command simulates, differentiates and
plans through registration files beside the scenario, in 2D and 3D, and refuses bad files
and keys with one line naming the key (and the file), exit status 2."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import SimpleITK as sitk
from command import refused, run

import needlejax as nj
from needlejax import scenario

ROOT = Path(__file__).resolve().parent.parent
PHASES = 4
SCALE_NOISE = {"tissue_sd": "tissue_sd = { scale = 0.3 }"}  # registration error as an amplitude


def _write_phases(folder: Path, d: int, amplitude_mm: float = 20.0, fold: bool = False) -> list[str]:
    """Four phases of a smooth B-spline motion over [-15, 83] cm per axis, as .tfm files
    (with `fold`, control points pushed every which way: the tissue folds)."""
    rng = np.random.default_rng(d)
    image = sitk.Image([50] * d, sitk.sitkFloat32)
    image.SetSpacing([20.0] * d)  # mm
    image.SetOrigin([-150.0] * d)
    names = []
    for k in range(PHASES):
        transform = sitk.BSplineTransformInitializer(image, [5] * d, 3)
        n = len(transform.GetParameters())
        shape = rng.normal(size=n) if fold else rng.uniform(0.5, 1, n)
        transform.SetParameters((amplitude_mm * np.sin(2 * np.pi * k / PHASES) * shape).tolist())
        names.append(f"motion{d}d/phase{k}.tfm")
        (folder / names[-1]).parent.mkdir(exist_ok=True)
        sitk.WriteTransform(transform, str(folder / names[-1]))
    return names


def _scenario(folder: Path, base: str, names: list[str], period: float, replace: dict[str, str]) -> Path:
    """A shipped scenario with its `[tissue]` replaced by the registered phases, and the
    lines that start with a key of `replace` replaced by its value."""
    lines, skipping = [], False
    for line in (ROOT / "scenarios" / base).read_text().splitlines():
        if line.startswith("[tissue]"):
            lines += ["[tissue]", 'map = "registered"', f"transforms = {json.dumps(names)}", f"period = {period}"]
            skipping = True
            continue
        if skipping and line.startswith("["):
            skipping = False
        if not skipping:
            lines.append(next((new for old, new in replace.items() if line.startswith(old)), line))
    path = folder / base.replace(".toml", "_registered.toml")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def planar(tmp_path_factory):
    folder = tmp_path_factory.mktemp("registered")
    names = _write_phases(folder, 2)
    return _scenario(folder, "robust_single_obstacle.toml", names, 48.0, SCALE_NOISE)


@pytest.fixture(scope="module")
def spatial(tmp_path_factory):
    folder = tmp_path_factory.mktemp("registered3d")
    names = _write_phases(folder, 3)
    return _scenario(folder, "3d_breathing.toml", names, 4.0, {})


def test_the_map_is_the_files_over_the_workspace(planar):
    """The scenario's map is `registered_map` of its files, checked over its bounds, and its
    `scale` is a differentiable scalar."""
    s = scenario.load(str(planar))
    psi = s.tissue_map()
    assert isinstance(psi, nj.RegisteredMap) and psi.dimension == 2
    direct = nj.registered_map([planar.parent / f"motion2d/phase{k}.tfm" for k in range(PHASES)], period=48.0)
    p = jnp.array([10.0, 20.0])
    np.testing.assert_allclose(psi(p, 7.0), direct(p, 7.0), atol=1e-12)
    assert s.parameters()["tissue.scale"] == 1.0
    assert float(s.tissue_map({"tissue.scale": 0.5}).scale) == 0.5


@pytest.mark.parametrize(
    ("setting", "key", "words"),
    [
        ('tissue.transforms=["motion2d/phase0.tfm", "nope.tfm"]', "tissue.transforms.1", "nope.tfm"),
        ('tissue.transforms="motion2d/phase0.tfm"', "tissue.transforms", "a list"),
        ('tissue.direction="sideways"', "tissue.direction", "phase_to_reference"),
        ("tissue.colour=3", "tissue.colour", "a key of the registered map"),
        ('tissue.unit="inch"', "tissue.unit", "mm or cm"),
        ("tissue.period=-1.0", "tissue.period", "positive"),
        ("workspace.bounds=[0.0, -10.0, 140.0, 45.0]", "tissue.transforms.0", "motion2d/phase0.tfm"),
        ('tissue.transforms=["bad.tfm"]', "tissue.transforms.0", "SimpleITK"),
        ("3D", "tissue.transforms", "2D transforms"),
    ],
)
def test_bad_files_and_keys_are_refused_by_name(planar, spatial, setting, key, words):
    (planar.parent / "bad.tfm").write_text("not a transform\n")
    if setting == "3D":  # a 3D phase in a 2D scenario
        setting = f'tissue.transforms=["{spatial.parent / "motion3d" / "phase0.tfm"}"]'
    line = refused(run("simulate", planar, "--set", setting), key)
    assert words in line, line


@pytest.mark.slow
def test_a_folding_motion_is_refused_naming_the_phase_and_point(tmp_path):
    names = _write_phases(tmp_path, 2, amplitude_mm=400.0, fold=True)
    path = _scenario(tmp_path, "robust_single_obstacle.toml", names, 48.0, SCALE_NOISE)
    line = refused(run("simulate", path), "tissue")
    assert "det J" in line and "point" in line, line


@pytest.mark.slow
def test_a_needle_leaving_a_fields_domain_is_not_finite(spatial):
    """Outside a B-spline's domain ITK's displacement is zero and the map is not smooth: the
    map is NaN there, in its value and its derivatives, and a rollout that starts there
    fails as not finite instead of going on in still tissue."""
    psi, needle, controls, entry, t0 = scenario.load(str(spatial), ["entry.x=-20.0"]).problem()
    assert np.all(np.isnan(nj.jacobian(psi, entry[:3], 0.0)))
    end = nj.simulate_endpoint(psi, needle, controls, entry, t0=t0, solver=nj.FixedStep(steps=16))
    assert end.status != nj.Status.ok


@pytest.mark.slow
def test_simulate_and_its_scale_gradient_in_2d(planar):
    """`simulate --grad tissue.scale` agrees with central differences of two runs (of the
    fixed-step solver, whose steps do not move with the value)."""
    fixed = ("--set", 'solver.method="fixed"', "--set", "solver.steps=256")
    result = run("simulate", planar, *fixed, "--grad", "tissue.scale", "--json")
    assert result.returncode == 0, result.stderr
    grad = json.loads(result.stdout)["grad"]["tissue.scale"]["real"]
    ends = []
    for scale in (1.0 - 1e-5, 1.0 + 1e-5):
        out = run("simulate", planar, *fixed, "--set", f"tissue.scale={scale}", "--json")
        ends.append(np.array(json.loads(out.stdout)["real"]))
    np.testing.assert_allclose(grad, (ends[1] - ends[0]) / 2e-5, rtol=1e-6, atol=1e-8)
    assert abs(grad[0]) > 1e-3


@pytest.mark.slow
def test_plan_and_robust_through_the_registered_motion(planar):
    """The planner finds and verifies a plan through the registered motion, and `robust`
    estimates P(success) with the registration's `scale` uncertain."""
    result = run("plan", planar, "--json")
    assert result.returncode == 0, result.stderr
    plan = json.loads(result.stdout)
    assert plan["status"] == "found" and plan["verified"]
    result = run("robust", planar, "--set", "uncertainty.samples=500", "--json")
    assert result.returncode == 0, result.stderr
    estimate = json.loads(result.stdout)
    assert 0 < estimate["p_success"] < 1 and estimate["samples"] == 500


@pytest.mark.slow
def test_simulate_in_3d(spatial):
    result = run("simulate", spatial, "--json")
    assert result.returncode == 0, result.stderr
    end = json.loads(result.stdout)
    assert end["status"] == "ok" and np.isfinite(end["real"]["position"]).all()
