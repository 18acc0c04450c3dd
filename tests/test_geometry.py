"""Geometry against shapely on thousands of random polylines and polygons, convex and not."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

import needlejax as nj
from needlejax import _geometry as g


def random_polygon(rng, convex):
    center = rng.uniform(-10, 10, 2)
    count = int(rng.integers(3, 9))
    angles = (np.arange(count) + rng.uniform(0, 0.8, count)) * 2 * np.pi / count  # gaps < π: simple
    radii = rng.uniform(1, 6) * (np.ones(count) if convex else rng.uniform(0.3, 1.0, count))
    outline = np.column_stack([center[0] + radii * np.cos(angles), center[1] + radii * np.sin(angles)])
    if convex:
        outline = np.asarray(Polygon(outline).convex_hull.exterior.coords)[:-1]
    return outline


def random_polylines(rng, count, points=9):
    start = rng.uniform(-15, 15, (count, 1, 2))
    steps = rng.normal(0, 1.2, (count, points - 1, 2))
    return np.concatenate([start, start + np.cumsum(steps, axis=1)], axis=1)


@pytest.mark.parametrize("convex", [True, False], ids=["convex", "non-convex"])
def test_path_clearance_matches_shapely(convex):
    rng = np.random.default_rng(7 if convex else 8)
    outlines = [random_polygon(rng, convex) for _ in range(5)]
    packed = g.polygons(outlines)
    lines = random_polylines(rng, 2000)
    ours = np.asarray(jax.jit(jax.vmap(lambda pts: g.path_clearance(pts, packed)))(jnp.asarray(lines)))
    shapes = [Polygon(o) for o in outlines]
    assert all(s.is_valid for s in shapes)
    theirs = np.array([min(LineString(line).distance(s) for s in shapes) for line in lines])
    np.testing.assert_allclose(np.maximum(ours, 0.0), theirs, atol=1e-9)
    starts_inside = np.array([any(s.contains(Point(line[0])) for s in shapes) for line in lines])
    np.testing.assert_array_equal(ours < 0, starts_inside)
    buried = np.array([any(s.contains(Point(p)) for s in shapes for p in line) for line in lines])
    assert np.all(ours[buried] <= 0) and buried.sum() > 100  # a point inside: never clear
    assert 100 < np.sum(theirs == 0) < 1900  # both outcomes are well represented


def test_inside_and_signed_distance_match_shapely():
    rng = np.random.default_rng(3)
    outlines = [random_polygon(rng, convex=False) for _ in range(4)]
    packed, shapes = g.polygons(outlines), [Polygon(o) for o in outlines]
    points = rng.uniform(-16, 16, (3000, 2))
    inside = np.asarray(jax.vmap(lambda p: g.inside(p, packed))(jnp.asarray(points)))[:, : len(shapes)]
    expected = np.array([[s.contains(Point(p)) for s in shapes] for p in points])
    np.testing.assert_array_equal(inside, expected)
    signed = np.asarray(jax.vmap(lambda p: g.signed_distance(p, packed))(jnp.asarray(points)))
    union = shapely.union_all(shapes)
    expected_signed = np.array(
        [-union.boundary.distance(Point(p)) if union.contains(Point(p)) else union.distance(Point(p)) for p in points]
    )
    np.testing.assert_allclose(signed, expected_signed, atol=1e-9)


@pytest.mark.slow
def test_smooth_signed_distance_is_a_smooth_lower_bound():
    packed = g.polygons([g.rectangle([0, 0], [2, 1]), [[3, 3], [4, 3], [3.5, 4]]], count=2)
    points = jnp.asarray(np.random.default_rng(0).uniform(-5, 5, (500, 2)))
    exact = jax.vmap(lambda p: g.signed_distance(p, packed))(points)
    smooth = np.asarray(jax.vmap(lambda p: g.smooth_signed_distance(p, packed, 20.0))(points))
    exact = np.asarray(exact)
    outside = exact > 0
    assert np.all(smooth[outside] <= exact[outside] + 1e-12)  # a clearance it reports is kept
    # Within a factor 4^(-1/16) of each polygon's exact distance (4 edges each), and
    # log(polygons)/sharpness below the least.
    assert np.all(np.abs(smooth - exact) <= (1 - 4 ** (-1 / 16)) * np.abs(exact) + np.log(2) / 20 + 1e-12)
    assert np.all(np.abs(smooth - exact)[outside & (exact < 0.5)] <= 0.1)  # close to the exact one near the boundary
    grads = jax.vmap(jax.grad(lambda p: g.smooth_signed_distance(p, packed, 20.0)))(points)
    assert np.all(np.isfinite(np.asarray(grads)))


@pytest.mark.slow
def test_bounds_are_closed_and_padding_is_inert():
    bounds = jnp.array([0.0, -10.0, 40.0, 40.0])
    assert bool(g.in_bounds(jnp.array([0.0, 0.0]), bounds)) and not bool(g.in_bounds(jnp.array([-1e-9, 0.0]), bounds))
    one = g.polygons([g.rectangle([5, 5], [1, 1])], count=1, vertices=4)
    padded = g.polygons([g.rectangle([5, 5], [1, 1])], count=8, vertices=16)
    line = jnp.asarray(random_polylines(np.random.default_rng(1), 1)[0])
    np.testing.assert_allclose(g.path_clearance(line, one), g.path_clearance(line, padded))


def test_real_outline_moves_with_the_tissue():
    psi = nj.PeriodicStretch(amplitude=0.2, omega=np.pi / 24)
    outline = jnp.asarray(g.rectangle([10, 5], [2, 1]))
    ring = np.asarray(g.real_outline(psi, outline, 12.0, density=4))
    assert ring.shape == (17, 2)
    np.testing.assert_allclose(ring[0], [8 * 1.2, 4.0])
    np.testing.assert_allclose(ring[-1], ring[0])
    np.testing.assert_allclose(ring[:, 1].min(), 4.0)
