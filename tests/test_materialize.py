"""The helpers that keep a value computed once on XLA-CPU: identities in value and in every
derivative, and, in the compiled program, one kernel where XLA would otherwise copy the work
into each reader (the property the rollouts' speed rests on)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from needlejax._materialize import materialized, tangents_materialized
from needlejax._tissue import components

X = jnp.linspace(0.1, 2.0, 1000)


def _readers(x, m):
    """Three kernels' worth of readers of one sine, cosine and product."""
    y, z = m(jnp.sin(x) * jnp.cos(x) + x * x, jnp.sin(x) * x)
    return y * 2 + x * z, y * 3 - x, y * y + z


def _sines(f, *args) -> int:
    return jax.jit(f).lower(*args).compile().as_text().count(" sine(")


def test_materialized_values_are_computed_once():
    plain = _sines(lambda x: _readers(x, lambda *v: v), X)
    once = _sines(lambda x: _readers(x, materialized), X)
    # Without it XLA-CPU computes the sine in each reader; the helper is one kernel.
    assert plain > 1
    assert once == 1


@pytest.mark.slow
def test_materialized_is_the_identity_in_value_and_derivatives():
    def f(m):
        return lambda x: sum(jnp.sum(v) for v in _readers(x, m))

    plain, once = f(lambda *v: v), f(materialized)
    np.testing.assert_array_equal(once(X), plain(X))
    np.testing.assert_allclose(jax.grad(once)(X), jax.grad(plain)(X), rtol=1e-14)
    x = jnp.array([0.3, 0.7])
    np.testing.assert_allclose(jax.hessian(once)(x), jax.hessian(plain)(x), rtol=1e-13)


def _through_split(m):
    """A stack split by `components`, as the rollouts' rate takes a stage's state."""

    def f(x):
        parts = components(m(jnp.stack([jnp.sin(x[0]) * x[1], x[0] * x[1], jnp.cos(x[1])])))
        return parts[0] * parts[1] + jnp.exp(parts[2]) * parts[0]

    return f


@pytest.mark.slow
@pytest.mark.parametrize("x", [jnp.array([0.4, 1.3]), jnp.array([-1.1, 0.2])])
def test_tangents_materialized_is_the_identity_in_every_mode(x):
    plain, marked = _through_split(lambda s: s), _through_split(tangents_materialized)
    assert marked(x) == plain(x)
    tangent = jnp.array([0.7, -0.2])
    np.testing.assert_allclose(jax.jvp(marked, (x,), (tangent,))[1], jax.jvp(plain, (x,), (tangent,))[1], rtol=1e-14)
    np.testing.assert_allclose(jax.grad(marked)(x), jax.grad(plain)(x), rtol=1e-14)
    np.testing.assert_allclose(jax.hessian(marked)(x), jax.hessian(plain)(x), rtol=1e-13)
    batch = jnp.stack([x, 2 * x])
    np.testing.assert_allclose(jax.vmap(jax.grad(marked))(batch), jax.vmap(jax.grad(plain))(batch), rtol=1e-14)


def test_tangents_materialized_leaves_the_plain_program_alone():
    plain, marked = _through_split(lambda s: s), _through_split(tangents_materialized)
    x = jnp.array([0.4, 1.3])
    assert jax.jit(marked).lower(x).as_text().count("optimization_barrier") == 0
    assert "optimization_barrier" in jax.jit(jax.grad(marked)).lower(x).as_text()
    assert jax.jit(jax.grad(plain)).lower(x).as_text().count("optimization_barrier") == 0


def test_the_plain_layout_marks_nothing_and_an_unknown_one_is_refused():
    """`_layout.laid_out("plain")` turns every mark (`barrier`, `materialized`,
    `tangents_materialized`) into the identity: the program holds no barrier, in value or
    derivative; the default layout keeps them."""
    from needlejax._layout import barrier, laid_out, layout

    def f(x):
        a, b = materialized(jnp.sin(x), jnp.cos(x))
        return jnp.sum(barrier(tangents_materialized(jnp.stack([a, b]))))

    def barriers(kind):
        with laid_out(kind):
            return str(jax.make_jaxpr(jax.grad(f))(0.3)).count("optimization_barrier")

    assert barriers("many") >= 2 and barriers("plain") == 0
    with laid_out("plain"):
        assert layout() == "plain" and float(jax.grad(f)(0.3)) == float(jnp.cos(0.3) - jnp.sin(0.3))
    assert layout() == "many"
    with pytest.raises(ValueError, match="layout"), laid_out("gpu"):
        pass
