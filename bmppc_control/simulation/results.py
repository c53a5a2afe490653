"""What a run returns: a python-control response with declared funnel and solver fields."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

from control import TimeResponseData

from .._warnings import FunnelExitWarning, SolverWarning
from ..blocks.law import FunnelExit

#: The message of a run that reached its final time (on every path and method).
SUCCESS_MESSAGE = "The solver successfully reached the end of the integration interval."


@dataclass
class SolverStats:
    """Work done by the ODE solver in one :func:`~bmppc_control.simulate` call."""

    method: str
    nfev: int
    njev: int
    nlu: int
    nsteps: int
    wall_time: float
    #: How the right-hand side was evaluated: "compiled" (numba, see
    #: bmppc_control.simulation.compiled), "ordered" (one dependency-ordered numpy pass) or
    #: "python-control" (its repeated passes, for a diagram with an algebraic loop).
    path: str = "ordered"
    #: Why the compiled path was not taken, when it was tried.
    note: str = ""

    def __str__(self) -> str:
        return (f"{self.method} ({self.path}): {self.nsteps} steps, {self.nfev} rhs calls, "
                f"{self.njev} Jacobians, {self.nlu} LU decompositions, {self.wall_time:.3f} s")


class SimulationResponse(TimeResponseData):
    """A `control.TimeResponseData` with the funnel watch's findings as declared fields.

    It is what :func:`~bmppc_control.simulate` and
    :func:`~bmppc_control.simulate_sampled` return; everything python-control
    does with a response (``resp.plot()``, ``t, y = resp``, ``to_pandas()``)
    works on it unchanged.

    Parameters
    ----------
    *args, **kwargs
        As for `control.TimeResponseData`.
    funnel_exit : FunnelExit or None
        Where and when a funnel was left (None: every funnel held).
    solver_stats : SolverStats or SampledStats
        The work the run took.
    dt : float or None
        The controller's sample period (None for a continuous loop).
    """

    def __init__(self, *args, funnel_exit: FunnelExit | None = None, solver_stats=None,
                 dt: float | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.funnel_exit = funnel_exit
        self.solver_stats = solver_stats
        self.dt = dt


class FunnelExitError(RuntimeError):
    """Raised by ``simulate(..., on_exit="raise")`` at a funnel exit.

    Attributes
    ----------
    exit : FunnelExit
    response : SimulationResponse
        The response up to the exit.
    """

    def __init__(self, exit: FunnelExit, response: TimeResponseData) -> None:
        super().__init__(str(exit))
        self.exit, self.response = exit, response


def outcome(traj, watch, law_inputs, stopped: str) -> tuple[FunnelExit | None, str]:
    """``(funnel exit or None, message)`` of a driver `Trajectory`: the exit recorded at
    its exit point by `watch` (law inputs from ``law_inputs(t, x)``), and the message of
    a run that held, left a funnel (with the solver's reason when it failed there), or
    stopped early (`stopped`)."""
    exit_ = None
    if traj.exit_point is not None:
        te, xe = traj.exit_point
        exit_ = watch.exit(te, law_inputs(te, xe))
    if traj.status == 0:
        return exit_, SUCCESS_MESSAGE
    if exit_ is not None:
        return exit_, f"{exit_} (solver: {traj.message})" if traj.solver_failed else str(exit_)
    return exit_, stopped


def finish(out: SimulationResponse, on_exit: str, failure: str | None) -> SimulationResponse:
    """Return `out`, warn or raise per `on_exit` (`failure`: a solver or budget message
    when the run stopped early without an exit)."""
    exit_ = out.funnel_exit
    if on_exit == "quiet":
        return out
    if exit_ is not None:
        if on_exit == "raise":
            raise FunnelExitError(exit_, out)
        warnings.warn(out.message, FunnelExitWarning, stacklevel=3)
    elif failure:
        warnings.warn(failure, SolverWarning, stacklevel=3)
    return out


__all__ = [
    "finish", "FunnelExitError", "outcome", "SimulationResponse", "SolverStats",
    "SUCCESS_MESSAGE",
]
