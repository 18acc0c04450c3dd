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
from pathlib import Path

from .._stub import read_stub

_EXPORTS = read_stub(Path(__file__).parent / "__init__.pyi")
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        try:  # a submodule, such as `runs._plan`, reached as an attribute
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as error:
            if error.name != f"{__name__}.{name}":  # a library the submodule needs
                raise
            raise AttributeError(f"module 'needlejax.runs' has no attribute {name!r}") from None
    module, attribute = _EXPORTS[name]
    value = getattr(importlib.import_module(module, __name__), attribute)
    globals()[name] = value  # once loaded, a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
