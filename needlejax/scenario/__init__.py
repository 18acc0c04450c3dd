"""Scenario files (TOML): loading, `--set` overrides and validation (`docs/scenarios.md`), the
library objects a scenario builds, and the map registry its `[tissue] map` key names.

    from needlejax import scenario
    s = scenario.load("scenarios/plan_single_obstacle.toml", ["planner.seed=3"])
    s.problem(), s.planner_settings()
"""

from ._maps import BUILTIN_MAPS as BUILTIN_MAPS
from ._maps import map_parameters as map_parameters
from ._maps import resolve_map as resolve_map
from ._maps import static_parameters as static_parameters
from ._scenario import Scenario as Scenario
from ._schema import IgnoredKeyWarning as IgnoredKeyWarning
from ._schema import ScenarioError as ScenarioError
from ._validate import apply_override as apply_override
from ._validate import ignored_optimize_keys as ignored_optimize_keys
from ._validate import load as load
from ._validate import parse_value as parse_value
from ._validate import validate as validate
