"""The planner: `config.py` (its settings), `problem.py` (the problem and its children),
`sampling.py`, `pieces.py` (what the loop sees: propagator, validity, goal test), `growth.py`
(one tree on fixed-capacity arrays), `tree.py` (the tree and its plan), `rrt.py` (`plan`),
`replay.py` (re-simulating a plan) and `robust.py` (the most probable plan of a tree)."""

from .config import GOAL_TESTS as GOAL_TESTS
from .config import INITIAL_CAPACITY as INITIAL_CAPACITY
from .config import STOP_RULES as STOP_RULES
from .config import PlannerConfig as PlannerConfig
from .config import Stop as Stop
from .config import child_steps as child_steps
from .config import longest_child_steps as longest_child_steps
from .config import path_steps as path_steps
from .config import with_max_steps as with_max_steps
from .growth import CHUNK as CHUNK
from .growth import LANES as LANES
from .pieces import GoalTest as GoalTest
from .pieces import Pieces as Pieces
from .pieces import Propagator as Propagator
from .pieces import Validity as Validity
from .pieces import goal_along as goal_along
from .pieces import goal_at_end as goal_at_end
from .pieces import goal_test as goal_test
from .pieces import segment_valid as segment_valid
from .pieces import truncates as truncates
from .problem import Children as Children
from .problem import PlanningProblem as PlanningProblem
from .problem import check_dimensions as check_dimensions
from .problem import children as children
from .problem import expansion as expansion
from .replay import PlanCheck as PlanCheck
from .replay import check_plan as check_plan
from .replay import edge_paths as edge_paths
from .replay import plan_path as plan_path
from .robust import CANDIDATES as CANDIDATES
from .robust import ROW_BUCKET as ROW_BUCKET
from .robust import RobustPlan as RobustPlan
from .robust import goal_candidates as goal_candidates
from .robust import robust_plan as robust_plan
from .rrt import first_run as first_run
from .rrt import grow as grow
from .rrt import growing as growing
from .rrt import plan as plan
from .sampling import SAMPLE_BLOCK as SAMPLE_BLOCK
from .sampling import Sampler as Sampler
from .sampling import sample_block as sample_block
from .sampling import samples as samples
from .tree import Plan as Plan
from .tree import Tree as Tree
from .tree import branch_controls as branch_controls
