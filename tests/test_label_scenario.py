"""`[workspace] labels = "…"` in scenario files (docs/images.md): the workspace is
`label_workspace` of the image beside the scenario, with analytic shapes beside the labels;
bad files and keys are refused with one line naming the key (and the file), exit status 2;
(slow) the command plans, estimates P(success), optimizes and draws through labels, in 2D
and 3D."""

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
SPACING = 2.0  # mm


def _write(path: Path, labels: np.ndarray, origin_cm) -> None:
    """A label image of an `(x, y[, z])`-indexed array at `SPACING`, its first voxel's centre
    at `origin_cm`."""
    image = sitk.GetImageFromArray(np.ascontiguousarray(labels.T))
    image.SetSpacing([SPACING] * labels.ndim)
    image.SetOrigin([10.0 * o for o in origin_cm])
    sitk.WriteImage(image, str(path))


def _centres(lower_cm, count):
    h = SPACING / 10
    axes = [lower_cm[a] + h * np.arange(n) for a, n in enumerate(count)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1)


def _scenario(folder: Path, base: str, workspace: list[str], target: list[str], name: str = "labels") -> Path:
    """A shipped scenario with its `[workspace]` and `[target]` replaced by the given lines,
    written beside the image as `{base}_{name}.toml`."""
    lines, skipping = [], False
    for line in (ROOT / "scenarios" / base).read_text().splitlines():
        section = line.split("]")[0] + "]" if line.startswith("[") else None
        if section in ("[workspace]", "[target]"):
            lines += [section, *(workspace if section == "[workspace]" else target)]
            skipping = True
            continue
        if skipping and line.startswith("["):
            skipping = False
        if not skipping:
            lines.append(line)
    path = folder / base.replace(".toml", f"_{name}.toml")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def planar(tmp_path_factory):
    """robust_single_obstacle.toml's obstacle (label 1) and target (label 2) drawn at 2 mm,
    voxel faces on their edges, over its bounds and 2 cm more."""
    folder = tmp_path_factory.mktemp("labels")
    lower, count = (-6.9, -11.9), (275, 325)
    x, y = np.moveaxis(_centres(lower, count), -1, 0)
    labels = np.zeros(count, np.uint8)
    labels[(6 < x) & (x < 20) & (14 < y) & (y < 20)] = 1
    labels[(18 < x) & (x < 22) & (30 < y) & (y < 34)] = 2
    _write(folder / "anatomy2d.mha", labels, lower)
    return _scenario(
        folder,
        "robust_single_obstacle.toml",
        ['labels = "anatomy2d.mha"', "obstacles = [1]", "bounds = [-5.0, -10.0, 40.0, 45.0]"],
        ["label = 2"],
    )


@pytest.fixture(scope="module")
def spatial(tmp_path_factory):
    """plan3d_lung.toml's bronchus and vessel (label 1) and nodule (label 2) drawn at 2 mm
    over its bounds and 1 cm more; the bounds left to their default."""
    folder = tmp_path_factory.mktemp("labels3d")
    lower, count = (-10.9, -6.9, -6.9), (100, 70, 80)
    p = _centres(lower, count)
    bronchus = np.linalg.norm(p - [0.0, -2.5, -1.0], axis=-1) < 1.2
    vessel = np.hypot(p[..., 0] + 2.0, p[..., 2]) < 0.4
    labels = np.where(bronchus | vessel, 1, 0).astype(np.uint8)
    labels[np.linalg.norm(p - [4.0, 1.5, 2.0], axis=-1) < 0.75] = 2
    _write(folder / "anatomy3d.nrrd", labels, lower)
    return _scenario(folder, "plan3d_lung.toml", ['labels = "anatomy3d.nrrd"', "obstacles = [1]"], ["label = 2"])


def test_the_workspace_is_the_image_beside_the_scenario(planar, spatial):
    """The scenario's workspace is `label_workspace` of its image; without bounds, they are
    the image's extent less one voxel; the target's centre is its deepest voxel."""
    s = scenario.load(str(planar))
    space = s.workspace()
    assert isinstance(space, nj.LabelWorkspace) and space.dimension == 2
    direct = nj.label_workspace(planar.parent / "anatomy2d.mha", obstacles=[1], target=2, bounds=space.bounds)
    for p in ([10.0, 12.0], [20.0, 25.0], [13.0, 17.0]):
        assert float(space.point_clearance(jnp.array(p))) == float(direct.point_clearance(jnp.array(p)))
    assert abs(float(space.point_clearance(jnp.array([10.0, 12.0]))) - 2.0) < 0.2
    np.testing.assert_allclose(s.target_center(), [20.0, 32.0], atol=0.2)
    s3 = scenario.load(str(spatial))
    h = SPACING / 10
    np.testing.assert_allclose(
        s3.data["workspace"]["bounds"], [-10.9 + h, -6.9 + h, -6.9 + h, 8.7, 6.7, 8.7], atol=1e-9
    )
    space3 = s3.workspace()
    assert isinstance(space3, nj.LabelWorkspace) and space3.dimension == 3
    assert float(space3.point_clearance(jnp.array([0.0, -2.5, -1.0]))) < -1.0  # in the bronchus
    assert bool(space3.target_contains(jnp.array([4.0, 1.5, 2.0])))


def test_analytic_shapes_beside_the_labels(planar):
    """A polygon beside a label in 2D, an analytic target box instead of the label; the
    obstacle indices of messages count the labels too."""
    polygon = "[[25.0, 5.0], [30.0, 5.0], [30.0, 8.0], [25.0, 8.0]]"
    path = _scenario(
        planar.parent,
        "robust_single_obstacle.toml",
        ['labels = "anatomy2d.mha"', f"obstacles = [1, {polygon}]", "bounds = [-5.0, -10.0, 40.0, 45.0]"],
        ["center = [20.0, 32.0]", "half_size = [2.0, 2.0]"],
        name="mixed",
    )
    space = scenario.load(str(path)).workspace()
    assert float(space.point_clearance(jnp.array([27.0, 4.0]))) == pytest.approx(1.0)
    assert float(space.point_clearance(jnp.array([13.0, 17.0]))) < -2.0
    assert bool(space.target_contains(jnp.array([21.9, 33.9])))
    line = refused(run("simulate", path, "--set", "workspace.obstacles.1=[[25.0, 5.0], [30.0, 5.0]]"), "obstacles")
    assert "workspace.obstacles.1" in line, line


@pytest.mark.parametrize(
    ("setting", "key", "words"),
    [
        ('workspace.labels="nope.mha"', "workspace.labels", "nope.mha"),
        ('workspace.labels="bad.mha"', "workspace.labels", "bad.mha"),
        ("workspace.obstacles=[7]", "workspace.obstacles", "anatomy2d.mha"),
        ('workspace.obstacles=["lung"]', "workspace.obstacles", "label values"),
        ("target.label=9", "target.label", "anatomy2d.mha"),
        ("target.label=1", "target.label", "not also an obstacle"),
        ("target.center=[20.0, 32.0]", "target", "not both"),
        ('workspace.unit="inch"', "workspace.unit", "mm or cm"),
        ("workspace.colour=3", "workspace.colour", "a key of a labelled [workspace]"),
        ("workspace.bounds=[-5.0, -10.0, 60.0, 45.0]", "workspace.bounds", "extent"),
        ("entry.y=17.0", "entry", "outside the obstacles"),
        ("3D", "workspace.labels", "2D image"),
    ],
)
def test_bad_files_and_keys_are_refused_by_name(planar, spatial, setting, key, words):
    (planar.parent / "bad.mha").write_text("not an image\n")
    if setting == "3D":  # a 3D scenario given the 2D image
        setting = f'workspace.labels="{planar.parent / "anatomy2d.mha"}"'
        line = refused(run("simulate", spatial, "--set", setting), key)
        assert "a 3D" in line, line
        return
    extra = ("--set", "entry.x=13.0") if key == "entry" else ()
    line = refused(run("simulate", planar, "--set", setting, *extra), key)
    assert words in line, line


def test_a_target_label_needs_a_label_image():
    line = refused(run("simulate", ROOT / "scenarios" / "robust_single_obstacle.toml", "--set", "target.label=2"), "")
    assert "workspace.labels" in line, line


@pytest.mark.slow
def test_plan_robust_and_optimize_through_labels(planar, tmp_path):
    """The planner finds and verifies a plan among the labels; `robust` estimates
    P(success); `optimize` refines an entry; the figures are written."""
    result = run("plan", planar, "--json")
    assert result.returncode == 0, result.stderr
    plan = json.loads(result.stdout)
    assert plan["status"] == "found" and plan["verified"]
    # P(success) against the analytic shapes' on the same draws: tests/test_labels.py.
    labels = json.loads(run("robust", planar, "--set", "uncertainty.samples=1000", "--json").stdout)
    assert 0.2 < labels["p_success"] < 0.8, labels
    result = run("optimize", planar, "--set", "optimize.starts=4", "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["status"] == "found"
    result = run("figures", planar, "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert len(list(tmp_path.glob("*.png"))) >= 2


@pytest.mark.slow
def test_plan_optimize_and_simulate_in_3d(spatial):
    """The planner and the optimizer find verified insertions among 3D labels (`robust`
    runs the same workspace through `p_success`, as in 2D)."""
    for command in (("plan",), ("optimize", "--set", "optimize.starts=2")):
        result = run(*command, spatial, "--json")
        assert result.returncode == 0, result.stderr
        found = json.loads(result.stdout)
        assert found["status"] == "found" and found["verified"], command
    result = run("simulate", spatial, "--json")
    assert result.returncode == 0, result.stderr
