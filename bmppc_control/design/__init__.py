"""Design by simulation: tuning searches, parallel sweeps, the largest safe sample period.

- :mod:`.ppc`: :func:`ppc_design`, a design from the plant's model to requirements, with
  the front of verified designs between a tight band and robustness;
- :mod:`.tune`: :func:`tune`, Remark 8's procedure, a search for gains that keep every funnel;
- :mod:`.sweep`: :func:`sweep`, many runs in parallel, one summary row each;
- :mod:`.sampling`: :func:`largest_safe_period` of a sampled controller;
- :mod:`.protocol`: :func:`tune_baseline`, the one tuning protocol of a comparison.
"""

from .ppc import DesignWarning, FrontPoint, PPCDesignResult, ppc_design
from .protocol import BaselineTuning, tune_baseline
from .sampling import PeriodSearch, largest_safe_period
from .sweep import CaseTimeout, SweepInterrupted, SweepResult, sweep
from .tune import Design, Trial, TuneResult, tune

__all__ = [
    "BaselineTuning", "CaseTimeout", "Design", "DesignWarning", "FrontPoint",
    "largest_safe_period",
    "PeriodSearch", "ppc_design", "PPCDesignResult", "sweep", "SweepInterrupted", "SweepResult",
    "Trial", "tune", "tune_baseline", "TuneResult",
]
