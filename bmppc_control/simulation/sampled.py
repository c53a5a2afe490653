"""simulate_sampled: a sampled loop through the one integration driver.

The driver cuts the run at every sample instant t_k = k dt; there the
controller updates its held command (:class:`SampledProblem`), and the
funnels are watched continuously in between.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass

import numpy as np
from control import InterconnectedSystem
from numpy.typing import ArrayLike

from .._errors import NoCompiledForm
from .._signals import vector
from ..blocks.conditions import merge_params
from ..blocks.sampled import SampledLoop
from ..blocks.wiring import subsystems
from . import _control_api
from . import compiled as _compiled
from .compiled import _sampled
from .diagram import OrderedDiagram, bound, run_copy
from .driver import Problem, integrate
from .model import LoopModel
from .options import DEFAULT_ATOL, DEFAULT_RTOL, breakpoint_cuts, check_run_options, time_grid
from .results import SimulationResponse, finish, outcome
from .status import Status
from .steppers import select
from .watch import FunnelWatch


@dataclass
class SampledStats:
    """Work done by one :func:`simulate_sampled` call.

    Attributes
    ----------
    samples : int
        Controller updates made.
    nfev : int
        Plant right-hand-side evaluations.
    wall_time : float
        Seconds.
    method : str
        Plant integration method.
    path : str
        What evaluated the loop: "compiled" (its numba form,
        :mod:`bmppc_control.simulation.compiled`) or "numpy" (the blocks' own functions).
    note : str
        Why the compiled form did not run, when it was asked about ("" otherwise).
    """

    samples: int
    nfev: int
    wall_time: float
    method: str
    path: str = "numpy"
    note: str = ""


#: Methods of :func:`simulate_sampled` for the plant between samples.
SAMPLED_METHODS = ("rk4", "CVODE", "RK45", "DOP853", "Radau", "LSODA")


class SampledProblem(Problem):
    """The plant between samples, under the controller's held command.

    The state is the plant's then the controller's; the controller's does not
    move between samples. At each sample instant t_k (a cut, :meth:`cut`) the
    controller state takes the value its last step computed, the controller
    reads the plant outputs, its output is held and its next state computed;
    at a breakpoint between samples (another cut) the solver only restarts.
    The funnels are evaluated on the plant state x(t), with y_d(t) and the
    held sigma_k, at every node: the stricter reading, since the law itself
    sees only the samples. The held values are this object's own, replaced
    at each sample. Plant and controller are evaluated under `eff`, the run's
    parameters, and are never changed. `model` is an interconnected
    controller's structure (:class:`~.model.LoopModel`), read here when not given.
    """

    def __init__(self, loop: SampledLoop, eff: dict, samples: np.ndarray,
                 model: LoopModel | None = None) -> None:
        self.loop, self.plant, self.ctrl = loop, loop.plant, loop.controller
        self._samples = frozenset(float(v) for v in samples)
        self.n_plant, self.nx = loop.plant.nstates, loop.plant.nstates + loop.controller.nstates
        if model is None and isinstance(self.ctrl, InterconnectedSystem):
            model = LoopModel.of(self.ctrl)
        self._step = _controller_step(self.ctrl, eff, model)
        self._plant_rate, self._plant_out = _block_functions(self.plant, eff)
        self._c_in = [self.plant.output_labels.index(s) for s in self.ctrl.input_labels]
        self._p_in = [self.ctrl.output_labels.index(s) for s in self.plant.input_labels]
        slices, pos = [], 0
        for law in loop.laws:
            slices.append(slice(pos, pos + law.ninputs))
            pos += law.ninputs
        self.watch = FunnelWatch(loop.laws, slices, eff)
        self.watched = bool(self.watch)
        # each law's inputs among the controller's block inputs (its LoopModel's slots)
        self._ctrl_slices = None if model is None else \
            [model.slot_of(law).inputs for law in loop.laws]
        outs = self.plant.output_labels
        self._live = [[(q, outs.index(s)) for q, s in enumerate(law.input_labels) if s in outs]
                      for law in loop.laws]
        self._refs = [[(q, int(s[3:-1])) for q, s in enumerate(law.input_labels)
                       if s.startswith("yd[") and s not in outs] for law in loop.laws]
        self.error_labels, self._x1 = error_outputs(loop)
        self._xc_next = None
        self.up, self.yc = np.zeros(self.plant.ninputs), np.zeros(self.ctrl.noutputs)
        self._held = np.zeros(pos)

    def cut(self, t, x):
        if float(t) not in self._samples:    # a breakpoint between samples: the command holds
            return x
        x = np.array(x, dtype=float)
        if self._xc_next is not None:
            x[self.n_plant:] = self._xc_next
        xp, xc = x[:self.n_plant], x[self.n_plant:]
        uc = np.reshape(self._plant_out(t, xp, self.up), -1)[self._c_in]
        self._xc_next, self.yc, ulist = self._step(t, xc, uc)
        self.up = self.yc[self._p_in]
        if self.loop.laws:
            parts = [ulist[c] for c in self._ctrl_slices] if self._ctrl_slices is not None \
                else [uc] * len(self.loop.laws)
            self._held = np.concatenate([np.asarray(p, dtype=float) for p in parts])
        return x

    def rhs(self, t, x):
        dx = np.zeros(self.nx)
        dx[:self.n_plant] = self.plant_rate(t, x[:self.n_plant], self.up)
        return dx

    def plant_rate(self, t: float, xp: np.ndarray, up: np.ndarray) -> np.ndarray:
        """The plant's rate at (t, xp) under the held input `up`, by its own functions."""
        return np.reshape(self._plant_rate(t, xp, up), -1)

    def law_inputs(self, t, x) -> np.ndarray:
        """The laws' inputs at (t, x): x(t) and y_d(t) live, the rest held since t_k."""
        yp = np.reshape(self._plant_out(t, x[:self.n_plant], self.up), -1)
        u_in = self._held.copy()
        ref = self.loop.reference
        yd = None
        for q, cut in enumerate(self.watch.slices):
            for pos, idx in self._live[q]:
                u_in[cut.start + pos] = yp[idx]
            if self._refs[q] and ref is not None:
                yd = np.asarray(ref(t), dtype=float) if yd is None else yd
                for pos, j in self._refs[q]:
                    u_in[cut.start + pos] = yd[j]
        return u_in

    def margin(self, t, x) -> float:
        return self.watch.worst(t, self.law_inputs(t, x))[0]

    def observe(self, t, x):
        yp = np.reshape(self._plant_out(t, x[:self.n_plant], self.up), -1)
        parts = [yp, self.yc]
        if self._x1:      # e = x1 - yd, live, as closed_loop's error junction has it
            parts.append(yp[self._x1] - np.asarray(self.loop.reference(t), dtype=float))
        y = np.concatenate(parts)
        return y, np.zeros(0), (self.margin(t, x) if self.watched else np.inf)


def error_outputs(loop: SampledLoop) -> tuple[list[str], list[int]]:
    """The tracking errors ``e[j] = x1[j](t) - yd_j(t)`` a sampled response carries, as a
    :func:`~bmppc_control.closed_loop` response does: their names, and the plant outputs
    ``x1[j]`` they are taken from. None (two empty lists) without a reference block in the
    controller, when the plant does not output every ``x1[j]``, or when the loop already
    outputs an ``e[j]``."""
    m, outs = loop.reference_channels, list(loop.plant.output_labels)
    names, x1 = vector("e", m), vector("x1", m)
    if not m or any(s not in outs for s in x1) or \
            set(names) & set(outs + list(loop.controller.output_labels)):
        return [], []
    return names, [outs.index(s) for s in x1]


def simulate_sampled(
    loop: SampledLoop, T: ArrayLike, X0: ArrayLike, *, controller_X0: ArrayLike | None = None,
    params: dict | None = None, on_exit: str = "warn", method: str = "rk4",
    substeps: int = 1, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
    max_steps: int | None = None, max_wall_time: float | None = None,
    breakpoints: ArrayLike | None = None, max_step: float | None = None,
    first_step: float | None = None, return_x: bool | None = None, squeeze: bool | None = None,
    compiled: bool | None = None,
) -> SimulationResponse:
    """Simulate a :class:`SampledLoop`, watching every funnel between the samples too.

    At each t_k = t_0 + k dt the controller reads the plant outputs, its
    output is held, it updates its state, and the plant is integrated over
    [t_k, t_k + dt). The run goes through the same driver as
    :func:`~bmppc_control.simulate`, with the sample instants as its cuts
    (and the breakpoints, where the solver only restarts), and takes the
    same options with the same defaults, `method` aside.
    The funnels of the controller's laws are evaluated on the plant state
    x(t), with y_d(t) and the held sigma_k, at every node of the plant
    integration, and the run stops at the first ``|xi_{i,j}|`` = 1 (the
    stricter reading: the law itself sees only the samples).

    Parameters
    ----------
    loop : SampledLoop
    T : array_like or float
        Output times, or a final time (then 100 points per second).
    X0 : array_like
        Plant initial state.
    controller_X0 : array_like, optional
        Controller initial state (default zero: sigma(0) = 0).
    params : dict, optional
        Parameter overrides for plant and controller blocks.
    on_exit : {"warn", "raise", "quiet"}, optional
        As for :func:`~bmppc_control.simulate`.
    method : {"rk4", "CVODE", "RK45", "DOP853", "Radau", "LSODA"}, optional
        Plant integration between samples. "rk4" (default) takes `substeps`
        classical Runge-Kutta steps per period (per part of a period that a
        breakpoint splits; more where they would be longer than `max_step`),
        with the funnels checked at each node and an exit located by
        bisection; the others restart an adaptive solver at every sample
        (with a period of 0.1 ms the restarts dominate: about 4x slower; see
        ``docs/scenarios.md``).
    substeps : int, optional
        RK4 steps per sample period (default 1; per part, where a breakpoint
        splits a period).
    rtol, atol : float, optional
        Tolerances of the adaptive methods (the defaults of ``simulate``).
    max_steps, max_wall_time : int or float, optional
        Budgets on plant integration steps and wall time (s); when one runs
        out the run stops with ``success=False``.
    breakpoints : array_like, optional
        Instants between samples where the plant's right-hand side jumps,
        added to those the blocks declare (as for
        :func:`~bmppc_control.simulate`: a fault block's ``step_change``, a
        sensor-noise hold). The plant integration restarts at each; the
        controller still updates only at the samples.
    max_step, first_step : float, optional
        Largest and first step of the plant integration (s); "rk4" takes no
        `first_step` (its steps are equal).
    return_x, squeeze : bool, optional
        As for :func:`~bmppc_control.simulate`.
    compiled : bool or None, optional
        Run the loop's numba form (method "rk4" only: the plant's rate under the
        held command, the controller's step and the loop over the sample periods,
        generated from the blocks' own compiled forms; the same RK4 steps as the
        numpy path, through the same driver). None (default): when it is ready
        (built earlier in this process, or found in the disk cache), else numpy,
        and the form is built meanwhile in the background as :func:`simulate`'s
        (a forked child builds it into the disk cache, a thread loads it; the
        runs after it take it; ``resp.solver_stats.note`` says how it goes). True:
        build it if needed and wait (ValueError saying why when the loop or the
        method has none). False: never. ``resp.solver_stats.path`` says which ran.

    Returns
    -------
    SimulationResponse
        Outputs: the plant outputs, the controller outputs (held values),
        then, when the controller has a reference block and the plant
        outputs ``x1[j]``, the tracking errors ``e[j] = x1[j](t) - yd_j(t)``
        on the live state, as :func:`~bmppc_control.closed_loop` outputs
        them; so :func:`~bmppc_control.check_response`,
        :func:`~bmppc_control.constraint_report` and
        :func:`~bmppc_control.compare` read it as they read a continuous
        response, with the values the funnel watch judged (live x(t) and
        y_d(t), held sigma_k). States: plant then controller. Declared fields
        ``funnel_exit`` (:class:`~bmppc_control.simulation.FunnelExit` or
        None), ``solver_stats`` (:class:`SampledStats`) and ``dt``.

    Raises
    ------
    TypeError, ValueError
        For a bad loop, T, X0 or option, or an initial state outside a funnel.
    FunnelExitError
        With ``on_exit="raise"``, at a funnel exit.
    """
    if not isinstance(loop, SampledLoop):
        raise TypeError(f"loop must be a SampledLoop (see sampled_loop), got "
                        f"{type(loop).__name__}")
    check_run_options(on_exit, rtol, atol, max_wall_time, max_steps, max_step, first_step)
    if method not in SAMPLED_METHODS:
        raise ValueError(f"method must be one of {list(SAMPLED_METHODS)}, got {method!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be a positive int, got {substeps!r}")
    plant, ctrl, dt = loop.plant, loop.controller, loop.dt
    t = time_grid(T)
    xp = _state(X0, plant, "X0")
    xc = np.zeros(ctrl.nstates) if controller_X0 is None else \
        _state(controller_X0, ctrl, "controller_X0")
    eff = merge_params([plant, *subsystems(ctrl)],
                       {**plant.params, **ctrl.params}, params)   # (c1) under the overrides
    x0 = np.concatenate([xp, xc])
    n_samples = int(np.ceil((t[-1] - t[0]) / dt - 1e-9))
    samples = t[0] + dt * np.arange(n_samples)      # t_0 and the sample instants before t_end
    samples = samples[samples < t[-1]]
    declared = breakpoint_cuts(subsystems(plant) + subsystems(ctrl), eff, t[0], t[-1], breakpoints)
    model = LoopModel.of(ctrl) if isinstance(ctrl, InterconnectedSystem) else None
    first = SampledProblem(loop, eff, samples[:1], model)    # the update at t_0 only
    if first.watched:
        first.watch.check_initial(t[0], first.law_inputs(t[0], first.cut(t[0], x0)))
    select(method, rtol=rtol, atol=atol, max_step=max_step, first_step=first_step,
           substeps=substeps)       # the options checked as the numpy path checks them
    fast, note = _compiled_form(loop, eff, compiled, method, float(t[-1]))
    if fast is None:
        problem, z0, cuts, how = (SampledProblem(loop, eff, samples, model), x0,
                                  np.union1d(samples[1:], declared), method)
    else:
        problem = _sampled.CompiledSampledProblem(fast, loop, samples, first,
                                                  error_outputs(loop)[1])
        z0, cuts, how = problem.start(x0), problem.cuts(declared), \
            problem.choice(substeps, max_step)
    start = _time.perf_counter()
    try:
        traj = integrate(problem, t, z0, cuts=cuts, method=how, rtol=rtol, atol=atol,
                         max_step=max_step, first_step=first_step, substeps=substeps,
                         max_steps=max_steps, max_wall_time=max_wall_time)
    finally:        # a build this run started goes on now, not beside it
        _compiled.release()
    wall = _time.perf_counter() - start
    states = traj.x[:x0.size]
    exit_, message = outcome(
        traj, problem.watch, problem.law_inputs,
        f"plant integration stopped after t = {traj.t[-1]:.6g}: {traj.message}"
        if traj.t.size else traj.message)
    updates = int(np.searchsorted(samples, traj.t[-1], side="right")) if traj.t.size else 0
    out = SimulationResponse(
        traj.t, traj.y, states, np.zeros((0, traj.t.size)), issiso=False,
        output_labels=list(plant.output_labels) + list(ctrl.output_labels)
        + problem.error_labels,
        state_labels=list(plant.state_labels) + list(ctrl.state_labels), input_labels=[],
        title=f"sampled-data response, dt = {dt:g} s", sysname=f"{plant.name}+{ctrl.name}",
        params=eff, success=traj.status is Status.FINISHED, message=message, plot_inputs=False,
        return_x=bool(return_x), squeeze=squeeze, funnel_exit=exit_,
        solver_stats=SampledStats(updates, traj.nfev, wall, method,
                                  "numpy" if fast is None else "compiled", note), dt=dt,
        margin=traj.margin, status=traj.status)
    if traj.error is not None:
        traj.error.response = out
        raise traj.error
    no_failure = traj.status is Status.FINISHED or exit_ is not None
    return finish(out, on_exit, None if no_failure else message)


def _compiled_form(loop: SampledLoop, eff: dict, compiled: bool | None, method: str,
                   horizon: float) -> tuple:
    """``(SampledForm or None, note)``: the loop's compiled form when `compiled` asks for it
    and it is ready (None: else a background build starts, as ``simulate``'s) or built now
    (True); ValueError with compiled=True when there is none, and the reason as the note
    with None."""
    if compiled is False:
        return None, ""
    try:
        if method != "rk4":
            raise _compiled.NotCompilable(f"method={method!r} runs on numpy; the compiled "
                                          "form takes method='rk4'")
        return _sampled.find_sampled(loop, eff, wait=bool(compiled),
                                     background=compiled is None, horizon=horizon)
    except _compiled.NotCompilable as exc:
        if compiled:
            raise NoCompiledForm(f"compiled=True, but this sampled loop has no compiled "
                                 f"form: {exc}. Use compiled=None (the numpy path then)"
                                 ) from None
        return None, str(exc)


def _state(X0, sys, label) -> np.ndarray:
    x = np.asarray(X0, dtype=float).reshape(-1)
    if x.shape != (sys.nstates,):
        raise ValueError(f"{label} must hold the {sys.nstates} states {sys.state_labels} "
                         f"of {sys.name!r}, got {x.size} values")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{label} must be finite (no NaN or inf), got {x.tolist()}")
    return x


def _block_functions(plant, eff: dict):
    """``(rate, output)`` of the plant (or of a one-block controller) under `eff` as
    functions of ``(t, x, u)``: one ordered pass over a diagram (python-control's
    repeated passes, on a private copy, for one with an algebraic loop), else the block's
    functions bound once (:func:`~.diagram.bound`)."""
    if isinstance(plant, InterconnectedSystem):
        try:
            diagram = OrderedDiagram(plant, eff)
        except ValueError:
            private = run_copy(plant, eff)
            return _control_api.rhs(private), _control_api.output(private)
        return diagram.dynamics, diagram.output
    functions = bound(plant, eff)
    return functions.update or _control_api.rhs(run_copy(plant, eff)), functions.output


def _controller_step(ctrl, eff: dict, model: LoopModel | None = None):
    """``(t, x, u) -> (x_next, outputs, block inputs)`` from one pass over the controller
    under `eff` (`model`: its structure, for an interconnected controller)."""
    if isinstance(ctrl, InterconnectedSystem):
        try:
            return OrderedDiagram(ctrl, eff, model).evaluate
        except ValueError:
            private = run_copy(ctrl, eff)

        def slow(t, x, u):   # an algebraic loop: python-control's repeated passes, on a copy
            return (_control_api.rhs(private)(t, x, u), _control_api.output(private)(t, x, u),
                    _control_api.block_inputs(private, t, x, u))
        return slow

    rate, output = _block_functions(ctrl, eff)     # one block: its functions bound once

    def single(t, x, u):
        return (np.reshape(rate(t, x, u), -1), np.reshape(output(t, x, u), -1),
                np.asarray(u, dtype=float))
    return single


__all__ = [
    "error_outputs", "SAMPLED_METHODS", "SampledProblem", "SampledStats", "simulate_sampled",
]
