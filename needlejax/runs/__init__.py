"""What the command line does, as library functions a notebook can call: simulate, sweep,
plan, optimise and judge (under uncertainty) a scenario, and draw the thesis's figures, compiled and timed, with exactly the results the command prints.

    from needlejax import runs, scenario
    run = runs.plan_scenario(scenario.load("scenarios/plan_single_obstacle.toml"))
    run.result            # what `needlejax plan ... --json` prints
    run.plan, run.check   # the arrays behind it
    run.save("out/")      # what `--out out/` writes

Each function compiles once per shape: another scenario of the same sizes reuses the
compilation (and, under the command line, the persistent compilation cache).
"""

from .._batches import Blocked as Blocked
from .._batches import device_mesh as device_mesh
from ._figures import THESIS as THESIS
from ._figures import scenario_figures as scenario_figures
from ._figures import thesis_figures as thesis_figures
from ._io import RunError as RunError
from ._io import compiled as compiled
from ._io import floats as floats
from ._io import save_result as save_result
from ._io import write_atomically as write_atomically
from ._io import write_json as write_json
from ._optimize import OptimizeRun as OptimizeRun
from ._optimize import optimize_scenario as optimize_scenario
from ._plan import VERIFY_BUCKET as VERIFY_BUCKET
from ._plan import VERIFY_SOLVER as VERIFY_SOLVER
from ._plan import PlanRun as PlanRun
from ._plan import PlanSummary as PlanSummary
from ._plan import plan_scenario as plan_scenario
from ._robust import PATHS_DRAWN as PATHS_DRAWN
from ._robust import RobustRun as RobustRun
from ._robust import robust_scenario as robust_scenario
from ._simulate import SimulationRun as SimulationRun
from ._simulate import simulate_scenario as simulate_scenario
from ._sweeps import SWEEP_ROWS_PRINTED as SWEEP_ROWS_PRINTED
from ._sweeps import PlanSweepRun as PlanSweepRun
from ._sweeps import SweepRun as SweepRun
from ._sweeps import parse_sweep as parse_sweep
from ._sweeps import plan_sweep_scenario as plan_sweep_scenario
from ._sweeps import sweep_scenario as sweep_scenario
