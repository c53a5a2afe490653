"""Design by simulation: tuning searches, parallel sweeps, the largest safe sample period.

- :mod:`.ppc_design`: :func:`ppc_design`, a design from the plant's model, with its
  tracking floor and feasibility;
- :mod:`.tune`: :func:`tune`, Remark 8's procedure, a search for gains that keep every funnel;
- :mod:`.sweep`: :func:`sweep`, many runs in parallel, one summary row each;
- :mod:`.sampling`: :func:`largest_safe_period` of a sampled controller.
"""

from .ppc_design import DesignWarning, PPCDesignResult, ppc_design
from .sampling import PeriodSearch, largest_safe_period
from .sweep import CaseTimeout, SweepInterrupted, SweepResult, sweep
from .tune import Design, Trial, TuneResult, tune

__all__ = [
    "CaseTimeout", "Design", "DesignWarning", "PeriodSearch", "PPCDesignResult",
    "SweepInterrupted", "SweepResult", "Trial", "TuneResult", "largest_safe_period",
    "ppc_design", "sweep", "tune",
]
