"""BM-PPC designed from the plant's model, to requirements, every figure verified by runs.

One module per step of :func:`ppc_design`, each a function returning a frozen record, and
the short pipeline that calls them in order:

1. :mod:`.reach`: the input exact tracking needs against the actuator (:func:`ideal_input`);
2. :mod:`.small_signal` and :mod:`.barrier`: candidates in the two regimes of the law,
   wide inner funnels (the law nearly linear) and narrow ones (``|xi|`` near 1);
3. :mod:`.verify`: each candidate run nominally and perturbed, and judged;
4. :mod:`.tolerances`: what each survives, by bisection; :mod:`.front`: the trade-off;
5. :mod:`.pipeline`: :func:`ppc_design` and its :class:`PPCDesignResult`.

:mod:`.task` holds the task and the requirements every step reads.
"""

from .front import FrontPoint, pareto
from .pipeline import Candidate, PPCDesignResult, ppc_design
from .reach import DesignWarning, ideal_input
from .small_signal import K_from_gains, gains_from_K, log_boost
from .task import NOISE_DT, NOISE_SEEDS, Requirements, Task
from .tolerances import Tolerance, Tolerances, measure, tolerance, tolerances
from .verify import XI_HOLD, Verification, verify

__all__ = [
    "Candidate", "DesignWarning", "FrontPoint", "gains_from_K", "ideal_input", "K_from_gains",
    "log_boost", "measure", "NOISE_DT", "NOISE_SEEDS", "pareto", "ppc_design",
    "PPCDesignResult", "Requirements", "Task", "Tolerance", "tolerance", "Tolerances",
    "tolerances", "Verification", "verify", "XI_HOLD",
]
