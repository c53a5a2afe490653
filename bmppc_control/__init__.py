"""bmppc_control: bidirectional-modification prescribed performance control.

A python-control extension implementing Ni, Huang, Rovithakis and Yan,
"Low-Complexity Control Under Input Saturation and Performance Constraints:
A Bidirectional Modification Scheme". Each block is a
`control.NonlinearIOSystem` with named signals; wire them with
:func:`closed_loop` or `control.interconnect` and run :func:`simulate`.
"""

from .analysis import (
    ConstraintReport,
    Theorem2Bounds,
    check_conditions,
    constraint_report,
    feasible_rho0,
    theorem2_bounds,
)
from .closed_loop import closed_loop, reference_signal
from .examples import Scenario, paper_example, paper_plant, paper_reference
from .law import FunnelLaw, PPCLaw, PPCSignals, ppc_law, ppc_signals
from .mappings import Mapping, get_mapping
from .modification import SigmaGenerator, sigma_generator
from .performance import ExponentialPerformance, PerformanceFunction
from .plants import StrictFeedbackPlant, strict_feedback_plant
from .plotting import plot_response
from .saturation import Saturation, saturation
from .simulation import (
    BMPPCWarning,
    FunnelExit,
    FunnelExitError,
    FunnelExitWarning,
    SolverStats,
    SolverWarning,
    simulate,
)

__version__ = "0.1.0"

__all__ = [
    "BMPPCWarning", "ConstraintReport", "ExponentialPerformance", "FunnelExit",
    "FunnelExitError", "FunnelExitWarning", "FunnelLaw", "Mapping", "PPCLaw", "PPCSignals",
    "PerformanceFunction", "Saturation", "Scenario", "SigmaGenerator", "SolverStats",
    "SolverWarning", "StrictFeedbackPlant", "Theorem2Bounds", "check_conditions",
    "closed_loop", "constraint_report", "feasible_rho0", "get_mapping", "paper_example",
    "paper_plant", "paper_reference", "plot_response", "ppc_law", "ppc_signals", "reference_signal",
    "saturation", "sigma_generator", "simulate", "strict_feedback_plant", "theorem2_bounds",
]
