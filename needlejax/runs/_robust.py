"""Judging a scenario's insertion under its `[uncertainty]`: `needlejax robust`, P(success)
from sampled needles (`p_success`), and the JSON the command prints."""

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._success import SuccessEstimate, p_success
from ..scenario import Scenario
from ._compiled import CompiledCalls
from ._io import save_result

PATHS_DRAWN = 200
"""How many sampled needles the fan figure draws."""


@dataclasses.dataclass
class RobustRun:
    """One scenario's insertion judged under uncertainty: what `needlejax robust` prints,
    and the estimate behind it."""

    scenario: Scenario
    """The scenario."""
    estimate: SuccessEstimate
    """P(success), the failure counts, each sample's outcome and the drawn paths."""
    result: dict
    """What `robust --json` prints."""

    def save(self, directory: str | Path) -> list[Path]:
        """Write `robust_paths.png`, `robust_distance.png` and `robust.json`, as `--out` does.

        Args:
            directory: where to write; created if missing.

        Returns:
            The paths written.
        """
        psi, _, controls, _, t0 = self.scenario.problem()
        end = float(t0) + float(np.sum(np.asarray(controls.duration)))

        def draw(folder):
            from .. import plotting  # on first use: plotting imports matplotlib

            return plotting.save_robust(self.estimate, psi, self.scenario.workspace(), end, folder)

        return save_result(directory, draw, "robust.json", self.result)


def robust_scenario(
    scenario: Scenario,
    *,
    paths: int = PATHS_DRAWN,
    devices: int | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> RobustRun:
    """P(success) of a scenario's `[insertion]` under its `[uncertainty]` (no noise without
    it), judged against `[workspace]` and `[target]` with `[planner] goal`.

    Args:
        scenario: a loaded scenario, 2D or 3D.
        paths: how many sampled needles to keep for the figures.
        devices: how many devices to shard the samples over (default all).
        on_progress: `on_progress(done, samples)` after each chunk of samples.

    Returns:
        The `RobustRun`.

    Raises:
        ScenarioError: for a missing section (`[workspace]` and `[target]` first: without
            them an insertion cannot be judged).
    """
    scenario.require("workspace", "target")
    scenario.require("needle", "tissue", "entry", "insertion")
    settings = scenario.uncertainty_settings()
    psi, needle, controls, entry, t0 = scenario.problem()
    samples = settings["samples"]
    calls = CompiledCalls()
    estimate = p_success(
        psi, needle, controls, entry, t0, scenario.workspace(), scenario.noise(),
        goal=scenario.planner_settings()["goal"], samples=samples, seed=settings["seed"],
        paths=min(paths, samples), devices=devices, on_progress=on_progress, call=calls,
    )  # fmt: skip
    result = {
        "status": "ok",
        "p_success": estimate.p_success,
        "ci": list(estimate.ci),
        "samples": estimate.samples,
        "failures": estimate.failures,
        "compile_seconds": calls.compile_seconds,
        "seconds": calls.run_seconds,  # the samples' chunks (and drawn paths), not the input checks
    }
    return RobustRun(scenario, estimate, result)
