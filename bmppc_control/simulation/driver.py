"""The one integration loop every run goes through.

:func:`integrate` advances a stepper (:mod:`.steppers`) one advance (a step, or a batch) at a
time over the segments between cut instants (declared breakpoints, sample
instants), records the output times, watches the funnel margin and stops at
the first exit, at a solver failure or when a budget runs out. Runs differ
only in the :class:`Problem` they integrate: what evaluates the right-hand
side, the outputs and the margin, and what happens at a cut (a sampled
controller updates its held command there; a continuous loop restarts the
solver, which is exact at a jump).

The result is a :class:`Trajectory` with declared fields and a status from
:data:`STATUS`, in the manner of ``scipy.integrate.solve_ivp``'s ``OdeResult``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._errors import UserFunctionError
from .steppers import (
    BUDGET,
    EVENT,
    FAILED,
    OK,
    Budget,
    RK4Stepper,
    Stepper,
    crossing,
    moved,
    stepper_class,
)

#: A solver that fails where the funnel margin is below this has stalled at a funnel
#: boundary (status -4): it could not advance, and no crossing was located. Above it,
#: the failure is the solver's own (status -1), a jump the loop did not declare, say.
NEAR_BOUNDARY = 1e-3
#: A solver has stalled when its last STALL_STEPS accepted steps did not get on
#: (:func:`~.steppers.moved`: t advanced by less than 1e-9 of max(1, |t|)) while the margin
#: is below NEAR_BOUNDARY: it is creeping up to a boundary (steps of 1e-14 s, on the
#: flexible-joint chain at rtol 1e-8) without crossing.
STALL_STEPS = 100

#: What a :class:`Trajectory`'s ``status`` means, and its name in a response.
STATUS = {
    0: ("finished", "the final time was reached (every funnel held: its margin stayed > 0)"),
    1: ("exit", "a funnel was left: |xi| reached 1, located by root finding (the run ends "
                "at the crossing)"),
    -1: ("failed", "the solver failed"),
    -2: ("budget", "a budget (max_steps, max_wall_time) ran out"),
    -3: ("error", "a user function failed (see Trajectory.error)"),
    -4: ("stalled", f"the solver could not advance with a funnel margin below {NEAR_BOUNDARY:g} "
                    "and no crossing located: neither an exit nor a hold"),
}


class Problem:
    """What the driver integrates. Subclasses set ``nx`` and define the methods.

    ``watched`` says whether there are funnels to watch (``margin`` is then used).
    """

    nx: int
    watched: bool = False

    def rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        """dx/dt."""
        raise NotImplementedError

    def margin(self, t: float, x: np.ndarray) -> float:
        """min over the funnel laws of 1 - max |xi| (<= 0 at an exit)."""
        raise NotImplementedError

    def observe(self, t: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(outputs, inputs, margin)`` at an output time."""
        raise NotImplementedError

    def observe_many(self, ts: np.ndarray, X: np.ndarray, recorded: tuple | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`observe` at the output times `ts` (states: the rows of `X`), in order,
        up to and including the first one whose margin is not > 0 when watched: rows of
        ``(outputs, inputs)`` and the margins, possibly fewer than ``len(ts)``.
        `recorded` is what the stepper evaluated there (:meth:`.Stepper.outputs`),
        for a problem whose evaluation it is."""
        out = []
        for t, x in zip(ts, X, strict=True):
            out.append(self.observe(float(t), x))
            if self.watched and not out[-1][2] > 0:
                break
        return (np.array([np.asarray(o[0], dtype=float).reshape(-1) for o in out]),
                np.array([np.asarray(o[1], dtype=float).reshape(-1) for o in out]),
                np.array([o[2] for o in out], dtype=float))

    def cut(self, t: float, x: np.ndarray) -> np.ndarray:
        """The state to go on from at the start of a segment (identity by default)."""
        return x

    def stepper(self, method, cls: type[Stepper], extra: dict) -> tuple[type[Stepper], dict]:
        """The stepper for `method` (`cls` and its options, from
        :func:`~.steppers.stepper_class`); a problem with a stepper of its own for that
        method returns it instead."""
        return cls, extra


@dataclass(frozen=True)
class Trajectory:
    """One run of :func:`integrate`.

    Attributes
    ----------
    t, x, y, u : ndarray
        Times, states (nx, N), outputs and inputs at the recorded points: the
        output times reached, then the exit instant or the last accepted step.
    margin : ndarray
        The funnel margin at those points (inf without funnels).
    status : int
        See :data:`STATUS`.
    message : str
        The solver's or the budget's message ("" when the final time was reached).
    exit_point : tuple or None
        ``(t_e, x_e)`` where a funnel was left.
    nsteps, nfev, njev, nlu : int
        Accepted steps and work counters, over all segments.
    error : Exception or None
        The user function's error (status -3).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    margin: np.ndarray
    status: int
    message: str
    exit_point: tuple | None
    nsteps: int
    nfev: int
    njev: int
    nlu: int
    error: Exception | None = None


@dataclass
class _Rows:
    """The recorded points, in blocks of rows (appended in time order, never rewritten)."""

    t: list = field(default_factory=list)
    x: list = field(default_factory=list)
    y: list = field(default_factory=list)
    u: list = field(default_factory=list)
    m: list = field(default_factory=list)

    def add(self, t, x, y, u, m) -> None:
        self.extend(np.array([float(t)]), np.asarray(x, dtype=float).reshape(1, -1),
                    np.asarray(y, dtype=float).reshape(1, -1),
                    np.asarray(u, dtype=float).reshape(1, -1), np.array([float(m)]))

    def extend(self, ts: np.ndarray, X: np.ndarray, Y: np.ndarray, U: np.ndarray,
               M: np.ndarray) -> None:
        """Rows at the times `ts` (states, outputs and inputs as rows; margins)."""
        k = len(ts)
        if k:
            self.t.append(np.asarray(ts, dtype=float))
            self.m.append(np.asarray(M, dtype=float).reshape(k))
            for store, rows in ((self.x, X), (self.y, Y), (self.u, U)):
                store.append(np.asarray(rows, dtype=float).reshape(k, -1))

    def last_t(self) -> float:
        return float(self.t[-1][-1]) if self.t else -np.inf

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``(t, x, y, u, margin)`` with one column per point."""
        if not self.t:
            return (np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)),
                    np.zeros(0))
        return (np.concatenate(self.t),
                *(np.concatenate(store, axis=0).T for store in (self.x, self.y, self.u)),
                np.concatenate(self.m))


def _located(st: Stepper, margin, lo: float, hi: float, x_hi: np.ndarray
             ) -> tuple[float, np.ndarray]:
    """The crossing in (lo, hi] on the stepper's interpolant (:func:`~.steppers.crossing`),
    where the margin is positive at `lo` and not at `hi` (state `x_hi`); `hi` itself where
    the interpolant does not reach back to `lo` (a compiled batch's earlier step)."""
    if not st.dense or lo < st.t_old or lo >= hi:
        return hi, x_hi
    te = crossing(lambda tt: margin(tt, st.at(tt)), lo, hi)
    return te, (x_hi if te == hi else st.at(te))


def _stalled(st: Stepper, mark: tuple[int, float], margin) -> bool:
    """Whether `st` crept (see :data:`STALL_STEPS`) next to a boundary since `mark`."""
    return not moved(mark[1], st.t) and margin(st.t, st.x) < NEAR_BOUNDARY


def integrate(problem: Problem, grid: np.ndarray, x0: np.ndarray, *, cuts: np.ndarray,
              method, rtol: float, atol: float, max_step: float | None = None,
              first_step: float | None = None, substeps: int = 1,
              max_steps: int | None = None, max_wall_time: float | None = None) -> Trajectory:
    """Integrate `problem` from ``(grid[0], x0)`` to ``grid[-1]``, recording at `grid`.

    Parameters
    ----------
    problem : Problem
    grid : ndarray
        Output times, strictly increasing.
    x0 : ndarray
    cuts : ndarray
        Instants in (grid[0], grid[-1]) where the solver restarts after
        ``problem.cut``; the funnels are checked there too (a jump can move a
        measured xi out of its funnel at once, where no event sees a crossing).
    method : str or OdeSolver subclass
        See :func:`~bmppc_control.simulation.steppers.stepper_class`.
    rtol, atol, max_step, first_step, substeps
        Stepper options (`substeps` and `max_step` for "rk4", which takes no
        `first_step`: a ValueError).
    max_steps, max_wall_time : int or float, optional
        Budgets on accepted steps (all segments) and on wall time (s).

    Returns
    -------
    Trajectory
    """
    cls, extra = problem.stepper(method, *stepper_class(method)[:2])
    opts = dict(extra, rtol=rtol, atol=atol, max_step=max_step, first_step=first_step)
    if cls is RK4Stepper:       # fixed steps: no tolerances
        if first_step is not None:
            raise ValueError("first_step applies to the adaptive methods; 'rk4' takes equal "
                             "steps (substeps per segment, none longer than max_step)")
        opts = {"substeps": substeps, "max_step": max_step}
    t0, t_end = float(grid[0]), float(grid[-1])
    edges = np.concatenate([[t0], cuts, [t_end]])
    rows = _Rows()
    x = np.array(x0, dtype=float)
    margin = problem.margin if problem.watched else None
    status, message, exit_point, error = 0, "", None, None
    nfev = njev = nlu = 0
    budget = Budget(max_steps, max_wall_time)
    mark = (0, t0)           # (steps, t) where the stall window starts
    st = None
    try:
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            last = b == t_end
            x = problem.cut(a, x)
            if not np.all(np.isfinite(x)):
                # a block's update at the cut (a sampled controller unstable at its period)
                # diverged: the run ends here, as a failure, not inside the stepper
                status, message = -1, (f"the state is not finite at t = {a:.6g} s: a block "
                                       "diverged at its update (a sampled controller "
                                       "unstable at its period, for example)")
                break
            seg = grid[(grid >= a) & ((grid < b) | (last & (grid <= b)))]
            y, u, mg = problem.observe(a, x)
            if problem.watched and a > t0 and not mg > 0:
                rows.add(a, x, y, u, mg)
                status, exit_point, message = 1, (float(a), x.copy()), "funnel left at a cut"
                break
            if seg.size and seg[0] == a:
                rows.add(a, x, y, u, mg)
            pending, done = seg[seg > a], 0
            # inside [a, b) every block holds its pre-jump value: the stepper reads time at
            # most one bit before the cut (a stage at t = b, Radau's last node, included)
            top = b if last else float(np.nextafter(b, -np.inf))
            st = cls(problem.rhs, margin, a, x, b, grid=seg, budget=budget, top=top, **opts)
            while st.t < b:
                kind, msg = st.step()
                if kind == OK and margin is not None and budget.steps - mark[0] >= STALL_STEPS:
                    if _stalled(st, mark, margin):
                        kind, msg = FAILED, (f"{budget.steps - mark[0]} steps advanced t by "
                                             f"{st.t - mark[1]:.3g} s only")
                    mark = (budget.steps, st.t)
                if kind == BUDGET:
                    status, message = -2, msg
                    break
                if kind == FAILED:
                    status, message = -1, msg
                    break
                limit = st.exit[0] if kind == EVENT else st.t
                reached = int(np.searchsorted(pending, limit, side="right"))
                if reached > done:
                    ts, done = pending[done:reached], reached
                    X, recorded = st.outputs(ts)
                    Y, U, M = problem.observe_many(ts, X, recorded)
                    n = M.size
                    if problem.watched and n and not M[-1] > 0:
                        # an excursion within one step, seen on the output grid: the
                        # earliest violation wins over a later event, and its crossing
                        # is located between the last point known inside and that time
                        lo = max(rows.last_t() if n == 1 else float(ts[n - 2]), st.t_old)
                        te, xe = _located(st, margin, lo, float(ts[n - 1]), X[n - 1])
                        rows.extend(ts[:n - 1], X[:n - 1], Y[:n - 1], U[:n - 1], M[:n - 1])
                        y, u, mg = problem.observe(te, xe)
                        rows.add(te, xe, y, u, mg)
                        status, message = 1, "funnel left between two output times"
                        exit_point = (te, xe.copy())
                        break
                    rows.extend(ts[:n], X[:n], Y, U, M)
                if kind == EVENT:
                    te, xe = st.exit
                    if te > rows.last_t():
                        y, u, mg = problem.observe(te, xe)
                        rows.add(te, xe, y, u, mg)
                    status, exit_point, message = 1, (te, xe), msg
                    break
            nfev, njev, nlu = nfev + st.nfev, njev + st.njev, nlu + st.nlu
            if status != 0:
                break
            x = st.x
    except UserFunctionError as exc:
        status, message, error = -3, str(exc), exc
    if status in (-1, -2, -3) and st is not None and st.t > rows.last_t():
        # end at the last accepted step, not at the last output time before it
        try:
            y, u, mg = problem.observe(st.t, st.x)
        except UserFunctionError:
            pass
        else:
            rows.add(st.t, st.x, y, u, mg)
    t, xs, ys, us, ms = rows.arrays()
    if status == -1 and problem.watched and ms.size and ms[-1] < NEAR_BOUNDARY:
        status = -4         # the solver failed next to a boundary it did not cross
    return Trajectory(t, xs, ys, us, ms, status, message, exit_point, budget.steps, nfev, njev,
                      nlu, error)


__all__ = [
    "integrate", "NEAR_BOUNDARY", "Problem", "STATUS", "Trajectory",
]
