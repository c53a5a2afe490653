"""bmppc_control: bidirectional-modification prescribed performance control.

A python-control extension implementing Ni, Huang, Rovithakis and Yan,
"Low-Complexity Control Under Input Saturation and Performance Constraints:
A Bidirectional Modification Scheme". Each block is a
`control.NonlinearIOSystem` with named signals; wire them with
:func:`closed_loop` or `control.interconnect` and run :func:`simulate`.
"""

from ._errors import UserFunctionError
from .adapters import error_feedback, state_feedback
from .analysis import (
    ConstraintReport,
    ResponseCheck,
    Theorem2Bounds,
    check_conditions,
    check_response,
    constraint_report,
    feasible_rho0,
    theorem2_bounds,
)
from .baselines import (
    lqr_controller,
    pid_controller,
    reference_modification,
    refmod_ppc_law,
    standard_ppc_law,
)
from .closed_loop import ReferenceSignal, closed_loop, reference_signal
from .comparison import ComparisonTable, compare
from .examples import Scenario, paper_example, paper_plant, paper_reference
from .law import FunnelLaw, PPCLaw, PPCSignals, ppc_law, ppc_signals
from .mappings import Mapping, get_mapping
from .modification import SigmaGenerator, sigma_generator
from .performance import ExponentialPerformance, PerformanceFunction
from .plants import StrictFeedbackPlant, strict_feedback_plant
from .plotting import plot_comparison, plot_monte_carlo, plot_response
from .sampled_data import (
    PeriodSearch,
    SampledLoop,
    largest_safe_period,
    sampled,
    sampled_controller,
    sampled_loop,
    simulate_sampled,
)
from .saturation import Saturation, saturation
from .simulation import (
    BMPPCWarning,
    CacheWarning,
    FunnelExit,
    FunnelExitError,
    FunnelExitWarning,
    SampledReferenceWarning,
    SolverStats,
    SolverWarning,
    simulate,
)
from .sweep import CaseTimeout, SweepInterrupted, SweepResult, sweep
from .tuning import Trial, TuneResult, tune

__version__ = "0.1.0"

__all__ = [
    "BMPPCWarning",
    "CacheWarning",
    "CaseTimeout",
    "check_conditions",
    "check_response",
    "closed_loop",
    "compare",
    "ComparisonTable",
    "constraint_report",
    "ConstraintReport",
    "error_feedback",
    "ExponentialPerformance",
    "feasible_rho0",
    "FunnelExit",
    "FunnelExitError",
    "FunnelExitWarning",
    "FunnelLaw",
    "get_mapping",
    "largest_safe_period",
    "lqr_controller",
    "Mapping",
    "paper_example",
    "paper_plant",
    "paper_reference",
    "PerformanceFunction",
    "PeriodSearch",
    "pid_controller",
    "plot_comparison",
    "plot_monte_carlo",
    "plot_response",
    "ppc_law",
    "ppc_signals",
    "PPCLaw",
    "PPCSignals",
    "reference_modification",
    "reference_signal",
    "ReferenceSignal",
    "refmod_ppc_law",
    "ResponseCheck",
    "sampled",
    "sampled_controller",
    "sampled_loop",
    "SampledLoop",
    "SampledReferenceWarning",
    "Saturation",
    "saturation",
    "Scenario",
    "sigma_generator",
    "SigmaGenerator",
    "simulate",
    "simulate_sampled",
    "SolverStats",
    "SolverWarning",
    "standard_ppc_law",
    "state_feedback",
    "strict_feedback_plant",
    "StrictFeedbackPlant",
    "sweep",
    "SweepInterrupted",
    "SweepResult",
    "theorem2_bounds",
    "Theorem2Bounds",
    "Trial",
    "tune",
    "TuneResult",
    "UserFunctionError",
]
