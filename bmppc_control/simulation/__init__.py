"""The simulation layer: one driver for every kind of run.

- :mod:`.steppers`: scipy's solvers, SUNDIALS CVODE and fixed-step RK4, and
  the Radau IIA compiled with a loop (:mod:`.compiled._radau`), each advance returning
  an immutable record of what it did; :func:`~.steppers.select` chooses one;
- :mod:`.driver`: the integration loop over the segments between cut instants:
  work counters, budgets, the output grid, the funnel watch (one boundary rule,
  one event finder), and the :class:`Trajectory`;
- :mod:`.status`: :class:`Status`, the one vocabulary of how a run ended;
- :mod:`.watch`: one margin, one initial check and one exit record;
- :mod:`.diagram`: a block diagram evaluated in one ordered pass;
- :mod:`.compiled`: the same loop generated and compiled with numba, cached;
- :mod:`.continuous`: :func:`simulate` (a continuous loop, numpy or compiled);
- :mod:`.sampled`: :func:`simulate_sampled`, with the sample instants as cuts;
- :mod:`.options`: the options every run takes, checked at the boundary;
- :mod:`.results`: :class:`SimulationResponse` and :class:`SolverStats`.
"""

from .._warnings import (
    BMPPCWarning,
    CacheWarning,
    FunnelExitWarning,
    FunnelMarginWarning,
    SampledReferenceWarning,
    SolverWarning,
)
from ..blocks.law import FunnelExit
from .continuous import simulate, simulate_keywords
from .driver import NEAR_BOUNDARY, STATUS, Trajectory, integrate
from .options import (
    ALIASES,
    DEFAULT_ATOL,
    DEFAULT_METHOD,
    DEFAULT_RTOL,
    MAX_GRID_POINTS,
    SOLVE_IVP_KEYS,
    check_run_options,
    run_options,
)
from .results import (
    SUCCESS_MESSAGE,
    FunnelExitError,
    SimulationResponse,
    SolverStats,
    finish,
)
from .sampled import SAMPLED_METHODS, SampledStats, simulate_sampled
from .status import CHECK_STATUSES, RUN_STATUSES, Status
from .steppers import CVODE, SCIPY_METHODS

__all__ = [
    "ALIASES", "BMPPCWarning", "CHECK_STATUSES", "CVODE", "CacheWarning", "DEFAULT_ATOL",
    "DEFAULT_METHOD",
    "DEFAULT_RTOL", "FunnelExit", "FunnelExitError", "FunnelExitWarning", "FunnelMarginWarning",
    "NEAR_BOUNDARY", "RUN_STATUSES", "Status",
    "MAX_GRID_POINTS", "SAMPLED_METHODS", "SCIPY_METHODS", "SOLVE_IVP_KEYS", "STATUS",
    "SUCCESS_MESSAGE", "SampledReferenceWarning", "SampledStats", "SimulationResponse",
    "SolverStats", "SolverWarning", "Trajectory", "check_run_options", "finish", "integrate",
    "run_options", "simulate", "simulate_keywords", "simulate_sampled",
]
