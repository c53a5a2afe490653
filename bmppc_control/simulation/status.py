"""How a run ended, in one vocabulary from the driver to the sweep's rows.

:class:`Status` is the one status type of the package: the driver's
:class:`~bmppc_control.simulation.driver.Trajectory` and a
:class:`~bmppc_control.simulation.results.SimulationResponse` carry one of
:data:`RUN_STATUSES`; :func:`~bmppc_control.analysis.check_response` gives one of
:data:`CHECK_STATUSES` (a verdict on a response, which may be any response of
python-control's); a :func:`~bmppc_control.design.sweep` row gives a check's status,
or ``FAILED`` for a case that raised and ``NOT_RUN`` for a case an interruption left.

Each member is a ``str`` equal to its value (``Status.EXIT == "exit"``), so
tables, CSV files and comparisons with the strings of earlier releases read the
value.
"""

from __future__ import annotations

import enum


class Status(str, enum.Enum):
    """How a run, or a check of a response, ended; the value is its printed name."""

    #: The run reached its final time (every watched funnel's margin stayed > 0).
    FINISHED = "finished"
    #: A funnel was left: its margin came to or below 0 (the run ends at the crossing).
    EXIT = "exit"
    #: The solver could not advance next to a funnel boundary and no crossing was located.
    STALLED = "stalled"
    #: The solver failed (a sweep row: the case raised before or while simulating).
    FAILED = "failed"
    #: A budget (max_steps, max_wall_time) ran out.
    BUDGET = "budget"
    #: A user function failed (the run raises its UserFunctionError).
    ERROR = "error"
    #: A check: the response reached its final time with every funnel kept.
    HELD = "held"
    #: A check: the response ended before its final time (solver failure or budget).
    STOPPED = "stopped"
    #: A sweep row: the case was not run (the sweep was interrupted).
    NOT_RUN = "not run"

    def __str__(self) -> str:
        return self.value

    __format__ = str.__format__

    @property
    def meaning(self) -> str:
        """One sentence saying what the status means."""
        return _MEANING[self]


_MEANING = {
    Status.FINISHED: "the final time was reached (every funnel held: its margin stayed > 0)",
    Status.EXIT: "a funnel was left: its margin came to or below 0, located by root finding "
                 "(the run ends at the crossing; it is invalid from there on)",
    Status.STALLED: "the solver could not advance next to a funnel boundary, and no crossing "
                    "was located: neither an exit nor a hold (the margin says how near)",
    Status.FAILED: "the solver failed (in a sweep row: the case raised before or while "
                   "simulating)",
    Status.BUDGET: "a budget (max_steps, max_wall_time) ran out",
    Status.ERROR: "a user function failed (see Trajectory.error)",
    Status.HELD: "reached its final time with every funnel kept",
    Status.STOPPED: "ended before its final time (solver failure or budget); every funnel "
                    "held up to there, which says nothing about the rest of the horizon",
    Status.NOT_RUN: "not run (the sweep was interrupted first)",
}

#: What a run (a Trajectory, a SimulationResponse) ends with.
RUN_STATUSES = (Status.FINISHED, Status.EXIT, Status.STALLED, Status.FAILED, Status.BUDGET,
                Status.ERROR)
#: What :func:`~bmppc_control.analysis.check_response` finds.
CHECK_STATUSES = (Status.HELD, Status.EXIT, Status.STALLED, Status.STOPPED)


__all__ = [
    "CHECK_STATUSES", "RUN_STATUSES", "Status",
]
