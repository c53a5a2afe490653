"""What a run returns: a python-control response with declared funnel and solver fields."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from control import TimeResponseData

from .._warnings import FunnelExitWarning, FunnelMarginWarning, SolverWarning
from ..blocks.law import FunnelExit
from .driver import RETRY_CEILING, RETRY_SPAN
from .status import Status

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
        Where and when a funnel was left (None: no funnel was left).
    solver_stats : SolverStats or SampledStats
        The work the run took.
    dt : float or None
        The controller's sample period (None for a continuous loop).
    margin : ndarray or None
        The funnel margin 1 - max ``|xi_{i,j}|`` at each time point (the least
        over the loop's funnel laws; inf without funnels).
    status : Status
        How the run ended, one of :data:`~bmppc_control.simulation.status.RUN_STATUSES`
        (a ``str`` equal to its value): "finished", "exit", "stalled" (the solver
        could not advance next to a funnel boundary, and no crossing was located),
        "failed", "budget" or "error"; see :data:`bmppc_control.simulation.STATUS`.
    """

    def __init__(self, *args, funnel_exit: FunnelExit | None = None, solver_stats=None,
                 dt: float | None = None, margin: np.ndarray | None = None,
                 status: Status | str = Status.FINISHED, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.funnel_exit = funnel_exit
        self.solver_stats = solver_stats
        self.dt = dt
        self.margin = margin
        self.status = Status(status)

    @property
    def min_margin(self) -> float:
        """The least funnel margin over the time points (inf without funnels)."""
        return float(np.min(self.margin)) if self.margin is not None and self.margin.size \
            else np.inf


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
    a run that held, left a funnel, stalled next to a boundary (naming the step and
    channel nearest it and the margin), or stopped early (`stopped`)."""
    if traj.exit_point is not None:
        te, xe = traj.exit_point
        exit_ = watch.exit(te, law_inputs(te, xe))
        return exit_, str(exit_)
    if traj.status is Status.FINISHED:
        return None, SUCCESS_MESSAGE
    if traj.status is Status.STALLED:
        t_s = float(traj.t[-1])
        near = watch.exit(t_s, law_inputs(t_s, traj.x[:, -1]))
        return None, (
            f"the solver could not advance at t = {t_s:.9g} s, where law {near.law!r}'s "
            f"step i={near.step}, channel j={near.channel} is at a funnel margin of "
            f"{float(traj.margin[-1]):.3g} (|xi| = {abs(near.xi):.9g}); no crossing was "
            f"located, so this is neither an exit nor a hold (solver: {stopped}). The run "
            "is valid up to there; taken on from there at looser tolerances (up to "
            f"rtol = {RETRY_CEILING:g}) it crossed no boundary within "
            f"{RETRY_SPAN * max(1.0, abs(t_s)):.3g} s either")
    return None, stopped


def finish(out: SimulationResponse, on_exit: str, failure: str | None,
           rtol: float | None = None) -> SimulationResponse:
    """Return `out`, warn or raise per `on_exit` (`failure`: a solver or budget message
    when the run stopped early without an exit). A run that held with its least margin
    below `rtol`, which its tolerances do not resolve, warns with
    :class:`FunnelMarginWarning`."""
    exit_ = out.funnel_exit
    if on_exit == "quiet":
        return out
    if exit_ is not None:
        if on_exit == "raise":
            raise FunnelExitError(exit_, out)
        warnings.warn(out.message, FunnelExitWarning, stacklevel=3)
    elif failure:
        warnings.warn(failure, SolverWarning, stacklevel=3)
    elif rtol is not None and out.min_margin < rtol:
        warnings.warn("every funnel held, but " + margin_note(out.margin, out.time, rtol),
                      FunnelMarginWarning, stacklevel=3)
    return out


def margin_note(margin: np.ndarray, time: np.ndarray, rtol: float) -> str:
    """Where the least of `margin` (at the times `time`) came below `rtol`, which the
    tolerances do not resolve, said for a message; "" when it did not."""
    if not margin.size or not np.min(margin) < rtol:
        return ""
    k = int(np.argmin(margin))
    return (f"the funnel margin came within {float(margin[k]):.3g} of the boundary at "
            f"t = {float(time[k]):.6g} s, below what rtol = {rtol:g} resolves; run again "
            "with tighter rtol and atol to tell a ride along the boundary from a crossing")


__all__ = [
    "finish", "FunnelExitError", "margin_note", "outcome", "SimulationResponse", "SolverStats",
    "SUCCESS_MESSAGE",
]
