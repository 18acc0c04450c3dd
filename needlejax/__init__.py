"""needlejax: bevel-tip needle insertion in moving tissue, in JAX.

Tissue maps are `equinox.Module`s (or plain functions `psi(p, t)`); the motion model is
derived from them by autodiff; rollouts are batched with `vmap` and differentiable end to
end; planning problems are pytrees, so one `vmap` plans many.

The names below are loaded on first use (PEP 562), so `import needlejax` and the command's
`--help` do not import JAX; `dir(needlejax)` lists them all.
"""

import importlib
import importlib.metadata
from typing import TYPE_CHECKING

_EXPORTS = {
    "geometry": ["Workspace", "rectangle", "workspace"],
    "needle3d": ["Controls3", "Needle3", "controls3", "entry_state"],
    "kinematics": ["AbstractNeedle", "Needle", "canonical_rate", "real_rate", "relative_speed", "tissue_turn_rate", "to_real"],
    "rollout": [
        "RK4", "AbstractFixedMethod", "Adaptive", "Controls", "Endpoint", "FixedStep", "Status", "TipPath",
        "controls", "needle_body", "propagate", "simulate", "simulate_endpoint", "simulate_path",
    ],
    "optimize": [
        "Descent", "Freedom", "Insertion", "Objective", "Optimised", "descend", "gradient_mode", "insertion_loss",
        "optimize_insertion", "resolve_mode", "value_and_gradient",
    ],
    "outcomes": ["bounds_penalty", "clearance_penalty", "closest_approach", "final_distance2", "path_length"],
    "planning": [
        "Pieces", "PlannerConfig", "PlanningProblem", "Propagator", "Stop", "goal_along", "goal_at_end", "goal_test",
        "segment_valid",
    ],
    "plans": ["PlanCheck", "check_plan", "edge_paths", "plan_path"],
    "rrt": ["Plan", "Tree", "plan"],
    "tissue": [
        "AbstractMap", "Breathing", "FunctionMap", "Identity", "Identity3", "Jet", "LinearStretch", "PeriodicStretch",
        "PeriodicStretch3", "Scale", "Scale3", "determinant", "jacobian", "jacobian_derivative", "jacobian_rate", "jet",
    ],
    "trajectory": ["Trajectory", "insertion_length"],
    "trajectory3d": ["Trajectory3"],
}  # fmt: skip
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)

try:
    __version__ = importlib.metadata.version("needlejax")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'needlejax' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # once loaded, a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


# What static tools see; tests/test_package.py checks it equals _EXPORTS (diffrax's `X as X` re-exports).
if TYPE_CHECKING:
    from .geometry import Workspace as Workspace
    from .geometry import rectangle as rectangle
    from .geometry import workspace as workspace
    from .kinematics import AbstractNeedle as AbstractNeedle
    from .kinematics import Needle as Needle
    from .kinematics import canonical_rate as canonical_rate
    from .kinematics import real_rate as real_rate
    from .kinematics import relative_speed as relative_speed
    from .kinematics import tissue_turn_rate as tissue_turn_rate
    from .kinematics import to_real as to_real
    from .needle3d import Controls3 as Controls3
    from .needle3d import Needle3 as Needle3
    from .needle3d import controls3 as controls3
    from .needle3d import entry_state as entry_state
    from .optimize import Descent as Descent
    from .optimize import Freedom as Freedom
    from .optimize import Insertion as Insertion
    from .optimize import Objective as Objective
    from .optimize import Optimised as Optimised
    from .optimize import descend as descend
    from .optimize import gradient_mode as gradient_mode
    from .optimize import insertion_loss as insertion_loss
    from .optimize import optimize_insertion as optimize_insertion
    from .optimize import resolve_mode as resolve_mode
    from .optimize import value_and_gradient as value_and_gradient
    from .outcomes import bounds_penalty as bounds_penalty
    from .outcomes import clearance_penalty as clearance_penalty
    from .outcomes import closest_approach as closest_approach
    from .outcomes import final_distance2 as final_distance2
    from .outcomes import path_length as path_length
    from .planning import Pieces as Pieces
    from .planning import PlannerConfig as PlannerConfig
    from .planning import PlanningProblem as PlanningProblem
    from .planning import Propagator as Propagator
    from .planning import Stop as Stop
    from .planning import goal_along as goal_along
    from .planning import goal_at_end as goal_at_end
    from .planning import goal_test as goal_test
    from .planning import segment_valid as segment_valid
    from .plans import PlanCheck as PlanCheck
    from .plans import check_plan as check_plan
    from .plans import edge_paths as edge_paths
    from .plans import plan_path as plan_path
    from .rollout import RK4 as RK4
    from .rollout import AbstractFixedMethod as AbstractFixedMethod
    from .rollout import Adaptive as Adaptive
    from .rollout import Controls as Controls
    from .rollout import Endpoint as Endpoint
    from .rollout import FixedStep as FixedStep
    from .rollout import Status as Status
    from .rollout import TipPath as TipPath
    from .rollout import controls as controls
    from .rollout import needle_body as needle_body
    from .rollout import propagate as propagate
    from .rollout import simulate as simulate
    from .rollout import simulate_endpoint as simulate_endpoint
    from .rollout import simulate_path as simulate_path
    from .rrt import Plan as Plan
    from .rrt import Tree as Tree
    from .rrt import plan as plan
    from .tissue import AbstractMap as AbstractMap
    from .tissue import Breathing as Breathing
    from .tissue import FunctionMap as FunctionMap
    from .tissue import Identity as Identity
    from .tissue import Identity3 as Identity3
    from .tissue import Jet as Jet
    from .tissue import LinearStretch as LinearStretch
    from .tissue import PeriodicStretch as PeriodicStretch
    from .tissue import PeriodicStretch3 as PeriodicStretch3
    from .tissue import Scale as Scale
    from .tissue import Scale3 as Scale3
    from .tissue import determinant as determinant
    from .tissue import jacobian as jacobian
    from .tissue import jacobian_derivative as jacobian_derivative
    from .tissue import jacobian_rate as jacobian_rate
    from .tissue import jet as jet
    from .trajectory import Trajectory as Trajectory
    from .trajectory import insertion_length as insertion_length
    from .trajectory3d import Trajectory3 as Trajectory3
