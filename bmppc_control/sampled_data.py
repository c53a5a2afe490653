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
from control import InterconnectedSystem, NonlinearIOSystem, StateSpace, TimeResponseData
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp

from ._signals import vector
from .analysis import check_conditions, merge_params
from .closed_loop import ReferenceSignal, _require, reference_signal
from .diagram import OrderedDiagram
from .law import FunnelLaw, PPCLaw, funnel_margin
from .modification import SigmaGenerator
from .simulation import (
    SUCCESS_MESSAGE,
    FunnelExit,
    _exit_at,
    _time_grid,
    check_run_options,
    finish,
)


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
      exactly under zero-order hold of its inputs: since (dsigma) is linear in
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
    _require(law, "law", outputs=vector("u", law.noutputs))
    m = law.noutputs
    _require(sat, "sat", inputs=vector("u", m), outputs=vector("usat", m))
    blocks = [law, sat, reference_signal(reference, m)]
    if sigma is not None:
        _require(sigma, "sigma", inputs=vector("u", m) + vector("usat", m))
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
        _require(plant, "plant")
        _require(controller, "controller")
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
SAMPLED_METHODS = ("rk4", "RK45", "DOP853", "Radau", "LSODA")


def simulate_sampled(
    loop: SampledLoop, T: ArrayLike, X0: ArrayLike, *, controller_X0: ArrayLike | None = None,
    params: dict | None = None, on_exit: str = "warn", method: str = "rk4",
    substeps: int = 1, rtol: float = 1e-8, atol: float = 1e-10,
    max_wall_time: float | None = None,
) -> TimeResponseData:
    """Simulate a :class:`SampledLoop`, watching every funnel between the samples too.

    At each t_k = t_0 + k dt the controller reads the plant outputs, its
    output is held, it updates its state, and the plant is integrated over
    [t_k, t_k + dt). The funnels of the controller's laws are evaluated on
    the plant state x(t), with y_d(t) and the held sigma_k, at every node of
    the plant integration, and the run stops at the first ``|xi_{i,j}|`` = 1
    (the stricter reading: the law itself sees only the samples).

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
    method : {"rk4", "RK45", "DOP853", "Radau", "LSODA"}, optional
        Plant integration between samples. "rk4" (default) takes `substeps`
        classical Runge-Kutta steps per period, with the funnels checked at
        each node and an exit located by bisection; the others call
        ``scipy.integrate.solve_ivp`` once per period with a terminal funnel
        event (about 4x slower; see ``docs/scenarios.md`` for the comparison).
    substeps : int, optional
        RK4 steps per sample period (default 1).
    rtol, atol : float, optional
        Tolerances of the solve_ivp methods.
    max_wall_time : float, optional
        Wall-time budget (s); when exceeded the run stops with ``success=False``.

    Returns
    -------
    TimeResponseData
        Outputs: the plant outputs then the controller outputs (held
        values); states: plant then controller. Extra attributes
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
    check_run_options(on_exit, rtol, atol, max_wall_time)
    if method not in SAMPLED_METHODS:
        raise ValueError(f"method must be one of {list(SAMPLED_METHODS)}, got {method!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be a positive int, got {substeps!r}")
    plant, ctrl, dt = loop.plant, loop.controller, loop.dt
    t = _time_grid(T)
    xp = _state(X0, plant, "X0")
    xc = np.zeros(ctrl.nstates) if controller_X0 is None else \
        _state(controller_X0, ctrl, "controller_X0")
    eff = merge_params([plant, *getattr(ctrl, "syslist", [ctrl])],
                       {**plant.params, **ctrl.params}, params)   # (c1) under the overrides
    plant._update_params(eff)
    ctrl._update_params(eff)
    step = _controller_step(ctrl)
    c_in = [plant.output_labels.index(s) for s in ctrl.input_labels]
    p_in = [ctrl.output_labels.index(s) for s in plant.input_labels]
    watch = _Watch(loop, eff)
    integrate = _rk4 if method == "rk4" else _solve_ivp

    times, ys, xs = [], [], []

    def record(tt, xx, yy):   # one output row: plant outputs and state, held controller
        times.append(tt)
        ys.append(np.concatenate([yy, yc]))
        xs.append(np.concatenate([xx, xc]))

    exit_: FunnelExit | None = None
    success, message = True, "sampled-data simulation completed"
    nfev, nsamples = 0, 0
    start = _time.perf_counter()
    up = np.zeros(plant.ninputs)
    t_end = t[-1]
    n_samples = int(np.ceil((t_end - t[0]) / dt - 1e-9))
    for k in range(n_samples):
        tk = t[0] + k * dt
        tn = min(t[0] + (k + 1) * dt, t_end)
        yp = plant._out(tk, xp, up)
        uc = yp[c_in]
        xc_next, yc, ulist = step(tk, xc, uc)
        up = yc[p_in]
        watch.hold(ulist, uc)
        val, law, sig = watch.worst(tk, yp)
        if val <= 0:
            if k == 0:
                raise ValueError("the initial state is outside the funnels (|xi(0)| >= 1) of "
                                 f"law {law.name!r}; increase rho_{{i,j}}(0) (see "
                                 "feasible_rho0) or start closer to the reference")
            exit_ = _exit_at(tk, law, sig)
            record(tk, xp, yp)
            break
        nsamples += 1
        grid = t[(t >= tk) & (t < tn)] if k < n_samples - 1 else t[t >= tk]

        def rhs(tt, xx, up=up):
            return plant._rhs(tt, xx, up)

        def margin(tt, xx, up=up):
            return watch.worst(tt, plant._out(tt, xx, up))[0]

        res = integrate(rhs, margin if watch.active else None, tk, tn, xp, grid,
                        substeps=substeps, method=method, rtol=rtol, atol=atol)
        nfev += res.nfev
        for tt, xx in zip(res.t, res.x, strict=True):
            record(tt, xx, plant._out(tt, xx, up))
        if res.failure:
            success, message = False, f"plant integration failed after t = {tk:.6g}: " \
                                      f"{res.failure}"
            break
        if res.exit is not None:
            te, xe = res.exit
            _, law, sig = watch.worst(te, plant._out(te, xe, up))
            exit_ = _exit_at(te, law, sig)
            record(te, xe, plant._out(te, xe, up))
            break
        xp, xc = res.x_end, xc_next
        if not (np.all(np.isfinite(xp)) and np.all(np.isfinite(xc))):
            success, message = False, f"the state became non-finite after t = {tn:.6g}"
            break
        if max_wall_time is not None and _time.perf_counter() - start > max_wall_time:
            success = False
            message = f"wall-time budget max_wall_time={max_wall_time} s ran out at t = {tn:.6g}"
            break
    wall = _time.perf_counter() - start
    if exit_ is not None:
        success, message = False, str(exit_)
    tt = np.asarray(times)
    order = np.argsort(tt, kind="stable")
    tt = tt[order]
    keep = np.concatenate([[True], np.diff(tt) > 0])
    out = TimeResponseData(
        tt[keep], np.array(ys)[order][keep].T, np.array(xs)[order][keep].T,
        np.zeros((0, int(keep.sum()))), issiso=False,
        output_labels=list(plant.output_labels) + list(ctrl.output_labels),
        state_labels=list(plant.state_labels) + list(ctrl.state_labels), input_labels=[],
        title=f"sampled-data response, dt = {dt:g} s", sysname=f"{plant.name}+{ctrl.name}",
        params=eff, success=success, message=message or SUCCESS_MESSAGE, plot_inputs=False,
    )
    out.funnel_exit, out.dt = exit_, dt
    out.solver_stats = SampledStats(nsamples, nfev, wall, method)
    return finish(out, on_exit, None if success else message)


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
class _Interval:
    t: np.ndarray        # output times reached in the interval
    x: list              # plant states at those times
    x_end: np.ndarray    # plant state at the end of the interval
    exit: tuple | None   # (t_e, x_e) at a funnel exit
    nfev: int
    failure: str = ""


def _rk4_step(f, t, x, h):
    k1 = f(t, x)
    k2 = f(t + h / 2, x + h / 2 * k1)
    k3 = f(t + h / 2, x + h / 2 * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _rk4(f, margin, tk, tn, x, grid, *, substeps, **_):
    """Classical RK4 over [tk, tn] through the output times; funnels checked at the nodes."""
    nodes = np.union1d(np.linspace(tk, tn, substeps + 1), grid)
    wanted = set(grid.tolist())
    out_t, out_x, nfev = [], [], 0
    if grid.size and grid[0] == tk:
        out_t.append(tk)
        out_x.append(x)
    for a, b in zip(nodes[:-1], nodes[1:], strict=True):
        xb = _rk4_step(f, a, x, b - a)
        nfev += 4
        if margin is not None and margin(b, xb) <= 0:
            lo, hi, x_hi = a, b, xb          # margin(a) > 0 >= margin(b): bisect
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                xm = _rk4_step(f, a, x, mid - a)
                nfev += 4
                if margin(mid, xm) <= 0:
                    hi, x_hi = mid, xm
                else:
                    lo = mid
                if hi - lo <= 1e-12 * max(1.0, abs(hi)):
                    break
            return _Interval(np.array(out_t), out_x, x_hi, (hi, x_hi), nfev)
        x = xb
        if b in wanted:
            out_t.append(b)
            out_x.append(x)
    return _Interval(np.array(out_t), out_x, x, None, nfev)


def _solve_ivp(f, margin, tk, tn, x, grid, *, method, rtol, atol, **_):
    """One solve_ivp call over [tk, tn] with a terminal funnel event."""
    events = None
    if margin is not None:
        def events(tt, xx):
            return margin(tt, xx)
        events.terminal, events.direction = True, -1
    sol = solve_ivp(f, (tk, tn), x, method=method, rtol=rtol, atol=atol,
                    dense_output=grid.size > 0, events=events)
    if sol.status == -1:
        return _Interval(np.zeros(0), [], x, None, sol.nfev, sol.message)
    exit_ = None
    if sol.status == 1:
        exit_ = (float(sol.t_events[0][0]), sol.y_events[0][0])
        grid = grid[grid < exit_[0]]
    xs = list(sol.sol(grid).T) if grid.size else []
    return _Interval(grid, xs, sol.y[:, -1], exit_, sol.nfev)


class _Watch:
    """The laws' input vectors between samples: x(t) and yd(t) live, the rest held."""

    def __init__(self, loop: SampledLoop, eff: dict) -> None:
        self.loop = loop
        self.laws = loop.laws
        self.active = bool(self.laws)
        self.evaluators = [law.prepare(eff) for law in self.laws]
        outs = loop.plant.output_labels
        self.live = [[(q, outs.index(s)) for q, s in enumerate(law.input_labels) if s in outs]
                     for law in self.laws]
        self.refs = [[(q, int(s[3:-1])) for q, s in enumerate(law.input_labels)
                      if s.startswith("yd[") and s not in outs] for law in self.laws]
        ctrl = loop.controller
        self.slices = []
        if isinstance(ctrl, InterconnectedSystem):
            pos, where = 0, {}
            for sub in ctrl.syslist:
                where[id(sub)] = slice(pos, pos + sub.ninputs)
                pos += sub.ninputs
            self.slices = [where[id(law)] for law in self.laws]
        self.held = [None] * len(self.laws)

    def hold(self, ulist, uc) -> None:
        """Record the laws' input vectors at a sample instant (``ulist``: all block inputs)."""
        if self.slices:
            self.held = [np.array(ulist[self.slices[q]], dtype=float)
                         for q in range(len(self.laws))]
        else:
            self.held = [np.array(uc, dtype=float) for _ in self.laws]

    def worst(self, tt, yp):
        worst = (np.inf, None, None)
        ref = self.loop.reference
        yd = None
        for q, law in enumerate(self.laws):
            u_in = self.held[q].copy()
            for pos, idx in self.live[q]:
                u_in[pos] = yp[idx]
            if self.refs[q] and ref is not None:
                yd = np.asarray(ref(tt), dtype=float) if yd is None else yd
                for pos, j in self.refs[q]:
                    u_in[pos] = yd[j]
            sig = self.evaluators[q](tt, u_in)
            val = float(funnel_margin(sig.xi, sig.funnel))
            if val < worst[0]:
                worst = (val, law, sig)
        return worst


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
