"""The geometry behind the workspaces, for those who build their own: obstacle kinds
(`Polygons`, `Spheres`, `Capsules`), exact distances, crossings and signed distances of points
and polylines, polygon helpers, and random workspaces for tests and benchmarks. The
workspaces themselves (`Workspace`, `SpatialWorkspace`, `workspace`, `spatial_workspace`,
`rectangle`) are top-level names.

    from needlejax import geometry
    geometry.path_clearance(points, workspace.obstacles)
"""

from ._geometry import Ball as Ball
from ._geometry import Capsules as Capsules
from ._geometry import Crossings as Crossings
from ._geometry import Polygons as Polygons
from ._geometry import SpatialObstacles as SpatialObstacles
from ._geometry import Spheres as Spheres
from ._geometry import ball_meeting as ball_meeting
from ._geometry import bounds_exit as bounds_exit
from ._geometry import bounds_margin as bounds_margin
from ._geometry import in_ball as in_ball
from ._geometry import in_bounds as in_bounds
from ._geometry import in_target as in_target
from ._geometry import inside as inside
from ._geometry import obstacle_distance as obstacle_distance
from ._geometry import obstacle_entry as obstacle_entry
from ._geometry import path_clearance as path_clearance
from ._geometry import path_feasible as path_feasible
from ._geometry import polygon_centroid as polygon_centroid
from ._geometry import polygon_crossing as polygon_crossing
from ._geometry import polygons as polygons
from ._geometry import real_outline as real_outline
from ._geometry import segment_segment_distance as segment_segment_distance
from ._geometry import signed_distance as signed_distance
from ._geometry import smooth_signed_distance as smooth_signed_distance
from ._geometry import spatial_path_clearance as spatial_path_clearance
from ._geometry import spatial_path_feasible as spatial_path_feasible
from ._random_workspace.planar import RandomWorkspace as RandomWorkspace
from ._random_workspace.planar import random_workspace as random_workspace
from ._random_workspace.spatial import RandomSpatialWorkspace as RandomSpatialWorkspace
from ._random_workspace.spatial import random_spatial_workspace as random_spatial_workspace

__all__ = [
    "Ball",
    "Capsules",
    "Crossings",
    "Polygons",
    "RandomSpatialWorkspace",
    "RandomWorkspace",
    "SpatialObstacles",
    "Spheres",
    "ball_meeting",
    "bounds_exit",
    "bounds_margin",
    "in_ball",
    "in_bounds",
    "in_target",
    "inside",
    "obstacle_distance",
    "obstacle_entry",
    "path_clearance",
    "path_feasible",
    "polygon_centroid",
    "polygon_crossing",
    "polygons",
    "random_spatial_workspace",
    "random_workspace",
    "real_outline",
    "segment_segment_distance",
    "signed_distance",
    "smooth_signed_distance",
    "spatial_path_clearance",
    "spatial_path_feasible",
]
