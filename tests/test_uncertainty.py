"""The noise model's first layer (docs/uncertainty.md): draws as a pure function of a key,
one sample's perturbation as the table says, and the Wilson interval against scipy's."""

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import binomtest

import needlejax as nj
from needlejax import scenario

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("successes, samples", [(0, 10), (3, 10), (10, 10), (512, 1000), (9999, 10000), (1, 1)])
def test_the_wilson_interval_is_scipys(successes, samples):
    lo, hi = nj.uncertainty.wilson_interval(successes, samples)
    expected = binomtest(successes, samples).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose([float(lo), float(hi)], [expected.low, expected.high], rtol=1e-9, atol=1e-12)


def test_the_wilson_interval_of_traced_counts_is_the_same():
    """Known counts are computed in NumPy, traced ones in JAX (under `jit`, `vmap`): the same
    interval either way."""
    successes, samples = np.array([0, 3, 10, 512, 9999]), np.array([10, 10, 10, 1000, 10000])
    traced = jax.jit(jax.vmap(nj.uncertainty.wilson_interval))(jnp.asarray(successes), jnp.asarray(samples))
    known = [nj.uncertainty.wilson_interval(int(k), int(n)) for k, n in zip(successes, samples, strict=True)]
    assert all(isinstance(lo, np.floating) for lo, _ in known)
    np.testing.assert_allclose(np.stack(traced, axis=1), np.array(known, dtype=float), rtol=1e-12, atol=1e-15)


def _planar():
    controls = nj.controls([(1.0, 5.0), (0.0, 1.0), (-1.0, 6.0)])  # a pause between two segments
    return (
        nj.PeriodicStretch(amplitude=0.2, omega=0.5),
        nj.Needle(0.0468, 1.0),
        controls,
        jnp.array([1.0, 2.0, 0.3]),
        4.0,
    )


def _spatial():
    needle = nj.spatial.Needle(0.0468, 1.0, rotation_time=0.5)
    controls = needle.with_pauses(nj.spatial.controls([(0.0, 0.0, 5.0), (1.2, 0.0, 6.0)]), where=[False, True])
    entry = nj.spatial.entry_state([-8.0, 0.0, 0.0], [1.0, 0.0, 0.2], [0.0, 0.0, 1.0])
    return nj.Breathing(amplitude=1.5, omega=math.pi / 2, width=10.0), needle, controls, entry, 0.5


def _one(draws, i):
    return jax.tree.map(lambda leaf: leaf[i], draws)


@pytest.mark.parametrize("make, dimension", [(_planar, 2), (_spatial, 3)], ids=["2d", "3d"])
def test_no_noise_is_the_nominal_insertion_exactly(make, dimension):
    psi, needle, controls, entry, t0 = make()
    draws = nj.uncertainty.draw_noise(jax.random.key(0), 4, segments=2, dimension=dimension, tissue=("amplitude",))
    noise = nj.Noise(tissue_sd={"amplitude": 0.0})
    moved = nj.perturb(noise, _one(draws, 2), psi, needle, controls, entry, t0)
    for a, b in zip(jax.tree.leaves((psi, needle, controls, entry, t0)), jax.tree.leaves(moved)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_draws_are_a_pure_function_of_the_key_and_each_source_its_own():
    key = jax.random.key(7)
    one = nj.uncertainty.draw_noise(key, 100, segments=3, dimension=2, tissue=("amplitude",))
    two = nj.uncertainty.draw_noise(key, 100, segments=3, dimension=2, tissue=("omega", "amplitude"))
    np.testing.assert_array_equal(one.curvature, two.curvature)
    np.testing.assert_array_equal(one.tissue["amplitude"], two.tissue["amplitude"])  # naming omega changes nothing
    other = nj.uncertainty.draw_noise(jax.random.key(8), 100, segments=3, dimension=2)
    assert not np.allclose(one.curvature, other.curvature)
    assert one.duration.shape == (100, 3) and one.entry.shape == (100, 2) and one.direction.shape == (100, 2)
    # Standard normals: mean and spread within a few standard errors.
    many = nj.uncertainty.draw_noise(key, 20000, segments=1, dimension=3)
    for leaf in (many.curvature, many.time, many.entry[:, 2]):
        assert abs(float(jnp.mean(leaf))) < 4 / math.sqrt(20000) and abs(float(jnp.std(leaf)) - 1) < 0.03


def test_planar_perturbation_follows_the_table():
    psi, needle, controls, entry, t0 = _planar()
    draws = _one(nj.uncertainty.draw_noise(jax.random.key(1), 3, segments=2, dimension=2, tissue=("amplitude",)), 1)
    noise = nj.Noise(
        curvature_sd=0.05, angle_sd=0.02, entry_sd=0.1, time_sd=0.2, duration_sd=0.3, tissue_sd={"amplitude": 0.1}
    )
    psi1, needle1, controls1, entry1, t1 = nj.perturb(noise, draws, psi, needle, controls, entry, t0)
    z = jax.tree.map(np.asarray, draws)
    assert float(needle1.curvature) == pytest.approx(0.0468 * (1 + 0.05 * z.curvature), rel=1e-14)
    assert float(psi1.amplitude) == pytest.approx(0.2 * (1 + 0.1 * z.tissue["amplitude"]), rel=1e-14)
    assert float(psi1.omega) == 0.5
    np.testing.assert_allclose(
        entry1, [1.0 + 0.1 * z.entry[0], 2.0 + 0.1 * z.entry[1], 0.3 + 0.02 * z.angle], rtol=1e-14
    )
    assert float(t1) == pytest.approx(4.0 + 0.2 * z.time, rel=1e-14)
    # Draw j belongs to the j-th inserting segment: the pause keeps its second, takes none.
    expected = [5.0 * max(0.0, 1 + 0.3 * z.duration[0]), 1.0, 6.0 * max(0.0, 1 + 0.3 * z.duration[1])]
    np.testing.assert_allclose(controls1.duration, expected, rtol=1e-14)
    np.testing.assert_array_equal(controls1.bevel, controls.bevel)


def test_3d_perturbation_turns_the_direction_and_the_rolled_segments_only():
    psi, needle, controls, entry, t0 = _spatial()
    draws = _one(nj.uncertainty.draw_noise(jax.random.key(2), 3, segments=2, dimension=3), 0)
    noise = nj.Noise(direction_sd=0.05, roll_sd=0.1, duration_sd=0.02)
    _, _, controls1, entry1, _ = nj.perturb(noise, draws, psi, needle, controls, entry, t0)
    z = jax.tree.map(np.asarray, draws)
    direction = np.asarray(entry[3:6])
    turned = np.asarray(entry1[3:6])
    assert np.linalg.norm(turned) == pytest.approx(1.0, abs=1e-14)
    # tan(turn) = sd·|z|: the offset lies in the plane normal to the direction.
    angle = math.acos(min(1.0, float(turned @ direction)))
    assert math.tan(angle) == pytest.approx(0.05 * float(np.linalg.norm(z.direction)), rel=1e-9)
    np.testing.assert_array_equal(entry1[6:9], entry[6:9])  # the bevel's part normal to t is what counts
    # Rows: segment 0 (no roll), the pause, segment 1 (roll 1.2). Only segment 1 rolls more.
    np.testing.assert_allclose(controls1.roll, [0.0, 0.0, 1.2 + 0.1 * z.roll[1]], rtol=1e-14)
    np.testing.assert_allclose(controls1.duration[1], controls.duration[1])  # the rotation pause keeps its length


def test_many_samples_under_vmap_spread_as_their_deviation_says():
    psi, needle, controls, entry, t0 = _planar()
    draws = nj.uncertainty.draw_noise(jax.random.key(3), 10000, segments=2, dimension=2)
    noise = nj.Noise(curvature_sd=0.1)
    curvature = jax.vmap(lambda d: nj.perturb(noise, d, psi, needle, controls, entry, t0)[1].curvature)(draws)
    assert float(jnp.mean(curvature)) == pytest.approx(0.0468, abs=4 * 0.1 * 0.0468 / 100)
    assert float(jnp.std(curvature)) == pytest.approx(0.1 * 0.0468, rel=0.05)


def test_bad_noise_is_refused_by_name():
    psi, needle, controls, entry, t0 = _planar()
    draws = _one(nj.uncertainty.draw_noise(jax.random.key(0), 1, segments=2, dimension=2, tissue=("width",)), 0)
    with pytest.raises(ValueError, match="Noise.curvature_sd"):
        nj.Noise(curvature_sd=-0.1)
    with pytest.raises(ValueError, match="Noise.tissue_sd.width"):
        nj.perturb(nj.Noise(tissue_sd={"width": 0.1}), draws, psi, needle, controls, entry, t0)
    with pytest.raises(ValueError, match="Noise.direction_sd"):
        nj.perturb(nj.Noise(direction_sd=0.1), draws, psi, needle, controls, entry, t0)
    psi3, needle3, controls3, entry3, t3 = _spatial()
    draws3 = _one(nj.uncertainty.draw_noise(jax.random.key(0), 1, segments=2, dimension=3), 0)
    with pytest.raises(ValueError, match="Noise.angle_sd"):
        nj.perturb(nj.Noise(angle_sd=0.1), draws3, psi3, needle3, controls3, entry3, t3)
    short = _one(nj.uncertainty.draw_noise(jax.random.key(0), 1, segments=1, dimension=2), 0)
    with pytest.raises(ValueError, match="perturb: draws"):
        nj.perturb(nj.Noise(), short, psi, needle, controls, entry, t0)
    with pytest.raises(ValueError, match="perturb: entry"):
        nj.perturb(nj.Noise(), draws, psi, needle, controls, jnp.zeros(4), t0)
    with pytest.raises(ValueError, match="draw_noise: samples"):
        nj.uncertainty.draw_noise(jax.random.key(0), 0, segments=1, dimension=2)


# --- the [uncertainty] section -----------------------------------------------------------------


def test_the_uncertainty_section_gives_the_noise_model():
    path = ROOT / "scenarios" / "periodic_bevel.toml"
    assert scenario.load(path).uncertainty_settings()["samples"] == 10000
    assert all(float(leaf) == 0 for leaf in jax.tree.leaves(scenario.load(path).noise()))  # no section: no noise
    sets = ["uncertainty.curvature_sd=0.05", "uncertainty.angle_sd=0.02", "uncertainty.tissue_sd={ amplitude = 0.1 }"]
    noise = scenario.load(path, sets).noise()
    assert float(noise.curvature_sd) == 0.05 and float(noise.angle_sd) == 0.02
    assert {k: float(v) for k, v in noise.tissue_sd.items()} == {"amplitude": 0.1}


@pytest.mark.parametrize(
    "file, change, key",
    [
        ("periodic_bevel", "uncertainty.curvature_sd=-0.1", "uncertainty.curvature_sd"),
        ("periodic_bevel", "uncertainty.samples=0", "uncertainty.samples"),
        ("periodic_bevel", "uncertainty.temperature=0.0", "uncertainty.temperature"),
        ("periodic_bevel", "uncertainty.direction_sd=0.1", "uncertainty.direction_sd"),
        ("periodic_bevel", "uncertainty.tissue_sd={ stiffness = 0.1 }", "uncertainty.tissue_sd.stiffness"),
        ("periodic_bevel", "uncertainty.tissue_sd={ amplitude = -0.1 }", "uncertainty.tissue_sd.amplitude"),
        ("periodic_bevel", "uncertainty.spread=0.1", "uncertainty.spread"),
        ("identity_circle", "uncertainty.tissue_sd={ amplitude = 0.1 }", "uncertainty.tissue_sd.amplitude"),
        ("3d_breathing", "uncertainty.angle_sd=0.1", "uncertainty.angle_sd"),
    ],
)
def test_bad_uncertainty_is_refused_naming_the_key(file, change, key):
    with pytest.raises(scenario.ScenarioError, match=key.replace(".", r"\.")):
        scenario.load(ROOT / "scenarios" / f"{file}.toml", [change])
