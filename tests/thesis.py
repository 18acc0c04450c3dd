"""The thesis's Chapter 4 experiments (section 4.3) as it reports them: each shipped scenario's
entry angle (rad), sample budget n, and whether a plan was found."""

import numpy as np

CHAPTER_4 = {
    "plan_single_obstacle": (np.pi / 3, 400, True),
    "plan_two_obstacles_found": (np.pi / 3, 400, True),
    "plan_two_obstacles_blocked": (-np.pi / 3, 400, False),
    "plan_narrow_passage_found": (0.0, 500, True),
    "plan_narrow_passage_blocked": (np.pi / 3, 500, False),
    "plan_complex_obstacle_found": (2 * np.pi / 5, 1000, True),
    "plan_complex_obstacle_not_found": (5 * np.pi / 14, 1000, False),
}
