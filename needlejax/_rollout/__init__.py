"""The rollouts and their solvers: `base.py` (`AbstractSolver`), `fixed.py` (`FixedStep` and
its methods), `adaptive.py` (`Adaptive`), `rollout.py` (`simulate`, `simulate_endpoint`,
`simulate_path`, `propagate`)."""

from .adaptive import Adaptive as Adaptive
from .base import AbstractSolver as AbstractSolver
from .fixed import RK4 as RK4
from .fixed import AbstractFixedMethod as AbstractFixedMethod
from .fixed import FixedStep as FixedStep
from .rollout import propagate as propagate
from .rollout import simulate as simulate
from .rollout import simulate_endpoint as simulate_endpoint
from .rollout import simulate_path as simulate_path
