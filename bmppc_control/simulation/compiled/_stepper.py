"""The stepper of the compiled Radau IIA (:mod:`._radau`): its state arrays, its advances,
its dense output.

:func:`bmppc_control.simulation.steppers.select` chooses it for ``method="Radau"`` on a
loop compiled with its Radau; the driver advances it as it advances every other stepper.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..step import Rhs, Step, Stepper
from . import _radau


@dataclass(frozen=True)
class RadauDense:
    """The compiled Radau's dense output over one step, copied out of its state:
    ``y(t_old + s h) = y_old + s Q[0] + s^2 Q[1] + s^3 Q[2]``."""

    t_old: float
    h: float
    y_old: np.ndarray
    Q: np.ndarray = field(repr=False)

    def __call__(self, tq: float) -> np.ndarray:
        s = (tq - self.t_old) / self.h
        Q = self.Q
        return self.y_old + s * (Q[0] + s * (Q[1] + s * Q[2]))


class CompiledRadauStepper(Stepper):
    """Radau IIA compiled with the loop: up to :attr:`PAUSE` accepted steps an advance.

    The integrator's state lives in arrays this stepper owns and the compiled
    code updates at each accepted step, so a user function's fault inside a
    step leaves the last accepted step in place: the advance then returns it
    with the fault, which the driver replays
    (:meth:`~bmppc_control.simulation.steppers.Choice.replay`).
    The output times the steps of an advance pass are recorded by the compiled
    code from each step's dense output (:attr:`Step.recorded`).
    """

    #: Accepted steps per advance at most (the driver checks its budgets between them).
    PAUSE = 256
    #: What the kernel's return codes mean (:mod:`._radau`): the one place they are read.
    FAILURE = {_radau.RADAU_FAILED: "Radau: required step size is less than spacing "
                                    "between numbers"}

    def __init__(self, rhs: Rhs, t0: float, x0: np.ndarray, t_bound: float, *, loop,
                 watched: bool, rtol: float, atol: float, max_step: float | None = None,
                 first_step: float | None = None, grid: np.ndarray | None = None,
                 top: float | None = None) -> None:
        self._loop, self._watched = loop, watched
        self.t_bound = float(t_bound)
        self._top = self.t_bound if top is None else float(top)
        self._tol = (float(rtol), float(atol), np.inf if max_step is None else float(max_step))
        grid = np.zeros(0) if grid is None else np.asarray(grid, dtype=float)
        self._grid = np.ascontiguousarray(grid[(grid > t0) & (grid <= self.t_bound)])
        self._rows = _radau.grid_arrays(self._grid, np.size(x0), loop.ny)
        self._state = _radau.radau_state(float(t0), np.array(x0, dtype=float),
                                         float(first_step or 0.0))

    def advance(self, steps_left: int) -> Step:
        S, K = self._state[0], self._state[1]
        rtol, atol, max_step = self._tol
        before = K.copy()
        fault = None
        code = _radau.RADAU_TARGET
        try:
            advance, address = self._loop.radau
            code = advance(address, *self._state, self._loop.P, self._grid, *self._rows,
                           self.t_bound, self._top, rtol, atol, max_step,
                           min(self.PAUSE, steps_left), self._watched)
        except Exception as exc:  # noqa: BLE001 - a user function's fault: replayed
            fault = exc
        work = K - before
        y, y_old, Q = self._state[2], self._state[3], self._state[6]
        t_old, t_new = float(S[1]), float(S[0])
        failure = self.FAILURE.get(code)
        return Step(
            t_old, t_new, y.copy(),
            RadauDense(t_old, float(S[8]), y_old.copy(), Q.copy()) if K[5] == 1 else None,
            nsteps=int(work[0]), nfev=int(work[1]), njev=int(work[2]), nlu=int(work[3]),
            crossing=float(S[6]) if code == _radau.RADAU_EXIT else None,
            recorded=self._recorded(int(before[6]), int(K[6])),
            failure=None if failure is None else f"{failure} (t = {t_new:.9g} s)",
            fault=fault)

    def _recorded(self, k0: int, k1: int) -> tuple | None:
        if k1 <= k0:
            return None
        X, YG, MG = self._rows
        return self._grid[k0:k1].copy(), X[k0:k1].copy(), (YG[k0:k1].copy(), MG[k0:k1].copy())

    def raise_fault(self, exc: Exception, t: float, x: np.ndarray):
        """Raise the user's error of `exc`, a fault of the compiled code, at (t, x)."""
        self._loop.raise_user_fault(exc, t, x)


__all__ = [
    "CompiledRadauStepper", "RadauDense",
]
