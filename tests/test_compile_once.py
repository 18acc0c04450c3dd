"""Compile once, by design: the public rollouts and the optimizer are jitted inside, so a
second call with new values of the same shapes traces nothing (`eqx.debug` counts traces)."""

import gc

import equinox as eqx
import jax.numpy as jnp
import optax
import pytest
from command import ROOT

import needlejax as nj
from needlejax import runs, scenario
from needlejax._optimize import multistart as _optimize
from needlejax._rollout import rollout as _rollout

NEEDLE = nj.Needle(curvature=0.0468, speed=10.0)
CONTROLS = nj.controls([(1, 1.0), (-1, 1.0)])


def traces(function):
    return eqx.debug.get_num_traces(function)


@pytest.mark.slow
@pytest.mark.parametrize(
    "public, compiled",
    [
        (nj.simulate_endpoint, _rollout._endpoint),
        (nj.simulate_path, _rollout._compiled_path),
        (nj.simulate, _rollout._trajectory),
    ],
)
def test_a_second_rollout_with_new_values_does_not_trace(public, compiled):
    solver = nj.FixedStep(steps=8)
    first = public(nj.PeriodicStretch(0.2, 2.0), NEEDLE, CONTROLS, jnp.array([0.0, 30.0, 0.3]), 0.0, solver=solver)
    before = traces(compiled)
    second = public(
        nj.PeriodicStretch(0.1, 1.0), nj.Needle(0.05, 9.0), nj.controls([(-1, 2.0), (1, 0.5)]),
        jnp.array([1.0, 29.0, -0.2]), 0.7, solver=solver, min_determinant=1e-6,
    )  # fmt: skip
    assert traces(compiled) == before
    # New values, new answers: the compiled code is not a stale constant.
    assert not jnp.allclose(jnp.atleast_2d(first.canonical)[-1], jnp.atleast_2d(second.canonical)[-1])
    # A new shape (three segments) traces once more.
    public(
        nj.PeriodicStretch(0.2, 2.0), NEEDLE, nj.controls([(1, 1.0)] * 3), jnp.array([0.0, 30.0, 0.3]), solver=solver
    )
    assert traces(compiled) == before + 1


def _run_optimizer(**settings):
    base = nj.Insertion(entry=jnp.zeros(3), entry_time=jnp.asarray(0.0), controls=nj.controls([(1, 10.0)]))
    freedom, objective = nj.Freedom(entry_angle=True), nj.Objective(center=jnp.array([10.0, 5.0]))
    return nj.optimize_insertion(
        nj.Identity(), nj.Needle(0.05, 1.0), base, objective, freedom, starts=2, steps=3,
        solver=nj.FixedStep(8), **settings,
    )  # fmt: skip


def test_an_optimizer_by_name_compiles_once_for_every_learning_rate():
    _run_optimizer(optimizer="adam", learning_rate=0.05)
    before = traces(_optimize._optimize_insertion)
    slow, fast = (
        _run_optimizer(optimizer="adam", learning_rate=0.01),
        _run_optimizer(optimizer="adam", learning_rate=0.2),
    )
    assert traces(_optimize._optimize_insertion) == before
    assert not jnp.allclose(slow.value, fast.value)  # the rate reached the compiled code


def test_an_optax_object_compiles_once_per_object():
    adam = optax.adam(0.05)
    _run_optimizer(optimizer=adam)
    before = traces(_optimize._optimize_insertion)
    _run_optimizer(optimizer=adam)
    assert traces(_optimize._optimize_insertion) == before
    _run_optimizer(optimizer=optax.adam(0.05))  # a new object is a new static setting
    assert traces(_optimize._optimize_insertion) == before + 1


@pytest.mark.parametrize(
    "settings, argument",
    [
        ({"optimizer": "adamw"}, "optimizer"),
        ({"optimizer": "adam", "learning_rate": -1.0}, "learning_rate"),
        ({"optimizer": optax.sgd(0.1), "learning_rate": 0.1}, "learning_rate"),
        ({"optimizer": 3}, "optimizer"),
    ],
)
def test_bad_optimizer_settings_are_refused_by_name(settings, argument):
    with pytest.raises(nj.InputError, match=argument):
        _run_optimizer(**settings)


PLANNER_PIECES = ("grow", "first_run", "_widen_jit", "_advance_jit", "_finish_jit")


def planner_traces():
    from needlejax._planning import rrt

    return {name: traces(getattr(rrt, name)) for name in PLANNER_PIECES}


@pytest.mark.slow
def test_the_command_plans_a_shipped_scenario_at_one_capacity():
    """Every node of the budget fits one array: one executable, and a second run of the same
    shapes with another seed compiles nothing."""
    path = ROOT / "scenarios" / "plan_complex_obstacle_found.toml"
    first = runs.plan_scenario(scenario.load(path))
    before = planner_traces()
    second = runs.plan_scenario(scenario.load(path, ["planner.seed=7"]))
    assert planner_traces() == before
    assert int(first.plan.tree.stop) != nj.Stop.capacity and first.config.capacity == first.plan.tree.time.shape[0]
    assert int(second.plan.tree.count) != int(first.plan.tree.count)  # another tree from the same executable


@pytest.mark.slow
def test_the_command_grows_a_tree_without_compiling_again(monkeypatch):
    """A budget too large for one array grows as `plan` grows it, each capacity compiled
    once: a second run traces nothing, and the tree is the library's."""
    from needlejax._planning import config
    from needlejax.runs import _plan

    monkeypatch.setattr(config, "INITIAL_CAPACITY", 256)
    monkeypatch.setattr(_plan, "FULL_CAPACITY", 0)
    path = ROOT / "scenarios" / "plan_single_obstacle.toml"
    runs.plan_scenario(scenario.load(path))
    before = planner_traces()
    loaded = scenario.load(path, ["planner.seed=3"])
    run = runs.plan_scenario(loaded)
    assert planner_traces() == before
    assert int(run.plan.tree.count) > 256  # it grew
    library = nj.plan(loaded.planning_problem(), config=loaded.planner_config())
    assert jnp.array_equal(
        run.plan.tree.canonical[: int(run.plan.tree.count)], library.tree.canonical[: int(library.tree.count)]
    )


@eqx.filter_jit
def _collector_state(x):
    _SEEN.append(gc.isenabled())  # Python, at trace time
    return x + 1


_SEEN: list[bool] = []


@pytest.mark.parametrize("enabled", [True, False])
def test_compiling_pauses_the_garbage_collector_and_restores_it(enabled):
    """`compiled` traces with Python's cyclic collector off, and leaves it as it found it,
    also when two threads compile at once and end in either order."""
    import threading

    from needlejax.runs._compiled import _COLLECTOR, compiled, forget_compiled

    forget_compiled()
    (gc.enable if enabled else gc.disable)()
    try:
        _SEEN.clear()
        compiled(_collector_state, jnp.zeros(3))
        assert _SEEN == [False] and gc.isenabled() is enabled
        for order in ((0, 1), (1, 0)):
            entered, done = [threading.Event() for _ in range(2)], [threading.Event() for _ in range(2)]

            def hold(entered, done):
                with _COLLECTOR.paused():
                    entered.set()
                    done.wait()

            threads = [threading.Thread(target=hold, args=pair) for pair in zip(entered, done, strict=True)]
            for thread, event in zip(threads, entered, strict=True):
                thread.start()
                event.wait()
            assert not gc.isenabled()
            done[order[0]].set()
            threads[order[0]].join()
            assert not gc.isenabled()  # the other still compiles
            done[order[1]].set()
            threads[order[1]].join()
            assert gc.isenabled() is enabled
    finally:
        gc.enable()


def test_compiling_aside_gives_what_compiled_gives_and_its_errors():
    """`compiled_aside` compiles in a thread of its own: its future holds the executable
    `compiled` then returns at once from its store, and an error comes out of `result()`."""
    from needlejax.runs._compiled import compiled, compiled_aside, forget_compiled

    forget_compiled()
    executable, seconds = compiled_aside(_collector_state, jnp.ones(3)).result()
    assert seconds > 0 and jnp.array_equal(executable(jnp.ones(3)), jnp.full(3, 2.0))
    assert compiled(_collector_state, jnp.zeros(3)) == (executable, 0.0)  # the same shapes
    failing = compiled_aside(_collector_state, "not an array")
    with pytest.raises(TypeError):
        failing.result()
