"""The registered map against the tools that wrote its files: SimpleITK's own evaluation of
its transforms, SciPy's cubic interpolation of a displacement field and SciPy's cubic
splines in time; its derivatives against plain autodiff of the B-spline sum; the checks at
load; and gradients of an outcome with respect to the registration's coefficients."""

import itertools
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage
from scipy.interpolate import CubicSpline

import needlejax as nj
from needlejax import images

RNG = np.random.default_rng(20261225)


def _bspline(d: int, amplitude: float = 1.0, seed: int = 0) -> sitk.BSplineTransform:
    """A random cubic B-spline transform as SimpleITK's registration writes one, mm."""
    rng = np.random.default_rng(seed)
    image = sitk.Image([40, 30, 20][:d], sitk.sitkFloat32)
    image.SetSpacing([2.0, 2.5, 3.0][:d])
    image.SetOrigin([-10.0, 5.0, 2.0][:d])
    if d == 3:  # an oblique grid: the direction matters
        image.SetDirection(sitk.VersorTransform([0.2, 0.3, 0.1], 0.4).GetMatrix())
    transform = sitk.BSplineTransformInitializer(image, [4, 3, 2][:d], 3)
    transform.SetParameters((amplitude * rng.normal(size=len(transform.GetParameters()))).tolist())
    return transform


def _inside_domain(transform, n: int, low: float = 0.001, high: float = 0.999) -> np.ndarray:
    """`n` random points inside a B-spline transform's domain, mm."""
    d = transform.GetDimension()
    origin = np.array(transform.GetTransformDomainOrigin())
    size = np.array(transform.GetTransformDomainPhysicalDimensions())
    direction = np.array(transform.GetTransformDomainDirection()).reshape(d, d)
    return origin + (RNG.uniform(low, high, (n, d)) * size) @ direction.T


def _at(psi, points_cm: np.ndarray, t: float) -> np.ndarray:
    return np.asarray(_mapped(psi, jnp.asarray(points_cm), jnp.asarray(t)))


@eqx.filter_jit
def _mapped(psi, points, t):
    """`psi(·, t)` at each point, as one program (eagerly, `vmap` compiles each operation)."""
    return jax.vmap(lambda p: psi(p, t))(points)


@pytest.mark.parametrize("d", [2, 3])
def test_bspline_phases_are_the_transforms_itk_evaluates(tmp_path, d):
    """psi(·, t_k) is phase k's file as `SimpleITK.Transform.TransformPoint` evaluates it, to
    1e-9 mm, at random points inside the domain; the phases blend on one grid."""
    transforms = [_bspline(d, seed=k) for k in range(3)]
    paths = []
    for k, transform in enumerate(transforms):
        paths.append(tmp_path / f"phase{k}.tfm")
        sitk.WriteTransform(transform, str(paths[-1]))
    psi = nj.registered_map(paths, period=3.0)
    assert psi.blended is not None and psi.dimension == d
    points = _inside_domain(transforms[0], 200)
    for k, transform in enumerate(transforms):
        expected = np.array([transform.TransformPoint(p.tolist()) for p in points])
        assert np.max(np.abs(_at(psi, points / 10, float(k)) * 10 - expected)) < 1e-9


@pytest.mark.parametrize("d", [2, 3])
def test_a_displacement_field_is_scipys_cubic_interpolation(tmp_path, d):
    """A dense field (a vector image) is the interpolating cubic B-spline of its samples:
    `scipy.ndimage.map_coordinates(order=3, mode="mirror")` to 1e-9 mm, up to the edges."""
    size = [12, 10, 8][:d]
    samples = RNG.normal(size=(*reversed(size), d))  # SimpleITK's [z, y, x] order
    image = sitk.GetImageFromArray(samples, isVector=True)
    image.SetSpacing([1.5, 2.0, 2.5][:d])
    image.SetOrigin([3.0, -4.0, 1.0][:d])
    if d == 3:
        image.SetDirection(sitk.VersorTransform([0.2, 0.3, 0.1], 0.4).GetMatrix())
    path = tmp_path / "field.nii.gz"
    sitk.WriteImage(image, str(path))
    image = sitk.ReadImage(str(path))  # as stored: NIfTI keeps the direction in single precision
    psi = nj.registered_map([path], period=1.0)
    index = RNG.uniform(0, 1, (200, d)) * (np.array(size) - 1)
    index[:4] = [np.zeros(d), np.array(size) - 1.0, np.r_[0.0, np.array(size[1:]) - 1.0], 0.5 * np.ones(d)]
    points = np.array([image.TransformContinuousIndexToPhysicalPoint(i.tolist()) for i in index])
    by_axis = np.transpose(samples, (*reversed(range(d)), d))
    expected = np.stack(
        [ndimage.map_coordinates(by_axis[..., a], index.T, order=3, mode="mirror") for a in range(d)], axis=-1
    )
    assert np.max(np.abs((_at(psi, points / 10, 0.0) - points / 10) * 10 - expected)) < 1e-9


@pytest.mark.parametrize("d", [2, 3])
def test_a_list_of_files_composes_as_itk_does(tmp_path, d):
    """An affine and a B-spline listed for one phase: the last listed applied first, as
    SimpleITK's `CompositeTransform` of the same two does; a rigid transform as it is."""
    affine = sitk.AffineTransform(d)
    affine.SetMatrix((np.eye(d) + 0.1 * RNG.normal(size=(d, d))).ravel().tolist())
    affine.SetCenter(RNG.normal(size=d).tolist())
    affine.SetTranslation(RNG.normal(size=d).tolist())
    bspline = _bspline(d, seed=4)
    rigid = (
        sitk.Euler2DTransform([1.0, 2.0], 0.2, [0.5, -0.3])
        if d == 2
        else sitk.Euler3DTransform([1.0, 2.0, 3.0], 0.1, 0.2, 0.3, [0.5, -0.3, 0.2])
    )
    for name, transform in (("affine", affine), ("bspline", bspline), ("rigid", rigid)):
        sitk.WriteTransform(transform, str(tmp_path / f"{name}.tfm"))
    psi = nj.registered_map([[tmp_path / "affine.tfm", tmp_path / "bspline.tfm"], tmp_path / "rigid.tfm"], period=2.0)
    assert psi.blended is None
    points = _inside_domain(bspline, 50, 0.3, 0.7)
    composite = sitk.CompositeTransform([affine, bspline])
    for k, reference in enumerate((composite, rigid)):
        expected = np.array([reference.TransformPoint(p.tolist()) for p in points])
        assert np.max(np.abs(_at(psi, points / 10, float(k)) * 10 - expected)) < 1e-9


@pytest.mark.parametrize("period", [5.0, None])
def test_the_weights_in_time_are_scipys_cubic_spline(period):
    """The weights are the cardinal functions of SciPy's periodic (or clamped) cubic spline
    through the phases, at uneven times; each is 1 at its phase and 0 at the others."""
    times = np.array([0.0, 0.7, 1.5, 2.0, 3.1, 4.2])
    values = RNG.normal(size=times.size)
    spline = images.phase_spline(times, period)
    ts = np.linspace(-6.0, 12.0, 241)
    weights = np.asarray(_weights(spline, jnp.asarray(ts)))
    if period is None:
        expected = CubicSpline(times, values, bc_type="clamped")(np.clip(ts, times[0], times[-1]))
    else:
        knots = np.append(times, times[0] + period)
        expected = CubicSpline(knots, np.append(values, values[0]), bc_type="periodic")(np.mod(ts, period))
    np.testing.assert_allclose(weights @ values, expected, atol=1e-13)
    np.testing.assert_allclose(_weights(spline, jnp.asarray(times)), np.eye(times.size), atol=1e-13)


@eqx.filter_jit
def _weights(spline, ts):
    return jax.vmap(spline.weights)(ts)


def test_psi_is_twice_differentiable_in_time_across_the_phases():
    """d²psi/dt² is continuous across each phase (the spline is C²), and its third
    derivative is not (so the test can tell): one-sided values 1e-7 s apart."""
    psi = nj.registered_map([_bspline(2, seed=k) for k in range(4)], period=4.0)
    p = jnp.asarray(_inside_domain(_bspline(2), 1)[0] / 10)

    def derivative(order):
        f = lambda t: psi(p, t)  # noqa: E731
        for _ in range(order):
            f = jax.jacfwd(f)
        return jax.jit(f)

    second, third = derivative(2), derivative(3)
    for node in (0.0, 1.0, 2.0, 3.0):
        before, after = second(node - 1e-7), second(node + 1e-7)
        assert np.max(np.abs(after - before)) < 1e-5 * (1 + np.max(np.abs(before)))
        assert np.max(np.abs(third(node + 1e-7) - third(node - 1e-7))) > 1e-3


def _reference_psi(field: images.SplineField, spline: images.PhaseSpline, coefficients):
    """The same map by plain autodiff: Σ_k w_k(t) Σ_j β₃(x − j) c_kj over every node."""

    def beta(r):
        r = jnp.abs(r)
        return jnp.where(r < 1, (4 - 6 * r**2 + 3 * r**3) / 6, jnp.where(r < 2, (2 - r) ** 3 / 6, 0.0))

    def psi(p, t):
        x = field.index @ (p - field.origin)
        grids = [beta(x[a] - jnp.arange(n)) for a, n in enumerate(field.grid)]
        weights = grids[0]
        for g in grids[1:]:
            weights = weights[..., None] * g
        blended = jnp.tensordot(spline.weights(t), coefficients, axes=1)
        return p + jnp.tensordot(weights, blended, axes=len(field.grid))

    return psi


@pytest.mark.parametrize("d", [2, 3])
def test_the_analytic_derivatives_are_autodiffs_of_the_plain_sum(d):
    """J, ∂J/∂t and D_pJ from the basis's own derivatives equal plain autodiff of the
    B-spline sum over all nodes, to 1e-12."""
    psi = nj.registered_map([_bspline(d, 2.0, seed=k) for k in range(3)], period=3.0)
    reference = _reference_psi(psi.blended, psi.phases, psi.blended.coefficients)
    direction = jnp.asarray(RNG.normal(size=d))
    points = jnp.asarray(_inside_domain(_bspline(d), 3, 0.2, 0.8) / 10)

    def derivatives(psi):
        return jax.jit(jax.vmap(
            lambda p: (nj.jacobian(psi, p, 1.3), nj.jacobian_rate(psi, p, 1.3), nj.jacobian_derivative(psi, p, 1.3, direction))
        ))  # fmt: skip

    ours, theirs = derivatives(psi)(points), derivatives(reference)(points)
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
        assert np.max(np.abs(b)) > 1e-3


def test_a_3d_needle_takes_a_costly_maps_derivatives_from_one_evaluation():
    """A registered map is `costly`: the 3D needle's rate under a batch takes J and D²psi
    from one nested evaluation, and gets the numbers of one evaluation per derivative (the
    plain layout's) to 1e-12, at states inside the domain."""
    from needlejax._layout import laid_out, one_evaluation

    psi = nj.registered_map([_bspline(3, 2.0, seed=k) for k in range(3)], period=3.0)
    assert psi.costly and one_evaluation(psi) and not one_evaluation(nj.Breathing())
    points = jnp.asarray(_inside_domain(_bspline(3), 4, 0.3, 0.7) / 10)
    frames = [np.linalg.qr(RNG.normal(size=(3, 3)))[0] for _ in points]
    states = jnp.asarray([np.concatenate([p, f[:, 0], f[:, 1]]) for p, f in zip(np.asarray(points), frames)])
    control = nj.spatial.Controls(*(jnp.asarray(v) for v in (0.0, 0.4, 2.0, 1.0)))
    needle = nj.spatial.Needle(0.0468, 1.0)

    def rates():  # traced anew under each layout
        return jax.jit(jax.vmap(lambda q: needle.rate(psi, control, q, 1.3)))(states)

    one = rates()
    with laid_out("plain"):
        assert not one_evaluation(psi)
        each = rates()
    for a, b in zip(one, each, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(np.asarray(one[0][:, 3:]))) > 1e-3  # the map bends the frame


def _registered_stretch(amplitude, phases=8, mesh=6):
    """`PeriodicStretch` sampled as registered phases on an ITK-shaped grid over the plane."""
    stretch = nj.PeriodicStretch(amplitude=amplitude, omega=2 * np.pi / 4.0)
    low, high = np.array([-15.0, -5.0]), np.array([60.0, 50.0])
    spacing = (high - low) / mesh
    origin = low - spacing
    axes = [origin[a] + spacing[a] * np.arange(mesh + 3) for a in range(2)]
    nodes = jnp.asarray(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1))
    times = np.arange(phases) * 4.0 / phases
    chains = []
    for t in times:
        displacement = jax.vmap(jax.vmap(lambda p, t=t: stretch(p, t) - p))(nodes)
        chains.append(
            (images.SplineField(displacement[None], jnp.asarray(origin), jnp.diag(1 / spacing), (1.0, 1.0),
                                (mesh + 1.0,) * 2),)
        )  # fmt: skip
    return nj.RegisteredMap.from_phases(chains, images.phase_spline(times, 4.0)), stretch


def test_a_rollout_through_a_registered_stretch_follows_the_stretch():
    """A needle through the registered phases of a periodic stretch ends where the needle
    through the stretch itself ends, within the spline's error (the stretch is linear in
    space, so only the time interpolation errs)."""
    registered, stretch = _registered_stretch(0.2)
    needle, controls = nj.Needle(0.0468, 10.0), nj.controls([(1, 2.0), (-1, 2.0)])
    entry = jnp.array([0.0, 30.0, 0.0])
    ends = [nj.simulate_endpoint(psi, needle, controls, entry).real[:2] for psi in (registered, stretch)]
    assert np.max(np.abs(ends[0] - ends[1])) < 0.05
    assert np.max(np.abs(ends[0] - entry[:2])) > 10  # it went somewhere


@pytest.mark.slow
def test_the_gradient_reaches_the_coefficients_and_the_scale():
    """The gradient of a needle's final real x with respect to the registration's
    coefficients (along a random direction) and its `scale` matches central differences."""
    registered, _ = _registered_stretch(0.2, phases=4, mesh=4)
    needle, controls = nj.Needle(0.0468, 10.0), nj.controls([(1, 1.5), (-1, 1.5)])
    entry = jnp.array([0.0, 30.0, 0.0])
    solver = nj.FixedStep(steps=32)

    @jax.jit
    def final_x(coefficients, scale):
        psi = nj.RegisteredMap(
            registered.phases, registered.blended.__class__(
                coefficients, registered.blended.origin, registered.blended.index,
                registered.blended.lower, registered.blended.upper,
            ), (), scale,
        )  # fmt: skip
        return nj.simulate_endpoint(psi, needle, controls, entry, solver=solver).real[0]

    c0, s0 = registered.blended.coefficients, jnp.asarray(1.0)
    grad_c, grad_s = jax.grad(final_x, argnums=(0, 1))(c0, s0)
    direction = jnp.asarray(RNG.normal(size=c0.shape))
    h = 1e-5
    numeric = (final_x(c0 + h * direction, s0) - final_x(c0 - h * direction, s0)) / (2 * h)
    assert abs(float(jnp.sum(grad_c * direction)) - float(numeric)) < 1e-6 * (1 + abs(float(numeric)))
    numeric_s = (final_x(c0, s0 + h) - final_x(c0, s0 - h)) / (2 * h)
    assert abs(float(grad_s) - float(numeric_s)) < 1e-6 * (1 + abs(float(numeric_s)))
    assert abs(float(grad_s)) > 1e-3


def test_phase_to_reference_is_inverted_at_load():
    """Transforms registered the other way are inverted over the bounds: mapping a point by
    the forward map and then by the inverted one returns it, to 0.05 mm."""
    transforms = [_bspline(2, 0.5, seed=k) for k in range(2)]
    bounds = np.array([[-0.5, 6.0], [1.0, 7.0]])
    forward = nj.registered_map(transforms, period=2.0, bounds=bounds)
    inverse = nj.registered_map(transforms, period=2.0, bounds=bounds, direction="phase_to_reference")
    points = RNG.uniform(bounds[:, 0] + 0.5, bounds[:, 1] - 0.5, (50, 2))
    for k in range(2):
        there = _at(forward, points, float(k))
        back = _at(inverse, there, float(k))
        assert np.max(np.abs(back - points)) * 10 < 0.05


def test_the_checks_at_load_name_the_phase_and_the_point():
    """Bounds outside a field's domain, and a field that folds the tissue, are refused."""
    transforms = [_bspline(2, seed=k) for k in range(2)]
    inside = np.array([[-0.5, 6.0], [1.0, 7.0]])
    nj.registered_map(transforms, period=2.0, bounds=inside)  # passes
    with pytest.raises(nj.InputError, match=r"transforms\[0\]: expected bounds inside the field.s domain"):
        nj.registered_map(transforms, period=2.0, bounds=inside * 3)
    folding = [_bspline(2, amplitude=30.0, seed=k) for k in range(2)]
    with pytest.raises(nj.InputError, match=r"det J = -?[\d.]+(e-?\d+)? at (phase \d|t = [\d.]+ s), point \["):
        nj.registered_map(folding, period=2.0, bounds=inside)
    with pytest.raises(nj.InputError, match=r"transforms\[1\]: expected an existing file"):
        nj.registered_map([transforms[0], "no/such/file.tfm"], period=2.0)
    with pytest.raises(nj.InputError, match=r"period"):
        nj.registered_map(transforms)


def test_units_and_dimensions():
    """`unit="cm"` reads the files as cm; a point of the wrong dimension is refused."""
    transform = _bspline(3)
    in_mm, in_cm = (nj.registered_map([transform], period=1.0, unit=unit) for unit in ("mm", "cm"))
    point = _inside_domain(transform, 1)[0]
    np.testing.assert_allclose(_at(in_cm, point[None], 0.0)[0], _at(in_mm, point[None] / 10, 0.0)[0] * 10, atol=1e-9)
    with pytest.raises(ValueError, match=r"3D: expected a point of shape \(3,\)"):
        in_mm(jnp.zeros(2), 0.0)


def test_without_simpleitk_the_error_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "SimpleITK", None)
    with pytest.raises(ImportError, match=r"pip install 'needlejax\[images\]'"):
        nj.registered_map(["phase0.tfm"], period=1.0)


def test_the_two_dimensional_grids_reach_every_node_of_a_cell():
    """Every node of the 4 × 4 neighbourhood is read: a coefficient moved at any one of them
    changes the value at a point of the cell, and one outside it does not."""
    field = images.SplineField(jnp.zeros((1, 8, 8, 1)), jnp.zeros(2), jnp.eye(2), (1.0, 1.0), (6.0, 6.0))
    x = jnp.array([3.4, 4.7])
    for i, j in itertools.product(range(8), range(8)):
        moved = eqx_set(field, field.coefficients.at[0, i, j, 0].set(1.0))
        reached = 2 <= i <= 5 and 3 <= j <= 6
        assert (abs(float(moved.displacement(x)[0])) > 0) == reached, (i, j)


def eqx_set(field, coefficients):
    return images.SplineField(coefficients, field.origin, field.index, field.lower, field.upper)
