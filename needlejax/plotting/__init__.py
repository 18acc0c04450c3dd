"""Figures and animations (matplotlib; nothing in the library imports them, and the backend
is the caller's: the command line picks Agg).

A rollout's figures have the same names for both models: `plotting.planar` draws a planar
`Trajectory`, `plotting.spatial` a 3D one. Plans, sweeps and the entry optimizer have their
figures here; none of them runs a rollout (the runners pass the paths in).
"""

from . import planar as planar
from . import spatial as spatial
from ._common import insertion_length_figure as insertion_length_figure
from ._common import pauses as pauses
from ._common import save_figures as save_figures
from ._common import write_gif as write_gif
from ._optimization import landscape_figure as landscape_figure
from ._optimization import objective_figure as objective_figure
from ._optimization import save_optimization as save_optimization
from ._plans import plan_figure as plan_figure
from ._plans import save_plan as save_plan
from ._plans import snapshots_figure as snapshots_figure
from ._plans import tree_figure as tree_figure
from ._robust import distance_figure as distance_figure
from ._robust import fan_figure as fan_figure
from ._robust import save_robust as save_robust
from ._scene import Scene as Scene
from ._scene import insertion_animation as insertion_animation
from ._scene import save_motion as save_motion
from ._sweeps import sweep_success_figure as sweep_success_figure
