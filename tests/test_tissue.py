import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from maps import ALL, Swirl, breathing_bulge

import needlejax as nj
from needlejax._tissue import as_map, jacobian_columns, velocity
from needlejax.scenario import map_parameters, resolve_map


def test_periodic_stretch_jet_matches_closed_form():
    A, w = 0.2, 2.0
    psi = nj.PeriodicStretch(amplitude=A, omega=w)
    p, t = jnp.array([3.0, -2.0]), 0.7
    jet = nj.jet(psi, p, t)
    a = 1 + A * np.sin(w * t)
    np.testing.assert_allclose(jet.position, [a * 3.0, -2.0])
    np.testing.assert_allclose(jet.jacobian, [[a, 0], [0, 1]])
    np.testing.assert_allclose(jet.jacobian_rate, [[A * w * np.cos(w * t), 0], [0, 0]])
    np.testing.assert_allclose(jet.velocity, [A * w * np.cos(w * t) * 3.0, 0])


def test_jacobian_derivative_is_directional_derivative_of_jacobian():
    psi = breathing_bulge()
    p, t, v = jnp.array([1.0, 2.0]), 0.4, jnp.array([0.3, -0.8])
    h = 1e-6
    fd = (nj.jacobian(psi, p + h * v, t) - nj.jacobian(psi, p - h * v, t)) / (2 * h)
    np.testing.assert_allclose(nj.jacobian_derivative(psi, p, t, v), fd, rtol=1e-7, atol=1e-9)


def test_jacobian_rate_is_partial_at_fixed_point():
    psi = breathing_bulge()
    p, t, h = jnp.array([1.0, 2.0]), 0.4, 1e-6
    fd = (nj.jacobian(psi, p, t + h) - nj.jacobian(psi, p, t - h)) / (2 * h)
    np.testing.assert_allclose(nj.jacobian_rate(psi, p, t), fd, rtol=1e-7, atol=1e-9)
    fd_velocity = (psi(p, t + h) - psi(p, t - h)) / (2 * h)
    np.testing.assert_allclose(velocity(psi, p, t), fd_velocity, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize(
    "psi, p",
    [
        *[(ALL[name], jnp.array([1.0, -2.5])) for name in sorted(ALL)],
        (nj.Breathing(1.5, 1.3, 10.0), jnp.array([1.0, -2.0, 0.5])),
        (nj.PeriodicStretch(0.2, 2.0, axis=2), jnp.array([1.0, -2.0, 0.5])),
        (lambda p, t: jnp.stack([p[0] + t * p[1] ** 2, jnp.sin(p[1]) + p[2], p[2] * p[0]]), jnp.array([0.3, 0.4, 2.0])),
    ],
)
def test_jacobian_columns_are_the_columns_of_the_jacobian(psi, p):
    """The rollouts' J, a jvp per axis, is jax.jacfwd's, in the plane and in space."""
    columns = eqx.filter_jit(jacobian_columns)(as_map(psi), p, 0.7)
    assert len(columns) == p.shape[0]
    np.testing.assert_allclose(jnp.stack(columns, axis=1), nj.jacobian(psi, p, 0.7), rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize("name", sorted(ALL))
def test_maps_are_orientation_preserving(name):
    psi = ALL[name]
    rng = np.random.default_rng(0)
    points = jnp.asarray(rng.uniform(-40, 40, (500, 2)))
    times = jnp.asarray(rng.uniform(0, 10, 500))
    dets = jax.vmap(lambda p, t: nj.determinant(psi, p, t))(points, times)
    assert np.all(np.asarray(dets) > 0)


def test_map_parameters_are_leaves_that_gradients_reach():
    p, t = jnp.array([3.0, 1.0]), 0.5

    def x_real(amplitude, omega):
        return nj.PeriodicStretch(amplitude=amplitude, omega=omega)(p, t)[0]

    d_amplitude, d_omega = jax.grad(x_real, argnums=(0, 1))(0.2, 2.0)
    np.testing.assert_allclose(d_amplitude, np.sin(2.0 * t) * 3.0)
    np.testing.assert_allclose(d_omega, 0.2 * t * np.cos(2.0 * t) * 3.0)
    # The same derivative with respect to the map itself, as equinox differentiates a model.
    tissue = nj.PeriodicStretch(amplitude=0.2, omega=2.0)
    grads = eqx.filter_grad(lambda psi: psi(p, t)[0])(tissue)
    np.testing.assert_allclose(grads.amplitude, d_amplitude)
    np.testing.assert_allclose(grads.omega, d_omega)
    assert [float(leaf) for leaf in jax.tree.leaves(tissue)] == [0.2, 2.0]


def test_new_parameter_values_do_not_retrace():
    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def position(psi, p, t):
        return psi(p, t)

    p = jnp.array([3.0, 1.0])
    first = position(nj.PeriodicStretch(0.2, 2.0), p, 0.5)
    second = position(nj.PeriodicStretch(0.3, 1.0), p, 0.5)  # would raise on a second trace
    np.testing.assert_allclose(second[0], 3.0 * (1 + 0.3 * np.sin(0.5)))
    assert not np.allclose(first, second)


def test_plain_functions_are_maps_too():
    def shear(p, t):
        return jnp.stack([p[0] + 0.5 * t * p[1], p[1]])

    wrapped = as_map(shear)
    assert isinstance(wrapped, nj.FunctionMap) and jax.tree.leaves(wrapped) == []
    np.testing.assert_allclose(wrapped(jnp.array([1.0, 2.0]), 2.0), [3.0, 2.0])
    assert as_map(nj.Identity()) == nj.Identity()
    with pytest.raises(TypeError, match="callable"):
        as_map(3.0)


def test_resolve_map_builtin_and_module():
    assert resolve_map("scale") is nj.Scale and resolve_map("periodic_stretch") is nj.PeriodicStretch
    assert resolve_map("maps:Swirl") is Swirl and resolve_map("maps:bulge").__name__ == "bulge"
    assert map_parameters(nj.PeriodicStretch) == {"amplitude": 0.2, "omega": 2.0, "axis": 0}
    assert map_parameters(Swirl) == {"strength": 0.4, "omega": 0.7, "width": 15.0}
    with pytest.raises(ValueError, match="unknown map 'nope'"):
        resolve_map("nope")
    with pytest.raises(ValueError, match="cannot import"):
        resolve_map("no_such_module_xyz:f")
    with pytest.raises(ValueError, match="no callable"):
        resolve_map("maps:nothing_here")


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_the_stretches_and_scale_are_one_formula_in_2d_and_3d(axis):
    """The thesis's maps, dimension-generic: in 3D the stretched coordinate moves and the
    others stay; in 2D the same call gives the planar formula; an axis the point lacks is
    refused at trace time."""
    t, a, w = 0.7, 0.2, 2.0
    p3 = jnp.array([3.0, -2.0, 1.5])
    factor = 1 + a * np.sin(w * t)
    expected = np.asarray(p3).copy()
    expected[axis] *= factor
    np.testing.assert_allclose(nj.PeriodicStretch(a, w, axis=axis)(p3, t), expected, rtol=1e-15)
    linear = np.asarray(p3).copy()
    linear[axis] *= 0.05 + 1.0 * t
    np.testing.assert_allclose(nj.LinearStretch(axis=axis)(p3, t), linear, rtol=1e-15)
    if axis < 2:
        p2 = p3[:2]
        np.testing.assert_allclose(nj.PeriodicStretch(a, w, axis=axis)(p2, t), expected[:2], rtol=1e-15)
    else:
        with pytest.raises(ValueError, match="axis 2 is outside a 2D point"):
            nj.PeriodicStretch(a, w, axis=2)(p3[:2], t)
    np.testing.assert_allclose(nj.Scale(2.0, 0.5, 3.0)(p3, t), [6.0, -1.0, 4.5])
    np.testing.assert_allclose(nj.Scale(2.0, 0.5, 3.0)(p3[:2], t), [6.0, -1.0])
    with pytest.raises(ValueError, match=r"shape \(2,\) or \(3,\)"):
        nj.Scale()(jnp.ones(4), t)
