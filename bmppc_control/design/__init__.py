"""Design by simulation: tuning searches, parallel sweeps, the largest safe sample period.

- :mod:`.tune`: :func:`tune`, a search for gains that keep every funnel;
- :mod:`.sweep`: :func:`sweep`, many runs in parallel, one summary row each;
- :mod:`.sampling`: :func:`largest_safe_period` of a sampled controller;
- :mod:`.protocol`: :func:`tune_baseline`, the one tuning protocol of a comparison.
"""

from .protocol import BaselineTuning, tune_baseline
from .sampling import PeriodSearch, largest_safe_period
from .sweep import CaseTimeout, SweepInterrupted, SweepResult, sweep
from .tune import Design, Trial, TuneResult, tune

__all__ = [
    "BaselineTuning", "CaseTimeout", "Design", "largest_safe_period", "PeriodSearch", "sweep",
    "SweepInterrupted", "SweepResult", "Trial", "tune", "tune_baseline", "TuneResult",
]
