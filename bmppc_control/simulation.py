"""Simulation with funnel-exit detection, built on `control.input_output_response`.

The PPC loop is stiff (gains ~ 1/rho_inf) and the mapping is undefined at
``|xi|`` >= 1. Blocks evaluate a guarded mapping, so solver probes stay finite;
:func:`simulate` adds a terminal event on 1 - max ``|xi_{i,j}|`` so that a real
exit stops the run at the exit instant and is reported, never hidden.
"""

from __future__ import annotations

import inspect
import time as _time
import warnings
from dataclasses import dataclass

import control as ct
import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem, TimeResponseData
from numpy.typing import ArrayLike
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, OdeSolver, Radau, solve_ivp

from . import compiled as _compiled
from ._errors import UserFunctionError
from ._warnings import (
    BMPPCWarning,
    CacheWarning,
    FunnelExitWarning,
    SampledReferenceWarning,
    SolverWarning,
)
from .analysis import initial_violations, merge_params
from .diagram import OrderedDiagram
from .law import FunnelExit, FunnelLaw, funnel_margin
from .law import exit_at as _exit_at
from .plants import StrictFeedbackPlant

_METHODS: dict[str, type[OdeSolver]] = {
    "Radau": Radau, "BDF": BDF, "LSODA": LSODA, "RK45": RK45, "RK23": RK23, "DOP853": DOP853,
}

#: Most points a scalar T (a final time) may turn into: 100 per second up to 10,000 s.
#: Beyond it the grid alone would take over 8 MB of times and a loop's outputs ten
#: times that; give T as the array of times you need instead.
MAX_GRID_POINTS = 1_000_001

#: A funnel margin 1 - max |xi| at or below this is the funnel boundary: the terminal
#: event's tolerance, and the test for a solver that stopped on the boundary.
EXIT_MARGIN = 1e-6

#: Default solver, chosen by measurement on the paper example (see docs/solvers.md).
DEFAULT_METHOD = "Radau"
DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-8


class FunnelExitError(RuntimeError):
    """Raised by ``simulate(..., on_exit="raise")`` at a funnel exit.

    Attributes
    ----------
    exit : FunnelExit
    response : TimeResponseData
        The response up to the exit.
    """

    def __init__(self, exit: FunnelExit, response: TimeResponseData) -> None:
        super().__init__(str(exit))
        self.exit, self.response = exit, response


@dataclass
class SolverStats:
    """Work done by the ODE solver in one :func:`simulate` call."""

    method: str
    nfev: int
    njev: int
    nlu: int
    nsteps: int
    wall_time: float
    #: How the right-hand side was evaluated: "compiled" (numba, see
    #: bmppc_control.compiled), "ordered" (one dependency-ordered numpy pass) or
    #: "python-control" (its repeated passes, for a diagram with an algebraic loop).
    path: str = "ordered"
    #: Why the compiled path was not taken, when it was tried.
    note: str = ""

    def __str__(self) -> str:
        return (f"{self.method} ({self.path}): {self.nsteps} steps, {self.nfev} rhs calls, "
                f"{self.njev} Jacobians, {self.nlu} LU decompositions, {self.wall_time:.3f} s")


@dataclass
class _Block:
    sys: NonlinearIOSystem
    states: slice
    inputs: slice


def _blocks(sys: NonlinearIOSystem) -> list[_Block]:
    if not isinstance(sys, InterconnectedSystem):
        return [_Block(sys, slice(0, sys.nstates), slice(0, sys.ninputs))]
    out, xi, ui = [], 0, 0
    for sub in sys.syslist:
        if isinstance(sub, InterconnectedSystem) and any(
                isinstance(b.sys, FunnelLaw) for b in _blocks(sub)):
            raise ValueError(
                f"subsystem {sub.name!r} nests a funnel law inside another interconnect; "
                "flatten it (pass its blocks to control.interconnect directly) so that "
                "simulate can watch the funnels")
        out.append(_Block(sub, slice(xi, xi + sub.nstates), slice(ui, ui + sub.ninputs)))
        xi += sub.nstates
        ui += sub.ninputs
    return out


def _time_grid(T) -> np.ndarray:
    try:
        t = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        raise TypeError("T must be an array of time points") from None
    if t.ndim == 0:
        if not np.isfinite(t) or t <= 0:
            raise ValueError(f"a scalar T is the final time and must be finite and > 0, got {T}")
        points = int(max(101, 100 * float(t) + 1))
        if points > MAX_GRID_POINTS:
            raise ValueError(
                f"a scalar T = {float(t):g} s would make a grid of {points:,} points (100 per "
                f"second; {points * 8 / 2**20:,.0f} MiB of times alone, and as much again per "
                f"signal); the limit is {MAX_GRID_POINTS:,} points (T <= 10,000 s). Give T "
                "as an array of the times you need, e.g. np.linspace(0, T, 1001)")
        t = np.linspace(0.0, float(t), points)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("T must be a 1-D array of at least 2 time points (or a final time)")
    if not np.all(np.isfinite(t)):
        raise ValueError("T must be finite (no NaN or inf)")
    if np.any(np.diff(t) <= 0):
        raise ValueError("T must be strictly increasing")
    return t


def _initial_state(sys, blocks, X0) -> np.ndarray:
    bad = TypeError(f"X0 must be real numbers (a scalar 0 or one value per state), got {X0!r}")
    if X0 is None or isinstance(X0, (str, bytes)):
        raise bad
    try:
        raw = np.asarray(X0)
        if np.iscomplexobj(raw):
            raise bad
        x0 = raw.astype(float).reshape(-1)
    except (TypeError, ValueError):
        raise bad from None
    if not np.all(np.isfinite(x0)):
        raise ValueError(f"X0 must be finite (no NaN or inf), got {x0.tolist()}")
    if x0.size == sys.nstates:
        return x0.copy()
    if x0.size == 1 and x0[0] == 0:
        return np.zeros(sys.nstates)
    plants = [b for b in blocks if isinstance(b.sys, StrictFeedbackPlant)]
    if len(plants) == 1 and x0.size == plants[0].sys.nstates:
        full = np.zeros(sys.nstates)  # sigma(0) = 0 (dsigma), other blocks at rest
        full[plants[0].states] = x0
        return full
    sizes = f"{sys.nstates} (all states {sys.state_labels})"
    if plants:
        sizes += f" or {plants[0].sys.nstates} (the plant's states only)"
    raise ValueError(f"X0 has {x0.size} values but the system needs {sizes}")


def _input_array(sys, inputs, t: np.ndarray) -> np.ndarray:
    if sys.ninputs == 0:
        if inputs is not None:
            raise ValueError(f"system {sys.name!r} has no inputs (its reference is a block); "
                             "drop the inputs argument")
        return np.zeros((0, t.size))
    if inputs is None:
        inputs = 0.0
    try:
        u = np.asarray(inputs, dtype=float)
    except (TypeError, ValueError):
        raise TypeError("inputs must be numbers: a scalar or an array") from None
    if u.ndim == 0:
        u = np.full((sys.ninputs, t.size), float(u))
    elif u.shape == (sys.ninputs,):
        u = np.repeat(u[:, None], t.size, axis=1)
    elif u.shape == (t.size,) and sys.ninputs == 1:
        u = u[None, :]
    elif u.shape != (sys.ninputs, t.size):
        raise ValueError(
            f"inputs must be a scalar, shape ({sys.ninputs},) or ({sys.ninputs}, {t.size}) "
            f"for inputs {sys.input_labels}; got {u.shape}. A closed loop built with "
            "reference=... has no inputs")
    if not np.all(np.isfinite(u)):
        raise ValueError("inputs must be finite (no NaN or inf)")
    return u


def _solver_class(method) -> tuple[type[OdeSolver], str]:
    if isinstance(method, str):
        if method not in _METHODS:
            raise ValueError(f"unknown method {method!r}; use one of {sorted(_METHODS)} "
                             "or a scipy.integrate.OdeSolver subclass")
        return _METHODS[method], method
    if isinstance(method, type) and issubclass(method, OdeSolver):
        return method, method.__name__
    raise TypeError("method must be a solver name or a scipy.integrate.OdeSolver subclass")


def _recording(cls: type[OdeSolver], record: list, max_steps: int | None = None,
               max_wall_time: float | None = None) -> type[OdeSolver]:
    clock = {"start": _time.perf_counter(), "steps": 0}   # shared by a run's segments

    class Recorded(cls):  # keeps a handle on the solver instance for its counters
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.nsteps_accepted = 0
            self.budget_stop = False
            self.accepted: list = []       # (t, y) after every accepted step
            record.append(self)

        def _step_impl(self):
            # a budget ends the run like a solver failure: solve_ivp stops cleanly and
            # the response up to here is returned with success=False
            if max_steps is not None and clock["steps"] >= max_steps:
                self.budget_stop = True
                return False, f"step budget max_steps={max_steps} used up at t = {self.t:.6g} s"
            if max_wall_time is not None and \
                    _time.perf_counter() - clock["start"] > max_wall_time:
                self.budget_stop = True
                return False, (f"wall-time budget max_wall_time={max_wall_time:g} s used up "
                               f"at t = {self.t:.6g} s")
            out = super()._step_impl()
            if out[0]:
                self.nsteps_accepted += 1
                clock["steps"] += 1
                self.accepted.append((self.t, self.y.copy()))
            return out

    Recorded.__name__ = cls.__name__
    return Recorded


def _accepted_response(sys, run_sys, record, t0, x0, ufun, eff, exc) -> TimeResponseData:
    """The run up to the solver's last accepted step before a user function failed."""
    points = [(t0, x0)] + [p for solver in record for p in solver.accepted]
    times, states, outputs = [], [], []
    for tt, xx in points:
        try:
            y = run_sys.output(tt, xx, ufun(tt), params=eff)
        except UserFunctionError:
            break
        times.append(tt)
        states.append(xx)
        outputs.append(y)
    n = len(times)
    return TimeResponseData(
        np.array(times), np.array(outputs).reshape(n, -1).T, np.array(states).reshape(n, -1).T,
        np.zeros((sys.ninputs, n)) if sys.ninputs == 0 else
        np.column_stack([ufun(tt) for tt in times]), issiso=False,
        output_labels=sys.output_labels, state_labels=sys.state_labels,
        input_labels=sys.input_labels, title="Input/output response for " + sys.name,
        sysname=sys.name, params=eff, success=False, message=str(exc),
        plot_inputs=sys.ninputs > 0)


def _breakpoints(blocks, eff: dict, t0: float, t1: float, user) -> np.ndarray:
    """Instants in (t0, t1) where a block's output jumps (its ``breakpoints(t0, t1)``)."""
    found = [np.zeros(0)]
    sources = [b.sys for b in blocks] + [v for v in eff.values() if callable(v)]
    for src in sources:
        bp = getattr(src, "breakpoints", None)
        if callable(bp):
            found.append(np.asarray(bp(t0, t1), dtype=float).reshape(-1))
    if user is not None:
        arr = np.asarray(user, dtype=float).reshape(-1)
        if not np.all(np.isfinite(arr)):
            raise ValueError("breakpoints must be finite times (s)")
        found.append(arr)
    cuts = np.unique(np.concatenate(found))
    return cuts[(cuts > t0) & (cuts < t1)]


def _clipped(event, top):
    def clipped(tt, xx):
        return event(min(tt, top), xx)

    clipped.terminal = getattr(event, "terminal", False)
    clipped.direction = getattr(event, "direction", 0)
    return clipped


def _run_segments(sys, run_sys, t, x0, options, cuts, ufun, funnel_event=None):
    """solve_ivp restarted at every breakpoint; a response like python-control's.

    A solver stepping across a jump of the right-hand side (held noise, a
    fault instant) crawls or fails; restarting at the jump is exact. A jump
    can also move a measured xi out of its funnel at once, where no event
    sees a sign change: the funnels are checked at every restart.
    """
    edges = np.concatenate([[t[0]], cuts, [t[-1]]])
    options = dict(options)
    events = options.pop("events", None) or []
    times, states = [], []
    x, success, message, t_exit = np.asarray(x0, dtype=float), True, "", None
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        if funnel_event is not None and a > t[0] and funnel_event(a, x) <= 0:
            t_exit, message = (float(a), x.copy()), "funnel left at a breakpoint"
            break
        last = b == t[-1]
        grid = t[(t >= a) & ((t < b) | (last & (t <= b)))]
        ev = np.union1d(grid, [b])
        # inside [a, b) every block holds its pre-jump value: a solver stage at t = b
        # (Radau's last node) reads the block one bit before the jump
        top = np.nextafter(b, -np.inf) if not last else b

        def rhs(tt, xx, top=top):
            tt = min(tt, top)
            return run_sys._rhs(tt, xx, ufun(tt))

        seg_events = [_clipped(e, top) for e in events]
        sol = solve_ivp(rhs, (a, b), x, t_eval=ev, events=seg_events or None, **options)
        st, sy = np.asarray(sol.t, dtype=float), np.asarray(sol.y, dtype=float)
        if sy.ndim != 2:                   # no output time reached (a first-step failure)
            st, sy = np.zeros(0), np.zeros((x.size, 0))
        keep = np.isin(st, grid)
        times.append(st[keep])
        states.append(sy[:, keep])
        if sol.status == 1 and sol.t_events and sol.t_events[0].size:
            t_exit = (float(sol.t_events[0][0]), np.array(sol.y_events[0][0]))
            message = sol.message
            break
        if sol.status != 0:
            success, message = False, sol.message
            break
        x = sol.y[:, -1]
        message = sol.message
    times = np.concatenate(times)
    xs = np.hstack(states) if states else np.zeros((x0.size, 0))
    u = np.column_stack([ufun(tt) for tt in times]) if times.size else \
        np.zeros((sys.ninputs, 0))
    y = np.column_stack([run_sys._out(tt, xs[:, k], u[:, k]) for k, tt in enumerate(times)])
    resp = TimeResponseData(
        times, y, xs, u, issiso=sys.issiso(), output_labels=sys.output_labels,
        state_labels=sys.state_labels, input_labels=sys.input_labels,
        title="Input/output response for " + sys.name, sysname=sys.name,
        success=success, message=message)
    if t_exit is not None:
        resp.t_exit = t_exit
    return resp


def _worst(law_blocks, t, ulist, evaluators):
    """(value, law, signals) with value = min over laws of 1 - max|xi| (<= 0 at an exit)."""
    worst = (np.inf, None, None)
    for b, evaluate in zip(law_blocks, evaluators, strict=True):
        sig = evaluate(t, ulist[b.inputs])
        val = float(funnel_margin(sig.xi, sig.funnel))
        if val < worst[0]:
            worst = (val, b.sys, sig)
    return worst


def _run_compiled(sys, fast, diagram, t, x0, options):
    """solve_ivp on the compiled right-hand side; a response like python-control's."""
    sol = solve_ivp(fast.rhs, (t[0], t[-1]), x0, t_eval=t, **options)
    times, x = sol.t, sol.y
    Yb, margins = fast.grid(times, x)
    y = diagram._out_map @ np.vstack([Yb, diagram._C @ Yb])
    resp = TimeResponseData(
        times, y, x, np.zeros((0, times.size)), issiso=sys.issiso(),
        output_labels=sys.output_labels, state_labels=sys.state_labels,
        input_labels=sys.input_labels, title="Input/output response for " + sys.name,
        sysname=sys.name, success=sol.success, message=sol.message)
    events = sol.t_events or []
    if sol.status == 1 and events and events[0].size:
        resp.t_exit = (float(events[0][0]), np.array(sol.y_events[0][0]))
    return resp, margins


def simulate(
    sys: NonlinearIOSystem, T: ArrayLike, X0: ArrayLike = 0.0, *,
    inputs: ArrayLike | None = None, params: dict | None = None,
    on_exit: str = "warn", method: str | type[OdeSolver] | None = None,
    rtol: float | None = None, atol: float | None = None, max_steps: int | None = None,
    max_wall_time: float | None = None, compiled: bool | None = None,
    breakpoints: ArrayLike | None = None, max_step: float | None = None,
    first_step: float | None = None, return_x: bool | None = None,
    squeeze: bool | None = None, solve_ivp_kwargs: dict | None = None, **kwargs,
) -> TimeResponseData:
    """Simulate a closed loop with `control.input_output_response`, watching every funnel.

    Parameters
    ----------
    sys : NonlinearIOSystem
        Usually from :func:`closed_loop`; any `control.interconnect` of
        python-control systems works. Every :class:`~bmppc_control.law.FunnelLaw`
        block in it is watched.
    T : array_like or float
        Time points of the response, or a final time (then a grid of 100
        points per second is used).
    X0 : array_like, optional
        Initial state: all states of `sys`, or the plant's states only, in
        which case sigma(0) = 0 and any other block starts at rest.
    inputs (or U) : array_like, optional
        Loop inputs (e.g. ``yd[j]`` when the loop has no reference block):
        scalar, one value per input, or an (ninputs, len(T)) array,
        interpolated linearly between the points of T; zero by default. A
        loop without inputs takes none. Inputs that vary over T get a
        :class:`SampledReferenceWarning`: a reference block is exact.
    params : dict, optional
        Parameter overrides, keyed as the blocks' ``params`` (e.g.
        ``{"sigma.gamma": 0.0}``); checked as at construction.
    on_exit : {"warn", "raise", "quiet"}, optional
        At a funnel exit, return the response up to the exit with
        ``success=False`` and warn with :class:`FunnelExitWarning` ("warn",
        default), raise :class:`FunnelExitError` ("raise"), or return it
        without a warning ("quiet": the exit and any solver failure are
        only in ``success``, ``message`` and ``funnel_exit``, as
        :func:`~bmppc_control.sweep` records them).
    method (or solve_ivp_method) : str or scipy.integrate.OdeSolver subclass, optional
        ODE method (default "Radau": about 10x fewer rhs calls than RK45 at
        equal accuracy on the stiff paper example).
    rtol, atol : float, optional
        Solver tolerances (defaults 1e-6, 1e-8).
    max_steps, max_wall_time : int or float, optional
        Budgets on accepted solver steps and on integration wall time (s).
        When one runs out the run stops there and returns with
        ``success=False``, a message naming the budget and a
        :class:`SolverWarning`, so that a stiff run cannot grind for minutes.
    compiled : bool or None, optional
        Evaluate the loop with numba (:mod:`bmppc_control.compiled`): None
        (default) when numba is installed and the loop has a compiled form,
        True to require it (ValueError saying why not), False never. The
        first run of a loop structure in a process compiles it (seconds).
    breakpoints : array_like, optional
        Instants where the loop's right-hand side jumps, added to those the
        blocks declare (a ``breakpoints(t0, t1)`` method or attribute, as
        :func:`~bmppc_control.scenarios.sensor_noise`, ``step_change``
        schedules and the fault blocks have). The numpy path restarts the
        solver at each, instead of stepping across a discontinuity.
    max_step, first_step : float, optional
        Largest and first step of the solver (s), as in `scipy.integrate.solve_ivp`.
    return_x (or return_states), squeeze : bool, optional
        As in `control.input_output_response`: what unpacking the response
        gives (``t, y, x = resp`` with `return_x`) and whether
        single-signal arrays are squeezed.
    solve_ivp_kwargs : dict, optional
        python-control's way to pass solver options: the keys ``method``,
        ``rtol``, ``atol``, ``max_step`` and ``first_step`` are honoured
        (each given once, here or as a keyword); any other key raises
        TypeError, since T is the evaluation grid and the funnel event is
        simulate's own.

    Returns
    -------
    TimeResponseData
        The python-control response, with two extra attributes:
        ``funnel_exit`` (:class:`FunnelExit` or None) and ``solver_stats``
        (:class:`SolverStats`). ``resp.params`` holds the effective parameters.

    Raises
    ------
    ValueError, TypeError
        For bad T, X0, inputs or parameters, a violated (c1), an initial
        state outside a funnel (``|xi_{i,j}(0)|`` >= 1; see :func:`feasible_rho0`),
        or a keyword simulate does not honour (TypeError naming it).
    FunnelExitError
        With ``on_exit="raise"``, at a funnel exit.

    Examples
    --------
    >>> from bmppc_control import paper_example, simulate
    >>> sc = paper_example()
    >>> resp = simulate(sc.closed_loop, [0.0, 1.0, 2.0], sc.X0)
    >>> resp.success, resp.funnel_exit is None
    (True, True)
    """
    if not isinstance(sys, NonlinearIOSystem):
        raise TypeError(f"sys must be a control.NonlinearIOSystem, got {type(sys).__name__}")
    opts = run_options(dict(inputs=inputs, method=method, rtol=rtol, atol=atol,
                            max_step=max_step, first_step=first_step, return_x=return_x),
                       kwargs, solve_ivp_kwargs)
    inputs, method, rtol, atol = opts["inputs"], opts["method"], opts["rtol"], opts["atol"]
    check_run_options(on_exit, rtol, atol, max_wall_time)
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int)
                                  or max_steps < 1):
        raise ValueError(f"max_steps must be a positive int or None, got {max_steps!r}")
    t = _time_grid(T)
    cls, method_name = _solver_class(method)
    blocks = _blocks(sys)
    eff = merge_params([b.sys for b in blocks], sys.params, params)
    laws = [b for b in blocks if isinstance(b.sys, FunnelLaw)]
    x0 = _initial_state(sys, blocks, X0)
    U = _input_array(sys, inputs, t)
    if U.size and np.any(np.ptp(U, axis=1) > 0):
        warnings.warn(
            f"the inputs {sys.input_labels} vary over T and are interpolated linearly between "
            f"its points (spacing up to {np.max(np.diff(t)):.3g} s). PPC funnels end narrow, "
            "so the hold error can cause a funnel exit the continuous reference would not "
            "(Section V's design leaves its funnel with yd sampled every 10 ms). Give the "
            "reference as a function, closed_loop(..., reference=yd), or sample it finely",
            SampledReferenceWarning, stacklevel=2)

    def ufun(tt):
        if U.shape[0] == 0:
            return U[:, 0]
        return np.array([np.interp(tt, t, row) for row in U])

    sys._update_params(eff)
    # one dependency-ordered pass per evaluation instead of python-control's
    # repeated passes; a diagram with an algebraic loop keeps python-control's
    diagram = None
    if isinstance(sys, InterconnectedSystem):
        try:
            diagram = OrderedDiagram(sys)
        except ValueError:
            diagram = None
    run_sys = diagram.as_system() if diagram is not None else sys

    def law_input_vector(tt, xx):
        if diagram is not None:
            return diagram.signals(tt, xx, ufun(tt))[0]
        if isinstance(sys, InterconnectedSystem):
            return sys._compute_static_io(tt, xx, ufun(tt))[0]
        return ufun(tt)

    if laws:
        ul0 = law_input_vector(t[0], x0)
        problems = [f"{b.sys.name}: {p}" for b in laws
                    for p in initial_violations(b.sys, t[0], ul0[b.inputs], eff)]
        if problems:
            raise ValueError(
                "the initial state is outside the funnels (|xi(0)| >= 1) at "
                + "; ".join(problems) + ". Increase rho_{i,j}(0) (see feasible_rho0) "
                "or start closer to the reference")

    last: dict = {}
    evaluators = [b.sys.prepare(eff) for b in laws]
    fast, note = None, ""
    if compiled is not False and isinstance(sys, InterconnectedSystem) and \
            (compiled or _compiled.available()):
        try:
            fast = _compiled.compile_loop(sys, eff)
        except _compiled.NotCompilable as exc:
            if compiled:
                raise ValueError(f"compiled=True, but this loop has no compiled form: {exc}. "
                                 "Use compiled=None (the numpy path then)") from None
            note = str(exc)

    def margin(tt, xx):
        if fast is not None:
            return fast.margin(tt, xx)
        return _worst(laws, tt, law_input_vector(tt, xx), evaluators)[0]

    def funnel_event(tt, xx):
        val = margin(tt, xx)
        last.update(t=tt, x=np.array(xx), val=val)
        return val

    funnel_event.terminal = True
    funnel_event.direction = -1
    record: list = []
    options = {key: opts[key] for key in ("max_step", "first_step") if opts[key] is not None}
    options.update(method=_recording(cls, record, max_steps, max_wall_time), rtol=rtol,
                   atol=atol)
    if laws:
        options["events"] = [funnel_event]

    cuts = _breakpoints(blocks, eff, t[0], t[-1], breakpoints)
    start = _time.perf_counter()
    try:
        if fast is not None:
            resp, margins = _run_compiled(sys, fast, diagram, t, x0, options)
            path = "compiled"
        elif cuts.size:
            resp = _run_segments(sys, run_sys, t, x0, options, cuts, ufun,
                                 funnel_event if laws else None)
            margins = None
            path = "ordered" if diagram is not None else "python-control"
        else:
            # without inputs, interpolating U on the full grid at every call is wasted
            # work: give python-control the end points and the grid as evaluation times
            grid, U_in = (t[[0, -1]], U[:, [0, -1]]) if U.shape[0] == 0 else (t, U)
            resp = ct.input_output_response(run_sys, grid, U_in, x0, params=eff,
                                            solve_ivp_kwargs=options, evaluation_times=t,
                                            ignore_errors=True)
            margins = None
            path = "ordered" if diagram is not None else "python-control"
    except UserFunctionError as exc:
        exc.response = _accepted_response(sys, run_sys, record, t[0], x0, ufun, eff, exc)
        raise
    wall = _time.perf_counter() - start
    stats = SolverStats(method_name, sum(int(r.nfev) for r in record),
                        sum(int(getattr(r, "njev", 0)) for r in record),
                        sum(int(getattr(r, "nlu", 0)) for r in record),
                        sum(int(r.nsteps_accepted) for r in record), wall, path, note)

    times, y, x, u = resp.t, resp.y, resp.x, resp.u
    exit_ = None
    event_hit = bool(resp.success and laws and times[-1] < t[-1] and last
                     and last["val"] <= EXIT_MARGIN)
    if laws:
        # an excursion within one solver step is caught on the output grid; the
        # earliest violation wins over a later terminal event
        if margins is None:
            margins = np.array([margin(times[kk], x[:, kk]) for kk in range(times.size)])
        bad = np.flatnonzero(margins <= 0)
        if bad.size:
            kk = int(bad[0])
            _, law, sig = _worst(laws, times[kk], law_input_vector(times[kk], x[:, kk]),
                                 evaluators)
            exit_ = _exit_at(times[kk], law, sig)
            times, y, x, u = times[:kk + 1], y[:, :kk + 1], x[:, :kk + 1], u[:, :kk + 1]
    end = None
    if exit_ is None and event_hit:
        # a terminal funnel event: append the exit instant itself
        te, xe = getattr(resp, "t_exit", None) or (last["t"], last["x"])
        _, law, sig = _worst(laws, te, law_input_vector(te, xe), evaluators)
        exit_ = _exit_at(te, law, sig)
        end = (te, xe)
    elif exit_ is None and not resp.success and record and record[-1].accepted:
        # a budget or a solver failure between output points: end at the last
        # accepted step, not at the last grid point before it
        end = record[-1].accepted[-1]
        te, xe = end
        if laws and not any(r.budget_stop for r in record) and margin(te, xe) <= EXIT_MARGIN:
            # the solver failed on the funnel boundary itself (the law's gain blows up
            # there, so no step across it is accepted and the event cannot fire): that
            # is the exit, reported as one with the solver's own message kept
            _, law, sig = _worst(laws, te, law_input_vector(te, xe), evaluators)
            exit_ = _exit_at(te, law, sig)
    if end is not None and end[0] > times[-1]:
        te, xe = end
        times = np.append(times, te)
        x = np.column_stack([x, xe])
        u = np.column_stack([u, ufun(te)])
        y = np.column_stack([y, run_sys.output(te, xe, ufun(te), params=eff)])
    success, message = resp.success, resp.message or SUCCESS_MESSAGE
    if exit_ is not None:
        # keep the solver's own reason too (a budget, a failure) when it also stopped
        success = False
        message = str(exit_) if resp.success else f"{exit_} (solver: {resp.message})"
    out = TimeResponseData(
        times, y, x, u, issiso=resp.issiso, output_labels=resp.output_labels,
        state_labels=resp.state_labels, input_labels=resp.input_labels, title=resp.title,
        sysname=resp.sysname, params=eff, success=success, message=message,
        plot_inputs=sys.ninputs > 0, return_x=bool(opts["return_x"]), squeeze=squeeze,
    )
    out.funnel_exit, out.solver_stats = exit_, stats
    return finish(out, on_exit, None if resp.success else
                  f"{resp.message} (at t = {times[-1]:.6g} s)")


#: The message of a run that reached its final time (scipy's, on every path).
SUCCESS_MESSAGE = "The solver successfully reached the end of the integration interval."

#: python-control's names (`control.input_output_response`) for simulate's keywords.
ALIASES = {"U": "inputs", "solve_ivp_method": "method", "return_states": "return_x"}
#: The `solve_ivp_kwargs` keys simulate honours.
SOLVE_IVP_KEYS = ("method", "rtol", "atol", "max_step", "first_step")


def run_options(given: dict, kwargs: dict, solve_ivp_kwargs: dict | None) -> dict:
    """simulate's options with python-control's aliases and `solve_ivp_kwargs` folded in.

    `given` holds the keywords simulate names (None where not given). Every
    other keyword must be an alias in :data:`ALIASES`, and every key of
    `solve_ivp_kwargs` one of :data:`SOLVE_IVP_KEYS`: anything else is a
    TypeError naming it, so that no option reaches the solver unchecked or is
    dropped. Returns the options with the defaults filled in.
    """
    opts = dict(given)

    def put(name, value, source):
        if opts.get(name) is not None:
            raise TypeError(f"{source} and {name}= both set {name!r}; give it once")
        opts[name] = value

    for key, value in kwargs.items():
        if key not in ALIASES:
            raise TypeError(
                f"simulate() got the keyword {key!r}, which it does not honour. It takes "
                f"{', '.join(simulate_keywords())}; T is the evaluation grid")
        put(ALIASES[key], value, f"{key}=")
    if solve_ivp_kwargs is not None:
        if not isinstance(solve_ivp_kwargs, dict):
            raise TypeError("solve_ivp_kwargs must be a dict of solver options")
        for key, value in solve_ivp_kwargs.items():
            if key not in SOLVE_IVP_KEYS:
                raise TypeError(
                    f"solve_ivp_kwargs[{key!r}] is not honoured by simulate; it takes the keys "
                    f"{list(SOLVE_IVP_KEYS)} (T is the evaluation grid and the funnel event "
                    "is simulate's own)")
            put(key, value, f"solve_ivp_kwargs[{key!r}]")
    for key in ("max_step", "first_step"):
        val = opts.get(key)
        if val is not None and not (np.isscalar(val) and np.isfinite(val) and val > 0):
            raise ValueError(f"{key} must be a finite number of seconds > 0, got {val!r}")
    defaults = {"method": DEFAULT_METHOD, "rtol": DEFAULT_RTOL, "atol": DEFAULT_ATOL}
    return {**opts, **{k: v for k, v in defaults.items() if opts.get(k) is None}}


def simulate_keywords() -> list[str]:
    """The keywords :func:`simulate` honours (its own, then python-control's aliases)."""
    own = [p for p in inspect.signature(simulate).parameters if p not in ("sys", "T", "X0",
                                                                            "kwargs")]
    return own + list(ALIASES)


def check_run_options(on_exit, rtol, atol, max_wall_time) -> None:
    """The checks of the options :func:`simulate` and ``simulate_sampled`` share (their
    ``params`` are checked by :func:`~bmppc_control.analysis.merge_params`)."""
    if on_exit not in ("warn", "raise", "quiet"):
        raise ValueError(f"on_exit must be 'warn', 'raise' or 'quiet', got {on_exit!r}")
    for tol, label in ((rtol, "rtol"), (atol, "atol")):
        if not (np.isscalar(tol) and np.isfinite(tol) and tol > 0):
            raise ValueError(f"{label} must be a finite number > 0, got {tol!r}")
    if max_wall_time is not None and not (np.isscalar(max_wall_time)
                                          and np.isfinite(max_wall_time) and max_wall_time > 0):
        raise ValueError(f"max_wall_time must be a number of seconds > 0, got {max_wall_time!r}")


def finish(out: TimeResponseData, on_exit: str, failure: str | None) -> TimeResponseData:
    """Return `out`, warn or raise per `on_exit` (its ``funnel_exit`` set; `failure`: a
    solver or budget message when the run stopped early without an exit)."""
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
    "ALIASES", "BMPPCWarning", "CacheWarning", "DEFAULT_ATOL", "DEFAULT_METHOD", "DEFAULT_RTOL",
    "FunnelExit", "FunnelExitError", "FunnelExitWarning", "SOLVE_IVP_KEYS", "SUCCESS_MESSAGE",
    "SampledReferenceWarning", "SolverStats", "SolverWarning", "check_run_options", "finish",
    "run_options", "simulate", "simulate_keywords",
]
