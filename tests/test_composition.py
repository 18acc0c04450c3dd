"""The library leaves the process alone and composes under a user's own transformations:
`jax.jit(jax.vmap(...))` of a rollout, of `p_success`'s per-sample judge and of `plan` give
what the unbatched calls give; a library call starts no thread, installs no signal handler,
leaves the garbage collector as it was, and its results carry no wall-clock field."""

import gc
import signal
import subprocess
import sys
import textwrap
import threading

import jax
import jax.numpy as jnp
import numpy as np
import planners
import pytest

import needlejax as nj

PSI = nj.PeriodicStretch(amplitude=0.2, omega=np.pi / 24)
NEEDLE = nj.Needle(0.0468, 1.0)
CONTROLS = nj.controls([(1, 6.0), (0, 5.0), (1, 6.0)])
ENTRY = jnp.array([0.0, 0.0, 0.3])
# The nominal needle ends at (9.09, 6.07), passing the obstacle's corner: a mixed case.
SPACE_BOUNDS = [-2.0, -4.0, 22.0, 14.0]
SPACE = nj.workspace(SPACE_BOUNDS, [nj.rectangle([6.0, 4.2], [0.8, 0.5])], nj.rectangle([9.0, 6.0], [0.4, 0.4]))
NOISE = nj.Noise(curvature_sd=0.005, angle_sd=0.03, time_sd=0.5, tissue_sd={"amplitude": 0.05})


def test_jit_of_vmap_of_simulate_endpoint_is_each_call():
    times = jnp.array([0.0, 3.0, 7.5])
    batched = jax.jit(jax.vmap(lambda t: nj.simulate_endpoint(PSI, NEEDLE, CONTROLS, ENTRY, t).real))(times)
    for i, t in enumerate(times):
        one = nj.simulate_endpoint(PSI, NEEDLE, CONTROLS, ENTRY, float(t)).real
        np.testing.assert_allclose(batched[i], one, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_jit_of_vmap_of_the_per_sample_judge_is_p_success():
    estimate = nj.p_success(PSI, NEEDLE, CONTROLS, ENTRY, 0.0, SPACE, NOISE, samples=300, seed=4)
    assert 0 < estimate.p_success < 1  # a mixed case: the outcomes can disagree
    judge = jax.jit(jax.vmap(lambda i: nj.sample_outcome(PSI, NEEDLE, CONTROLS, ENTRY, 0.0, SPACE, NOISE, i, seed=4)))
    outcome, distance = judge(jnp.arange(300))
    np.testing.assert_array_equal(np.asarray(outcome), estimate.outcome)
    np.testing.assert_allclose(np.asarray(distance), estimate.final_distance, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_jit_of_vmap_of_plan_runs_at_a_fixed_capacity():
    """Under the user's `jit` the tree cannot grow: a capacity too small for the budget ends
    the plan with `Stop.capacity`, as the docs say; one large enough plans what a Python
    call plans."""
    problem = planners.from_random(1)
    seeds = jnp.array([0, 1])
    small = nj.PlannerConfig(iterations=400, capacity=16, stop="budget")
    full = nj.PlannerConfig(iterations=60, stop="budget")
    for config in (small, full):
        many = jax.jit(jax.vmap(lambda s, c=config: nj.plan(problem.problem(key=s), config=c)))(seeds)
        for i in range(2):
            one = nj.plan(problem.problem(key=int(seeds[i])), config=config)
            count = int(one.tree.count)
            assert int(many.tree.count[i]) == count
            assert int(many.tree.stop[i]) == int(one.tree.stop)
            np.testing.assert_array_equal(many.tree.parent[i, :count], one.tree.parent[:count])
    assert int(many.tree.stop[0]) == nj.Stop.budget
    stopped = jax.jit(lambda p: nj.plan(p, config=small))(problem.problem())
    assert int(stopped.tree.stop) == nj.Stop.capacity


@pytest.mark.slow
def test_a_library_call_leaves_the_process_alone():
    before = (threading.active_count(), signal.getsignal(signal.SIGINT), gc.isenabled())
    estimate = nj.p_success(PSI, NEEDLE, CONTROLS, ENTRY, 0.0, SPACE, NOISE, samples=64)
    nj.plan(planners.from_random(2).problem(), config=nj.PlannerConfig(iterations=30))
    assert (threading.active_count(), signal.getsignal(signal.SIGINT), gc.isenabled()) == before
    assert not any("seconds" in field for field in nj.SuccessEstimate._fields + nj.RobustInsertion._fields)
    assert estimate.samples == 64


@pytest.mark.slow
def test_ctrl_c_stops_a_long_p_success_between_its_chunks():
    """Python's own handler (the library installs none): SIGINT after the first chunk of a
    40-chunk estimate raises `KeyboardInterrupt` at the end of the chunk running, not at the
    estimate's end."""
    code = textwrap.dedent(f"""
        import sys
        import jax
        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp, numpy as np
        import needlejax as nj
        from needlejax._success.estimate import CHUNK
        psi, needle = nj.PeriodicStretch(amplitude=0.2, omega=np.pi / 24), nj.Needle(0.0468, 1.0)
        space = nj.workspace({SPACE_BOUNDS}, [], nj.rectangle([9.0, 6.0], [0.4, 0.4]))
        try:
            nj.p_success(psi, needle, nj.controls([(1, 6.0)]), jnp.array([0.0, 0.0, 0.3]), 0.0, space,
                         nj.Noise(angle_sd=0.03), samples=40 * CHUNK,
                         on_progress=lambda done, total: print(done, total, flush=True))
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(0)
        print("finished", flush=True)
    """)
    process = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = process.stdout.readline().split()  # one chunk done: the loop is running
    assert len(first) == 2, process.communicate(timeout=60)[1]
    process.send_signal(signal.SIGINT)
    rest, stderr = process.communicate(timeout=120)
    lines = rest.split("\n")
    assert process.returncode == 0 and "interrupted" in lines and "finished" not in lines, stderr
    done = [int(line.split()[0]) for line in lines if line and line != "interrupted"]
    assert max(done, default=int(first[0])) < int(first[1])  # stopped short of the end
