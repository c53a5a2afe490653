"""The one integration loop every run goes through.

:func:`integrate` advances a stepper (:mod:`.steppers`) one advance (a step, or a batch) at a
time over the segments between cut instants (declared breakpoints, sample
instants). Each advance returns an immutable :class:`~.steppers.Step`; the
driver owns what follows from it: it adds up the work, checks the budgets,
records the output times, watches the funnel margin with the one boundary
rule (:func:`outside`) and locates an exit with the one event finder
(:func:`locate`), and stops at the first exit, at a solver failure or when a
budget runs out. Runs differ only in the :class:`Problem` they integrate: what
evaluates the right-hand side, the outputs and the margin, and what happens at
a cut (a sampled controller updates its held command there; a continuous loop
restarts the solver, which is exact at a jump).

The result is a :class:`Trajectory` with declared fields and a
:class:`~.status.Status`, in the manner of ``scipy.integrate.solve_ivp``'s
``OdeResult``.

A margin is ``1 - max |xi|`` (> 0 inside every funnel,
:func:`~bmppc_control.blocks.law.funnel_margin`); the event is its crossing from
positive to non-positive, and nothing else: a margin that stays positive, however
small, is a hold. The crossing is reported at the earliest instant found with a
margin <= 0, within a few units in the last place of the root, so that the exit
record shows the funnel left (a root estimate on the inside would show ``|xi|`` < 1,
and at a jump of the loop, the value before it).

A solver that cannot advance next to a boundary is taken on from its last accepted
point at looser tolerances over a microsecond (:data:`RETRY_FACTOR`), where it can take
the step that crosses; a stall (Status.STALLED) is what is left when that finds no
crossing either.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np

from .._errors import UserFunctionError
from .compiled import _radau
from .status import RUN_STATUSES, Status
from .step import Step, Stepper, clipped
from .steppers import Choice, select

#: A solver that fails where the funnel margin is below this has stalled at a funnel
#: boundary (Status.STALLED): it could not advance, and no crossing was located. Above
#: it, the failure is the solver's own (Status.FAILED), a jump the loop did not declare.
NEAR_BOUNDARY = 1e-3
#: A solver has stalled when its last STALL_STEPS accepted steps did not get on
#: (:func:`moved`) while the margin is below NEAR_BOUNDARY: it is creeping up to a
#: boundary (steps of 1e-14 s, on the flexible-joint chain at rtol 1e-8) without crossing.
STALL_STEPS = 100
#: Anywhere else, IDLE_STEPS accepted steps that did not get on are a failure (CVODE
#: stepping at ``t + h = t``), not a stall without end.
IDLE_STEPS = 5000
#: Steps that advance t by less than STALL_SPAN * max(1, |t|) all told are not getting on.
STALL_SPAN = 1e-9
#: A run that stalls next to a boundary is taken on from its last accepted point by the
#: same method at RETRY_FACTOR times its tolerances (again from a retry that stalls, up to
#: rtol RETRY_CEILING), over RETRY_SPAN * max(1, |t|) s at most: a margin falling through
#: values far below any tolerance (the flexible-joint chain, at 3e-8 four nanoseconds
#: before its crossing) stalls a tight Radau, whose error estimate cannot follow the
#: mapping's slope there, while a looser one takes the step across. The exit it locates
#: is the run's, within RETRY_SPAN of the instant the run stalled at.
RETRY_FACTOR = 1e3
RETRY_CEILING = 1e-3
RETRY_SPAN = 1e-6
#: How close to its root :func:`locate` places an exit, in units of the time's ulp (the
#: compiled Radau's own bisection uses the same).
CROSSING_ULPS = _radau.RADAU_CROSSING_ULPS
#: Steps of scipy's Radau at most that replay a compiled user fault from the last step.
REPLAY_STEPS = 10000

#: What a :class:`Trajectory`'s (and a response's) ``status`` means, by its value.
STATUS = {s.value: s.meaning for s in RUN_STATUSES}


def moved(t0: float, t1: float) -> bool:
    """Whether steps from `t0` to `t1` got on: t advanced by STALL_SPAN * max(1, |t1|)."""
    return t1 - t0 >= STALL_SPAN * max(1.0, abs(t1))


def outside(margin: float) -> bool:
    """The one boundary rule: a margin at or below the boundary (or NaN) is an exit."""
    return not margin > 0


def locate(margin: Callable[[float, np.ndarray], float], step: Step, lo: float, hi: float,
           x_hi: np.ndarray) -> tuple[float, np.ndarray, int]:
    """The one event finder: the exit instant in (lo, hi] on the step's interpolant,
    where the margin is inside at `lo` and :func:`outside` at `hi` (state `x_hi`).

    Bisection down to :data:`CROSSING_ULPS` units in the last place of `hi`, keeping
    the bracket; the right end is returned, so the margin there is outside: the funnel
    is left at the instant reported, at a smooth crossing and at a jump alike. `hi`
    itself where the step has no interpolant over [lo, hi] (a compiled batch's earlier
    step). Returns ``(t_e, x_e, rhs calls the interpolant made)``.
    """
    if step.dense is None or lo < step.t_old or lo >= hi:
        return hi, x_hi, 0
    tol = CROSSING_ULPS * np.finfo(float).eps * max(abs(hi), 1.0)
    probes = 0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        probes += 1
        if outside(margin(mid, step.dense(mid))):
            hi = mid
        else:
            lo = mid
    x_e = x_hi if hi == step.t_new else step.dense(hi)
    return hi, np.array(x_e, dtype=float), (probes + (hi != step.t_new)) * step.dense_nfev


def step_exit(margin, step: Step) -> tuple[float, np.ndarray, int] | None:
    """Where `step` left a funnel, or None: its integrator's own crossing when the
    boundary rule holds there, else the event finder's, when the step ends outside."""
    if step.crossing is not None and step.dense is not None:
        te = step.crossing
        xe = step.y if te == step.t_new else np.array(step.dense(te), dtype=float)
        if outside(margin(te, xe)):
            return te, xe, step.dense_nfev
    if outside(margin(step.t_new, step.y)):
        return locate(margin, step, step.t_old, step.t_new, step.y)
    return None


@dataclass(frozen=True)
class Limits:
    """The run's budgets on accepted steps and wall time (from `start`)."""

    max_steps: int | None
    max_wall_time: float | None
    start: float

    def left(self, steps: int, t: float) -> str | None:
        """None while both budgets last after `steps` steps; else the message naming the
        one used up."""
        if self.max_steps is not None and steps >= self.max_steps:
            return f"step budget max_steps={self.max_steps} used up at t = {t:.6g} s"
        if self.max_wall_time is not None and \
                time.perf_counter() - self.start > self.max_wall_time:
            return (f"wall-time budget max_wall_time={self.max_wall_time:g} s used up at "
                    f"t = {t:.6g} s")
        return None

    def steps_left(self, steps: int) -> int:
        """Accepted steps the next advance may take."""
        return np.iinfo(np.int64).max if self.max_steps is None else self.max_steps - steps


@dataclass(frozen=True)
class Work:
    """Accepted steps and work counters, added up over the advances."""

    nsteps: int = 0
    nfev: int = 0
    njev: int = 0
    nlu: int = 0

    def plus(self, step: Step) -> Work:
        """These counters with `step`'s added."""
        return Work(self.nsteps + step.nsteps, self.nfev + step.nfev, self.njev + step.njev,
                    self.nlu + step.nlu)

    def more(self, nfev: int) -> Work:
        """These counters with `nfev` more right-hand-side calls (the event finder's)."""
        return Work(self.nsteps, self.nfev + nfev, self.njev, self.nlu)


class Problem:
    """What the driver integrates. Subclasses set ``nx`` and define the methods.

    ``watched`` says whether there are funnels to watch (``margin`` is then used);
    ``radau_loop`` is a compiled loop whose Radau runs ``method="Radau"``
    (:func:`~.steppers.select`), or None.
    """

    nx: int
    watched: bool = False
    radau_loop = None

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
        `recorded` is what the stepper evaluated there (:attr:`.Step.recorded`),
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
    status : Status
        One of :data:`~.status.RUN_STATUSES` (see :data:`STATUS`).
    message : str
        The solver's or the budget's message ("" when the final time was reached).
    exit_point : tuple or None
        ``(t_e, x_e)`` where a funnel was left.
    nsteps, nfev, njev, nlu : int
        Accepted steps and work counters, over all segments.
    error : Exception or None
        The user function's error (Status.ERROR).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    margin: np.ndarray
    status: Status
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

    def take(self, later: _Rows) -> None:
        """Append the rows of `later`, which begin after these."""
        for store, more in ((self.t, later.t), (self.x, later.x), (self.y, later.y),
                            (self.u, later.u), (self.m, later.m)):
            store.extend(more)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``(t, x, y, u, margin)`` with one column per point."""
        if not self.t:
            return (np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)),
                    np.zeros(0))
        return (np.concatenate(self.t),
                *(np.concatenate(store, axis=0).T for store in (self.x, self.y, self.u)),
                np.concatenate(self.m))


@dataclass(frozen=True)
class _End:
    """How a segment ended: `status` None when it reached its end; (t, x) the last
    accepted point."""

    status: Status | None
    t: float
    x: np.ndarray
    work: Work
    message: str = ""
    exit_point: tuple | None = None
    error: Exception | None = None


def _states(step: Step, ts: np.ndarray, nx: int) -> tuple[np.ndarray, tuple | None]:
    """The states at the output times `ts` inside `step` (rows), and what the stepper
    evaluated there when it recorded them itself, else None."""
    if step.recorded is not None:
        rts, X, (Yb, M) = step.recorded
        k = len(ts)
        if len(rts) >= k and np.array_equal(rts[:k], ts):
            return X[:k], (Yb[:k], M[:k])
    X = [step.y if tq == step.t_new else step.dense(float(tq)) for tq in ts]
    return np.array(X, dtype=float).reshape(len(ts), nx), None


def _record(problem: Problem, margin, step: Step, ts: np.ndarray, rows: _Rows
            ) -> tuple[tuple | None, int]:
    """Record the output times `ts` the step passed; ``(exit point, rhs calls)`` when
    one of them is outside a funnel: an excursion within one step, seen on the output
    grid, whose crossing is located between the last point known inside and that time
    (the earliest violation wins over a later event)."""
    X, recorded = _states(step, ts, problem.nx)
    Y, U, M = problem.observe_many(ts, X, recorded)
    n = M.size
    if problem.watched and n and outside(M[-1]):
        lo = max(rows.last_t() if n == 1 else float(ts[n - 2]), step.t_old)
        te, xe, nfev = locate(margin, step, lo, float(ts[n - 1]), X[n - 1])
        rows.extend(ts[:n - 1], X[:n - 1], Y[:n - 1], U[:n - 1], M[:n - 1])
        rows.add(te, xe, *problem.observe(te, xe))
        return (te, xe.copy()), nfev
    rows.extend(ts[:n], X[:n], Y, U, M)
    return None, 0


def _progress(mark: tuple[int, float], work: Work, step: Step, margin
              ) -> tuple[tuple[int, float], str | None]:
    """The stall window's new mark, and a failure message when the steps since `mark`
    did not get on (:data:`STALL_STEPS` next to a boundary, :data:`IDLE_STEPS`
    anywhere)."""
    steps = work.nsteps - mark[0]
    if steps < STALL_STEPS:
        return mark, None
    if moved(mark[1], step.t_new):
        return (work.nsteps, step.t_new), None
    near = margin is not None and margin(step.t_new, step.y) < NEAR_BOUNDARY
    if near or steps >= IDLE_STEPS:
        return mark, f"{steps} steps advanced t by {step.t_new - mark[1]:.3g} s only"
    return mark, None


def _replay(choice: Choice, problem: Problem, faulted: Stepper, step: Step, b: float,
            top: float) -> NoReturn:
    """Raise a compiled fault as the user's error: step on from the last accepted step
    with scipy's Radau on the same right-hand side, whose call raises it as a
    UserFunctionError with the block, time and state; failing that (it did not fault
    again), the compiled loop's own reading of it at the last step."""
    st = choice.replay(problem.rhs, step.t_new, step.y, b, top)
    for _ in range(REPLAY_STEPS):
        rec = st.advance(1)
        if rec.failure is not None or rec.t_new >= b:
            break
    faulted.raise_fault(step.fault, step.t_new, step.y)
    raise step.fault


def _advance(problem: Problem, choice: Choice, st: Stepper, pending: np.ndarray, a: float,
             b: float, top: float, x: np.ndarray, rows: _Rows, limits: Limits,
             work: Work) -> _End:
    """Advance `st` over [a, b] from (a, x) until b, an exit, a failure or a budget."""
    margin = clipped(problem.margin, top) if problem.watched else None
    t, done, mark = a, 0, (work.nsteps, a)
    try:
        while t < b:
            why = limits.left(work.nsteps, t)
            if why is not None:
                return _End(Status.BUDGET, t, x, work, why)
            step = st.advance(limits.steps_left(work.nsteps))
            work = work.plus(step)
            if step.fault is not None:
                t, x = step.t_new, step.y
                _replay(choice, problem, st, step, b, top)
            if step.failure is not None:
                return _stalled(problem, choice, pending[done:], t, b, top, x, limits,
                                _End(Status.FAILED, t, x, work, step.failure), rows)
            t, x = step.t_new, step.y
            mark, why = _progress(mark, work, step, margin)
            if why is not None:
                return _stalled(problem, choice, pending[done:], t, b, top, x, limits,
                                _End(Status.FAILED, t, x, work, f"{choice.name}: {why}"), rows)
            found = None if margin is None else step_exit(margin, step)
            limit = step.t_new if found is None else found[0]
            reached = int(np.searchsorted(pending, limit, side="right"))
            if reached > done:
                excursion, nfev = _record(problem, margin, step, pending[done:reached], rows)
                work, done = work.more(nfev), reached
                if excursion is not None:
                    return _End(Status.EXIT, t, x, work, "funnel left between two output "
                                "times", excursion)
            if found is not None:
                te, xe, nfev = found
                if te > rows.last_t():
                    rows.add(te, xe, *problem.observe(te, xe))
                return _End(Status.EXIT, t, x, work.more(nfev),
                            "a funnel was left", (te, xe))
    except UserFunctionError as exc:
        return _End(Status.ERROR, t, x, work, str(exc), error=exc)
    return _End(None, t, x, work)


def _stalled(problem: Problem, choice: Choice, pending: np.ndarray, t: float, b: float,
             top: float, x: np.ndarray, limits: Limits, failed: _End, rows: _Rows) -> _End:
    """A run whose solver could not advance at (t, x): where the margin is below
    NEAR_BOUNDARY, the exit that a retry at looser tolerances (:data:`RETRY_FACTOR`)
    locates within :data:`RETRY_SPAN`, its error, or the budget it used up; otherwise
    `failed` (with the retry's work), which is a stall next to a boundary."""
    looser = choice.loosened(RETRY_FACTOR, RETRY_CEILING) if problem.watched else None
    if looser is None or not clipped(problem.margin, top)(t, x) < NEAR_BOUNDARY:
        return failed
    end_t = min(b, t + RETRY_SPAN * max(1.0, abs(t)))
    ahead, scratch = pending[pending <= end_t], _Rows()
    st = looser.make(problem.rhs, t, x, end_t, grid=ahead, top=top, watched=True)
    retry = _advance(problem, looser, st, ahead, t, end_t, top, x, scratch, limits,
                     failed.work)
    if retry.status in (Status.EXIT, Status.ERROR, Status.BUDGET):
        rows.take(scratch)
        return retry
    return _End(failed.status, failed.t, failed.x, retry.work, failed.message)


def _segment(problem: Problem, choice: Choice, grid: np.ndarray, a: float, b: float,
             last: bool, first: bool, x: np.ndarray, rows: _Rows, limits: Limits,
             work: Work) -> _End:
    """One segment [a, b] between cuts, from the state `x` before the cut at `a`."""
    try:
        x_cut = problem.cut(a, x)
        if not np.all(np.isfinite(x_cut)):
            # a block's update at the cut (a sampled controller unstable at its period)
            # diverged: the run ends here, as a failure, not inside the stepper (its last
            # point is the state before the update)
            return _End(Status.FAILED, a, x, work, (
                f"the state is not finite at t = {a:.6g} s: a block diverged at its update "
                "(a sampled controller unstable at its period, for example)"))
        x = x_cut
        seg = grid[(grid >= a) & ((grid < b) | (last & (grid <= b)))]
        y, u, mg = problem.observe(a, x)
    except UserFunctionError as exc:
        return _End(Status.ERROR, a, x, work, str(exc), error=exc)
    if problem.watched and not first and outside(mg):
        rows.add(a, x, y, u, mg)
        return _End(Status.EXIT, a, x, work, "funnel left at a cut", (float(a), x.copy()))
    if seg.size and seg[0] == a:
        rows.add(a, x, y, u, mg)
    # inside [a, b) every block holds its pre-jump value: the stepper reads time at most
    # one bit before the cut (a stage at t = b, Radau's last node, included)
    top = b if last else float(np.nextafter(b, -np.inf))
    st = choice.make(problem.rhs, a, x, b, grid=seg, top=top, watched=problem.watched)
    return _advance(problem, choice, st, seg[seg > a], a, b, top, x, rows, limits, work)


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
        See :func:`~bmppc_control.simulation.steppers.select`.
    rtol, atol, max_step, first_step, substeps
        Stepper options (`substeps` and `max_step` for "rk4", which takes no
        `first_step`: a ValueError).
    max_steps, max_wall_time : int or float, optional
        Budgets on accepted steps (all segments) and on wall time (s).

    Returns
    -------
    Trajectory
    """
    choice = select(method, problem.radau_loop, rtol=rtol, atol=atol, max_step=max_step,
                    first_step=first_step, substeps=substeps)
    limits = Limits(max_steps, max_wall_time, time.perf_counter())
    t0, t_end = float(grid[0]), float(grid[-1])
    edges = np.concatenate([[t0], cuts, [t_end]])
    rows = _Rows()
    end = _End(None, t0, np.array(x0, dtype=float), Work())
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        end = _segment(problem, choice, grid, float(a), float(b), b == t_end, a == t0, end.x,
                       rows, limits, end.work)
        if end.status is not None:
            break
    status = Status.FINISHED if end.status is None else end.status
    if status in (Status.FAILED, Status.BUDGET, Status.ERROR) and end.t > rows.last_t():
        # end at the last accepted step, not at the last output time before it
        try:
            rows.add(end.t, end.x, *problem.observe(end.t, end.x))
        except UserFunctionError:
            pass
    t, xs, ys, us, ms = rows.arrays()
    if status is Status.FAILED and problem.watched and ms.size and ms[-1] < NEAR_BOUNDARY:
        status = Status.STALLED     # the solver failed next to a boundary it did not cross
    w = end.work
    return Trajectory(t, xs, ys, us, ms, status, end.message, end.exit_point, w.nsteps,
                      w.nfev, w.njev, w.nlu, end.error)


__all__ = [
    "CROSSING_ULPS", "integrate", "Limits", "locate", "moved", "NEAR_BOUNDARY", "outside",
    "Problem", "RETRY_CEILING", "RETRY_FACTOR", "RETRY_SPAN", "STALL_SPAN", "STATUS",
    "step_exit", "Trajectory", "Work",
]
