"""needlejax: bevel-tip needle insertion in moving tissue, in JAX.

Tissue maps are plain functions `psi(p, t)`; the motion model is derived from them by
autodiff; rollouts are batched with `vmap` and differentiable end to end.
"""

import importlib.metadata

from .geometry import Workspace as Workspace
from .geometry import rectangle as rectangle
from .geometry import workspace as workspace
from .kinematics import Needle as Needle
from .kinematics import canonical_rate as canonical_rate
from .kinematics import real_rate as real_rate
from .kinematics import relative_speed as relative_speed
from .kinematics import tissue_turn_rate as tissue_turn_rate
from .kinematics import to_real as to_real
from .rollout import STATUS_NAMES as STATUS_NAMES
from .rollout import Adaptive as Adaptive
from .rollout import Controls as Controls
from .rollout import Endpoint as Endpoint
from .rollout import FixedStep as FixedStep
from .rollout import TipPath as TipPath
from .rollout import Trajectory as Trajectory
from .rollout import controls as controls
from .rollout import needle_body as needle_body
from .rollout import simulate as simulate
from .rollout import simulate_endpoint as simulate_endpoint
from .rollout import simulate_path as simulate_path
from .rrt import STOP_NAMES as STOP_NAMES
from .rrt import Plan as Plan
from .rrt import PlannerConfig as PlannerConfig
from .rrt import Tree as Tree
from .rrt import check_plan as check_plan
from .rrt import extract_plan as extract_plan
from .rrt import grow as grow
from .rrt import plan_tree as plan_tree
from .tissue import Jet as Jet
from .tissue import determinant as determinant
from .tissue import identity as identity
from .tissue import jacobian as jacobian
from .tissue import jacobian_derivative as jacobian_derivative
from .tissue import jacobian_rate as jacobian_rate
from .tissue import jet as jet
from .tissue import linear_stretch as linear_stretch
from .tissue import periodic_stretch as periodic_stretch
from .tissue import scale as scale

try:
    __version__ = importlib.metadata.version("needlejax")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"
