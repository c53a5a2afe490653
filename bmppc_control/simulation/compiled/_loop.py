"""A closed loop compiled: :func:`compile_loop` builds (or finds) it, once per structure."""

from __future__ import annotations

import functools
import importlib.metadata
import os
import threading
import types
import warnings
from concurrent.futures import Future

import numpy as np
from control import InterconnectedSystem

from ..._errors import UserFunctionError, checked_call
from ..._warnings import CacheWarning
from ..model import LoopModel
from . import _background, _numba_api, _radau
from ._cache import cache_key, cached_module, forget_compiled, mark_built, on_disk, remove_entry
from ._codegen import Builder, Site, const, source
from ._forms import LoopInputs
from ._kernels import (
    LOCK,
    NOT_BUILT,
    USER_FAULT,
    NotCompilable,
    available,
    bound_names,
    compile_kernels,
    emit,
    is_typing_error,
    jit_cached,
    numba_module,
)
from ._user import jitted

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
                 radau: tuple | None = None, ny: int = 0) -> None:
        #: The compiled ``core(t, z, P)`` (one per loop structure; P holds the values).
        self.core = core
        self.P, self._calls = P, list(calls or [])
        #: ``(advance, address)``: the compiled integrator, the same for every loop, and
        #: the address it takes this loop's core by (:mod:`._integrator`), or None.
        self.radau = radau
        #: Length of the signal vector ``y`` (``core``'s second value).
        self.ny = int(ny)

    def evaluate(self, t: float, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(dz/dt, block outputs y, margin)`` at (t, z), from one call of the core."""
        # one signature only (C-contiguous float64), so the disk cache always applies
        z = np.ascontiguousarray(z, dtype=float)
        try:
            return self.core(float(t), z, self.P)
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
        return self.evaluate(t, z)[0]

    def margin(self, t: float, z: np.ndarray) -> float:
        """Funnel margin at (t, z)."""
        return self.evaluate(t, z)[2]

    def grid(self, ts: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Block outputs (rows) and margins at the columns of Z."""
        Y = np.empty((0, ts.size))
        M = np.empty(ts.size)
        for j in range(ts.size):
            _, y, M[j] = self.evaluate(ts[j], Z[:, j])
            if j == 0:
                Y = np.empty((y.size, ts.size))
            Y[:, j] = y
        return Y, M


def compile_loop(sys: InterconnectedSystem, params: dict | None = None, *,
                 wait: bool = True, horizon: float = 0.0,
                 inputs: tuple[np.ndarray, np.ndarray] | None = None) -> CompiledLoop | None:
    """Compile `sys` (continuous time, no inputs; blocks of this package, the baselines
    included, or LTI).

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
    inputs : (ndarray, ndarray), optional
        For a loop with inputs: the times t (N,) and the values U (ninputs, N)
        that the run interpolates linearly (zeros when not given: the
        structure, and so the compiled form, does not depend on them).

    Returns
    -------
    CompiledLoop or None

    Raises
    ------
    NotCompilable
        With the reason; the numpy path of :func:`~bmppc_control.simulate`
        applies then.
    """
    return find_loop(sys, params, wait=wait, horizon=horizon, inputs=inputs)[0]


def find_loop(sys: InterconnectedSystem, params: dict | None = None, *,
              wait: bool = True, background: bool = False, horizon: float = 0.0,
              inputs: tuple[np.ndarray, np.ndarray] | None = None,
              model: LoopModel | None = None) -> tuple[CompiledLoop | None, str]:
    """:func:`compile_loop`, and the note of the run that takes what it returns.

    With ``wait=False, background=True`` (``simulate``'s default) a loop that is
    not ready gets a background build (:mod:`._background`): the note says that
    it started, runs, failed, or why none did; the compiled loop it built has a
    note saying so. Otherwise the note is "" for a compiled loop and
    :data:`NOT_BUILT` for None. `model` is the structure of `sys` when it was read
    already (:meth:`~bmppc_control.simulation.model.LoopModel.of`).
    """
    if not isinstance(sys, InterconnectedSystem):
        raise NotCompilable("only interconnected systems are compiled")
    if not sys.isctime():
        raise NotCompilable("the loop is not continuous-time")
    model = LoopModel.of(sys) if model is None else model
    if model.order is None:
        raise NotCompilable(model.why_unordered)
    if not available():
        raise NotCompilable('numba is not installed (pip install "bmppc_control[compiled]")')
    b, rhs_gather, key = _wiring(model, params, horizon, inputs)
    nx, ny = sys.nstates, model.ny
    P = b.vector()
    src = source(b, rhs_gather, nx, ny)
    if wait:                # a build under way in the background: wait for its entry
        _background.wait(key)
    busy = background and _background.busy(key)     # its thread loads the entry
    with _CACHE_LOCK:
        future = _CACHE.get(key)
        mine = future is None and (wait or (not busy and on_disk(src, b.names)))
        if mine:
            future = _CACHE[key] = Future()
    if future is None:
        return None, _background_note(key, b, rhs_gather, nx, ny) if background else NOT_BUILT
    if mine:
        _settle(future, b, rhs_gather, nx, ny)
    elif not wait and not future.done():
        return None, (_background.note(key) if background else None) or NOT_BUILT
    compiled = future.result()
    if isinstance(compiled, NotCompilable):
        raise compiled
    core, radau = compiled
    return CompiledLoop(core, P, b.calls, radau, ny), _background.built_note(key)


def _wiring(model: LoopModel, params, horizon: float, inputs) -> tuple[Builder, list, tuple]:
    """The generated wiring of the loop of `model`: the builder with every block's lines
    (in evaluation order), the gathers of the stateful blocks' inputs for the rates, and
    the loop's structural key (one compiled loop per key)."""
    sys, C, B = model.sys, model.C, model.B
    b = Builder()
    if sys.ninputs:     # the loop inputs ue at t: the run's table, interpolated
        t_in, U = inputs if inputs is not None else (np.array([0.0, max(horizon, 1.0)]),
                                                      np.zeros((sys.ninputs, 2)))
        emit(LoopInputs(t_in, U), b, Site(-1, slice(0, 0), slice(0, 0), "ue", params, horizon))
    gathers = {}
    for slot in model.blocks:
        rows = C[slot.inputs]
        if slot.sys.ninputs == 0:
            gathers[slot.index] = None
        elif np.any(B[slot.inputs]):    # from the loop inputs too
            gathers[slot.index] = (f"{b.name('M', const(rows))} @ y + "
                                   f"{b.name('B', const(B[slot.inputs]))} @ ue")
        elif np.all(np.count_nonzero(rows, axis=1) == 1) and np.all(rows[rows != 0] == 1):
            picks = np.argmax(rows != 0, axis=1).astype(np.int64)
            gathers[slot.index] = f"y[{b.name('I', picks)}]"
        else:
            gathers[slot.index] = f"{b.name('M', const(rows))} @ y"
    for k in model.order:
        slot = model.blocks[k]
        gather = gathers[k] if np.any(slot.feedthrough) else None
        emit(slot.sys, b, Site(k, slot.states, slot.outputs, f"u{k}", params, horizon, gather))
    rhs_gather = [line for slot in model.blocks
                  if slot.sys.nstates and gathers[slot.index] is not None
                  for line in (b.heads[slot.index], f"u{slot.index} = {gathers[slot.index]}")]
    key = (tuple(b.keys), C.shape, C.tobytes(), B.shape, B.tobytes(), model.order)
    return b, rhs_gather, key


def _background_note(key, b: Builder, rhs_gather: list, nx: int, ny: int) -> str:
    """Start the background build of a loop that is not ready (once), or say how it goes
    or why there is none."""
    known = _background.note(key)
    if known is not None:
        return known
    try:
        digest = cache_key(source(b, rhs_gather, nx, ny), b.names,
                           importlib.metadata.version("numba"))
    except importlib.metadata.PackageNotFoundError:
        digest = None
    if digest is None:
        return (f"{NOT_BUILT}. No background build: a user function of the loop reads "
                "objects other than numbers, arrays, modules and functions, so the loop "
                "cannot be cached on disk")
    name = f"bmppc_core_{digest}"
    args = (b, rhs_gather, nx, ny)
    return _background.start(key, name, functools.partial(_build_to_disk, name, *args),
                             functools.partial(_load, key, *args))


def _build_to_disk(name: str, *args) -> str:
    """In the background build's child: build the loop into the disk cache; "" when its
    entry is there, else why not."""
    out = _generate(*args)
    if isinstance(out, NotCompilable):
        return str(out)
    if not on_disk(source(*args), args[0].names):
        return f"the entry {name} did not reach the disk cache"
    return ""


def _load(key, *args) -> str:
    """In the parent, once the child built the entry: load it for the runs (NotCompilable
    when it cannot be loaded; the runs' note then says why). Returns "" when it was
    loaded from the disk cache, else what happened instead."""
    with _CACHE_LOCK:
        if key in _CACHE:
            return ""
        future = _CACHE[key] = Future()
    _settle(future, *args)
    try:
        out = future.result()
    except BaseException:
        with _CACHE_LOCK:   # not the runs' error: they go on without it (numpy, or a build)
            _CACHE.pop(key, None)
        raise
    if isinstance(out, NotCompilable):
        raise out
    # numba's own record of the core's load: a miss is a compile in this thread, not a load
    missed = _numba_api.cache_missed(out[0])
    return "numba compiled it again here: its disk cache could not be loaded" if missed else ""


def _settle(future: Future, *args) -> None:
    """Build a loop into `future` (the core, or the NotCompilable saying why not)."""
    try:
        future.set_result(_generate(*args))
    except BaseException as exc:  # noqa: BLE001 - kept for whoever waits on it
        future.set_exception(exc)


_CACHE_LOCK = threading.Lock()


_INTEGRATOR: list = []


def integrator(numba):
    """The compiled integrator for every loop, ``advance_at(core address, ...)``
    (:mod:`._integrator`): built, or loaded from numba's disk cache, once per process."""
    with LOCK:
        if not _INTEGRATOR:
            numba_module()
            from numba.extending import register_jitable

            from . import _integrator
            register_jitable(_radau.radau_advance)
            # from a file named by the cache key, as the kernels (_keyed_module): a change
            # to _radau.py compiles it again
            module = _keyed_module(_integrator.source(), _integrator.names(),
                                   "bmppc_integrator")
            fn = _integrator.advance_at if module is None else vars(module)["advance_at"]
            _INTEGRATOR.append(jit_cached(numba, fn, _integrator.signature()))
        return _INTEGRATOR[0]


def _keyed_module(text: str, names: dict, prefix: str):
    """A module of package code numba compiles (the block kernels, the integrator), from
    the disk cache's file named by the cache key, its `names` bound; or None where there
    is no such file. numba keys its cache by the file of the function it compiles, not by
    the files of the functions that calls (the equations in ``blocks/``, ``_radau.py``);
    the key follows every file compiled code depends on, so a change to one of them
    compiles these again."""
    module = cached_module(text, {}, importlib.metadata.version("numba"), prefix=prefix)
    if module is not None:
        vars(module).update({k: v for k, v in names.items() if not k.startswith("__")})
        _KEYED[prefix] = module.__bmppc_cache__
    return module


#: The keyed modules this process compiles from, by prefix: ``(directory, name)`` (what a
#: damaged entry of numba's is healed from, :func:`_generate`)
_KEYED: dict[str, tuple] = {}


def namespace(b: Builder):
    """``(numba, the names a generated module binds)``: numpy, the registered kernels, the
    builder's names (the user's functions jitted) and its ints; or the NotCompilable
    saying why there is none."""
    try:
        numba = numba_module()
        compile_kernels(numba, functools.partial(_keyed_module, prefix="bmppc_kernels"))
        with LOCK:
            names = {k: jitted(v) if isinstance(v, types.FunctionType) else v
                     for k, v in b.names.items()}
    except NotCompilable as exc:
        return exc
    return numba, {"np": np, **bound_names(), **names, "O": np.array(b.ints, dtype=np.int64)}


def _generate(b: Builder, rhs_gather: list, nx: int, ny: int):
    made = namespace(b)
    if isinstance(made, NotCompilable):
        return made
    numba, ns = made
    src = source(b, rhs_gather, nx, ny)
    P = b.vector()
    for attempt in (0, 1):
        module = cached_module(src, b.names, numba.__version__)
        try:
            if module is None:
                exec(src, ns)  # noqa: S102 - generated wiring only
                jit, space = (lambda fn, sig: numba.njit(sig)(fn)), ns
            else:
                vars(module).update(ns)
                jit, space = functools.partial(jit_cached, numba), vars(module)
            # the loop's core, of the one signature the integrator takes it as
            with LOCK:      # compiled (or loaded) now: a function numba cannot type fails here
                core = jit(space["core"], _radau.core_signature(numba.types))
                core(0.0, np.zeros(nx), P)
            from ._integrator import address_of
            radau = (integrator(numba), address_of(core))
            if module is not None:
                mark_built(*module.__bmppc_cache__)
            return core, radau
        except NotCompilable:
            raise
        except Exception as exc:  # noqa: BLE001 - reported as the reason, or healed
            if os.environ.get("BMPPC_DEBUG"):
                raise
            if module is not None and attempt == 0 and not is_typing_error(numba, exc):
                # numba's cached files for this entry, or for the block kernels or the
                # integrator it calls, are damaged (a cut index, say; loading does not say
                # which): remove the entry and numba's files of those, and build once more
                remove_entry(*module.__bmppc_cache__)
                for entry in _KEYED.values():
                    forget_compiled(*entry)
                warnings.warn(f"the cached compiled loop {module.__bmppc_cache__[1]} could not "
                              f"be loaded ({type(exc).__name__}); it was removed, with numba's "
                              "files of the block kernels and the integrator, and is built "
                              "again", CacheWarning, stacklevel=5)
                continue
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            return NotCompilable(f"numba could not compile the loop: {first}")
    raise AssertionError("unreachable")  # pragma: no cover
