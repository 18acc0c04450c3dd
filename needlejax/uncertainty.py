"""The sampling behind P(success) (`docs/uncertainty.md`): the draws and their
perturbation's schedule of steps, the Wilson interval, the smooth surrogate's margins, and the
sampled polylines kept for figures. `Noise`, `perturb`, `p_success`, `sample_outcome`,
`smooth_p_success`, `path_outcome`, `SuccessEstimate` and `OUTCOMES` are top-level names.

    from needlejax import uncertainty
    draws = uncertainty.sample_draws(jax.random.key(0), 7, segments=3, dimension=2)
"""

from ._success import NoiselessWarning as NoiselessWarning
from ._success import SampledPaths as SampledPaths
from ._success import Schedule as Schedule
from ._success import polyline_schedule as polyline_schedule
from ._success import success_margins as success_margins
from ._uncertainty import Draws as Draws
from ._uncertainty import draw_noise as draw_noise
from ._uncertainty import sample_draws as sample_draws
from ._uncertainty import wilson_interval as wilson_interval

__all__ = [
    "NoiselessWarning",
    "Draws",
    "SampledPaths",
    "Schedule",
    "draw_noise",
    "polyline_schedule",
    "sample_draws",
    "success_margins",
    "wilson_interval",
]
