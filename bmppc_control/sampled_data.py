"""Sampled-data control: a discrete-time controller with zero-order hold on a continuous plant.

python-control cannot interconnect systems with different time bases, so a
sampled loop is two systems wired by signal name (:class:`SampledLoop`): the
continuous plant and a discrete-time controller (``dt > 0``), usually
:func:`sampled_controller`, the law, saturation, sigma-generator and
reference each made discrete by :func:`sampled`. :func:`simulate_sampled`
alternates one controller update at t_k = k dt with an integration of the
plant over [t_k, t_k + dt) under the held command, and watches every funnel
continuously in between.
"""

from __future__ import annotations

import copy
import time as _time
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem, StateSpace
from numpy.typing import ArrayLike

from ._signals import vector
from .analysis import check_conditions, merge_params
from .closed_loop import ReferenceSignal, reference_signal, require_signals
from .diagram import OrderedDiagram
from .law import FunnelLaw, PPCLaw
from .modification import SigmaGenerator
from .simulation.driver import Problem, integrate
from .simulation.options import DEFAULT_ATOL, DEFAULT_RTOL, check_run_options, time_grid
from .simulation.results import SimulationResponse, finish, outcome
from .simulation.watch import FunnelWatch


def _check_dt(dt) -> float:
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)):
        raise TypeError(f"dt must be a sample period in seconds (a float > 0), got {dt!r}")
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite sample period > 0 s, got {dt!r}")
    return dt


def sampled(block: NonlinearIOSystem, dt: float) -> NonlinearIOSystem:
    """The discrete-time version of one block at sample period `dt`.

    - A static block (law, saturation, reference, LQR gain, ...) keeps its
      function, signals, parameters and class (so a sampled
      :class:`~bmppc_control.law.PPCLaw` is still watched); it is evaluated
      at the sample instants.
    - A :class:`~bmppc_control.modification.SigmaGenerator` is discretized
      exactly under zero-order hold of its inputs: since (8) is linear in
      sigma, sigma_{k+1} = sigma_k + (1 - e^{-beta dt}) / beta * sigma'(t_k).
    - A linear `control.StateSpace` block uses `control.sample_system` (zoh).
    - Any other dynamic block is discretized by forward Euler,
      x_{k+1} = x_k + dt f(t_k, x_k, u_k).

    Parameters
    ----------
    block : NonlinearIOSystem
        A continuous-time block.
    dt : float
        Sample period (s), > 0.

    Returns
    -------
    NonlinearIOSystem
        A discrete-time block (``block.dt == dt``) with the same signal names.

    Examples
    --------
    >>> from bmppc_control import sigma_generator
    >>> from bmppc_control.sampled_data import sampled
    >>> gen = sampled(sigma_generator(2, beta=10, mu=4.1, gamma=0.02, uhat=20), 0.01)
    >>> gen.dt, gen.state_labels
    (0.01, ['sigma'])
    """
    dt = _check_dt(dt)
    if not isinstance(block, NonlinearIOSystem | StateSpace):
        raise TypeError(f"block must be a control.NonlinearIOSystem or StateSpace, "
                        f"got {type(block).__name__}")
    if isinstance(block, InterconnectedSystem):
        raise TypeError(f"{block.name!r} is an interconnection: sample its blocks one by one "
                        "(or use sampled_controller)")
    if block.isdtime(strict=True):
        raise ValueError(f"block {block.name!r} is already discrete-time (dt = {block.dt})")
    if isinstance(block, StateSpace):
        return ct.sample_system(block, dt, method="zoh", name=block.name)
    out = copy.copy(block)
    out.params = dict(block.params)
    out.dt = dt
    if block.nstates == 0:
        return out
    rate = block.updfcn
    if isinstance(block, SigmaGenerator):
        beta_key = block.keys["beta"]

        def updfcn(t, x, u, params):
            beta = params[beta_key]
            return x + (-np.expm1(-beta * dt) / beta) * rate(t, x, u, params)   # exact zoh
    else:
        def updfcn(t, x, u, params):
            return x + dt * np.asarray(rate(t, x, u, params), dtype=float)      # forward Euler
    out.updfcn = updfcn
    return out


def sampled_controller(
    law: NonlinearIOSystem, sat: NonlinearIOSystem, sigma: NonlinearIOSystem | None = None,
    reference: Callable[[float], np.ndarray] | None = None, *, dt: float,
    name: str = "controller",
) -> InterconnectedSystem:
    """The BM-PPC controller (law, saturation, sigma-generator, reference) at period `dt`.

    Each block is made discrete with :func:`sampled` and the four are
    interconnected by signal name. The saturation is evaluated at the
    sample instants, so the plant receives the held ``usat``.

    Parameters
    ----------
    law, sat : NonlinearIOSystem
        Continuous-time law (inputs ``x{i}[j]``, ``yd[j]``, ``sigma``;
        outputs ``u[j]``) and saturation (``u[j]`` -> ``usat[j]``).
    sigma : NonlinearIOSystem, optional
        The sigma-generator (or another modification block); None for none.
    reference : callable
        ``yd(t) -> (m,)``.
    dt : float
        Sample period (s).
    name : str, optional
        Name of the interconnection.

    Returns
    -------
    control.InterconnectedSystem
        Discrete-time, inputs: the law's inputs that no block outputs
        (``x{i}[j]``); outputs ``usat[j]``, ``u[j]`` and the modification
        block's outputs.

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> from bmppc_control.sampled_data import sampled_controller
    >>> sc = paper_example()
    >>> ctrl = sampled_controller(sc.law, sc.saturation, sc.sigma, sc.reference, dt=0.001)
    >>> ctrl.dt, ctrl.input_labels, ctrl.output_labels[:2]
    (0.001, ['x1[0]', 'x1[1]', 'x2[0]', 'x2[1]'], ['usat[0]', 'usat[1]'])
    """
    dt = _check_dt(dt)
    if reference is None or not callable(reference):
        raise TypeError("reference must be a callable yd(t) -> (m,) (the sampled controller "
                        "reads its reference itself)")
    require_signals(law, "law", outputs=vector("u", law.noutputs))
    m = law.noutputs
    require_signals(sat, "sat", inputs=vector("u", m), outputs=vector("usat", m))
    blocks = [law, sat, reference_signal(reference, m)]
    if sigma is not None:
        require_signals(sigma, "sigma", inputs=vector("u", m) + vector("usat", m))
        blocks.append(sigma)
        if isinstance(law, PPCLaw) and isinstance(sigma, SigmaGenerator):
            check_conditions(law, sigma)
    blocks = [sampled(b, dt) for b in blocks]
    produced = {s for b in blocks for s in b.output_labels}
    inplist = [s for s in law.input_labels if s not in produced]
    outlist = vector("usat", m) + vector("u", m) + ([] if sigma is None
                                                     else list(sigma.output_labels))
    return ct.interconnect(blocks, inplist=inplist, outlist=outlist, inputs=inplist,
                           outputs=outlist, name=name, dt=dt)


class SampledLoop:
    """A continuous plant and a discrete-time controller, wired by signal name.

    The controller reads the plant outputs it names (sampled at t_k) and the
    plant reads the controller outputs it names (held over [t_k, t_k + dt)).

    Parameters
    ----------
    plant : NonlinearIOSystem
        Continuous-time plant without direct feedthrough.
    controller : NonlinearIOSystem
        Discrete-time controller (``dt > 0``), e.g. :func:`sampled_controller`.

    Attributes
    ----------
    plant, controller : NonlinearIOSystem
    dt : float
        The controller's sample period.
    laws : list of FunnelLaw
        The funnel laws inside the controller, watched by :func:`simulate_sampled`.
    """

    def __init__(self, plant: NonlinearIOSystem, controller: NonlinearIOSystem) -> None:
        require_signals(plant, "plant")
        require_signals(controller, "controller")
        if not plant.isctime(strict=True):
            raise ValueError(f"plant {plant.name!r} must be continuous-time (dt = 0), "
                             f"got dt = {plant.dt}")
        if not controller.isdtime(strict=True) or controller.dt is True:
            raise ValueError(f"controller {controller.name!r} must be discrete-time with a "
                             f"numeric sample period; got dt = {controller.dt}. Build it "
                             "with sampled_controller or sampled(block, dt)")
        self.dt = _check_dt(controller.dt)
        missing = [s for s in controller.input_labels if s not in plant.output_labels]
        if missing:
            raise ValueError(f"controller reads {missing}, which the plant does not output "
                             f"(plant outputs {plant.output_labels})")
        missing = [s for s in plant.input_labels if s not in controller.output_labels]
        if missing:
            raise ValueError(f"plant reads {missing}, which the controller does not output "
                             f"(controller outputs {controller.output_labels})")
        self.plant, self.controller = plant, controller
        subs = controller.syslist if isinstance(controller, InterconnectedSystem) \
            else [controller]
        self.laws = [s for s in subs if isinstance(s, FunnelLaw)]
        refs = [s for s in subs if isinstance(s, ReferenceSignal)]
        self.reference = refs[0].yd if refs else None

    def __repr__(self) -> str:
        return (f"SampledLoop(plant={self.plant.name!r}, controller={self.controller.name!r}, "
                f"dt={self.dt:g})")


def sampled_loop(
    plant: NonlinearIOSystem, law: NonlinearIOSystem, sat: NonlinearIOSystem,
    sigma: NonlinearIOSystem | None, reference: Callable[[float], np.ndarray], *, dt: float,
) -> SampledLoop:
    """The sampled-data counterpart of :func:`~bmppc_control.closed_loop`.

    Parameters
    ----------
    plant : NonlinearIOSystem
        Continuous plant, inputs ``usat[j]``, outputs ``x{i}[j]``.
    law, sat, sigma, reference
        As for :func:`sampled_controller`.
    dt : float
        Sample period (s).

    Returns
    -------
    SampledLoop

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import paper_example
    >>> from bmppc_control.sampled_data import sampled_loop, simulate_sampled
    >>> sc = paper_example()
    >>> loop = sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=2e-4)
    >>> resp = simulate_sampled(loop, np.linspace(0, 0.5, 6), sc.X0)
    >>> resp.success, resp.funnel_exit is None
    (True, True)
    >>> slow = sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=1e-3)
    >>> ex = simulate_sampled(slow, np.linspace(0, 0.5, 6), sc.X0, on_exit="quiet").funnel_exit
    >>> ex.step, round(ex.time, 2)
    (2, 0.33)
    """
    return SampledLoop(plant, sampled_controller(law, sat, sigma, reference, dt=dt))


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
    """

    samples: int
    nfev: int
    wall_time: float
    method: str


#: Methods of :func:`simulate_sampled` for the plant between samples.
SAMPLED_METHODS = ("rk4", "CVODE", "RK45", "DOP853", "Radau", "LSODA")


class SampledProblem(Problem):
    """The plant between samples, under the controller's held command.

    The state is the plant's then the controller's; the controller's does not
    move between samples. At each cut t_k (:meth:`cut`) the controller state
    takes the value its last step computed, the controller reads the plant
    outputs, its output is held and its next state computed. The funnels are
    evaluated on the plant state x(t), with y_d(t) and the held sigma_k, at
    every node: the stricter reading, since the law itself sees only the
    samples. The held values are this object's own, replaced at each cut.
    """

    def __init__(self, loop: SampledLoop, eff: dict) -> None:
        self.loop, self.plant, self.ctrl = loop, loop.plant, loop.controller
        self.n_plant, self.nx = loop.plant.nstates, loop.plant.nstates + loop.controller.nstates
        self._step = _controller_step(self.ctrl)
        self._c_in = [self.plant.output_labels.index(s) for s in self.ctrl.input_labels]
        self._p_in = [self.ctrl.output_labels.index(s) for s in self.plant.input_labels]
        slices, pos = [], 0
        for law in loop.laws:
            slices.append(slice(pos, pos + law.ninputs))
            pos += law.ninputs
        self.watch = FunnelWatch(loop.laws, slices, eff)
        self.watched = bool(self.watch)
        self._ctrl_slices = None       # each law's inputs among the controller's block inputs
        if isinstance(self.ctrl, InterconnectedSystem):
            where, at = {}, 0
            for sub in self.ctrl.syslist:
                where[id(sub)] = slice(at, at + sub.ninputs)
                at += sub.ninputs
            self._ctrl_slices = [where[id(law)] for law in loop.laws]
        outs = self.plant.output_labels
        self._live = [[(q, outs.index(s)) for q, s in enumerate(law.input_labels) if s in outs]
                      for law in loop.laws]
        self._refs = [[(q, int(s[3:-1])) for q, s in enumerate(law.input_labels)
                       if s.startswith("yd[") and s not in outs] for law in loop.laws]
        self._xc_next = None
        self.up, self.yc = np.zeros(self.plant.ninputs), np.zeros(self.ctrl.noutputs)
        self._held = np.zeros(pos)

    def cut(self, t, x):
        x = np.array(x, dtype=float)
        if self._xc_next is not None:
            x[self.n_plant:] = self._xc_next
        xp, xc = x[:self.n_plant], x[self.n_plant:]
        uc = np.reshape(self.plant._out(t, xp, self.up), -1)[self._c_in]
        self._xc_next, self.yc, ulist = self._step(t, xc, uc)
        self.up = self.yc[self._p_in]
        if self.loop.laws:
            parts = [ulist[c] for c in self._ctrl_slices] if self._ctrl_slices is not None \
                else [uc] * len(self.loop.laws)
            self._held = np.concatenate([np.asarray(p, dtype=float) for p in parts])
        return x

    def rhs(self, t, x):
        dx = np.zeros(self.nx)
        dx[:self.n_plant] = np.reshape(self.plant._rhs(t, x[:self.n_plant], self.up), -1)
        return dx

    def law_inputs(self, t, x) -> np.ndarray:
        """The laws' inputs at (t, x): x(t) and y_d(t) live, the rest held since t_k."""
        yp = np.reshape(self.plant._out(t, x[:self.n_plant], self.up), -1)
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
        y = np.concatenate([np.reshape(self.plant._out(t, x[:self.n_plant], self.up), -1), self.yc])
        return y, np.zeros(0), (self.margin(t, x) if self.watched else np.inf)


def simulate_sampled(
    loop: SampledLoop, T: ArrayLike, X0: ArrayLike, *, controller_X0: ArrayLike | None = None,
    params: dict | None = None, on_exit: str = "warn", method: str = "rk4",
    substeps: int = 1, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
    max_steps: int | None = None, max_wall_time: float | None = None,
) -> SimulationResponse:
    """Simulate a :class:`SampledLoop`, watching every funnel between the samples too.

    At each t_k = t_0 + k dt the controller reads the plant outputs, its
    output is held, it updates its state, and the plant is integrated over
    [t_k, t_k + dt). The run goes through the same driver as
    :func:`~bmppc_control.simulate`, with the sample instants as its cuts.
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
        classical Runge-Kutta steps per period, with the funnels checked at
        each node and an exit located by bisection; the others restart an
        adaptive solver at every sample (with a period of 0.1 ms the
        restarts dominate: about 4x slower; see ``docs/scenarios.md``).
    substeps : int, optional
        RK4 steps per sample period (default 1).
    rtol, atol : float, optional
        Tolerances of the adaptive methods (the defaults of ``simulate``).
    max_steps, max_wall_time : int or float, optional
        Budgets on plant integration steps and wall time (s); when one runs
        out the run stops with ``success=False``.

    Returns
    -------
    SimulationResponse
        Outputs: the plant outputs then the controller outputs (held
        values); states: plant then controller. Declared fields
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
    check_run_options(on_exit, rtol, atol, max_wall_time, max_steps)
    if method not in SAMPLED_METHODS:
        raise ValueError(f"method must be one of {list(SAMPLED_METHODS)}, got {method!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be a positive int, got {substeps!r}")
    plant, ctrl, dt = loop.plant, loop.controller, loop.dt
    t = time_grid(T)
    xp = _state(X0, plant, "X0")
    xc = np.zeros(ctrl.nstates) if controller_X0 is None else \
        _state(controller_X0, ctrl, "controller_X0")
    eff = merge_params([plant, *getattr(ctrl, "syslist", [ctrl])],
                       {**plant.params, **ctrl.params}, params)   # (c1) under the overrides
    plant._update_params(eff)
    ctrl._update_params(eff)
    x0 = np.concatenate([xp, xc])
    first = SampledProblem(loop, eff)
    if first.watched:
        first.watch.check_initial(t[0], first.law_inputs(t[0], first.cut(t[0], x0)))
    problem = SampledProblem(loop, eff)
    n_samples = int(np.ceil((t[-1] - t[0]) / dt - 1e-9))
    cuts = t[0] + dt * np.arange(1, n_samples)
    cuts = cuts[cuts < t[-1]]
    start = _time.perf_counter()
    traj = integrate(problem, t, x0, cuts=cuts, method=method, rtol=rtol, atol=atol,
                     substeps=substeps, max_steps=max_steps, max_wall_time=max_wall_time)
    wall = _time.perf_counter() - start
    exit_, message = outcome(
        traj, problem.watch, problem.law_inputs,
        f"plant integration stopped after t = {traj.t[-1]:.6g}: {traj.message}"
        if traj.t.size else traj.message)
    samples = int(np.searchsorted(np.concatenate([[t[0]], cuts]), traj.t[-1], side="right")) \
        if traj.t.size else 0
    out = SimulationResponse(
        traj.t, traj.y, traj.x, np.zeros((0, traj.t.size)), issiso=False,
        output_labels=list(plant.output_labels) + list(ctrl.output_labels),
        state_labels=list(plant.state_labels) + list(ctrl.state_labels), input_labels=[],
        title=f"sampled-data response, dt = {dt:g} s", sysname=f"{plant.name}+{ctrl.name}",
        params=eff, success=traj.status == 0, message=message, plot_inputs=False,
        funnel_exit=exit_, solver_stats=SampledStats(samples, traj.nfev, wall, method),
        dt=dt)
    if traj.error is not None:
        traj.error.response = out
        raise traj.error
    return finish(out, on_exit, None if traj.status == 0 or exit_ is not None else message)


def _state(X0, sys, label) -> np.ndarray:
    x = np.asarray(X0, dtype=float).reshape(-1)
    if x.shape != (sys.nstates,):
        raise ValueError(f"{label} must hold the {sys.nstates} states {sys.state_labels} "
                         f"of {sys.name!r}, got {x.size} values")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{label} must be finite (no NaN or inf), got {x.tolist()}")
    return x


def _controller_step(ctrl):
    """``(t, x, u) -> (x_next, outputs, block inputs)`` from one pass over the controller."""
    if isinstance(ctrl, InterconnectedSystem):
        try:
            return OrderedDiagram(ctrl).evaluate
        except ValueError:
            pass

        def slow(t, x, u):   # an algebraic loop: python-control's repeated passes
            ulist, _ = ctrl._compute_static_io(t, x, u)
            return ctrl._rhs(t, x, u), ctrl._out(t, x, u), ulist
        return slow

    def single(t, x, u):
        return (np.reshape(ctrl._rhs(t, x, u), -1), np.reshape(ctrl._out(t, x, u), -1),
                np.asarray(u, dtype=float))
    return single


@dataclass
class PeriodSearch:
    """Result of :func:`largest_safe_period`.

    Attributes
    ----------
    safe : float
        The largest sample period tried at which every funnel held.
    unsafe : float
        The smallest sample period tried at which a funnel was left.
    tried : list of dict
        Every run in the order made: ``dt``, ``held``, ``exit_time``,
        ``message``, ``wall_time``.
    """

    safe: float
    unsafe: float
    tried: list

    def __str__(self) -> str:
        lines = [f"largest safe sample period: {self.safe:.4g} s (fails at {self.unsafe:.4g} s)"]
        for r in sorted(self.tried, key=lambda r: r["dt"]):
            what = "holds" if r["held"] else f"exit at t = {r['exit_time']:.4g} s" \
                if r["exit_time"] is not None else r["message"]
            lines.append(f"  dt = {r['dt']:.4g} s: {what} ({r['wall_time']:.1f} s wall)")
        return "\n".join(lines)


def largest_safe_period(
    make_loop: Callable[[float], SampledLoop], T: ArrayLike, X0: ArrayLike, *,
    dt_min: float, dt_max: float, rel_tol: float = 0.05, **simulate_options,
) -> PeriodSearch:
    """Bisect (in log dt) for the largest sample period at which every funnel holds.

    Parameters
    ----------
    make_loop : callable
        ``make_loop(dt) -> SampledLoop``.
    T, X0
        Passed to :func:`simulate_sampled`.
    dt_min, dt_max : float
        A period that holds and one that does not (both are simulated first
        and a ValueError says which assumption failed).
    rel_tol : float, optional
        Stop when unsafe / safe - 1 <= rel_tol (default 5%).
    **simulate_options
        Passed to :func:`simulate_sampled` (``on_exit`` is "quiet").

    Returns
    -------
    PeriodSearch
        The bracket [safe, unsafe] and every run. Bisection assumes that
        the loop holds for every period below the threshold; the runs in
        ``tried`` are the evidence for the periods actually simulated.
    """
    lo, hi = _check_dt(dt_min), _check_dt(dt_max)
    if not lo < hi:
        raise ValueError(f"dt_min must be < dt_max, got {lo} and {hi}")
    if not (np.isscalar(rel_tol) and 0 < rel_tol < 1):
        raise ValueError(f"rel_tol must be in (0, 1), got {rel_tol!r}")
    tried: list = []

    def holds(dt: float) -> bool:
        resp = simulate_sampled(make_loop(dt), T, X0, **{**simulate_options, "on_exit": "quiet"})
        ex = resp.funnel_exit
        tried.append({"dt": dt, "held": bool(resp.success), "message": resp.message,
                      "exit_time": None if ex is None else ex.time,
                      "wall_time": resp.solver_stats.wall_time})
        if not resp.success and ex is None:
            raise ValueError(f"the run at dt = {dt:g} s failed without a funnel exit: "
                             f"{resp.message}")
        return bool(resp.success)

    if not holds(lo):
        raise ValueError(f"a funnel is left already at dt_min = {lo:g} s; lower dt_min")
    if holds(hi):
        raise ValueError(f"every funnel holds at dt_max = {hi:g} s; raise dt_max")
    while hi / lo - 1 > rel_tol:
        mid = float(np.sqrt(lo * hi))
        if holds(mid):
            lo = mid
        else:
            hi = mid
    return PeriodSearch(lo, hi, tried)
