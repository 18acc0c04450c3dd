"""The entry optimizer: gradient descent (optax) or least squares (optimistix) on a
differentiable insertion outcome over the values left free — entry angle, entry time, entry
point along an edge, segment durations, 3D direction and rolls — from many starts in one
vmapped call (`docs/model.md`, "Choosing the entry").

`freedom.py` (what may change, and how a coordinate reaches its range), `objective.py` (what
is minimised), `gradients.py` (which mode differentiates it), `descent.py` and
`least_squares.py` (the two solvers), `multistart.py` (the entry points, from many starts).
"""

from .descent import GRADIENT_OPTIMIZERS as GRADIENT_OPTIMIZERS
from .descent import Descent as Descent
from .descent import descend as descend
from .descent import named_optimizer as named_optimizer
from .freedom import FREE_VALUES as FREE_VALUES
from .freedom import PLANAR_VALUES as PLANAR_VALUES
from .freedom import SPATIAL_VALUES as SPATIAL_VALUES
from .freedom import Freedom as Freedom
from .freedom import Insertion as Insertion
from .gradients import FORWARD_MODE_MAX_PARAMETERS as FORWARD_MODE_MAX_PARAMETERS
from .gradients import gradient_mode as gradient_mode
from .gradients import resolve_mode as resolve_mode
from .gradients import value_and_gradient as value_and_gradient
from .least_squares import LEAST_SQUARES as LEAST_SQUARES
from .least_squares import REACHED as REACHED
from .least_squares import STARTS_AXIS as STARTS_AXIS
from .least_squares import TOLERANCE as TOLERANCE
from .least_squares import least_squares as least_squares
from .least_squares import least_squares_solver as least_squares_solver
from .multistart import OPTIMIZERS as OPTIMIZERS
from .multistart import UNTIL as UNTIL
from .multistart import Optimized as Optimized
from .multistart import aim as aim
from .multistart import descend_insertion as descend_insertion
from .multistart import optimize_insertion as optimize_insertion
from .objective import OPTIMIZE_SOLVER as OPTIMIZE_SOLVER
from .objective import UNBOUNDED as UNBOUNDED
from .objective import Objective as Objective
from .objective import insertion_loss as insertion_loss
