"""After a run: funnel checks and reports, comparison tables, plots.

- :mod:`.reports`: :func:`check_response`, :func:`constraint_report`,
  Theorem 2's bounds;
- :mod:`.comparison`: BM-PPC against other controllers on one plant;
- :mod:`.specification`: the task every controller of a comparison is scored against;
- :mod:`.robustness`: the perturbations each controller of a comparison survives;
- :mod:`.plotting`: the paper's figures.

The checks before a run are in :mod:`bmppc_control.blocks.conditions`.
"""

from .comparison import ComparisonTable, compare
from .plotting import plot_comparison, plot_error_overlay, plot_monte_carlo, plot_response
from .reports import (
    STATUS,
    ConstraintReport,
    ResponseCheck,
    Theorem2Bounds,
    check_response,
    constraint_report,
    law_inputs,
    theorem2_bounds,
    vector_signal,
)
from .robustness import RobustnessTable, robustness
from .specification import Specification

__all__ = [
    "check_response", "compare", "ComparisonTable", "constraint_report", "ConstraintReport",
    "law_inputs", "plot_comparison", "plot_error_overlay", "plot_monte_carlo", "plot_response",
    "ResponseCheck", "robustness", "RobustnessTable", "Specification", "STATUS",
    "theorem2_bounds", "Theorem2Bounds", "vector_signal",
]
