"""Step controllers: one accepted step at a time, each locating its own funnel exit.

The driver (:mod:`bmppc_control.simulation.driver`) advances a stepper (one
accepted step at a time, or a batch of them), reads the state at the output
times inside the last advance through :meth:`at`, and stops at the first event. Where the exit is
located belongs to the stepper, as a step controller owns its jumps:

- :class:`CvodeStepper`: SUNDIALS CVODE (BDF) through scikit-sundae, with
  CVODE's own root finding on the funnel margin;
- :class:`ScipyStepper`: any ``scipy.integrate.OdeSolver``, the crossing
  found by :func:`crossing` on the step's dense output;
- :class:`CompiledRadauStepper`: Radau IIA compiled with a compiled loop
  (:mod:`bmppc_control.simulation._radau`), which takes up to 256 steps in one
  call, records the output times they pass from their dense output, and
  bisects the crossing on it;
- :class:`RK4Stepper`: classical fixed-step RK4 through the output times
  (the sampled-data default), the crossing found by :func:`crossing` on re-steps.

A margin is ``1 - max |xi|`` (> 0 inside every funnel,
:func:`~bmppc_control.blocks.law.funnel_margin`); the event is its crossing from
positive to non-positive, and nothing else: a margin that stays positive, however
small, is a hold. Every stepper reports the crossing at the earliest instant it
found with a margin <= 0, within a few units in the last place of the root, so
that the exit record shows the funnel left (a root estimate on the inside would
show ``|xi|`` < 1, and at a jump of the loop, the value before it).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, OdeSolver, Radau

from . import _radau

Rhs = Callable[[float, np.ndarray], np.ndarray]
Margin = Callable[[float, np.ndarray], float]

#: scipy's solvers, selectable by name.
SCIPY_METHODS: dict[str, type[OdeSolver]] = {
    "Radau": Radau, "BDF": BDF, "LSODA": LSODA, "RK45": RK45, "RK23": RK23, "DOP853": DOP853,
}
#: The name of SUNDIALS CVODE (BDF, variable order 1-5) in ``method=``.
CVODE = "CVODE"

OK, EVENT, FAILED, BUDGET = "ok", "event", "failed", "budget"

#: Steps that advance t by less than STALL_SPAN * max(1, |t|) all told are not getting on:
#: the driver's stall test, and CVODE's after a call of MAX_CALL_STEPS steps.
STALL_SPAN = 1e-9


def moved(t0: float, t1: float) -> bool:
    """Whether steps from `t0` to `t1` got on: t advanced by STALL_SPAN * max(1, |t1|)."""
    return t1 - t0 >= STALL_SPAN * max(1.0, abs(t1))

#: How close to its root :func:`crossing` locates an exit, in units of the time's ulp.
CROSSING_ULPS = _radau.RADAU_CROSSING_ULPS


def crossing(g: Callable[[float], float], lo: float, hi: float) -> float:
    """The exit instant in (lo, hi] of a margin with ``g(lo) > 0`` and ``not g(hi) > 0``.

    Bisection down to :data:`CROSSING_ULPS` units in the last place of `hi`, keeping
    the bracket; the right end is returned, so ``g`` there is <= 0 (or NaN): the
    funnel is left at the instant reported, at a smooth crossing and at a jump alike.
    """
    tol = CROSSING_ULPS * np.finfo(float).eps * max(abs(hi), 1.0)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if g(mid) > 0:
            lo = mid
        else:
            hi = mid
    return hi


class Budget:
    """The run's budgets on accepted steps and wall time, shared by its segments.

    :meth:`spend` counts one accepted step and says why the run must stop
    (a message) once a budget is used up, or None.
    """

    def __init__(self, max_steps: int | None, max_wall_time: float | None) -> None:
        self.max_steps, self.max_wall_time = max_steps, max_wall_time
        self.steps, self._start = 0, time.perf_counter()

    def left(self, t: float) -> str | None:
        """None while both budgets last; else the message naming the one used up."""
        if self.max_steps is not None and self.steps >= self.max_steps:
            return f"step budget max_steps={self.max_steps} used up at t = {t:.6g} s"
        if self.max_wall_time is not None and \
                time.perf_counter() - self._start > self.max_wall_time:
            return (f"wall-time budget max_wall_time={self.max_wall_time:g} s used up at "
                    f"t = {t:.6g} s")
        return None

    def spend(self, t: float) -> str | None:
        """Count the step just accepted (ending at t); then as :meth:`left`."""
        self.steps += 1
        return self.left(t)


class Stepper:
    """One integration segment [t0, t_bound], advanced by :meth:`step`.

    Every stepper takes ``rhs(t, x)``, ``margin(t, x)`` (or None: no funnels)
    and ``top``, the latest time it evaluates them at: one bit before a cut,
    where the blocks jump, so a stage at ``t_bound`` reads the values held
    before the jump (:func:`clipped`).

    Attributes
    ----------
    t, x : float, ndarray
        Where the last advance ended (an accepted step, or an output time).
    t_old : float
        Where its last step started.
    exit : tuple or None
        ``(t_e, x_e)`` after an advance that returned ``"event"``.
    nfev, njev, nlu : int
        Work counters of this segment.
    """

    #: Whether :meth:`at` serves any time in [t_old, t] (CVODE's reaches back only within
    #: its last internal step, which may start after t_old).
    dense: bool = True

    def __init__(self, t0: float, x0: np.ndarray, budget: Budget) -> None:
        self.t, self.x, self.t_old = float(t0), np.array(x0, dtype=float), float(t0)
        self.budget = budget
        self.exit: tuple | None = None
        self.nfev = self.njev = self.nlu = 0

    def step(self) -> tuple[str, str]:
        """Advance: ``("ok" | "event" | "failed" | "budget", message)``."""
        raise NotImplementedError

    def at(self, tq: float) -> np.ndarray:
        """The state at `tq` within the last advance: in [t_old, t], or an output time
        of `grid` the advance passed (interpolated on the step that passed it)."""
        raise NotImplementedError

    def outputs(self, ts: np.ndarray) -> tuple[np.ndarray, tuple | None]:
        """The states at the output times `ts` (increasing, within the last advance) as
        rows of a (len(ts), nx) array, and what the stepper's own code evaluated there
        (the loop's signal vector as rows, and the margins), or None when it evaluates
        nothing."""
        return np.array([self.at(float(tq)) for tq in ts]).reshape(len(ts), self.x.size), None


def clipped(fn, top: float | None):
    """`fn(t, x)` reading time at most `top` (None: as it is)."""
    if fn is None or top is None:
        return fn
    return lambda tt, xx: fn(min(tt, top), xx)


class _Stop(Exception):
    """Raised inside CVODE's callbacks to end the integration at a budget."""


class CvodeStepper(Stepper):
    """SUNDIALS CVODE, BDF, with root finding on the funnel margin.

    CVODE advances to the next output time by itself (one Python call per
    output time rather than per step: its per-call cost is what a per-step
    loop would pay). Its root function runs at the end of every step, so the
    steps are counted there; the wall-time budget is checked at every
    right-hand-side call, so that a run CVODE cannot advance (``t + h = t``)
    still stops at its budget. A call makes at most :attr:`MAX_CALL_STEPS`
    internal steps: one that ends without moving t by :data:`STALL_SPAN` is a
    failure, not a stall without end.
    """

    dense = False
    #: Internal steps per call at most (CVODE's ``max_num_steps``).
    MAX_CALL_STEPS = 5000
    _TOO_MUCH_WORK = -1          # CV_TOO_MUCH_WORK: MAX_CALL_STEPS steps before the target

    def __init__(self, rhs: Rhs, margin: Margin | None, t0: float, x0: np.ndarray,
                 t_bound: float, *, budget: Budget, rtol: float, atol: float,
                 max_step: float | None = None, first_step: float | None = None,
                 grid: np.ndarray | None = None, top: float | None = None) -> None:
        super().__init__(t0, x0, budget)
        rhs, margin = clipped(rhs, top), clipped(margin, top)
        try:
            from sksundae.cvode import CVODE as _CVODE
        except ImportError:  # pragma: no cover - a dependency of the package
            raise ImportError("method='CVODE' needs scikit-sundae (pip install "
                              "scikit-sundae), or choose a scipy method such as 'Radau'") from None
        self.t_bound = float(t_bound)
        grid = np.zeros(0) if grid is None else grid
        self._targets = [float(v) for v in grid if self.t < v < self.t_bound] + [self.t_bound]
        self._target = self._targets[0]
        self._end = (self.t, self.x.copy())      # the last step end the root function saw

        def f(t, y, yp):
            self.nfev += 1          # counted here: a budget stop returns no result to read
            if budget.max_wall_time is not None:
                why = budget.left(self._end[0])
                if why is not None:
                    raise _Stop(why)
            yp[:] = rhs(t, np.array(y))

        def g(t, y, out):
            x = np.array(y)
            out[0] = 1.0 if margin is None else margin(t, x)
            # the end of an accepted step (one that could not move t counts too)
            if t != self._target and t >= self._end[0]:
                self._end = (t, x)
                why = self.budget.spend(t)
                if why is not None:
                    raise _Stop(why)

        g.terminal, g.direction = [True], [-1]
        self._solver = _CVODE(f, method="BDF", rtol=rtol, atol=atol,
                              max_num_steps=self.MAX_CALL_STEPS, max_step=max_step or 0.0,
                              first_step=first_step or 0.0, eventsfn=g, num_events=1)
        self._solver.init_step(self.t, self.x)

    def step(self) -> tuple[str, str]:
        target = self._targets[0]
        self._target = target
        start = self._end[0]
        try:
            r = self._solver.step(target, method="normal", tstop=self.t_bound)
        except _Stop as stop:
            self.t_old, (self.t, self.x) = self.t, self._end
            return BUDGET, str(stop.args[0])
        self.njev = int(r.njev)
        if not r.success:
            self.t_old, (self.t, self.x) = self.t, self._end
            if r.status == self._TOO_MUCH_WORK and moved(start, self._end[0]):
                return OK, ""        # MAX_CALL_STEPS steps that moved t: go on to the target
            return FAILED, f"CVODE: {r.message}"
        self.t_old, self.t, self.x = self.t, float(np.ravel(r.t)[0]), np.array(r.y).reshape(-1)
        if r.status == 2:           # CV_ROOT_RETURN: CVODE returns the bracket's far end
            self.exit = (self.t, self.x.copy())
            return EVENT, "a funnel was left"
        self._targets.pop(0)
        return OK, ""

    def at(self, tq: float) -> np.ndarray:
        if tq == self.t:
            return self.x.copy()
        return np.array(self._solver.step(tq, method="normal").y).reshape(-1)


class ScipyStepper(Stepper):
    """A ``scipy.integrate.OdeSolver``; the crossing located on its dense output."""

    def __init__(self, rhs: Rhs, margin: Margin | None, t0: float, x0: np.ndarray,
                 t_bound: float, *, budget: Budget, solver: type[OdeSolver], rtol: float,
                 atol: float, max_step: float | None = None, first_step: float | None = None,
                 grid: np.ndarray | None = None, top: float | None = None) -> None:
        super().__init__(t0, x0, budget)
        rhs, margin = clipped(rhs, top), clipped(margin, top)
        extra = {k: v for k, v in (("max_step", max_step), ("first_step", first_step))
                 if v is not None}
        self._solver = solver(rhs, self.t, self.x, t_bound, rtol=rtol, atol=atol, **extra)
        self._margin = margin
        self._dense = None

    def step(self) -> tuple[str, str]:
        why = self.budget.left(self.t)
        if why is not None:
            return BUDGET, why
        s = self._solver
        message = s.step()
        self.nfev, self.njev, self.nlu = int(s.nfev), int(s.njev), int(s.nlu)
        if s.status == "failed":
            return FAILED, str(message)
        self.t_old, self.t, self.x = s.t_old, float(s.t), np.array(s.y)
        self._dense = None               # built when an output time or a crossing needs it
        self.budget.steps += 1
        if self._margin is not None:
            g_new = self._margin(self.t, self.x)
            if not g_new > 0:
                dense = self._interpolant()
                te = crossing(lambda tt: self._margin(tt, dense(tt)), self.t_old, self.t)
                self.exit = (te, self.x.copy() if te == self.t else np.array(dense(te)))
                return EVENT, "a funnel was left"
        return OK, ""

    def _interpolant(self):
        if self._dense is None:
            self._dense = self._solver.dense_output()
        return self._dense

    def at(self, tq: float) -> np.ndarray:
        if tq == self.t:
            return self.x.copy()
        return np.array(self._interpolant()(tq))


class CompiledRadauStepper(Stepper):
    """Radau IIA compiled with the loop: up to :attr:`PAUSE` accepted steps in one call.

    The integrator's state lives in arrays this stepper owns and the compiled
    code updates at each accepted step, so a budget is checked between calls
    and a user function's fault inside a step leaves the last accepted step
    in place. Such a fault is replayed from there by scipy's Radau on the same
    compiled right-hand side, whose call raises the user's error with the
    block, time and state. The output times the steps of a call pass are
    recorded by the compiled code from each step's dense output, so
    :meth:`at` serves any output time since the previous call.
    """

    #: Accepted steps per call at most (the wall-time budget is checked between calls).
    PAUSE = 256

    def __init__(self, rhs: Rhs, margin: Margin | None, t0: float, x0: np.ndarray,
                 t_bound: float, *, budget: Budget, loop, rtol: float, atol: float,
                 max_step: float | None = None, first_step: float | None = None,
                 grid: np.ndarray | None = None, top: float | None = None) -> None:
        super().__init__(t0, x0, budget)
        self._loop, self._rhs, self._watched = loop, clipped(rhs, top), margin is not None
        self.t_bound = float(t_bound)
        self._top = self.t_bound if top is None else float(top)
        self._tol = (float(rtol), float(atol), np.inf if max_step is None else float(max_step))
        grid = np.zeros(0) if grid is None else np.asarray(grid, dtype=float)
        self._grid = np.ascontiguousarray(grid[(grid > self.t) & (grid <= self.t_bound)])
        self._at_grid, self._y_grid, self._m_grid = _radau.grid_arrays(
            self._grid, self.x.size, loop.ny)
        self._advance = loop.radau
        self._state = _radau.radau_state(self.t, self.x, float(first_step or 0.0))

    def step(self) -> tuple[str, str]:
        S, K, y, y_old, f, J, Q = self._state
        rtol, atol, max_step = self._tol
        why = self.budget.left(self.t)
        if why is not None:
            return BUDGET, why
        left = self.PAUSE
        if self.budget.max_steps is not None:
            left = min(left, self.budget.max_steps - self.budget.steps)
        before = int(K[0])
        try:
            code = self._advance(S, K, y, y_old, f, J, Q, self._loop.P, self._grid,
                                 self._at_grid, self._y_grid, self._m_grid, self.t_bound,
                                 self._top, rtol, atol, max_step, left, self._watched)
        except Exception as exc:  # noqa: BLE001 - a user function's fault: replayed
            self._sync(before)
            self._replay()
            self._loop.raise_user_fault(exc, self.t, self.x)
        self._sync(before)
        if code == _radau.RADAU_FAILED:
            return FAILED, ("Radau: required step size is less than spacing between "
                            f"numbers (t = {self.t:.9g} s)")
        if code == _radau.RADAU_EXIT:
            te = float(S[6])
            self.exit = (te, self.at(te))
            return EVENT, "a funnel was left"
        return OK, ""       # t_bound reached, or PAUSE steps taken

    def _sync(self, before: int) -> None:
        S, K, y = self._state[0], self._state[1], self._state[2]
        self.budget.steps += int(K[0]) - before
        self.nfev, self.njev, self.nlu = int(K[1]), int(K[2]), int(K[3])
        if float(S[0]) != self.t:
            self.t_old, self.t, self.x = float(S[1]), float(S[0]), y.copy()

    def _replay(self) -> None:
        """Step on from the last accepted step with scipy's Radau on the same right-hand
        side until the user's fault is raised as a UserFunctionError (or not at all)."""
        sub = ScipyStepper(self._rhs, None, self.t, self.x, self.t_bound,
                           budget=Budget(None, None), solver=Radau, rtol=self._tol[0],
                           atol=self._tol[1])
        for _ in range(10000):
            if sub.t >= self.t_bound or sub.step()[0] != OK:
                return

    def at(self, tq: float) -> np.ndarray:
        S, K, y, y_old, Q = (self._state[k] for k in (0, 1, 2, 3, 6))
        if tq == self.t:
            return y.copy()
        k = int(np.searchsorted(self._grid, tq))
        if k < K[6] and self._grid[k] == tq:       # an output time a step passed
            return self._at_grid[k].copy()
        s = (tq - S[1]) / S[8]
        return y_old + s * (Q[0] + s * (Q[1] + s * Q[2]))

    def _rows(self, ts: np.ndarray) -> slice | None:
        """The rows of the recorded output times that are exactly `ts`, or None."""
        if len(ts) == 0:
            return None
        k = int(np.searchsorted(self._grid, ts[0]))
        stop = k + len(ts)
        if stop <= self._state[1][6] and np.array_equal(self._grid[k:stop], ts):
            return slice(k, stop)
        return None

    def outputs(self, ts: np.ndarray) -> tuple[np.ndarray, tuple | None]:
        rows = self._rows(ts)
        if rows is None:
            return super().outputs(ts)
        return self._at_grid[rows].copy(), (self._y_grid[rows], self._m_grid[rows])


def _rk4_step(f: Rhs, t: float, x: np.ndarray, h: float) -> np.ndarray:
    k1 = f(t, x)
    k2 = f(t + h / 2, x + h / 2 * k1)
    k3 = f(t + h / 2, x + h / 2 * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class RK4Stepper(Stepper):
    """Classical RK4 with `substeps` equal steps over the segment (more where they would
    be longer than `max_step`), plus a node at every output time; an exit between two
    nodes is bisected by re-stepping from the first."""

    def __init__(self, rhs: Rhs, margin: Margin | None, t0: float, x0: np.ndarray,
                 t_bound: float, *, budget: Budget, substeps: int = 1,
                 max_step: float | None = None, grid: np.ndarray | None = None,
                 top: float | None = None, **_) -> None:
        super().__init__(t0, x0, budget)
        rhs, margin = clipped(rhs, top), clipped(margin, top)
        if max_step is not None:
            substeps = max(substeps, int(np.ceil((t_bound - self.t) / max_step)))
        nodes = np.linspace(self.t, t_bound, substeps + 1)
        if grid is not None and grid.size:
            nodes = np.union1d(nodes, grid[(grid >= self.t) & (grid <= t_bound)])
        self._nodes, self._k = nodes, 1
        self._rhs, self._margin = rhs, margin
        self._x_old = self.x

    def step(self) -> tuple[str, str]:
        why = self.budget.left(self.t)
        if why is not None:
            return BUDGET, why
        self.budget.steps += 1
        a, b = self.t, float(self._nodes[self._k])
        xa = self.x
        xb = _rk4_step(self._rhs, a, xa, b - a)
        self.nfev += 4
        if self._margin is not None and not self._margin(b, xb) > 0:
            def g(tt):
                self.nfev += 4
                return self._margin(tt, _rk4_step(self._rhs, a, xa, tt - a))

            te = crossing(g, a, b)
            xe = xb if te == b else _rk4_step(self._rhs, a, xa, te - a)
            self.t_old, self._x_old, self.t, self.x = a, xa, te, xe
            self.exit = (te, xe.copy())
            return EVENT, "a funnel was left"
        self.t_old, self._x_old, self.t, self.x = a, xa, b, xb
        self._k += 1
        return OK, ""

    def at(self, tq: float) -> np.ndarray:
        if tq == self.t:
            return self.x.copy()
        if tq == self.t_old:
            return self._x_old.copy()
        return _rk4_step(self._rhs, self.t_old, self._x_old, tq - self.t_old)


def stepper_class(method) -> tuple[type[Stepper], dict, str]:
    """``(stepper class, its extra options, display name)`` for a ``method=`` value."""
    if isinstance(method, str):
        if method == CVODE:
            return CvodeStepper, {}, CVODE
        if method == "rk4":
            return RK4Stepper, {}, "rk4"
        if method in SCIPY_METHODS:
            return ScipyStepper, {"solver": SCIPY_METHODS[method]}, method
        raise ValueError(f"unknown method {method!r}; use {CVODE!r} (SUNDIALS), one of "
                         f"{sorted(SCIPY_METHODS)} or a scipy.integrate.OdeSolver subclass")
    if isinstance(method, type) and issubclass(method, OdeSolver):
        return ScipyStepper, {"solver": method}, method.__name__
    raise TypeError("method must be a solver name or a scipy.integrate.OdeSolver subclass")


__all__ = [
    "Budget", "clipped", "moved", "STALL_SPAN", "CompiledRadauStepper", "crossing",
    "CROSSING_ULPS", "CVODE",
    "CvodeStepper", "Margin",
    "Rhs", "RK4Stepper", "SCIPY_METHODS", "ScipyStepper", "Stepper", "stepper_class",
]
