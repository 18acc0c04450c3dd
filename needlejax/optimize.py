"""The optimizer's parts (`docs/optimizer.md`): the gradient and least-squares loops and
their modes, the penalties an `Objective` adds up, the multistart result, and the pieces of
`plan_insertion` (candidate entries, the batched verification). `optimize_insertion`, `aim`,
`plan_insertion`, `Insertion`, `Freedom` and `Objective` are top-level names.

    from needlejax import optimize
    value, gradient = optimize.value_and_gradient(loss, z, mode="forward")
"""

from ._optimize import OPTIMIZE_SOLVER as OPTIMIZE_SOLVER
from ._optimize import Descent as Descent
from ._optimize import Optimized as Optimized
from ._optimize import descend as descend
from ._optimize import gradient_mode as gradient_mode
from ._optimize import insertion_loss as insertion_loss
from ._optimize import least_squares as least_squares
from ._optimize import resolve_mode as resolve_mode
from ._optimize import value_and_gradient as value_and_gradient
from ._outcomes import bounds_penalty as bounds_penalty
from ._outcomes import bounds_residuals as bounds_residuals
from ._outcomes import clearance_penalty as clearance_penalty
from ._outcomes import clearance_residuals as clearance_residuals
from ._planned_insertion import Candidates as Candidates
from ._planned_insertion import PlannedInsertion as PlannedInsertion
from ._planned_insertion import candidate_entries as candidate_entries
from ._planned_insertion import check_insertions as check_insertions
from ._planned_insertion import plan_insertions as plan_insertions

__all__ = [
    "OPTIMIZE_SOLVER",
    "Candidates",
    "Descent",
    "Optimized",
    "PlannedInsertion",
    "bounds_penalty",
    "bounds_residuals",
    "candidate_entries",
    "check_insertions",
    "clearance_penalty",
    "clearance_residuals",
    "descend",
    "gradient_mode",
    "insertion_loss",
    "least_squares",
    "plan_insertions",
    "resolve_mode",
    "value_and_gradient",
]
