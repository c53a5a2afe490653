"""After a run: funnel checks and reports, comparison tables, plots.

- :mod:`.reports`: :func:`check_response`, :func:`constraint_report`,
  Theorem 2's bounds;
- :mod:`.comparison`: BM-PPC against other controllers on one plant;
- :mod:`.specification`: the task every controller of a comparison is scored against;
- :mod:`.robustness`: the perturbations each controller of a comparison survives;
- :mod:`.plotting`: the paper's figures.

The checks before a run moved to :mod:`bmppc_control.blocks.conditions`;
their old names here still work for one release, with a DeprecationWarning.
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

_MOVED = ("check_conditions", "feasible_rho0", "initial_violations", "merge_params")


def __getattr__(name: str):
    if name in _MOVED:       # bmppc_control.analysis was one module in release 0.1
        from .._moved import warn_moved
        from ..blocks import conditions

        warn_moved(f"analysis.{name}", ("blocks.conditions",))
        return getattr(conditions, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "check_response", "compare", "ComparisonTable", "constraint_report", "ConstraintReport",
    "law_inputs", "plot_comparison", "plot_error_overlay", "plot_monte_carlo", "plot_response",
    "ResponseCheck", "robustness", "RobustnessTable", "Specification", "STATUS",
    "theorem2_bounds", "Theorem2Bounds", "vector_signal",
]
