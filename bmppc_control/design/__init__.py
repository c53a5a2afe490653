"""Design by simulation: tuning searches, parallel sweeps, the largest safe sample period.

- :mod:`.tune`: :func:`tune`, a search for gains that keep every funnel;
- :mod:`.sweep`: :func:`sweep`, many runs in parallel, one summary row each;
- :mod:`.sampling`: :func:`largest_safe_period` of a sampled controller.
"""

from .sampling import PeriodSearch, largest_safe_period
from .sweep import CaseTimeout, SweepInterrupted, SweepResult, sweep
from .tune import Design, Trial, TuneResult, tune

__all__ = [
    "CaseTimeout", "Design", "PeriodSearch", "SweepInterrupted", "SweepResult", "Trial",
    "TuneResult", "largest_safe_period", "sweep", "tune",
]
