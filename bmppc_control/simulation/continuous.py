"""`simulate`: a continuous closed loop through the one driver, every funnel watched.

The PPC loop is stiff (gains ~ 1/rho_inf) and the mapping is undefined at
``|xi|`` >= 1. Blocks evaluate a guarded mapping, so solver probes stay finite;
the driver (:mod:`.driver`) watches 1 - max ``|xi_{i,j}|`` with a root-finding
event, so that a real exit stops the run at the exit instant and is reported,
never hidden. This module says only what evaluates the loop: the blocks' own
functions in one ordered numpy pass (:class:`LoopProblem`), or their compiled
form (:class:`CompiledProblem`, from :mod:`bmppc_control.simulation.compiled`).
"""

from __future__ import annotations

import functools
import inspect
import time as _time
import warnings

import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem
from numpy.typing import ArrayLike
from scipy.integrate import OdeSolver

from .._errors import NoCompiledForm
from .._warnings import SampledReferenceWarning
from ..blocks.conditions import merge_params
from ..blocks.sampled import SampledLoop
from . import _control_api
from . import compiled as _compiled
from .compiled._problem import CompiledProblem
from .diagram import OrderedDiagram, run_copy
from .driver import Problem, integrate
from .model import LoopModel
from .options import (
    ALIASES,
    breakpoint_cuts,
    check_run_options,
    initial_state,
    input_array,
    input_function,
    inputs_vary,
    run_options,
    time_grid,
)
from .results import SimulationResponse, SolverStats, finish, margin_note, outcome
from .status import Status
from .steppers import select
from .watch import FunnelWatch


def _model(sys: NonlinearIOSystem) -> LoopModel:
    """The loop's structure, refused when a funnel law is nested where the watch cannot
    see its inputs."""
    model = LoopModel.of(sys)
    if model.nested_laws:
        raise ValueError(
            f"subsystem {model.nested_laws[0]!r} nests a funnel law inside another "
            "interconnect; flatten it (pass its blocks to control.interconnect directly) so "
            "that simulate can watch the funnels")
    return model


class LoopProblem(Problem):
    """A loop evaluated by its blocks' own numpy functions, under one run's parameters.

    The loop is given by its structure (`model`, :class:`~.model.LoopModel`). One
    dependency-ordered pass (:class:`~bmppc_control.simulation.diagram.OrderedDiagram`)
    where the diagram allows it, else python-control's repeated passes for a
    diagram with an algebraic loop, or the system itself when it is one block,
    both on a private copy (:func:`~bmppc_control.simulation.diagram.run_copy`):
    `sys` is never changed.
    """

    def __init__(self, model: LoopModel, params: dict, watch: FunnelWatch, ufun) -> None:
        sys = model.sys
        self.sys, self.model, self.watch, self.ufun = sys, model, watch, ufun
        self.nx, self.watched = sys.nstates, bool(watch)
        self.diagram = OrderedDiagram(sys, params, model) if model.order is not None else None
        self.path = "ordered" if self.diagram is not None else "python-control"
        # python-control's own passes evaluate a copy of sys with the run's parameters
        self._private = run_copy(sys, params) if self.diagram is None else None
        # the margin reads the laws' inputs only: the blocks upstream of them
        self._law_order = None if self.diagram is None else self.diagram.order_for(model.laws)

    def _signals(self, t, x, u):
        """(all block inputs, loop outputs) at (t, x, u)."""
        if self.diagram is not None:
            return self.diagram.inputs_and_outputs(t, x, u)
        out = _control_api.output(self._private)(t, x, u)
        if isinstance(self._private, InterconnectedSystem):
            return _control_api.block_inputs(self._private, t, x, u), out
        return u, out

    def rhs(self, t, x):
        u = self.ufun(t)
        if self.diagram is not None:
            return self.diagram.dynamics(t, x, u)
        return np.reshape(_control_api.rhs(self._private)(t, x, u), -1)

    def law_inputs(self, t, x) -> np.ndarray:
        """The block inputs at (t, x); those of the funnel laws are the ones that hold."""
        if self.diagram is not None:
            return self.diagram.signals(t, x, self.ufun(t), self._law_order)[0]
        return self._signals(t, x, self.ufun(t))[0]

    def margin(self, t, x) -> float:
        return self.watch.worst(t, self.law_inputs(t, x))[0]

    def observe(self, t, x):
        u = self.ufun(t)
        if self.diagram is None:
            ulist, y = self._signals(t, x, u)
            known = None
        else:                   # the laws' signals from the same pass as the outputs
            ulist, y, known = self.diagram.observe(t, x, u)
        return y, u, (self.watch.worst(t, ulist, known)[0] if self.watched else np.inf)


def _fast_loop(model: LoopModel, eff: dict, compiled: bool | None, horizon: float,
               inputs) -> tuple:
    """(CompiledLoop or None, the run's note): the compiled form when it is ready, or when
    the caller waits for it (compiled=True); with compiled=None a loop that is not ready
    is built in the background (:mod:`bmppc_control.simulation.compiled`), and the note
    says so."""
    sys = model.sys
    if compiled is False or not isinstance(sys, InterconnectedSystem):
        return None, ""
    if not (compiled or _compiled.available()):
        return None, ""
    try:
        return _compiled.find_loop(sys, eff, wait=bool(compiled), background=compiled is None,
                                   horizon=horizon, inputs=inputs, model=model)
    except _compiled.NotCompilable as exc:
        if compiled:
            raise NoCompiledForm(f"compiled=True, but this loop has no compiled form: {exc}. "
                                 "Use compiled=None (the numpy path then)") from None
        return None, str(exc)


def simulate(
    sys: NonlinearIOSystem, T: ArrayLike, X0: ArrayLike = 0.0, *,
    inputs: ArrayLike | None = None, params: dict | None = None,
    on_exit: str = "warn", method: str | type[OdeSolver] | None = None,
    rtol: float | None = None, atol: float | None = None, max_steps: int | None = None,
    max_wall_time: float | None = None, compiled: bool | None = None,
    breakpoints: ArrayLike | None = None, max_step: float | None = None,
    first_step: float | None = None, return_x: bool | None = None,
    squeeze: bool | None = None, solve_ivp_kwargs: dict | None = None, **kwargs,
) -> SimulationResponse:
    """Simulate a closed loop as `control.input_output_response` does, watching every funnel.

    Parameters
    ----------
    sys : NonlinearIOSystem
        Usually from :func:`closed_loop`; any `control.interconnect` of
        python-control systems works. Every :class:`~bmppc_control.blocks.law.FunnelLaw`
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
        ODE method: "Radau" (default: Radau IIA of order 5; on the compiled
        path the one compiled with the loop, else scipy's), another scipy
        solver ("BDF", "LSODA", "RK45", ...), or "CVODE" (SUNDIALS'
        variable-order BDF through scikit-sundae, with its own root finding
        on the funnel margin), all run by the same driver. The default was
        chosen by measuring errors against a tight reference: the multistep
        methods stall near 2e-4 on the paper example's velocity states
        (``docs/solvers.md``).
    rtol, atol : float, optional
        Solver tolerances (defaults 1e-6, 1e-8).
    max_steps, max_wall_time : int or float, optional
        Budgets on accepted solver steps and on integration wall time (s).
        When one runs out the run stops there and returns with
        ``success=False``, a message naming the budget and a
        :class:`SolverWarning`, so that a stiff run cannot grind for minutes.
    compiled : bool or None, optional
        Evaluate the loop with numba (:mod:`bmppc_control.simulation.compiled`). None
        (default): use the compiled form when it is ready (built earlier in
        this process, or found in the disk cache), else run on numpy, so that
        no run waits on a compiler, and build it meanwhile in the background:
        on Linux a forked child process, at a lower priority, builds it into
        the disk cache once this run has ended, or 10 s into it (once per loop
        structure, one loop at a time), and a
        thread of this process loads it when it is done, so that the runs
        after it, in this process or a new one, take the compiled form.
        ``resp.solver_stats.path`` says which path ran and
        ``resp.solver_stats.note`` how the build goes (started, with the
        child's process id; loading; built; failed, and why, once: it is not
        tried again) or why there is none (``BMPPC_BACKGROUND_BUILD=0`` in
        the environment turns the background builds off; no fork on macOS
        and Windows; a cache directory that is not private). True: build the
        compiled form if needed, and wait for it (a background build under
        way is waited for; ValueError saying why when the loop has none);
        later runs then take it. False: never.
    breakpoints : array_like, optional
        Instants where the loop's right-hand side jumps, added to those the
        blocks declare (a ``breakpoints(t0, t1)`` method or attribute, as
        :func:`~bmppc_control.blocks.faults.sensor_noise`, ``step_change``
        schedules and the fault blocks have). Every path restarts the solver
        at each, instead of stepping across a discontinuity.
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
    SimulationResponse
        The python-control response (a `control.TimeResponseData`) with the
        declared fields ``funnel_exit`` (:class:`FunnelExit` or None) and
        ``solver_stats`` (:class:`SolverStats`). ``resp.params`` holds the
        effective parameters.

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
    if isinstance(sys, SampledLoop):
        raise TypeError("sys is a SampledLoop (a discrete-time controller sampling a "
                        "continuous plant): run it with simulate_sampled(loop, T, X0, ...), "
                        "or a scenario's loop with Scenario.simulate(T)")
    if not isinstance(sys, NonlinearIOSystem):
        raise TypeError(f"sys must be a control.NonlinearIOSystem, got {type(sys).__name__}")
    opts = run_options(dict(inputs=inputs, method=method, rtol=rtol, atol=atol,
                            max_step=max_step, first_step=first_step, return_x=return_x),
                       kwargs, solve_ivp_kwargs, simulate_keywords())
    check_run_options(on_exit, opts["rtol"], opts["atol"], max_wall_time, max_steps,
                      opts["max_step"], opts["first_step"])
    t = time_grid(T)
    method_name = select(opts["method"]).name
    model = _model(sys)
    blocks = [slot.sys for slot in model.blocks]
    eff = merge_params(blocks, sys.params, params)
    x0 = initial_state(sys, model.blocks, X0)
    U = input_array(sys, opts["inputs"], t)
    cuts = breakpoint_cuts(blocks, eff, t[0], t[-1], breakpoints)
    if inputs_vary(U):
        warnings.warn(
            f"the inputs {sys.input_labels} vary over T and are interpolated linearly between "
            f"its points (spacing up to {np.max(np.diff(t)):.3g} s). PPC funnels end narrow, "
            "so the hold error can cause a funnel exit the continuous reference would not "
            "(Section V's design leaves its funnel with yd sampled every 10 ms). Give the "
            "reference as a function, closed_loop(..., reference=yd), or sample it finely",
            SampledReferenceWarning, stacklevel=2)

    ufun = input_function(t, U)

    # ---- what evaluates the loop: eff, given to it (sys is never changed) --------------
    watch = FunnelWatch([s.sys for s in model.law_blocks], [s.inputs for s in model.law_blocks],
                        eff)
    problem: LoopProblem | CompiledProblem = LoopProblem(model, eff, watch, ufun)
    if watch:
        watch.check_initial(t[0], problem.law_inputs(t[0], x0))
    fast, note = _fast_loop(model, eff, compiled, float(t[-1]), (t, U))
    if fast is not None:
        problem = CompiledProblem(fast, problem)

    # ---- integrate --------------------------------------------------------------------
    start = _time.perf_counter()
    try:
        traj = integrate(problem, t, x0, cuts=cuts, method=opts["method"], rtol=opts["rtol"],
                         atol=opts["atol"], max_step=opts["max_step"],
                         first_step=opts["first_step"], max_steps=max_steps,
                         max_wall_time=max_wall_time)
    finally:        # a build this run started goes on now, not beside it
        _compiled.release()
    stats = SolverStats(method_name, traj.nfev, traj.njev, traj.nlu, traj.nsteps,
                        _time.perf_counter() - start, problem.path, note)

    # ---- the response -----------------------------------------------------------------
    exit_, message = outcome(traj, watch, problem.law_inputs, traj.message)
    if exit_ is not None and watch:     # a crossing after a stretch the tolerances blur
        note = margin_note(traj.margin[:-1], traj.t[:-1], opts["rtol"])
        message += f" (before it, {note})" if note else ""
    resp = SimulationResponse(
        traj.t, traj.y, traj.x, traj.u, issiso=sys.issiso(), output_labels=sys.output_labels,
        state_labels=sys.state_labels, input_labels=sys.input_labels,
        title="Input/output response for " + sys.name, sysname=sys.name, params=eff,
        success=traj.status is Status.FINISHED, message=message, plot_inputs=sys.ninputs > 0,
        return_x=bool(opts["return_x"]), squeeze=squeeze, funnel_exit=exit_,
        solver_stats=stats, margin=traj.margin, status=traj.status)
    if traj.error is not None:
        traj.error.response = resp
        raise traj.error
    failure = None if traj.status is Status.FINISHED or exit_ is not None else \
        message if traj.status in (Status.BUDGET, Status.STALLED) else \
        f"{message} (at t = {traj.t[-1]:.6g} s)"
    return finish(resp, on_exit, failure, opts["rtol"] if watch else None)


def simulate_keywords() -> list[str]:
    """The keywords :func:`simulate` honours (its own, then python-control's aliases)."""
    return list(_keywords())


@functools.cache
def _keywords() -> tuple[str, ...]:
    # read from the signature once: a run asks at every call
    own = [p for p in inspect.signature(simulate).parameters if p not in ("sys", "T", "X0",
                                                                            "kwargs")]
    return tuple(own + list(ALIASES))


__all__ = [
    "CompiledProblem", "LoopProblem", "simulate", "simulate_keywords",
]
