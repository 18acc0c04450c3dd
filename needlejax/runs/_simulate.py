"""Simulating a scenario: the rollout, its insertion length and requested gradients, and the
JSON the command prints."""

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import spatial
from .._first_call import compiler_options
from .._needle._body import insertion_length
from .._needle.planar import Trajectory
from .._results import Endpoint, Status
from .._rollout import simulate, simulate_endpoint, simulate_path
from ..scenario import Scenario
from ._io import RunError, floats, frame, ready, save_result, timed_compile


def _end_and_length(psi, needle, controls, entry, t0, solver):
    path = simulate_path(psi, needle, controls, entry, t0, solver=solver)
    end = Endpoint(path.t[-1], path.canonical[-1], needle.to_real(psi, path.canonical[-1], path.t[-1]), path.status)
    return end, insertion_length(psi, needle, path, path.t[-1])


@dataclasses.dataclass
class SimulationRun:
    """One scenario rolled out: what `needlejax simulate` prints, and the arrays behind it."""

    scenario: Scenario
    """The scenario."""
    endpoint: Endpoint
    """Where the rollout ended."""
    result: dict
    """What `simulate --json` prints."""
    compile_seconds: float
    """Compiling the rollout, s."""

    def trajectory(self) -> Trajectory | spatial.Trajectory:
        """The whole `Trajectory` (computed on demand: the figures need it, the result not).

        Returns:
            The scenario's `Trajectory` (`spatial.Trajectory` in 3D), with the scenario's solver.
        """
        psi, needle, controls, entry, t0 = self.scenario.problem()
        solver = self.scenario.solver()
        return eqx.filter_jit(lambda: simulate(psi, needle, controls, entry, t0, solver=solver))()

    def save(self, directory: str | Path) -> list[Path]:
        """Write the figures and `result.json`, as `--out` does.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """
        from .. import plotting  # on first use: plotting imports matplotlib

        figures = plotting.spatial if self.scenario.dimension == 3 else plotting.planar
        psi, needle = self.scenario.tissue_map(), self.scenario.needle()

        def draw(folder):
            return figures.save_simulation(self.trajectory(), psi, needle, folder)

        return save_result(directory, draw, "result.json", self.result)


_MAP_FAILURES = {
    "singular_map": "the map is singular or orientation-reversing (det J <= 0)",
    "nonfinite": "the map gave NaN or inf (psi or det J is not finite)",
}
"""The statuses that end a single rollout as bad input, and what they say about the map."""


def simulate_scenario(scenario: Scenario, *, grad: Sequence[str] = ()) -> SimulationRun:
    """Roll out a scenario's `[insertion]` with its `[solver]` (adaptive by default).

    Args:
        scenario: a loaded scenario with `[needle]`, `[tissue]`, `[entry]`, `[insertion]`.
        grad: scenario scalars (`"entry.angle"`, `"tissue.amplitude"`, ...) to differentiate
            the final configurations by, in forward mode.

    Returns:
        The `SimulationRun`.

    Raises:
        ScenarioError: for a missing section or an unknown `grad` key.
        RunError: with status `"singular_map"` when the map folds on the path.
    """
    scenario.require("needle", "tissue", "entry", "insertion")
    for key in grad:
        scenario.check_parameter(key)
    solver = scenario.solver()
    base = {key: jnp.asarray(value) for key, value in scenario.parameters().items()}

    def run(values):
        return _end_and_length(*scenario.problem(values), solver)

    # One needle: compiled as the library compiles a top-level `simulate` (`_first_call.py`).
    compiled, compile_seconds = timed_compile(run, base, compiler_options=compiler_options())
    end, length = ready(compiled(base))
    status = Status(int(end.status)).name
    t_end = float(end.t)
    if status in _MAP_FAILURES:
        point = ", ".join(f"{x:.6g}" for x in floats(end.canonical[: scenario.dimension]))
        raise RunError(
            f"{scenario.source}: tissue: {_MAP_FAILURES[status]} at t = {t_end:.6g} s, canonical point ({point})",
            status=status,
        )
    three = scenario.dimension == 3
    result = {
        "status": status,
        "t": t_end,
        "canonical": frame(end.canonical, canonical=True) if three else floats(end.canonical),
        "real": frame(end.real) if three else floats(end.real),
        "insertion_length": float(length),
    }
    if grad:
        # Forward mode: a few named scalars in, six or nine numbers out; it compiles in about
        # half the time of reverse mode through the solver's loop.
        forward = solver.for_mode("forward")

        def ends(selected):
            psi, needle, controls, entry, t0 = scenario.problem({**base, **selected}, varying=grad)
            end = simulate_endpoint(psi, needle, controls, entry, t0, solver=forward)
            if three:  # docs/cli.md: the real position and tangent
                return {"real": {"position": end.real[:3], "tangent": end.real[3:6]}}
            return {"real": end.real, "canonical": end.canonical}

        jacobian = eqx.filter_jit(jax.jacfwd(ends))({key: base[key] for key in grad})
        values = jax.tree.map(floats, jacobian)
        result["grad"] = {key: {space: _pick(values[space], key) for space in values} for key in grad}
    return SimulationRun(scenario, end, result, compile_seconds)


def _pick(derivatives, key):
    """`key`'s derivatives out of a result's `{part: {key: values}}` or `{key: values}`."""
    return derivatives[key] if key in derivatives else {part: values[key] for part, values in derivatives.items()}
