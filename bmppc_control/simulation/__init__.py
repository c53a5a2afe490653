"""The simulation layer: one driver for every kind of run.

- :mod:`.steppers`: SUNDIALS CVODE (default), scipy's solvers and fixed-step RK4,
  one accepted step at a time, each locating its own funnel exit;
- :mod:`.driver`: the integration loop over the segments between cut instants,
  the funnel watch on the output grid, budgets, and the :class:`Trajectory`;
- :mod:`.watch`: one margin, one initial check and one exit record;
- :mod:`.continuous`: :func:`simulate` (a continuous loop, numpy or compiled);
- :mod:`.options`: the options every run takes, checked at the boundary;
- :mod:`.results`: :class:`SimulationResponse` and :class:`SolverStats`.

The sampled-data runs (:func:`~bmppc_control.simulate_sampled`) go through
the same driver, with the sample instants as cuts.
"""

from .._warnings import (
    BMPPCWarning,
    CacheWarning,
    FunnelExitWarning,
    SampledReferenceWarning,
    SolverWarning,
)
from ..law import FunnelExit
from .continuous import simulate
from .driver import EXIT_MARGIN, STATUS, Trajectory, integrate
from .options import (
    ALIASES,
    DEFAULT_ATOL,
    DEFAULT_METHOD,
    DEFAULT_RTOL,
    MAX_GRID_POINTS,
    SOLVE_IVP_KEYS,
    check_run_options,
    run_options,
    simulate_keywords,
)
from .results import (
    SUCCESS_MESSAGE,
    FunnelExitError,
    SimulationResponse,
    SolverStats,
    finish,
)
from .steppers import CVODE, SCIPY_METHODS

__all__ = [
    "ALIASES", "BMPPCWarning", "CVODE", "CacheWarning", "DEFAULT_ATOL", "DEFAULT_METHOD",
    "DEFAULT_RTOL", "EXIT_MARGIN", "FunnelExit", "FunnelExitError", "FunnelExitWarning",
    "MAX_GRID_POINTS", "SCIPY_METHODS", "SOLVE_IVP_KEYS", "STATUS", "SUCCESS_MESSAGE",
    "SampledReferenceWarning", "SimulationResponse", "SolverStats", "SolverWarning",
    "Trajectory", "check_run_options", "finish", "integrate", "run_options", "simulate",
    "simulate_keywords",
]
