"""An optional compiled closed loop: numba compiles the blocks' own functions.

The equations stay where they are: :func:`~bmppc_control.blocks.law.recursion`,
:func:`~bmppc_control.blocks.mappings.guarded`,
:func:`~bmppc_control.blocks.performance.exponential_rho`,
:func:`~bmppc_control.blocks.saturation.saturate`,
:func:`~bmppc_control.blocks.modification.sigma_rate` and
:func:`~bmppc_control.blocks.plants.strict_feedback_step` are plain numpy functions
that the blocks call, and this module registers the very same functions with
numba (``register_jitable``). What it writes itself is only the wiring of
one closed loop: which slice of the signal vector feeds which block, in the
order of :class:`~bmppc_control.simulation.diagram.OrderedDiagram`. The user's plant
functions f_i, g_i and reference yd are compiled with ``numba.njit`` as
they are; a loop that cannot be compiled (a block of another kind, a plant
function numba cannot type, loop inputs) is reported by
:class:`NotCompilable` and :func:`~bmppc_control.simulate` keeps the numpy
path.

Compiled loops are cached per process by their structure and by the code
(and closure values) of the user's functions, so the many loops of a sweep
compile once; parameter values are passed at run time.

Install with ``pip install "bmppc_control[compiled]"`` (numba).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import stat
import sys
import tempfile
import threading
import types
import warnings
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from control import InterconnectedSystem, StateSpace

from .._errors import UserFunctionError, checked_call
from .._warnings import CacheWarning
from ..blocks.faults import (
    ActuatorEffectiveness,
    SensorNoise,
    effective_input,
    hold_index,
    measured,
    step_value,
)
from ..blocks.law import PPCLaw, funnel_margin, recursion, split_law_input
from ..blocks.mappings import LOG, TAN, guarded, log_value, tan_value
from ..blocks.modification import (
    SigmaGenerator,
    enhancement_term,
    input_norm,
    saturation_deficiency,
    sigma_rate,
)
from ..blocks.performance import ExponentialPerformance, exponential_rho
from ..blocks.plants import StrictFeedbackPlant, strict_feedback_step
from ..blocks.saturation import Saturation, saturate
from ..blocks.wiring import ReferenceSignal
from . import _radau
from .diagram import OrderedDiagram, feedthrough_inputs

#: Prefix of the error the generated wiring raises for a bad value of a user function.
USER_FAULT = "bmppc-user-function:"


class NotCompilable(Exception):
    """The loop has no compiled form; ``str(exc)`` says why."""


def available() -> bool:
    """True when numba is installed (found without importing it: an import costs 0.5 s)."""
    return importlib.util.find_spec("numba") is not None


#: :attr:`SolverStats.note <bmppc_control.simulation.SolverStats>` of a run whose loop
#: has a compiled form that is not built yet.
NOT_BUILT = ("the compiled form is not built yet; this run used numpy. "
             "simulate(..., compiled=True) builds it (15-35 s) and later runs, in this "
             "process or a new one, take it")


#: The blocks' own functions that compiled code calls (registered with numba as they are).
_KERNELS = (guarded, log_value, tan_value, exponential_rho, recursion, split_law_input,
            funnel_margin, saturate, input_norm, saturation_deficiency, enhancement_term,
            sigma_rate, strict_feedback_step, step_value, effective_input, hold_index, measured)

# Block kernels: the wiring of one block's functions to the run-time parameter
# vector P (its slice starts at o). They are compiled once per machine (numba's
# disk cache); the generated per-loop code only calls them.
_LOG_SC, _LOG_TC, _LOG_DC = LOG.guard
_TAN_SC, _TAN_TC, _TAN_DC = TAN.guard


def _map_log(s):
    return guarded(s, log_value, _LOG_SC, _LOG_TC, _LOG_DC)


def _map_tan(s):
    return guarded(s, tan_value, _TAN_SC, _TAN_TC, _TAN_DC)


def _law_parts(t, u, P, o, n, m):
    nm = n * m
    x, yd, sigma = split_law_input(u, n, m)
    base = exponential_rho(t, P[o:o + nm].reshape(n, m), P[o + nm:o + 2 * nm].reshape(n, m),
                           P[o + 2 * nm:o + 3 * nm].reshape(n, m))
    k = P[o + 3 * nm:o + 3 * nm + n]
    eta = P[o + 3 * nm + n:o + 4 * nm + n].reshape(n, m)
    return np.ascontiguousarray(x), yd.copy(), base, sigma, k, eta


def _law_log(t, u, P, o, n, m):
    x, yd, base, sigma, k, eta = _law_parts(t, u, P, o, n, m)
    xi, alpha, funnel = recursion(x, yd, base, sigma, k, eta, _map_log)
    return alpha[n - 1].copy(), funnel_margin(xi, funnel)


def _law_tan(t, u, P, o, n, m):
    x, yd, base, sigma, k, eta = _law_parts(t, u, P, o, n, m)
    xi, alpha, funnel = recursion(x, yd, base, sigma, k, eta, _map_tan)
    return alpha[n - 1].copy(), funnel_margin(xi, funnel)


def _sigma(s, u, P, o, m, norm):
    return sigma_rate(s, u[:m], u[m:], P[o], P[o + 1], P[o + 2], P[o + 3], norm)


def _sat(u, P, o, m):
    return saturate(u, P[o:o + m])


def _matvec(M, v):
    return M @ v


def _effect(t, u, P, o, m):
    return effective_input(step_value(t, P[o], P[o + 1:o + 1 + m], P[o + 1 + m:o + 1 + 2 * m]),
                           u)


def _noise(t, u, P, o, nm):
    # P[o]: dt, then std; then where the table of samples starts in P and its rows
    start, rows = int(P[o + 1 + nm]), int(P[o + 2 + nm])
    k = min(hold_index(t, P[o]), rows - 1)
    return measured(u, P[o + 1:o + 1 + nm], P[start + k * nm:start + (k + 1) * nm])


_BLOCK_KERNELS = {}
_registered = False
#: Compiling is serialized (threads of a Dask cluster may build the same loop at once).
_LOCK = threading.RLock()


def _numba():
    with _LOCK:
        return _numba_locked()


def _numba_locked():
    global _registered
    try:
        import numba
        from numba.extending import register_jitable
    except ImportError:
        raise NotCompilable(
            'numba is not installed (pip install "bmppc_control[compiled]")') from None
    if not _registered:
        for fn in _KERNELS + (_law_parts, _map_log, _map_tan):
            register_jitable(fn)
        for fn in (_law_log, _law_tan, _sigma, _sat, _matvec, _effect, _noise):
            _BLOCK_KERNELS[fn.__name__] = _jit_cached(numba, fn)
        # the integrator's loop-independent helpers: compiled once, cached by numba
        for name, fn in _radau.helpers().items():
            register_jitable(fn)          # for the helpers that call each other
            _BLOCK_KERNELS[name] = _jit_cached(numba, fn)
        _BLOCK_KERNELS.update(_radau.constants())
        _registered = True
    return numba


# --- the user's functions -------------------------------------------------------------

_USER: dict = {}


def _user(fn, what: str):
    """``(stable description, fn)``; `fn` is compiled only when the loop is built."""
    key = _stable(fn)
    if key is None:
        raise NotCompilable(f"{what} is not a plain function of numbers and arrays (its "
                            "closure, or a global it reads, holds other objects)")
    return key, fn


def _jitted(fn):
    """A user function compiled by numba, once per stable description in a process."""
    if type(fn).__name__ == "CPUDispatcher":
        return fn
    key = _stable(fn)
    if key not in _USER:
        _USER[key] = _numba().njit(_with_compiled_helpers(fn))
    return _USER[key]


def _with_compiled_helpers(fn: types.FunctionType) -> types.FunctionType:
    """`fn` reading the plain functions it calls from its module (``inertia(q)`` in a
    user's ``f2``) as their compiled forms: numba cannot call a Python function. The
    key (:func:`_stable`) already covers those functions, recursively."""
    helpers = {name: fn.__globals__[name] for name in _names(fn.__code__)
               if isinstance(fn.__globals__.get(name), types.FunctionType)}
    if not helpers:
        return fn
    scope = dict(fn.__globals__)
    scope.update({name: _jitted(helper) for name, helper in helpers.items()})
    out = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    out.__kwdefaults__ = fn.__kwdefaults__
    return out


# --- code generation ------------------------------------------------------------------

def _const(M) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(M, dtype=float))


@dataclass
class _Builder:
    """Collects the generated lines, the constants they name and the parameter layout."""

    out: list = field(default_factory=list)
    rhs: list = field(default_factory=list)
    margin: list = field(default_factory=list)
    names: dict = field(default_factory=dict)
    keys: list = field(default_factory=list)
    chunks: list = field(default_factory=list)
    ints: list = field(default_factory=list)
    #: (block, function label, python function, state slice or None, shape) per checked call
    calls: list = field(default_factory=list)
    size: int = 0
    #: (index in P, array): arrays appended after every block's values, their start
    #: written at that index (a noise table, whose length depends on the horizon)
    tails: list = field(default_factory=list)

    def vector(self) -> np.ndarray:
        """The run-time parameter vector P: the blocks' values, then the tails."""
        P = np.concatenate(self.chunks + [np.zeros(0)])
        for where, arr in self.tails:
            P[where] = P.size
            P = np.concatenate([P, arr.reshape(-1)])
        return P

    def checked(self, target: str, call: str, nrows: int, square: bool, origin) -> list[str]:
        """Lines that evaluate a user function into `target` and raise the code of
        ``origin`` (see :data:`USER_FAULT`) when it is of the wrong shape or not finite."""
        self.calls.append(origin)
        bad = f"{target}.shape[0] != {nrows}"
        if square:
            bad += f" or {target}.shape[1] != {nrows}"
        return [f"{target} = {call}",
                f"if {bad} or not np.all(np.isfinite({target})): "
                f"raise ValueError('{USER_FAULT}{len(self.calls) - 1}')"]

    def name(self, prefix: str, value) -> str:
        label = f"{prefix}{len(self.names)}"
        self.names[label] = value
        return label

    def offset(self, value: int) -> str:
        """An int passed as a run-time value (literals would make numba specialize)."""
        self.ints.append(int(value))
        return f"O[{len(self.ints) - 1}]"

    def param(self, values) -> str:
        """Append `values` to the run-time parameter vector; return its slice."""
        arr = np.asarray(values, dtype=float).reshape(-1)
        start = self.size
        self.chunks.append(arr)
        self.size += arr.size
        return f"P[{start}:{self.size}]"


def _sl(s: slice) -> str:
    return f"{s.start}:{s.stop}"


def _emit_law(b: _Builder, k, sub: PPCLaw, ys, u, params):
    if sub.mapping not in (LOG, TAN):
        raise NotCompilable(f"law {sub.name!r} uses the mapping {sub.mapping.name!r}; "
                            "only the built-in 'log' and 'tan' are compiled")
    if not all(isinstance(r, ExponentialPerformance) for r in sub.rho):
        raise NotCompilable(f"law {sub.name!r} has performance functions other than "
                            "ExponentialPerformance")
    n, m = sub.n, sub.m
    g = sub.gains(params)
    o = b.size
    for a in ("rho0", "rho_inf", "rate"):
        b.param(np.array([np.broadcast_to(getattr(r, a), (m,)) for r in sub.rho]))
    b.param(g["k"])
    b.param(g["eta"])
    b.keys.append(("ppc", n, m, sub.mapping.name))
    b.out += [f"al{k}, mg{k} = _law_{sub.mapping.name}(t, {u}, P, {b.offset(o)}, "
              f"{b.offset(n)}, {b.offset(m)})",
              f"y[{_sl(ys)}] = al{k}"]
    b.margin.append(f"mg = min(mg, mg{k})")


def _emit(b: _Builder, k: int, sub, xs: slice, us: slice, ys: slice, u: str, params,
          horizon: float) -> None:
    if isinstance(sub, StrictFeedbackPlant):
        n, m = sub.n, sub.m
        if sub.ninputs != m:
            raise NotCompilable(f"plant {sub.name!r} has disturbance inputs")
        fs = [_user(f, f"plant {sub.name!r} f[{i}]") for i, f in enumerate(sub.f)]
        gs = [_user(g, f"plant {sub.name!r} g[{i}]") for i, g in enumerate(sub.g)]
        b.keys.append(("plant", n, m, tuple(f[0] for f in fs), tuple(g[0] for g in gs)))
        b.out.append(f"y[{_sl(ys)}] = z[{_sl(xs)}]")
        x0 = xs.start
        block = f"plant {sub.name!r}"
        for i in range(n):
            fi, gi = b.name("F", fs[i][1]), b.name("G", gs[i][1])
            drive = (f"np.ascontiguousarray(z[{x0 + m * (i + 1)}:{x0 + m * (i + 2)}])"
                     if i < n - 1 else u)
            xbar = f"z[{x0}:{x0 + m * (i + 1)}]"
            cut = slice(x0, x0 + m * (i + 1))
            b.rhs += b.checked(f"f{k}_{i}", f"{fi}(t, {xbar})", m, False,
                               (block, f"f[{i}]", sub.f[i], cut, (m,)))
            b.rhs += b.checked(f"g{k}_{i}", f"{gi}(t, {xbar})", m, True,
                               (block, f"g[{i}]", sub.g[i], cut, (m, m)))
            b.rhs.append(f"dz[{x0 + m * i}:{x0 + m * (i + 1)}] = strict_feedback_step("
                         f"f{k}_{i}, g{k}_{i}, {drive})")
    elif isinstance(sub, SigmaGenerator):
        v = sub.values(params)
        o = b.size
        b.param([v["beta"], v["mu"], v["gamma"], v["uhat"]])
        b.keys.append(("sigma", sub.m, sub.norm))
        b.out.append(f"y[{_sl(ys)}] = z[{_sl(xs)}]")
        b.names["NORM_" + sub.norm] = sub.norm
        b.rhs.append(f"dz[{xs.start}] = _sigma(z[{xs.start}], {u}, P, {b.offset(o)}, "
                     f"{b.offset(sub.m)}, NORM_{sub.norm})")
    elif isinstance(sub, Saturation):
        if callable({**sub.params, **(params or {})}[sub.level_key]):
            raise NotCompilable(f"saturation {sub.name!r} has a time-varying level")
        b.keys.append(("sat", sub.m))
        o = b.size
        b.param(sub.level(0.0, params))
        b.out.append(f"y[{_sl(ys)}] = _sat({u}, P, {b.offset(o)}, {b.offset(sub.m)})")
    elif isinstance(sub, PPCLaw):
        _emit_law(b, k, sub, ys, u, params)
    elif isinstance(sub, ActuatorEffectiveness):
        if sub.steps is None:
            raise NotCompilable(f"actuator {sub.name!r}: only a constant or a step_change "
                                "factor is compiled")
        t_step, before, after = sub.steps
        o = b.size
        b.param([t_step])
        b.param(before)
        b.param(after)
        b.keys.append(("effectiveness", sub.m))
        b.out.append(f"y[{_sl(ys)}] = _effect(t, {u}, P, {b.offset(o)}, {b.offset(sub.m)})")
    elif isinstance(sub, SensorNoise):
        noise, nm = sub.noise, sub.ninputs
        o = b.size
        b.param([noise.dt])
        b.param(noise.std)
        table = noise.table(horizon)
        b.param([0.0, table.shape[0]])
        b.tails.append((o + 1 + nm, table))
        b.keys.append(("noise", nm))
        b.out.append(f"y[{_sl(ys)}] = _noise(t, {u}, P, {b.offset(o)}, {b.offset(nm)})")
    elif isinstance(sub, ReferenceSignal):
        key, fn = _user(sub.yd, f"reference {sub.name!r}")
        b.keys.append(("reference", sub.m, key))
        b.out += b.checked(f"r{k}", f"{b.name('R', fn)}(t)", sub.m, False,
                           (f"reference {sub.name!r}", "yd", sub.yd, None, (sub.m,)))
        b.out.append(f"y[{_sl(ys)}] = r{k}")
    elif isinstance(sub, StateSpace) and sub.isctime():
        A, B, C, D = (_const(M) for M in (sub.A, sub.B, sub.C, sub.D))
        b.keys.append(("ss",) + tuple((M.shape, M.tobytes()) for M in (A, B, C, D)))
        terms = []
        if sub.nstates:
            terms.append(f"_matvec({b.name('C', C)}, z[{_sl(xs)}])")
            rhs = [f"_matvec({b.name('A', A)}, z[{_sl(xs)}])"]
            if sub.ninputs:
                rhs.append(f"_matvec({b.name('B', B)}, {u})")
            b.rhs.append(f"dz[{_sl(xs)}] = " + " + ".join(rhs))
        if sub.ninputs and np.any(D):
            terms.append(f"_matvec({b.name('D', D)}, {u})")
        b.out.append(f"y[{_sl(ys)}] = " + (" + ".join(terms) if terms else "0.0"))
    else:
        raise NotCompilable(f"block {sub.name!r} ({type(sub).__name__}) has no compiled form")


_CACHE: dict = {}


class CompiledLoop:
    """A closed loop's right-hand side and signals, compiled by numba.

    One compiled function ``core(t, z) -> (dz/dt, y, margin)`` gives the
    state derivative, the block outputs ``y`` (ordered as the diagram's
    signal vector, ``sys.connect_map``'s columns) and the funnel margin:
    min over the funnel laws of 1 - max ``|xi_{i,j}|`` (see
    :func:`~bmppc_control.blocks.law.funnel_margin`); <= 0 at an exit.
    """

    def __init__(self, core, P: np.ndarray, calls: list | None = None,
                 radau: tuple | None = None) -> None:
        self._core, self.P, self._calls = core, P, list(calls or [])
        #: ``radau_advance`` compiled with this loop (:mod:`._radau`), or None.
        self.radau = radau

    def _eval(self, t: float, z: np.ndarray):
        # one signature only (C-contiguous float64), so the disk cache always applies
        z = np.ascontiguousarray(z, dtype=float)
        try:
            return self._core(float(t), z, self.P)
        except ValueError as exc:
            self.raise_user_fault(exc, t, z)

    def raise_user_fault(self, exc: ValueError, t: float, z: np.ndarray):
        """Re-raise `exc` from the compiled core at (t, z) as the user's error: the
        user's own function, called again as the numpy path calls it, says exactly what
        it returned (UserFunctionError with the block, time and state)."""
        text = str(exc)
        if not text.startswith(USER_FAULT):
            raise exc
        block, label, fun, cut, shape = self._calls[int(text[len(USER_FAULT):])]
        state = None if cut is None else z[cut]
        checked_call(fun, block, label, t, state, shape)
        raise UserFunctionError(block, label, t, () if state is None else state,
                                f"returned a value of the wrong shape (not {shape}) or not "
                                "finite in the compiled loop")

    def rhs(self, t: float, z: np.ndarray) -> np.ndarray:
        """dz/dt at (t, z)."""
        return self._eval(t, z)[0]

    def margin(self, t: float, z: np.ndarray) -> float:
        """Funnel margin at (t, z)."""
        return self._eval(t, z)[2]

    def grid(self, ts: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Block outputs (rows) and margins at the columns of Z."""
        Y = np.empty((0, ts.size))
        M = np.empty(ts.size)
        for j in range(ts.size):
            _, y, M[j] = self._eval(ts[j], Z[:, j])
            if j == 0:
                Y = np.empty((y.size, ts.size))
            Y[:, j] = y
        return Y, M


def compile_loop(sys: InterconnectedSystem, params: dict | None = None, *,
                 wait: bool = True, horizon: float = 0.0) -> CompiledLoop | None:
    """Compile `sys` (continuous time, no inputs, blocks of this package or LTI).

    Parameters
    ----------
    sys : control.InterconnectedSystem
    params : dict, optional
        Parameter overrides (checked by the blocks as in the numpy path).
    wait : bool, optional
        True (default): build the compiled form now if it is not ready. False:
        return it only when it is ready (built earlier in this process, or
        found in the disk cache, which loads in about a second); otherwise
        return None without building it.
    horizon : float, optional
        The last time the run reaches (s): a sensor-noise block's samples are
        drawn up to it.

    Returns
    -------
    CompiledLoop or None

    Raises
    ------
    NotCompilable
        With the reason; the numpy path of :func:`~bmppc_control.simulate`
        applies then.
    """
    if not isinstance(sys, InterconnectedSystem):
        raise NotCompilable("only interconnected systems are compiled")
    if sys.ninputs:
        raise NotCompilable(f"the loop has inputs {sys.input_labels}; give the reference "
                            "as a block (closed_loop(..., reference=yd))")
    if not sys.isctime():
        raise NotCompilable("the loop is not continuous-time")
    try:
        diagram = OrderedDiagram(sys)
    except ValueError as exc:
        raise NotCompilable(str(exc)) from None
    if not available():
        raise NotCompilable('numba is not installed (pip install "bmppc_control[compiled]")')
    C = diagram._C
    b = _Builder()
    gathers = {}
    for k, (sub, _, us, _) in enumerate(diagram._blocks):
        rows = C[us]
        if sub.ninputs == 0:
            gathers[k] = None
        elif np.all(np.count_nonzero(rows, axis=1) == 1) and np.all(rows[rows != 0] == 1):
            gathers[k] = b.name("I", np.argmax(rows != 0, axis=1).astype(np.int64))
        else:
            gathers[k] = b.name("M", _const(rows))
    index = {id(blk[0]): k for k, blk in enumerate(diagram._blocks)}

    def gather(k):
        g = gathers[k]
        return "" if g is None else (f"y[{g}]" if g.startswith("I") else f"{g} @ y")

    for sub, xs, us, ys, _ in diagram._order:
        k = index[id(sub)]
        if gathers[k] is not None and np.any(feedthrough_inputs(sub)):
            b.out.append(f"u{k} = {gather(k)}")
        _emit(b, k, sub, xs, us, ys, f"u{k}", params, horizon)
    rhs_gather = [f"u{k} = {gather(k)}" for k, blk in enumerate(diagram._blocks)
                  if blk[0].nstates and gathers[k] is not None]
    nx, ny = sys.nstates, diagram._ny
    key = (tuple(b.keys), C.shape, C.tobytes(), tuple(index[id(o[0])] for o in diagram._order))
    P = b.vector()
    with _CACHE_LOCK:
        future = _CACHE.get(key)
        mine = future is None and (wait or _on_disk(_source(b, rhs_gather, nx, ny), b.names))
        if mine:
            future = _CACHE[key] = Future()
    if future is None:
        return None
    if mine:
        _settle(future, b, rhs_gather, nx, ny)
    elif not wait and not future.done():
        return None
    compiled = future.result()
    if isinstance(compiled, NotCompilable):
        raise compiled
    core, radau = compiled
    return CompiledLoop(core, P, b.calls, radau)


def _settle(future: Future, *args) -> None:
    """Build a loop into `future` (the core, or the NotCompilable saying why not)."""
    try:
        future.set_result(_generate(*args))
    except BaseException as exc:  # noqa: BLE001 - kept for whoever waits on it
        future.set_exception(exc)


_CACHE_LOCK = threading.Lock()


def _source(b: _Builder, rhs_gather: list, nx: int, ny: int) -> str:
    body = "\n    ".join([f"y = np.empty({ny})"] + b.out + rhs_gather + [f"dz = np.empty({nx})"]
                           + b.rhs + ["mg = np.inf"] + b.margin)
    return (f"def core(t, z, P):\n    {body}\n    return dz, y, mg\n\n\n"
            + _radau.LOOP_SOURCE)


def _generate(b: _Builder, rhs_gather: list, nx: int, ny: int):
    try:
        numba = _numba()
        with _LOCK:
            names = {k: _jitted(v) if isinstance(v, types.FunctionType) else v
                     for k, v in b.names.items()}
    except NotCompilable as exc:
        return exc
    ns = {"np": np, "strict_feedback_step": strict_feedback_step, **_BLOCK_KERNELS,
          **names, "O": np.array(b.ints, dtype=np.int64)}
    src = _source(b, rhs_gather, nx, ny)
    P = b.vector()
    for attempt in (0, 1):
        module = _cached_module(src, b.names, numba.__version__)
        try:
            if module is None:
                exec(src, ns)  # noqa: S102 - generated wiring only
                jit, space = numba.njit, ns
            else:
                vars(module).update(ns)
                jit, space = functools.partial(_jit_cached, numba), vars(module)
            # the loop's functions: the core, then the integrator's, which call it by name
            for name in _radau.INLINED:
                space[name] = numba.njit(inline="always")(space[name])
            core, radau = jit(space["core"]), jit(space["radau_advance"])
            space["core"] = core
            # compile (or load) now, so that a function numba cannot type is reported here
            with _LOCK:
                core(0.0, np.zeros(nx), P)
                _radau.warm_up(radau, nx, P)
            if module is not None:
                _mark_built(*module.__bmppc_cache__)
            return core, radau
        except NotCompilable:
            raise
        except Exception as exc:  # noqa: BLE001 - reported as the reason, or healed
            if os.environ.get("BMPPC_DEBUG"):
                raise
            if module is not None and attempt == 0 and not _is_typing_error(numba, exc):
                # numba's cached files for this entry are damaged (a cut index, say):
                # remove the entry and build it once more
                _remove_entry(*module.__bmppc_cache__)
                warnings.warn(f"the cached compiled loop {module.__bmppc_cache__[1]} could not "
                              f"be loaded ({type(exc).__name__}); it was removed and is built "
                              "again", CacheWarning, stacklevel=5)
                continue
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            return NotCompilable(f"numba could not compile the loop: {first}")
    raise AssertionError("unreachable")  # pragma: no cover


def _is_typing_error(numba, exc: Exception) -> bool:
    """numba's own compile errors (a function it cannot type), as opposed to a cache fault."""
    return isinstance(exc, numba.core.errors.NumbaError)


def _jit_cached(numba, fn):
    """``numba.njit(cache=True)(fn)``, or without numba's cache where it finds no writable
    place for it (an installed package with no writable home directory)."""
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        return numba.njit(fn)


# --- numba's disk cache for the generated wiring ---------------------------------------
#
# numba caches a function by its source file. The wiring is written to a file
# named by a digest of everything compiled into it: the generated source, the
# source files of the block functions, the versions of Python, numpy and numba,
# and a stable description of each user function (its bytecode, constants,
# defaults, closure values, and the globals and module attributes it reads, in
# sorted order so that the digest is the same in every process). A loop whose
# user functions cannot be described stably (objects other than numbers,
# arrays, modules and functions) is compiled in memory instead.
#
# What the cache trusts: only a directory that belongs to this user and that
# no one else can write to (it is created 0700). Every file is compared with
# the source it must hold before it is imported, so an edited, cut or replaced
# file (a symlink included) is removed and written again; new files are created
# exclusively under a random name and renamed into place. numba's own index
# files live in that private directory's __pycache__.

_SOURCES = ("blocks/law.py", "blocks/mappings.py", "blocks/performance.py",
            "blocks/saturation.py", "blocks/modification.py", "blocks/plants.py",
            "blocks/faults.py", "simulation/compiled.py", "simulation/_radau.py")

_HEADER = ("# ruff: noqa\n# generated by bmppc_control.simulation.compiled; safe to delete\n"
           "# (the wiring of one closed loop; its names are bound at load)\n")


def cache_dir() -> Path:
    """Where compiled loops are cached: ``$BMPPC_CACHE_DIR`` or ``~/.cache/bmppc_control``."""
    env = os.environ.get("BMPPC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "bmppc_control"


_DATA = (bool, int, float, complex, str, bytes, type(None))


def _stable(v, depth: int = 0) -> str | None:
    """A description of `v` that changes whenever compiled code reading it would, or None."""
    if depth > 6:
        return None
    if isinstance(v, _DATA):
        return f"{type(v).__name__}({v!r})"
    if isinstance(v, np.generic):
        return f"{v.dtype.str}({v!r})"
    if isinstance(v, np.ndarray):
        return f"array({v.dtype.str},{v.shape},{hashlib.sha256(v.tobytes()).hexdigest()})"
    if isinstance(v, types.ModuleType):
        return f"module({v.__name__})"
    if isinstance(v, tuple):
        return _joined("tuple", [_stable(e, depth + 1) for e in v])
    if isinstance(v, types.CodeType):
        return _joined("code", [v.co_code.hex(), repr(v.co_names), repr(v.co_varnames),
                                repr(v.co_freevars)]
                       + [_stable(c, depth + 1) for c in v.co_consts])
    if type(v).__name__ == "CPUDispatcher":
        return _stable(v.py_func, depth + 1)
    if isinstance(v, types.FunctionType):
        return _function(v, depth)
    if isinstance(v, (np.ufunc, types.BuiltinFunctionType)):
        return f"builtin({getattr(v, '__module__', '')}.{v.__name__})"
    return None


def _joined(kind: str, parts: list) -> str | None:
    return None if any(p is None for p in parts) else f"{kind}(" + "|".join(parts) + ")"


def _function(fn: types.FunctionType, depth: int) -> str | None:
    """Code, defaults, keyword defaults, closure values and every global and module
    attribute the code names, in sorted order (independent of the hash seed)."""
    names = sorted(_names(fn.__code__))
    cells = [c.cell_contents for c in fn.__closure__ or ()]
    kwdefaults = tuple(sorted((fn.__kwdefaults__ or {}).items()))
    parts = [_stable(fn.__code__, depth + 1), _stable(fn.__defaults__, depth + 1),
             _stable(kwdefaults, depth + 1)]
    parts += [_stable(c, depth + 1) for c in cells]
    read = [(name, fn.__globals__[name]) for name in names if name in fn.__globals__]
    parts += [_named(name, _stable(v, depth + 1)) for name, v in read]
    for mod in (v for v in [v for _, v in read] + cells if isinstance(v, types.ModuleType)):
        parts += _module_reads(mod, names, depth)
    return _joined("function", parts)


def _named(name: str, desc: str | None) -> str | None:
    return None if desc is None else f"{name}={desc}"


def _module_reads(mod: types.ModuleType, names: list, depth: int) -> list:
    """What a function may read as attributes of `mod` (``cfg.c``): the values of the
    data attributes its code names; functions and classes by name, a function of the
    same module by its code. Looked up in the module's dict (no lazy imports)."""
    out = []
    space = vars(mod)
    own = not _installed(mod)
    for name in names:
        if name not in space:
            continue
        v = space[name]
        if own and isinstance(v, types.FunctionType) and v.__module__ == mod.__name__ \
                and depth < 3:
            desc = _stable(v, depth + 2)
        elif isinstance(v, (types.ModuleType, type)) or callable(v):
            desc = f"{type(v).__name__}({getattr(v, '__qualname__', name)})"
        else:
            desc = _stable(v, depth + 1)
            if desc is None and not own:       # np.r_ and the like: the version covers it
                desc = f"object({type(v).__qualname__})"
        out.append(_named(f"{mod.__name__}.{name}", desc))
    return out


def _installed(mod: types.ModuleType) -> bool:
    """A built-in module or one under the interpreter's prefixes (stdlib, site-packages):
    its functions are described by name, since the versions in the key cover them."""
    path = getattr(mod, "__file__", None)
    if path is None:
        return True
    path = os.path.realpath(path)
    return any(path.startswith(root + os.sep) for root in _prefixes())


@functools.cache
def _prefixes() -> frozenset:
    return frozenset(os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix))


def _names(code: types.CodeType) -> set:
    out = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            out |= _names(c)
    return out


def _refuse(directory: Path, why: str) -> None:
    warnings.warn(f"the compile cache {directory} is not used: {why}. The loop is compiled "
                  "in memory (set BMPPC_CACHE_DIR to a private directory)", CacheWarning,
                  stacklevel=4)
    return None


def _private(path: Path, what: str) -> str | None:
    """Why `path` (an existing directory) may not be trusted, or None."""
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode):
        st = os.stat(path)
    if not stat.S_ISDIR(st.st_mode):
        return f"{what} is not a directory"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"{what} belongs to uid {st.st_uid}, not to this user (uid {os.getuid()})"
    if st.st_mode & 0o022:
        return (f"others can write to {what} (mode {st.st_mode & 0o777:o}); "
                f"chmod 700 {path}")
    return None


def _private_dir() -> Path | None:
    """The cache directory if it is private to this user (created 0700), else None."""
    directory = cache_dir()
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        why = _private(directory, "it")
        pyc = directory / "__pycache__"
        if why is None and os.path.lexists(pyc):
            why = _private(pyc, "its __pycache__")
    except OSError as exc:
        why = f"it cannot be created or read ({exc.strerror or exc})"
    return _refuse(directory, why) if why else directory


def _read_exact(path: Path, text: bytes) -> bool | None:
    """True when `path` is a regular file holding exactly `text`, False when it is
    anything else (edited, cut, a link), None when it does not exist."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        return None if not os.path.islink(path) else False
    except OSError:
        return False
    with os.fdopen(fd, "rb") as fh:
        return stat.S_ISREG(os.fstat(fh.fileno()).st_mode) and fh.read() == text


def _remove_entry(directory: Path, name: str) -> None:
    """Delete a cached module and numba's files for it (links are removed, not followed)."""
    for victim in [directory / f"{name}.py", directory / f"{name}.built",
                   *(directory / "__pycache__").glob(f"{name}.*")]:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(victim)


def _write_exclusive(directory: Path, path: Path, text: bytes) -> None:
    """Write `text` to `path` through a new file of a random name, created exclusively."""
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(text)
        os.replace(tmp, path)       # replaces a link at `path` itself, never its target
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _digest(src: str, names: dict, numba_version: str) -> str | None:
    here = Path(__file__).parents[1]   # the package's root
    parts = [src, numba_version, np.__version__, sys.version]
    parts += [hashlib.sha256((here / f).read_bytes()).hexdigest() for f in _SOURCES]
    for label in sorted(names):
        desc = _stable(names[label])
        if desc is None:
            return None
        parts.append(f"{label}={desc}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:24]


def _on_disk(src: str, names: dict) -> bool:
    """Whether this loop was built into the disk cache before (then it loads in about a
    second, and is worth waiting for); decided without importing numba."""
    try:
        version = importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        return False
    digest = _digest(src, names, version)
    if digest is None:
        return False
    directory = cache_dir()
    return (directory / f"bmppc_core_{digest}.built").is_file() and \
        (directory / f"bmppc_core_{digest}.py").is_file()


def _mark_built(directory: Path, name: str) -> None:
    """Record that numba compiled (and cached) this entry: later processes wait for it."""
    with contextlib.suppress(OSError):
        (directory / f"{name}.built").touch()


def _cached_module(src: str, names: dict, numba_version: str):
    """The module of the generated source from the disk cache (written first when
    missing; verified before import, rebuilt once when damaged), or None."""
    digest = _digest(src, names, numba_version)
    if digest is None:
        return None
    directory = _private_dir()
    if directory is None:
        return None
    name = f"bmppc_core_{digest}"
    path = directory / f"{name}.py"
    text = (_HEADER + src).encode()
    try:
        state = _read_exact(path, text)
        if state is False:
            warnings.warn(f"the cached wiring {path} did not hold what it must (edited, cut "
                          "or replaced); it was removed and is written again", CacheWarning,
                          stacklevel=4)
            _remove_entry(directory, name)
        if state is not True:
            _write_exclusive(directory, path, text)
        if _read_exact(path, text) is not True:
            return None
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    except OSError:
        return None
    module.__bmppc_cache__ = (directory, name)
    return module


__all__ = [
    "available", "cache_dir", "compile_loop", "CompiledLoop", "NOT_BUILT", "NotCompilable",
    "USER_FAULT",
]
