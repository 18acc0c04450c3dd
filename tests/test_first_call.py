"""One needle's rollout at the top level compiles with XLA's elemental emitters
(`needlejax/_first_call.py`); under a transformation it is the program XLA compiles by
default. Both give the same numbers, in 2D and 3D, and neither path breaks the other."""

import equinox as eqx
import jax
import jax.numpy as jnp
import pytest

import needlejax as nj
from needlejax import _first_call
from needlejax._rollout import rollout as _rollout

SOLVER = nj.FixedStep(8)
PLANAR = (
    nj.PeriodicStretch(0.2, jnp.pi / 24), nj.Needle(0.0468, 10.0), nj.controls([(1, 2.0), (-1, 2.0)]),
    jnp.array([0.0, 30.0, 0.1]),
)  # fmt: skip
SPATIAL = (
    nj.Breathing(1.5, jnp.pi / 2, 10.0), nj.spatial.Needle(0.0468, 1.0),
    nj.spatial.controls([(0.0, 0.0, 6.0), (jnp.pi / 2, 0.5, 4.0)]),
    nj.spatial.entry_state(jnp.array([-8.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.2]), jnp.array([0.0, 0.0, 1.0])),
)  # fmt: skip


def test_only_a_call_outside_every_transformation_is_at_the_top_level():
    x = jnp.ones(3)
    assert _first_call.at_top_level((x, 1.0))
    seen = []

    def record(y):
        seen.append(_first_call.at_top_level((y,)))
        return y

    jax.jit(record)(x)  # a tracer argument
    jax.jit(lambda: record(x))()  # a jit around a call that closes over its arguments
    jax.grad(lambda y: record(y).sum())(x)
    jax.vmap(record)(x)
    assert seen == [False, False, False, False]


@pytest.mark.parametrize(
    "problem, solver",
    [
        pytest.param(PLANAR, SOLVER, id="2D"),
        pytest.param(SPATIAL, SOLVER, id="3D", marks=pytest.mark.slow),
        pytest.param(PLANAR, nj.Adaptive(), id="2D-adaptive", marks=pytest.mark.slow),
    ],
)
def test_the_top_level_program_gives_the_numbers_of_xlas_default(problem, solver):
    # The adaptive solver's steps follow its error estimates: rounding could move one.
    public = [nj.simulate] if isinstance(solver, nj.Adaptive) else [nj.simulate, nj.simulate_path, nj.simulate_endpoint]
    for simulate in public:
        quick = simulate(*problem, solver=solver)
        default = jax.jit(lambda s=simulate: s(*problem, solver=solver))()  # the `eqx.filter_jit` path
        for a, b in zip(jax.tree.leaves(quick), jax.tree.leaves(default), strict=True):
            assert jnp.asarray(a).shape == jnp.asarray(b).shape
            assert jnp.allclose(a, b, rtol=0, atol=1e-12), simulate.__name__


def test_each_path_keeps_its_own_program():
    controls = nj.controls([(1, 1.0)] * 5)  # a shape no other test compiles
    traces = lambda: eqx.debug.get_num_traces(_rollout._endpoint)  # noqa: E731
    before = traces()
    nj.simulate_endpoint(*PLANAR[:2], controls, PLANAR[3], solver=SOLVER)
    assert traces() == before + 1
    jax.jit(lambda: nj.simulate_endpoint(*PLANAR[:2], controls, PLANAR[3], solver=SOLVER))()
    assert traces() == before + 2  # the default program, traced apart
    nj.simulate_endpoint(*PLANAR[:2], controls, PLANAR[3] + 0.1, solver=SOLVER)  # new values, both paths
    jax.jit(lambda: nj.simulate_endpoint(*PLANAR[:2], controls, PLANAR[3] + 0.1, solver=SOLVER))()
    assert traces() == before + 2


def test_no_compiler_option_off_a_cpu(monkeypatch):
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert _first_call.compiler_options() is None
    assert not _first_call.at_top_level((jnp.ones(3),))
