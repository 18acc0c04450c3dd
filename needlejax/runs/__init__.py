"""What the command line does, as library functions a notebook can call: simulate, sweep,
plan, optimize and judge (under uncertainty) a scenario, and draw the thesis's figures, compiled and timed, with exactly the results the command prints.

    from needlejax import runs, scenario
    run = runs.plan_scenario(scenario.load("scenarios/plan_single_obstacle.toml"))
    run.result            # what `needlejax plan ... --json` prints
    run.plan, run.check   # the arrays behind it
    run.save("out/")      # what `--out out/` writes

Each function compiles once per shape: another scenario of the same sizes reuses the
compilation (and, under the command line, the persistent compilation cache).

Each name is imported on first use (PEP 562): the command line installs its Ctrl-C
handler (`catch_interrupts`) before JAX is imported.
"""

import importlib

_EXPORTS = {
    "Blocked": ".._batches",
    "device_mesh": ".._batches",
    "THESIS": "._figures",
    "scenario_figures": "._figures",
    "thesis_figures": "._figures",
    "catch_interrupts": "._interrupts",
    "interrupted": "._interrupts",
    "use_executable_cache": "._executables",
    "RunError": "._io",
    "compiled": "._io",
    "floats": "._io",
    "save_result": "._io",
    "write_atomically": "._io",
    "write_json": "._io",
    "OptimizeRun": "._optimize",
    "optimize_scenario": "._optimize",
    "PlanRun": "._plan",
    "PlanSummary": "._plan",
    "plan_scenario": "._plan",
    "PATHS_DRAWN": "._robust",
    "RobustRun": "._robust",
    "robust_scenario": "._robust",
    "SimulationRun": "._simulate",
    "simulate_scenario": "._simulate",
    "SWEEP_ROWS_PRINTED": "._sweeps",
    "PlanSweepRun": "._sweeps",
    "SweepRun": "._sweeps",
    "parse_sweep": "._sweeps",
    "plan_sweep_scenario": "._sweeps",
    "sweep_scenario": "._sweeps",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        try:  # a submodule, such as `runs._plan`, reached as an attribute
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError:
            raise AttributeError(f"module 'needlejax.runs' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value  # once loaded, a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
