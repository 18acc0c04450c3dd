"""The scenario format: its sections and keys, what each expects, and its defaults, which are
those of the classes the keys configure (`PlannerConfig`, `PlanningProblem`, `Adaptive`,
`FixedStep`, `Needle`, `Freedom`, `optimize_insertion`, `robust_plan`; the
`robust_*` keys of `[optimize]` leave `robust_insertion`'s)."""

import dataclasses
import inspect
import math
from typing import Any

from .._needle.planar import Needle
from .._optimize import LEAST_SQUARES, UNTIL, Freedom, optimize_insertion
from .._planning import GOAL_TESTS, STOP_RULES, PlannerConfig, PlanningProblem, longest_child_steps
from .._planning.robust import robust_plan
from .._rollout import Adaptive, FixedStep
from .._uncertainty import NOISE_SOURCES


class ScenarioError(ValueError):
    """A scenario that cannot be used; `str(error)` is the one-line message for the user."""


class IgnoredKeyWarning(UserWarning):
    """A scenario key the chosen settings do not use (`learning_rate` with a least-squares
    optimizer); the command prints it as one line on standard error."""


_NUMBER = "a finite number"
_REQUIRED = object()


def _default(owner, name: str) -> Any:
    """The default of `name` in a class's fields or a function's signature: the scenario's
    defaults are the defaults of what they configure."""
    field = {f.name: f for f in dataclasses.fields(owner)}.get(name) if dataclasses.is_dataclass(owner) else None
    if field is not None and field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    if field is not None and field.default is not dataclasses.MISSING:
        value = field.default
    else:  # a function's, or a class's own `__init__`'s (`Freedom`'s)
        value = inspect.signature(owner).parameters[name].default
    return list(value) if isinstance(value, tuple) else value


def _choices(values) -> str:
    """`'"a" or "b"'` for a message."""
    quoted = [f'"{v}"' for v in values]
    return ", ".join(quoted[:-1]) + f" or {quoted[-1]}" if len(quoted) > 1 else quoted[0]


SOLVER_METHODS = ("adaptive", "fixed")
"""`[solver] method`: `Adaptive` or `FixedStep`."""
OPTIMIZERS = (*LEAST_SQUARES, "adam", "lbfgs")
"""`[optimize] optimizer`: optimistix's `levenberg_marquardt` (the default) or `gauss_newton`
on the residuals, or optax's `adam` or `lbfgs` on the loss."""
ROBUST_OPTIMIZERS = ("adam", "lbfgs")
"""`[optimize] robust_optimizer`: gradient optimizers (least squares does not apply to P̃)."""
OPTIMIZE_MODES = ("plan", "aim")
"""`[optimize] mode`: plan from candidate entries and refine, or aim an `[insertion]`."""
OBJECTIVES = ("nominal", "robust")
"""`[optimize] objective`: the nominal optimum alone, or then the most probable insertion
near it under `[uncertainty]` (`robust_insertion`)."""

# section -> key -> (expected kind, default); _REQUIRED marks keys without a default.
_SCHEMA: dict[str, dict[str, tuple[str, Any]]] = {
    "needle": {
        "curvature": (_NUMBER, _REQUIRED),
        "speed": (_NUMBER, _REQUIRED),
        "rotation_time": (_NUMBER, _default(Needle, "rotation_time")),
    },
    "entry": {
        "x": (_NUMBER, _REQUIRED),
        "y": (_NUMBER, _REQUIRED),
        "angle": (_NUMBER, _REQUIRED),
        "time": (_NUMBER, _default(PlanningProblem, "entry_time")),
    },
    "insertion": {"segments": ("a list of {bevel, duration} tables", _REQUIRED)},
    "workspace": {"bounds": ("[xmin, ymin, xmax, ymax]", _REQUIRED), "obstacles": ("a list of polygons", [])},
    "target": {
        "center": ("[x, y]", None),
        "half_size": ("[hx, hy]", None),
        "polygon": ("a polygon [[x, y], ...]", None),
    },
    "planner": {
        "segment_time": (_NUMBER, None),
        "segment_times": ("a non-empty list of positive times (s)", None),
        "goal": (_choices(GOAL_TESTS), _default(PlannerConfig, "goal")),
        "iterations": ("an integer", _default(PlannerConfig, "iterations")),
        "batch": ("an integer", _default(PlannerConfig, "batch")),
        "goal_bias": (_NUMBER, _default(PlanningProblem, "goal_bias")),
        "clearance": (_NUMBER, _default(PlanningProblem, "clearance")),
        "stop": (_choices(STOP_RULES), _default(PlannerConfig, "stop")),
        "seed": ("an integer", 0),
        "steps": ("an integer", _default(PlannerConfig, "steps")),
        "capacity": ("an integer", _default(PlannerConfig, "capacity")),
        "rolls": ("an integer", _default(PlannerConfig, "rolls")),
        "duties": ("a list of duty cycles in [0, 1]", list(_default(PlannerConfig, "duties"))),
    },
    "solver": {
        "method": (_choices(SOLVER_METHODS), None),
        "rtol": (_NUMBER, _default(Adaptive, "rtol")),
        "atol": (_NUMBER, _default(Adaptive, "atol")),
        "saves": ("an integer", _default(Adaptive, "saves")),
        "max_steps": ("an integer", _default(Adaptive, "max_steps")),
        "steps": ("an integer", _default(FixedStep, "steps")),
    },
    "optimize": {
        "mode": (_choices(OPTIMIZE_MODES), OPTIMIZE_MODES[0]),
        "free": ("a non-empty list of free values", ["entry.angle"]),
        "angle_range": ("[lo, hi] (rad)", _default(Freedom, "angle_range")),
        "time_range": ("[lo, hi] (s)", _default(Freedom, "time_range")),
        "entry_edge": ("[[x0, y0], [x1, y1]]", _default(Freedom, "entry_edge")),
        "starts": ("an integer", _default(optimize_insertion, "starts")),
        "steps": ("an integer", _default(optimize_insertion, "steps")),
        "optimizer": (_choices(OPTIMIZERS), OPTIMIZERS[0]),
        "learning_rate": (_NUMBER, None),
        # None: "first" for a least-squares optimizer, "all" for a gradient one (no convergence).
        "until": (_choices(UNTIL), None),
        "direction_cone": (_NUMBER, float(_default(Freedom, "direction_cone"))),
        "seed": ("an integer", 0),
        "objective": (_choices(OBJECTIVES), OBJECTIVES[0]),
        # No defaults filled in (robust_insertion's apply): a key the file gives and the
        # nominal objective does not use is one the command can warn about.
        "robust_optimizer": (_choices(ROBUST_OPTIMIZERS), None),
        "robust_steps": ("an integer", None),
        "robust_samples": ("an integer", None),
        "robust_learning_rate": (_NUMBER, None),
    },
    "uncertainty": {  # docs/uncertainty.md: standard deviations (default 0) and the sampling
        **{f"{source}_sd": (_NUMBER, 0.0) for source in NOISE_SOURCES},
        "tissue_sd": ("a table of relative standard deviations by map parameter", {}),
        "samples": ("an integer", 10000),
        "seed": ("an integer", 0),
        "temperature": (_NUMBER, 0.05),
        "candidates": ("an integer", _default(robust_plan, "candidates")),
    },
}
"""What each section's keys expect, and their defaults."""
_SECTIONS = (
    "needle", "tissue", "entry", "insertion", "workspace", "target", "planner", "solver", "optimize", "uncertainty",
)  # fmt: skip

# A scenario is 3D when [entry] has z (docs/model3d.md): its entry and segments differ.
_ENTRY_3D: dict[str, tuple[str, Any]] = {
    "x": (_NUMBER, _REQUIRED),
    "y": (_NUMBER, _REQUIRED),
    "z": (_NUMBER, _REQUIRED),
    "direction": ("[dx, dy, dz] (the canonical tangent)", _REQUIRED),
    "bevel": ("[bx, by, bz] (the side the needle curves towards)", _REQUIRED),
    "time": (_NUMBER, 0.0),
}
_TARGET_3D: dict[str, tuple[str, Any]] = {"center": ("[x, y, z]", _REQUIRED), "radius": (_NUMBER, _REQUIRED)}
_WORKSPACE_3D: dict[str, tuple[str, Any]] = {
    "bounds": ("[xmin, ymin, zmin, xmax, ymax, zmax]", _REQUIRED),
    "spheres": ("a list of {center, radius} tables", []),
    "capsules": ("a list of {a, b, radius} tables", []),
}
_OPTIMIZE_3D: dict[str, tuple[str, Any]] = _SCHEMA["optimize"] | {
    "free": ("a non-empty list of free values", ["entry.direction"]),
}
_SPATIAL = {"entry": _ENTRY_3D, "target": _TARGET_3D, "workspace": _WORKSPACE_3D, "optimize": _OPTIMIZE_3D}
"""The sections whose keys differ in a 3D scenario."""
_SEGMENT_2D = ("bevel", "duration", "duty")
_SEGMENT_3D = ("duration", "roll", "spin", "duty")


def _did_you_mean(name: str, known) -> str:
    """`"; did you mean 'x'?"` for the closest known name, or nothing."""
    import difflib

    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _max_steps(settings) -> int | None:
    """`PlannerConfig.max_steps` for several segment times: `ceil(steps·max/min)`."""
    times = settings["segment_times"]
    if len(times) < 2:
        return None
    return longest_child_steps(settings["steps"], min(times), max(times))
