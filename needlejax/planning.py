"""The planner's parts, for those who change it (`docs/planner.md`, "Extension points"):
its pieces (`Pieces`, `Propagator`, the goal tests, `segment_valid`), the `Tree` a plan
carries, the replay of a plan's edges, the goal candidates a robust plan chooses among, and
the accurate re-simulation a plan is verified by. `plan`, `PlanningProblem`, `PlannerConfig`,
`Plan`, `Stop` and `check_plan` are top-level names.

    from needlejax import planning
    plan = nj.plan(problem, config=config, propagate=planning.Propagator(...))
"""

from ._planning import Pieces as Pieces
from ._planning import Propagator as Propagator
from ._planning import Tree as Tree
from ._planning import goal_along as goal_along
from ._planning import goal_at_end as goal_at_end
from ._planning import goal_test as goal_test
from ._planning import segment_valid as segment_valid
from ._planning.replay import VERIFY_BUCKET as VERIFY_BUCKET
from ._planning.replay import VERIFY_SOLVER as VERIFY_SOLVER
from ._planning.replay import PlanCheck as PlanCheck
from ._planning.replay import edge_paths as edge_paths
from ._planning.replay import plan_path as plan_path
from ._planning.robust import goal_candidates as goal_candidates

__all__ = [
    "Pieces",
    "PlanCheck",
    "Propagator",
    "Tree",
    "VERIFY_BUCKET",
    "VERIFY_SOLVER",
    "edge_paths",
    "goal_along",
    "goal_at_end",
    "goal_candidates",
    "goal_test",
    "plan_path",
    "segment_valid",
]
