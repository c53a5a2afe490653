"""What every stepper is: :class:`Stepper`, advanced by the driver, and :class:`Step`, the
immutable record of one advance.

The steppers themselves are in :mod:`.steppers` (scipy's, CVODE's, RK4) and in
:mod:`.compiled._stepper` (the Radau IIA compiled with a loop); :func:`.steppers.select`
chooses among them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Rhs = Callable[[float, np.ndarray], np.ndarray]
Margin = Callable[[float, np.ndarray], float]
Dense = Callable[[float], np.ndarray]


@dataclass(frozen=True)
class Step:
    """What one advance of a stepper did.

    Attributes
    ----------
    t_old, t_new : float
        The advance's last step spans [t_old, t_new] (an advance of several steps
        passed its earlier ones).
    y : ndarray
        The state at `t_new`.
    dense : callable or None
        ``dense(t)``, the state at t in [t_old, t_new], valid until the next advance
        (None: the stepper has none).
    nsteps, nfev, njev, nlu : int
        Accepted steps and work done by this advance.
    dense_nfev : int
        Right-hand-side calls per call of `dense` (RK4 re-steps; 0 for a polynomial).
    crossing : float or None
        Where the integrator located a margin crossing by itself, within its last
        step (the driver checks it by its boundary rule).
    recorded : tuple or None
        ``(ts, X, evaluated)``: output times the advance recorded itself, the states
        there (rows) and what it evaluated there (the signal vectors and margins).
    failure : str or None
        The integrator's message when it failed (no step was accepted then).
    fault : Exception or None
        A user function's fault inside compiled code (the driver replays it).
    """

    t_old: float
    t_new: float
    y: np.ndarray
    dense: Dense | None = None
    nsteps: int = 0
    nfev: int = 0
    njev: int = 0
    nlu: int = 0
    dense_nfev: int = 0
    crossing: float | None = None
    recorded: tuple | None = None
    failure: str | None = None
    fault: Exception | None = None


def clipped(fn, top: float | None):
    """`fn(t, x)` reading time at most `top` (None: as it is)."""
    if fn is None or top is None:
        return fn
    return lambda tt, xx: fn(min(tt, top), xx)


class Stepper:
    """One integration segment [t0, t_bound], advanced by :meth:`advance`.

    Every stepper takes ``rhs(t, x)`` and ``top``, the latest time it evaluates
    it at: one bit before a cut, where the blocks jump, so a stage at
    ``t_bound`` reads the values held before the jump (:func:`clipped`). It keeps
    its integrator; what an advance did comes back as a :class:`Step`.
    """

    def advance(self, steps_left: int) -> Step:
        """Take at least one step (at most `steps_left` where the stepper batches)."""
        raise NotImplementedError


__all__ = [
    "clipped", "Dense", "Margin", "Rhs", "Step", "Stepper",
]
