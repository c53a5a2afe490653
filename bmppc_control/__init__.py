"""bmppc_control: bidirectional-modification prescribed performance control.

A python-control extension implementing Ni, Huang, Rovithakis and Yan,
"Low-Complexity Control Under Input Saturation and Performance Constraints:
A Bidirectional Modification Scheme". Each block is a
`control.NonlinearIOSystem` with named signals; wire them with
:func:`closed_loop` or `control.interconnect` and run :func:`simulate`.

The package is layered; each layer imports only from those before it:

- :mod:`bmppc_control.blocks`: the plant, saturation, sigma-generator,
  performance functions, mappings, the law, the baselines, faults, wiring,
  sampled blocks and the checks before a run;
- :mod:`bmppc_control.simulation`: the one integration driver, its steppers,
  the compiled loops, :func:`simulate` and :func:`simulate_sampled`;
- :mod:`bmppc_control.analysis`: checks and reports after a run,
  comparisons and plots;
- :mod:`bmppc_control.design`: :func:`ppc_design`, :func:`tune`, :func:`sweep` and
  :func:`largest_safe_period`;
- :mod:`bmppc_control.paper`: the Section V example, the studies and the CLI.

Here are the names a user calls, and the types they return.
"""

from ._errors import NoCompiledForm, UserFunctionError
from .analysis import (
    ComparisonTable,
    ConstraintReport,
    ResponseCheck,
    RobustnessTable,
    Specification,
    Theorem2Bounds,
    check_response,
    compare,
    constraint_report,
    plot_comparison,
    plot_error_overlay,
    plot_monte_carlo,
    plot_response,
    robustness,
    theorem2_bounds,
)
from .blocks import (
    ActuatorEffectiveness,
    Disturbance,
    ExponentialPerformance,
    FunnelExit,
    FunnelLaw,
    Mapping,
    PerformanceFunction,
    PIDController,
    PPCLaw,
    PPCSignals,
    ReferenceModification,
    ReferenceSignal,
    RefModPPCLaw,
    SampledLoop,
    Saturation,
    SensorNoise,
    SigmaGenerator,
    StandardPPCLaw,
    StepChange,
    StrictFeedbackPlant,
    actuator_effectiveness,
    actuator_lag,
    check_conditions,
    closed_loop,
    disturbance,
    error_feedback,
    feasible_rho0,
    get_mapping,
    lqi_controller,
    lqr_controller,
    pid_controller,
    ppc_law,
    reference_derivatives,
    reference_modification,
    reference_signal,
    refmod_ppc_law,
    sampled,
    sampled_controller,
    sampled_loop,
    saturation,
    sensor_noise,
    sigma_generator,
    standard_ppc_law,
    state_feedback,
    step_change,
    strict_feedback_plant,
)
from .design import (
    BaselineTuning,
    CaseTimeout,
    Design,
    DesignWarning,
    FrontPoint,
    PeriodSearch,
    PPCDesignResult,
    SweepInterrupted,
    SweepResult,
    Trial,
    TuneResult,
    largest_safe_period,
    ppc_design,
    sweep,
    tune,
    tune_baseline,
)
from .paper import MonteCarloTable, Scenario, paper_example, paper_plant, paper_reference
from .simulation import (
    BMPPCWarning,
    CacheWarning,
    FunnelExitError,
    FunnelExitWarning,
    FunnelMarginWarning,
    SampledReferenceWarning,
    SampledStats,
    SimulationResponse,
    SolverStats,
    SolverWarning,
    simulate,
    simulate_sampled,
)

__version__ = "0.1.0"

__all__ = [
    "actuator_effectiveness", "actuator_lag", "ActuatorEffectiveness", "BaselineTuning",
    "BMPPCWarning", "CacheWarning", "CaseTimeout", "check_conditions", "check_response",
    "closed_loop", "compare", "ComparisonTable", "constraint_report", "ConstraintReport",
    "Design", "DesignWarning", "disturbance", "Disturbance", "error_feedback",
    "ExponentialPerformance", "feasible_rho0", "FrontPoint", "FunnelExit", "FunnelExitError",
    "FunnelExitWarning", "FunnelLaw", "FunnelMarginWarning", "get_mapping",
    "largest_safe_period", "lqi_controller", "lqr_controller", "Mapping", "MonteCarloTable",
    "NoCompiledForm",
    "paper_example", "paper_plant", "paper_reference", "PerformanceFunction", "PeriodSearch",
    "pid_controller", "PIDController", "plot_comparison", "plot_error_overlay",
    "plot_monte_carlo", "plot_response", "ppc_design", "ppc_law", "PPCDesignResult", "PPCLaw",
    "PPCSignals", "reference_derivatives", "reference_modification", "reference_signal",
    "ReferenceModification", "ReferenceSignal", "refmod_ppc_law", "RefModPPCLaw",
    "ResponseCheck", "robustness", "RobustnessTable", "sampled", "sampled_controller",
    "sampled_loop", "SampledLoop", "SampledReferenceWarning", "SampledStats", "saturation",
    "Saturation", "Scenario", "sensor_noise", "SensorNoise", "sigma_generator",
    "SigmaGenerator", "simulate", "simulate_sampled", "SimulationResponse", "SolverStats",
    "SolverWarning", "Specification", "standard_ppc_law", "StandardPPCLaw", "state_feedback",
    "step_change", "StepChange", "strict_feedback_plant", "StrictFeedbackPlant", "sweep",
    "SweepInterrupted", "SweepResult", "theorem2_bounds", "Theorem2Bounds", "Trial", "tune",
    "tune_baseline", "TuneResult", "UserFunctionError",
]
