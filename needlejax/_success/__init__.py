"""Whether a needle succeeds: the judge of one polyline and the Monte-Carlo estimate of
P(success) over sampled needles (`estimate.py`), and its smooth surrogate, rolled out by the
same walk (`surrogate.py`)."""

from .estimate import OUTCOMES as OUTCOMES
from .estimate import NoiselessWarning as NoiselessWarning
from .estimate import SampledPaths as SampledPaths
from .estimate import Schedule as Schedule
from .estimate import SuccessEstimate as SuccessEstimate
from .estimate import p_success as p_success
from .estimate import path_outcome as path_outcome
from .estimate import polyline_schedule as polyline_schedule
from .estimate import sample_outcome as sample_outcome
from .surrogate import smooth_p_success as smooth_p_success
from .surrogate import success_margins as success_margins
