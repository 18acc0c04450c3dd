"""Where the API no longer trusts its caller (#50): each concrete bad value is an
`InputError` naming the argument, in 2D and 3D, while traced values pass; a P(success) whose
noise cannot change an outcome says so; and the command's last tracebacks are one line."""

import warnings

import jax
import jax.numpy as jnp
import pytest
from command import ROOT, run

import needlejax as nj

PLANAR_SPACE = nj.workspace(
    [0.0, 0.0, 10.0, 10.0], [nj.rectangle([5.0, 5.0], [1.0, 1.0])], nj.rectangle([8, 8], [1, 1])
)
SPATIAL_SPACE = nj.spatial_workspace(
    [-5.0, -5.0, -5.0, 5.0, 5.0, 5.0],
    spheres=[{"center": [2.0, 0.0, 0.0], "radius": 1.0}],
    target={"center": [4.0, 4.0, 4.0], "radius": 0.5},
)
SPATIAL_NEEDLE = nj.spatial.Needle(0.05, 1.0)


def _spatial_entry(x):
    return nj.spatial.entry_state([x, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])


CASES = {
    "a string curvature": ("Needle.curvature", lambda: nj.Needle("a", 10)),
    "a string map parameter": ("PeriodicStretch.amplitude", lambda: nj.PeriodicStretch(amplitude="x")),
    "a string entry": ("simulate: entry", lambda: nj.simulate(nj.Identity(), nj.Needle(0.05, 1.0), nj.controls([(1, 1.0)]), "abc")),
    "a string key": ("PlanningProblem.key", lambda: nj.PlanningProblem(nj.Identity(), nj.Needle(0.05, 1.0), jnp.array([1.0, 1.0, 0.0]), PLANAR_SPACE, key="abc")),
    "a float key": ("PlanningProblem.key", lambda: nj.PlanningProblem(nj.Identity(), nj.Needle(0.05, 1.0), jnp.array([1.0, 1.0, 0.0]), PLANAR_SPACE, key=1.5)),
    "a planar entry outside the bounds": ("PlanningProblem.entry", lambda: nj.PlanningProblem(nj.Identity(), nj.Needle(0.05, 1.0), jnp.array([100.0, 0.0, 0.0]), PLANAR_SPACE)),
    "a planar entry in an obstacle": ("PlanningProblem.entry", lambda: nj.PlanningProblem(nj.Identity(), nj.Needle(0.05, 1.0), jnp.array([5.0, 5.0, 0.0]), PLANAR_SPACE)),
    "a 3D entry outside the bounds": ("PlanningProblem.entry", lambda: nj.PlanningProblem(nj.Identity(), SPATIAL_NEEDLE, _spatial_entry(9.0), SPATIAL_SPACE)),
    "a 3D entry in an obstacle": ("PlanningProblem.entry", lambda: nj.PlanningProblem(nj.Identity(), SPATIAL_NEEDLE, _spatial_entry(2.0), SPATIAL_SPACE)),
    "a NaN target": ("aim: target", lambda: nj.aim(nj.Identity(), nj.Needle(0.05, 1.0), nj.Insertion(jnp.zeros(3), 0.0, nj.controls([(1, 4.0)])), jnp.array([jnp.nan, 5.0]), nj.Freedom(entry_angle=True))),
    "a NaN objective centre": ("Objective.center", lambda: nj.Objective(center=[jnp.nan, 0.0])),
    "a zero direction": ("entry_state: direction", lambda: nj.spatial.entry_state([0, 0, 0], [0, 0, 0], [0, 0, 1])),
    "a bevel along the direction": ("entry_state: bevel", lambda: nj.spatial.entry_state([0, 0, 0], [0, 0, 1], [0, 0, 2])),
    "a two-number direction": ("entry_state: direction", lambda: nj.spatial.entry_state([0, 0, 0], [0, 1], [0, 0, 1])),
}  # fmt: skip


@pytest.mark.parametrize("case", CASES)
def test_a_bad_concrete_value_is_refused_by_name(case):
    argument, call = CASES[case]
    with pytest.raises(nj.InputError) as caught:
        call()
    assert caught.value.argument == argument


def test_good_and_traced_values_pass():
    nj.PlanningProblem(nj.Identity(), nj.Needle(0.05, 1.0), jnp.array([1.0, 1.0, 0.0]), PLANAR_SPACE, key=3)
    nj.PlanningProblem(nj.Identity(), SPATIAL_NEEDLE, _spatial_entry(-4.0), SPATIAL_SPACE)
    # Under vmap the entry is traced: the bounds check waits for the planner (it cannot look).
    jax.vmap(
        lambda x: nj.PlanningProblem(nj.Identity(), nj.Needle(0.05, 1.0), jnp.array([x, 1.0, 0.0]), PLANAR_SPACE).entry
    )(jnp.array([1.0, 100.0]))
    jax.jit(nj.spatial.entry_state)(jnp.zeros(3), jnp.zeros(3), jnp.zeros(3))  # traced: a status later, not here


@pytest.mark.slow
def test_noise_that_cannot_change_an_outcome_is_said():
    args = (nj.Identity(), nj.Needle(0.05, 1.0), nj.controls([(1, 4.0)]), jnp.zeros(3), 0.0, PLANAR_SPACE)
    with pytest.warns(nj.uncertainty.NoiselessWarning, match="zero throughout"):
        nj.p_success(*args, nj.Noise(curvature_sd=0.0, angle_sd=0.0), samples=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error", nj.uncertainty.NoiselessWarning)
        nj.p_success(*args, nj.Noise(angle_sd=0.01), samples=8)


@pytest.mark.slow
def test_the_command_says_zero_noise_in_one_line(tmp_path):
    text = (ROOT / "scenarios" / "robust_single_obstacle.toml").read_text()
    lines = [line for line in text.splitlines() if not line.strip().endswith("_sd") and "_sd =" not in line]
    path = tmp_path / "still.toml"
    path.write_text("\n".join(lines) + "\n")
    result = run("robust", path, "--set", "uncertainty.samples=64", "--json")
    assert result.returncode == 0 and "needlejax: warning: p_success: the noise is zero throughout" in result.stderr


def test_an_out_that_cannot_be_written_is_one_line_and_the_result_is_printed(monkeypatch):
    from needlejax import cli

    def fail(save, out):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cli, "save_whole", fail)
    result = run("simulate", ROOT / "scenarios" / "periodic_bevel.toml", "--out", "out-never", "--json")
    assert result.returncode == 2 and '"status": "ok"' in result.stdout
    assert result.stderr.strip().splitlines() == [
        "needlejax: --out out-never: cannot write there (No space left on device)"
    ]


def test_a_sweep_too_large_for_memory_is_refused_before_allocation():
    result = run("simulate", ROOT / "scenarios" / "periodic_bevel.toml", "--sweep", "entry.angle=-1:1:100000000000")
    assert result.returncode == 2 and "N = 100,000,000,000 values need 800.0 GB" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_z_on_a_planar_scenario_explains_itself():
    result = run("simulate", ROOT / "scenarios" / "periodic_bevel.toml", "--set", "entry.z=1.0")
    assert result.returncode == 2 and "entry.z: expected no z beside angle: z makes the scenario 3D" in result.stderr


@pytest.mark.parametrize(
    ("command", "scenario", "setting"),
    [("simulate", "periodic_bevel", "uncertainty.samples=5"), ("plan", "plan_single_obstacle", "optimize.starts=3")],
)
def test_a_setting_the_command_does_not_read_warns(command, scenario, setting):
    from needlejax.cli import unused_settings

    section = setting.partition(".")[0]
    assert unused_settings(command, [setting]) == [
        f"--set {setting.partition('=')[0]}: `{command}` does not read [{section}], so it changes nothing"
    ]
    assert unused_settings(command, ["needle.speed=2.0"]) == []


# --- a long session ---------------------------------------------------------------------------


def test_the_library_warns_once_when_the_memory_maps_near_the_limit(monkeypatch):
    from needlejax import _memory_maps

    if _memory_maps.memory_maps() is None:
        pytest.skip("no /proc/self/maps here")  # not Linux: nothing to count
    monkeypatch.setattr(_memory_maps, "WARN_AT", 1)
    monkeypatch.setattr(_memory_maps, "_warned", False)
    monkeypatch.setattr(_memory_maps, "_calls", 0)
    monkeypatch.setattr(_memory_maps, "EVERY", 4)
    args = (nj.Identity(), nj.Needle(0.05, 1.0), nj.controls([(1, 1.0)]), jnp.zeros(3))
    with pytest.warns(nj.MemoryMapsWarning, match="jax.clear_caches"):
        nj.simulate_endpoint(*args)
    with warnings.catch_warnings():
        warnings.simplefilter("error", nj.MemoryMapsWarning)
        for _ in range(2 * _memory_maps.EVERY):  # once only
            nj.simulate_endpoint(*args)


def test_the_command_keeps_a_bounded_number_of_executables(monkeypatch):
    import equinox as eqx

    from needlejax.runs import _compiled

    @eqx.filter_jit
    def double(x):
        return 2.0 * x

    monkeypatch.setattr(_compiled, "KEPT", 2)
    _compiled.forget_compiled()
    for size in (1, 2, 3):
        _compiled.compiled(double, jnp.ones(size))
    kept = [key for key in _compiled._EXECUTABLES if key[0] is double]
    assert [key[2][0][0] for key in kept] == [(2,), (3,)]  # the least recently used went first
    monkeypatch.setattr(_compiled, "CLEAR_AT", 0)  # past the maps' bound: everything goes
    _compiled.compiled(double, jnp.ones(4))
    assert [key[2][0][0] for key in _compiled._EXECUTABLES if key[0] is double] == [(4,)]
