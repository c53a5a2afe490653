"""The blocks: each equation of the paper in one place, as python-control systems.

- :mod:`.plants`: the strict-feedback plant (1); :mod:`.saturation`: (2);
- :mod:`.modification`: the sigma-generator (8)-(10);
- :mod:`.performance`: performance functions (19); :mod:`.mappings`: T;
- :mod:`.law`: the PPC recursion (12)-(18) and the law block;
- :mod:`.baselines`: standard PPC and reference modification;
  :mod:`.linear`: two-degree-of-freedom LQR, LQI and PID, the reference-derivative filter;
- :mod:`.faults`: actuator faults, disturbances and sensor noise;
- :mod:`.reference`: the reference y_d as a block; :mod:`.wiring`: :func:`closed_loop`;
  :mod:`.adapters`: python-control controllers on the same signals;
- :mod:`.sampled`: blocks made discrete, and sampled loops;
- :mod:`.conditions`: the checks before a run ((c1), feasible rho_0, (PC) at t0).

Nothing here integrates; :mod:`bmppc_control.simulation` does.
"""

from .adapters import error_feedback, state_feedback
from .baselines import (
    PIDController,
    ReferenceModification,
    RefModPPCLaw,
    StandardPPCLaw,
    lqi_controller,
    lqr_controller,
    pid_controller,
    reference_derivatives,
    reference_modification,
    refmod_ppc_law,
    standard_ppc_law,
)
from .conditions import check_conditions, feasible_rho0, initial_violations
from .faults import (
    ActuatorEffectiveness,
    Disturbance,
    SensorNoise,
    StepChange,
    actuator_effectiveness,
    actuator_lag,
    disturbance,
    sensor_noise,
    step_change,
)
from .law import FunnelExit, FunnelLaw, PPCLaw, PPCSignals, StaticPPCLaw, ppc_law
from .mappings import Mapping, get_mapping
from .modification import SigmaGenerator, sigma_generator
from .performance import ExponentialPerformance, PerformanceFunction
from .plants import StrictFeedbackPlant, strict_feedback_plant
from .reference import ReferenceSignal, reference_signal
from .sampled import SampledLoop, sampled, sampled_controller, sampled_loop
from .saturation import Saturation, saturation
from .wiring import closed_loop

__all__ = [
    "actuator_effectiveness", "actuator_lag", "ActuatorEffectiveness", "check_conditions",
    "closed_loop", "Disturbance", "disturbance", "error_feedback", "ExponentialPerformance",
    "feasible_rho0", "FunnelExit", "FunnelLaw", "get_mapping", "initial_violations",
    "lqi_controller", "lqr_controller", "Mapping", "PerformanceFunction", "pid_controller",
    "PIDController", "ppc_law", "PPCLaw", "PPCSignals", "reference_derivatives",
    "reference_modification", "reference_signal", "ReferenceModification", "ReferenceSignal",
    "refmod_ppc_law", "RefModPPCLaw", "sampled", "sampled_controller", "sampled_loop",
    "SampledLoop", "saturation", "Saturation", "sensor_noise", "SensorNoise", "sigma_generator",
    "SigmaGenerator", "standard_ppc_law", "StandardPPCLaw", "state_feedback", "StaticPPCLaw",
    "step_change", "StepChange", "strict_feedback_plant", "StrictFeedbackPlant",
]
