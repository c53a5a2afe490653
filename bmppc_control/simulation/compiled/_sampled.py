"""A sampled-data loop compiled: the plant under the held command, the controller's step,
and the RK4 loop over the sample periods, in one numba module per loop structure.

What is generated (by the blocks' own compiled forms, :func:`._kernels.emit`, so no equation
is written twice):

- ``plant_core(t, z, ue, P)``, ``plant_out(t, z, ue, P)``: the plant's rate and outputs
  under its held input ``ue``;
- ``ctrl_step(t, z, ue, P)``: one pass over the discrete controller at a sample instant:
  its next state ``z + c * rate`` (c from
  :func:`~bmppc_control.blocks.sampled.update_factor`, the factor :func:`sampled` built
  its update with: the sigma-generator's exact zero-order hold, forward Euler otherwise),
  its outputs and the funnel laws' inputs, which are then held;
- ``law_in`` and ``margin_fn``: the laws' inputs and the funnel margin on the live plant
  state and y_d(t), the rest held (what :class:`~..sampled.SampledProblem` evaluates);
- ``update``, ``rk4_step``, ``sampled_advance``: the loop's state machine (the
  :data:`TEMPLATE`, loop-independent text appended to each module).

The run's state for the driver is the sampled system's whole state: the plant's and the
controller's, then what the hold keeps between samples (the controller's next state, the
plant's held input, the controller's held outputs and the laws' held inputs), so that
every function of it is a function of ``(t, z)`` alone and one driver
(:func:`~..driver.integrate`) owns the events: :class:`CompiledSampledStepper` advances
many sample periods at a time and returns frozen :class:`~..step.Step` records, the
driver checks its boundary rule at each record's end and locates an exit with its one
event finder on the record's RK4 interpolant.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import threading
from dataclasses import dataclass

import numpy as np
from control import InterconnectedSystem

from ...blocks.law import FunnelLaw
from ...blocks.reference import ReferenceSignal
from ...blocks.sampled import SampledLoop, update_factor
from ..driver import Problem
from ..model import LoopModel, feedthrough_inputs
from ..step import Step, Stepper
from ..steppers import Choice, RK4Stepper
from . import _background
from ._cache import cache_key, cached_module, mark_built, on_disk
from ._codegen import Builder, Site, const
from ._kernels import (
    LOCK,
    USER_FAULT,
    NotCompilable,
    available,
    emit,
    jit_cached,
)
from ._loop import CompiledLoop, namespace

#: Return codes of ``sampled_advance``.
TARGET, EXIT, CUT_EXIT, PAUSE, DIVERGED = 0, 1, 2, 3, 4
#: The generated functions, in the order they are compiled.
FUNCTIONS = ("plant_out", "plant_core", "ctrl_step", "law_in", "margin_fn", "update",
             "rk4_step", "sampled_advance")

TEMPLATE = '''
def rk4_step(t, z, h, top, n_p, u0, u1, P):
    # one classical RK4 step of the plant part of z, its held input z[u0:u1], the stage
    # times read at most `top` (as RK4Stepper's clipped right-hand side)
    x = z[0:n_p].copy()
    up = np.ascontiguousarray(z[u0:u1])
    k1 = plant_core(min(t, top), x, up, P)
    k2 = plant_core(min(t + h / 2, top), x + h / 2 * k1, up, P)
    k3 = plant_core(min(t + h / 2, top), x + h / 2 * k2, up, P)
    k4 = plant_core(min(t + h, top), x + h * k3, up, P)
    out = z.copy()
    out[0:n_p] = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


def _record(K, z, t, GX, GY, GM, m, n_p, u0, u1, P):
    r = K[6]
    GX[r] = z
    GY[r] = plant_out(t, np.ascontiguousarray(z[0:n_p]), np.ascontiguousarray(z[u0:u1]), P)
    GM[r] = m
    K[6] = r + 1
    K[2] += 1


def _record_before(K, z, t, grid, GX, GY, GM, m, n_p, u0, u1, P):
    # an advance that returns at a sample instant before its update records the output
    # time there, if it is one, with the state before the update (the driver asks for
    # every output time up to the advance's end)
    if K[5] == 1 and K[2] < grid.size and grid[K[2]] == t:
        _record(K, z, t, GX, GY, GM, m, n_p, u0, u1, P)


def sampled_advance(S, K, z, z_old, edges, tops, grid, GX, GY, GM, sub0, max_step, mtop,
                    n_p, n_run, u0, u1, limit, watched, P):
    # S: t, t_old, top of the last step; K: part, next equal node, next output time, steps,
    # rhs calls, update pending at t, output times recorded. The parts are
    # [edges[p], edges[p+1]], a sample instant at each inner edge, where the controller
    # updates as soon as the part before it is done (so that a pause there, like the
    # numpy path's budget check after its cut, leaves the state after the update); each
    # part takes `sub` equal steps (RK4Stepper's linspace) and a node at each output time
    # inside it (their union). One RK4 step per pass of the loop.
    taken = 0
    n_parts = edges.size - 1
    ng = grid.size
    while K[0] < n_parts:
        p = K[0]
        pa, pb, top = edges[p], edges[p + 1], tops[p]
        if K[5] == 1:          # a sample instant: the controller's update, then its check
            znew, m = update(pa, z, P)
            if not np.all(np.isfinite(znew[0:n_run])):
                # the state diverged at the update (what the driver checks at a cut): a
                # failure, at the state before it, after this advance's records up to it
                if taken == 0:
                    return 4
                _record_before(K, z, pa, grid, GX, GY, GM,
                               margin_fn(pa, z, P) if watched else np.inf, n_p, u0, u1, P)
                return 3
            K[5] = 0
            z[:] = znew
            if K[2] < ng and grid[K[2]] == pa:
                _record(K, z, pa, GX, GY, GM, m, n_p, u0, u1, P)
            if not m > 0:
                return 2
            if taken >= limit:
                return 3
        sub = max(sub0, int(np.ceil((pb - pa) / max_step)))
        li, gi, t = K[1], K[2], S[0]
        nl = pb if li >= sub else li * ((pb - pa) / sub) + pa
        nxt = nl
        if gi < ng and grid[gi] < nxt:
            nxt = grid[gi]
        z_old[:] = z
        z[:] = rk4_step(t, z_old, nxt - t, top, n_p, u0, u1, P)
        S[1], S[0], S[2] = t, nxt, top
        K[3] += 1
        K[4] += 4
        taken += 1
        if nxt == nl:
            K[1] = li + 1
        t = nxt
        if t >= pb:
            K[0], K[1] = p + 1, 1
            K[5] = 1 if p + 1 < n_parts else 0
        m = margin_fn(min(t, mtop), z, P) if watched else np.inf
        if gi < ng and grid[gi] == t and (t < pb or p == n_parts - 1):
            _record(K, z, t, GX, GY, GM, m, n_p, u0, u1, P)
        if not m > 0:
            _record_before(K, z, t, grid, GX, GY, GM, m, n_p, u0, u1, P)
            return 1
        if K[5] == 0 and taken >= limit:
            return 3
    return 0
'''


def _structure(sys) -> tuple[list[tuple], np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                              tuple[int, ...]]:
    """From the system's :class:`~..model.LoopModel`: ``(blocks, C, B, Oy, Ou, order)``,
    each block as ``(block, state slice, input slice, output slice)``, its inputs
    ``C y + B ue`` and the system's outputs ``Oy y + Ou ue`` (one block: itself)."""
    model = LoopModel.of(sys)
    blocks = [(s.sys, s.states, s.inputs, s.outputs) for s in model.blocks]
    if isinstance(sys, InterconnectedSystem):
        if model.order is None:
            raise NotCompilable(f"{sys.name!r}: {model.why_unordered}")
        return (blocks, np.asarray(model.C), np.asarray(model.B), *model.output_matrices(),
                model.order)
    ny, ni = sys.noutputs, sys.ninputs
    return blocks, np.zeros((ni, ny)), np.eye(ni), np.eye(ny), np.zeros((ny, ni)), (0,)


def _pick(b: Builder, rows_y: np.ndarray, rows_u: np.ndarray) -> str:
    """The expression ``rows_y @ y + rows_u @ ue``, as an index gather where each row
    picks one signal with weight 1."""
    if rows_y.shape[0] == 0:
        return "np.zeros(0)"
    both = np.hstack([rows_y, rows_u])
    if np.all(np.count_nonzero(both, axis=1) == 1) and np.all(both[both != 0] == 1):
        picks = np.argmax(both != 0, axis=1).astype(np.int64)
        if not np.any(rows_u):
            return f"y[{b.name('I', picks)}]"
        if not np.any(rows_y):
            return f"np.ascontiguousarray(ue)[{b.name('I', picks - rows_y.shape[1])}]"
        return f"np.concatenate((y, np.ascontiguousarray(ue)))[{b.name('I', picks)}]"
    return (f"{b.name('M', const(rows_y))} @ y + {b.name('B', const(rows_u))} @ "
            "np.ascontiguousarray(ue)")


@dataclass
class _Diagram:
    """The lines one system's blocks wrote: per block (its input gather or None, out, rhs,
    margin lines), the gathers of the dynamic blocks' inputs, and the system's output
    expression."""

    lines: dict
    rhs_gather: list
    output: str
    blocks: list
    nx: int
    ny: int


def _emit_system(b: Builder, sys, params: dict, horizon: float) -> _Diagram:
    """Emit every block of `sys` in evaluation order (its inputs from ``y`` and ``ue``)."""
    blocks, C, B, Oy, Ou, order = _structure(sys)
    ny = sum(blk[0].noutputs for blk in blocks)
    gathers = {k: None if sub.ninputs == 0 else _pick(b, C[us], B[us])
               for k, (sub, _, us, _) in enumerate(blocks)}
    lines = {}
    for k in order:
        sub, xs, _, ys = blocks[k]
        marks = len(b.out), len(b.rhs), len(b.margin)
        gather = f"u{k} = {gathers[k]}" if gathers[k] is not None and \
            np.any(feedthrough_inputs(sub)) else None
        emit(sub, b, Site(k, xs, ys, f"u{k}", params, horizon))
        lines[k] = (gather, *(lst[mk:] for lst, mk in zip((b.out, b.rhs, b.margin), marks,
                                                          strict=True)))
        del b.out[marks[0]:], b.rhs[marks[1]:], b.margin[marks[2]:]
    rhs_gather = [f"u{k} = {gathers[k]}" for k, blk in enumerate(blocks)
                  if blk[0].nstates and gathers[k] is not None]
    output = _pick(b, Oy, Ou)
    return _Diagram(lines, rhs_gather, output, blocks, sum(blk[0].nstates for blk in blocks),
                    ny)


def _function(name: str, args: str, body: list[str], ret: str) -> str:
    return f"def {name}({args}):\n    " + "\n    ".join(body + [f"return {ret}"]) + "\n\n"
@dataclass(frozen=True)
class Layout:
    """Where each part of the driver's state sits: the plant's states, the controller's,
    then what the hold keeps (the controller's next state, the plant's held input, the
    controller's held outputs, the laws' held inputs)."""

    n_p: int
    n_c: int
    n_up: int
    n_yc: int
    n_h: int
    ny_p: int

    def part(self, name: str) -> slice:
        """The slice of "plant", "ctrl", "next", "up", "yc" or "held"."""
        sizes = {"plant": self.n_p, "ctrl": self.n_c, "next": self.n_c, "up": self.n_up,
                 "yc": self.n_yc, "held": self.n_h}
        start = 0
        for key, size in sizes.items():
            if key == name:
                return slice(start, start + size)
            start += size
        raise KeyError(name)

    @property
    def size(self) -> int:
        return self.n_p + 2 * self.n_c + self.n_up + self.n_yc + self.n_h


def _sl(s: slice) -> str:
    return f"{s.start}:{s.stop}"


def _lines(d: _Diagram, which: int, keys=None) -> list[str]:
    """The gathers and out (which=1), rhs (2) or margin (3) lines of the blocks `keys`
    (default: all, in evaluation order)."""
    out = []
    for k in (d.lines if keys is None else keys):
        gather, *rest = d.lines[k]
        if which == 1 and gather is not None:
            out.append(gather)
        out += rest[which - 1]
    return out


def _controller_step(b: Builder, d: _Diagram, params: dict, laws: list[int]) -> str:
    """``ctrl_step``: the controller's pass at a sample instant, its next state by each
    dynamic block's factor (:func:`~bmppc_control.blocks.sampled.update_factor`)."""
    body = [f"y = np.zeros({d.ny})"] + _lines(d, 1) + d.rhs_gather + \
        [f"dz = np.empty({d.nx})"] + _lines(d, 2) + [f"zn = np.empty({d.nx})"]
    for sub, xs, _, _ in d.blocks:
        if not sub.nstates:
            continue
        factor = update_factor(sub, params)
        if factor is None:
            raise NotCompilable(f"controller block {sub.name!r} is discrete-time with an "
                                "update that sampled() did not make from its rate")
        o = b.size
        b.param([factor])
        body.append(f"zn[{_sl(xs)}] = z[{_sl(xs)}] + P[{b.offset(o)}] * dz[{_sl(xs)}]")
    body.append(f"yc = {d.output}")
    held = ", ".join(f"u{k}" for k in laws)
    body.append(f"held = np.concatenate(({held},))" if laws else "held = np.zeros(0)")
    body += ["mg = np.inf"] + _lines(d, 3)
    return _function("ctrl_step", "t, z, ue, P", body, "zn, yc, held, mg")


def _law_functions(loop: SampledLoop, d: _Diagram, lay: Layout, laws: list[int]) -> str:
    """``law_in`` (the laws' inputs: plant outputs and y_d live, the rest held) and
    ``margin_fn`` (the laws on them: 1 - max |xi|, the least over the laws)."""
    outs = list(loop.plant.output_labels)
    h, up = lay.part("held"), lay.part("up")
    body = [f"yp = plant_out(t, np.ascontiguousarray(z[0:{lay.n_p}]), "
            f"np.ascontiguousarray(z[{_sl(up)}]), P)", f"ul = z[{_sl(h)}].copy()",
            f"y = np.zeros({d.ny})"]
    refs = [k for k, blk in enumerate(d.blocks) if isinstance(blk[0], ReferenceSignal)]
    pos, cuts = 0, []
    for k in laws:
        law = d.blocks[k][0]
        for q, s in enumerate(law.input_labels):
            if s in outs:
                body.append(f"ul[{pos + q}] = yp[{outs.index(s)}]")
            elif s.startswith("yd[") and refs:
                if refs[0] not in cuts:
                    body[3:3] = _lines(d, 1, [refs[0]])
                    cuts.append(refs[0])
                body.append(f"ul[{pos + q}] = y[{d.blocks[refs[0]][3].start + int(s[3:-1])}]")
        pos += law.ninputs
    src = _function("law_in", "t, z, P", body, "ul")
    body = ["ul = law_in(t, z, P)", f"y = np.zeros({d.ny})", "mg = np.inf"]
    pos = 0
    for k in laws:
        n = d.blocks[k][0].ninputs
        body.append(f"u{k} = ul[{pos}:{pos + n}].copy()")
        body += d.lines[k][1] + d.lines[k][3]
        pos += n
    return src + _function("margin_fn", "t, z, P", body, "mg")


def _update(b: Builder, loop: SampledLoop, lay: Layout) -> str:
    """``update``: the controller's update at a sample instant, on the driver's state, and
    the funnel margin after it: the laws' own at t_k, whose inputs are then exactly what
    ``law_in`` reads (x(t_k) and y_d(t_k) live, the rest just computed)."""
    c_in = np.array([loop.plant.output_labels.index(s) for s in loop.controller.input_labels],
                    dtype=np.int64)
    p_in = np.array([loop.controller.output_labels.index(s) for s in loop.plant.input_labels],
                    dtype=np.int64)
    xc, nxt, up, yc, h = (lay.part(k) for k in ("ctrl", "next", "up", "yc", "held"))
    body = ["out = z.copy()", f"out[{_sl(xc)}] = z[{_sl(nxt)}]",
            f"yp = plant_out(t, np.ascontiguousarray(z[0:{lay.n_p}]), "
            f"np.ascontiguousarray(z[{_sl(up)}]), P)",
            f"zn, yc, held, mg = ctrl_step(t, np.ascontiguousarray(out[{_sl(xc)}]), "
            f"yp[{b.name('I', c_in)}], P)",
            f"out[{_sl(up)}] = yc[{b.name('I', p_in)}]", f"out[{_sl(yc)}] = yc",
            f"out[{_sl(h)}] = held", f"out[{_sl(nxt)}] = zn"]
    return _function("update", "t, z, P", body, "out, mg")


def generate(loop: SampledLoop, params: dict, horizon: float) -> tuple[Builder, str, Layout]:
    """The Builder (names, P, calls), the module source and the state layout of `loop`
    under `params`; NotCompilable when a block has no compiled form."""
    plant, ctrl = loop.plant, loop.controller
    if not plant.isctime(strict=True):
        raise NotCompilable("the plant is not continuous-time")
    b = Builder()
    dp = _emit_system(b, plant, params, horizon)
    dc = _emit_system(b, ctrl, params, horizon)
    laws = [k for k, blk in enumerate(dc.blocks) if isinstance(blk[0], FunnelLaw)]
    lay = Layout(plant.nstates, ctrl.nstates, plant.ninputs, ctrl.noutputs,
                 sum(dc.blocks[k][0].ninputs for k in laws), plant.noutputs)
    src = (_function("plant_out", "t, z, ue, P", [f"y = np.zeros({dp.ny})"] + _lines(dp, 1),
                     dp.output)
           + _function("plant_core", "t, z, ue, P",
                       [f"y = np.zeros({dp.ny})"] + _lines(dp, 1) + dp.rhs_gather
                       + [f"dz = np.empty({dp.nx})"] + _lines(dp, 2), "dz")
           + _controller_step(b, dc, params, laws) + _law_functions(loop, dc, lay, laws)
           + _update(b, loop, lay) + TEMPLATE)
    return b, src, lay


_CACHE: dict = {}
_CACHE_LOCK = threading.Lock()


def _structure_key(b: Builder, src: str) -> tuple:
    """What identifies a compiled form in this process: the source, the blocks' keys (the
    user functions' descriptions among them) and the constant arrays it names."""
    arrays = tuple((k, v.shape, v.tobytes()) for k, v in sorted(b.names.items())
                   if isinstance(v, np.ndarray))
    return src, tuple(b.keys), arrays


def _warm_up(fns: dict, lay: Layout, P: np.ndarray) -> None:
    """Compile (or load) every function with the argument types a run gives them."""
    z = np.zeros(lay.size)
    up = lay.part("up")
    try:
        fns["update"](0.0, z, P)
        fns["law_in"](0.0, z, P)
        fns["margin_fn"](0.0, z, P)
        fns["rk4_step"](0.0, z, 1e-9, 1.0, lay.n_p, up.start, up.stop, P)
        fns["sampled_advance"](
            np.zeros(3), np.zeros(7, dtype=np.int64), z.copy(), z.copy(),
            np.array([0.0, 1e-9]), np.array([1e-9]), np.zeros(0), np.zeros((0, lay.size)),
            np.zeros((0, lay.ny_p)), np.zeros(0), 1, np.inf, 1e-9, lay.n_p, lay.n_p + lay.n_c,
            up.start, up.stop, 1, True, P)
    except ValueError as exc:   # a user function's value at the zero state: compiled all the same
        if not str(exc).startswith(USER_FAULT):
            raise


def _build(b: Builder, src: str, lay: Layout):
    """The dispatchers of the generated module (disk-cached where it can be), or the
    NotCompilable saying why not."""
    made = namespace(b)
    if isinstance(made, NotCompilable):
        return made
    numba, ns = made
    module = cached_module(src, b.names, numba.__version__)
    try:
        if module is None:
            space = dict(ns)
            exec(src, space)  # noqa: S102 - generated wiring only
            jit = numba.njit
        else:
            space = vars(module)
            space.update(ns)
            jit = functools.partial(jit_cached, numba)
        # callees by name: all dispatchers before any compiles
        for name in ("_record", "_record_before") + FUNCTIONS:
            space[name] = jit(space[name])
        fns = {name: space[name] for name in FUNCTIONS}
        with LOCK:
            _warm_up(fns, lay, b.vector())
        if module is not None:
            mark_built(*module.__bmppc_cache__)
        return fns
    except Exception as exc:  # noqa: BLE001 - reported as the reason
        if os.environ.get("BMPPC_DEBUG"):
            raise
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return NotCompilable(f"numba could not compile the sampled loop: {first}")


@dataclass(frozen=True)
class SampledForm:
    """A sampled loop's compiled functions with one run's parameter vector P.

    Attributes
    ----------
    fns : dict
        The compiled functions (:data:`FUNCTIONS`).
    P : ndarray
        The run's parameters, read at run time (a params override needs no new build).
    layout : Layout
    calls : list
        The user functions' call sites, to report a fault as the user's error.
    """

    fns: dict
    P: np.ndarray
    layout: Layout
    calls: list

    def call(self, name: str, t: float, z: np.ndarray, *args):
        """``fns[name](t, z, *args, P)``; a user function's fault raised as its
        UserFunctionError (the function called again as the numpy path calls it)."""
        z = np.ascontiguousarray(z, dtype=float)
        try:
            return self.fns[name](float(t), z, *args, self.P)
        except ValueError as exc:
            self.raise_user_fault(exc, t, z)

    def raise_user_fault(self, exc: ValueError, t: float, z: np.ndarray):
        """Raise `exc`, from the compiled code at (t, z), as the user's error (any other
        error as it is)."""
        CompiledLoop(None, self.P, self.calls).raise_user_fault(exc, float(t), z)


def find_sampled(loop: SampledLoop, params: dict, *, wait: bool, background: bool = False,
                 horizon: float = 0.0) -> tuple[SampledForm | None, str]:
    """The compiled form of `loop` under `params` (the run's parameters), and the run's
    note: built now when `wait`, else only when it is ready (built in this process, or in
    the disk cache); with `background` a form that is not ready gets a background build
    (:mod:`._background`, as ``simulate``'s loops do), which the note reports.

    Raises
    ------
    NotCompilable
        When the loop has none (a block without a compiled form, numba missing, ...).
    """
    if not available():
        raise NotCompilable('numba is not installed (pip install "bmppc_control[compiled]")')
    b, src, lay = generate(loop, params, horizon)
    key = _structure_key(b, src)
    if wait:                # a build under way in the background: wait for its entry
        _background.wait(key)
    with _CACHE_LOCK:
        fns = _CACHE.get(key)
    if fns is None:
        busy = background and _background.busy(key)     # its thread loads the entry
        if busy or not (wait or on_disk(src, b.names)):
            note = _background_note(key, b, src, lay) if background else None
            return None, note or NOT_BUILT_SAMPLED
        fns = _build(b, src, lay)
        with _CACHE_LOCK:
            fns = _CACHE.setdefault(key, fns)
    if isinstance(fns, NotCompilable):
        raise fns
    return SampledForm(fns, b.vector(), lay, list(b.calls)), _background.built_note(key)


#: The note of a run on numpy whose compiled form is not built.
NOT_BUILT_SAMPLED = ("the compiled form is not built yet; this run used numpy. "
                     "simulate_sampled(..., compiled=True) builds it, and later runs, in "
                     "this process or a new one, take it")


def _background_note(key, b: Builder, src: str, lay: Layout) -> str:
    """Start the background build of a form that is not ready (once), or say how it goes
    or why there is none."""
    known = _background.note(key)
    if known is not None:
        return known
    try:
        digest = cache_key(src, b.names, importlib.metadata.version("numba"))
    except importlib.metadata.PackageNotFoundError:
        digest = None
    if digest is None:
        return (f"{NOT_BUILT_SAMPLED}. No background build: a user function of the loop "
                "reads objects other than numbers, arrays, modules and functions, so the "
                "loop cannot be cached on disk")
    return _background.start(key, f"bmppc_core_{digest}",
                             functools.partial(_build_to_disk, b, src, lay),
                             functools.partial(_load, key, b, src, lay))


def _build_to_disk(b: Builder, src: str, lay: Layout) -> str:
    """In the background build's child: "" once the form is in the disk cache, else why
    not."""
    out = _build(b, src, lay)
    if isinstance(out, NotCompilable):
        return str(out)
    return "" if on_disk(src, b.names) else "the entry did not reach the disk cache"


def _load(key, b: Builder, src: str, lay: Layout) -> str:
    """In the parent, once the child built the entry: load it for the runs."""
    fns = _build(b, src, lay)
    if isinstance(fns, NotCompilable):
        raise fns
    with _CACHE_LOCK:
        _CACHE.setdefault(key, fns)
    return ""


def _dense(form: SampledForm, t_old: float, z_old: np.ndarray, top: float,
           tq: float) -> np.ndarray:
    """The RK4 interpolant of a step from (t_old, z_old): one RK4 step of length
    tq - t_old (as :class:`~..steppers.RK4Stepper`'s)."""
    if tq == t_old:
        return z_old.copy()
    up = form.layout.part("up")
    return form.call("rk4_step", t_old, z_old, float(tq) - t_old, float(top), form.layout.n_p,
                     up.start, up.stop)


class CompiledSampledStepper(Stepper):
    """The compiled sampled loop over one driver segment: up to :attr:`PAUSE` RK4 steps
    an advance, across the sample instants inside it.

    The segment [t0, t_bound] is cut at the sample instants into parts, each taking
    `substeps` equal RK4 steps (more where they would be longer than `max_step`) and a
    node at each output time, as the numpy path's :class:`~..steppers.RK4Stepper` takes
    them on each of its segments. At each sample instant the controller updates as soon
    as the part before it is done (the driver made the first part's update at its cut).
    An advance stops at the first node whose funnel margin is not > 0, at the first
    update after which it is not (a record of length zero, no interpolant), at an update
    that diverges (a failure, as the driver's cut reports one), at `steps_left` or
    :attr:`PAUSE` steps, or at t_bound; its :class:`~..step.Step` holds the last
    step, its RK4 interpolant, and the output times passed (recorded by the compiled
    loop: states, plant outputs and margins). A user function's fault is raised as its
    UserFunctionError at the last node (the driver records the run's error).

    Why a stepper of many periods, and not the numpy path's cut at every sample: a
    driver segment costs tens of microseconds of Python, and the paper's run has 100,000
    periods; so the driver's cuts are the breakpoints only, and this stepper's records
    give the driver what it checks (the boundary rule at each record's end, its event
    finder on the record's interpolant, the output rows).
    """

    #: RK4 steps per advance at most (the driver checks its budgets between advances).
    PAUSE = 4096

    def __init__(self, rhs, t0: float, x0: np.ndarray, t_bound: float, *, form: SampledForm,
                 samples: np.ndarray, watched: bool, substeps: int = 1,
                 max_step: float | None = None, replay=None, grid: np.ndarray | None = None,
                 top: float | None = None) -> None:
        t0, t_bound = float(t0), float(t_bound)
        self._form, self._watched, self._replay = form, bool(watched), replay
        inner = samples[(samples > t0) & (samples < t_bound)]
        self._edges = np.ascontiguousarray(np.concatenate([[t0], inner, [t_bound]]))
        tops = np.nextafter(self._edges[1:], -np.inf)
        tops[-1] = t_bound if top is None else float(top)
        self._tops, self._mtop = np.ascontiguousarray(tops), float(tops[-1])
        grid = np.zeros(0) if grid is None else np.asarray(grid, dtype=float)
        self._grid = np.ascontiguousarray(grid[(grid > t0) & (grid <= t_bound)])
        n, lay = self._grid.size, form.layout
        self._rows = (np.zeros((n, lay.size)), np.zeros((n, lay.ny_p)), np.zeros(n))
        self._S = np.array([t0, t0, tops[0]])
        self._K = np.array([0, 1, 0, 0, 0, 0, 0], dtype=np.int64)
        self._z = np.array(x0, dtype=float)
        self._z_old = self._z.copy()
        self._sub0 = int(substeps)
        self._max_step = np.inf if max_step is None else float(max_step)

    def advance(self, steps_left: int) -> Step:
        form, S, K = self._form, self._S, self._K
        lay, up = form.layout, form.layout.part("up")
        before = K.copy()
        try:
            code = form.fns["sampled_advance"](
                S, K, self._z, self._z_old, self._edges, self._tops, self._grid, *self._rows,
                self._sub0, self._max_step, self._mtop, lay.n_p, lay.n_p + lay.n_c, up.start,
                up.stop,
                int(min(self.PAUSE, steps_left)), self._watched, form.P)
        except ValueError as exc:
            t, z = float(S[0]), self._z.copy()
            if self._replay is not None and K[5] == 0 and str(exc).startswith(USER_FAULT):
                self._replay(t, z, *self._next_node())       # the fault, said exactly
            form.raise_user_fault(exc, t, z)
        work = dict(nsteps=int(K[3] - before[3]), nfev=int(K[4] - before[4]),
                    recorded=self._recorded(int(before[6]), int(K[6])))
        t_new = float(S[0])
        if code == DIVERGED:        # the driver's own message for a cut that diverged
            return Step(t_new, t_new, self._z.copy(), failure=(
                f"the state is not finite at t = {t_new:.6g} s: a block diverged at its "
                "update (a sampled controller unstable at its period, for example)"), **work)
        if code == CUT_EXIT:        # left at an update: the state after it, no interpolant
            return Step(t_new, t_new, self._z.copy(), **work)
        t_old = float(S[1])
        dense = functools.partial(_dense, form, t_old, self._z_old.copy(), float(S[2]))
        return Step(t_old, t_new, self._z.copy(), dense, dense_nfev=4, **work)

    def _next_node(self) -> tuple[float, float]:
        """``(next node, top)`` of the step the compiled loop takes from where it is (its
        choice of node, in Python)."""
        K, p = self._K, int(self._K[0])
        pa, pb = float(self._edges[p]), float(self._edges[p + 1])
        sub = max(self._sub0, int(np.ceil((pb - pa) / self._max_step)))
        nxt = pb if K[1] >= sub else K[1] * ((pb - pa) / sub) + pa
        if K[2] < self._grid.size and self._grid[K[2]] < nxt:
            nxt = float(self._grid[K[2]])
        return nxt, float(self._tops[p])

    def _recorded(self, k0: int, k1: int) -> tuple | None:
        if k1 <= k0:
            return None
        X, YP, M = self._rows
        return self._grid[k0:k1].copy(), X[k0:k1].copy(), (YP[k0:k1].copy(), M[k0:k1].copy())


class CompiledSampledProblem(Problem):
    """A sampled loop evaluated by its compiled form, on the driver's state
    (:class:`Layout`: the plant's and controller's states, then the held values).

    The driver's cuts are the breakpoints only (:meth:`cuts`); the sample instants
    inside a segment are the stepper's (:meth:`choice`), the first one of the run this
    problem's :meth:`cut`. Outputs, margin and law inputs are those of
    :class:`~..sampled.SampledProblem`, from the same blocks' compiled code.
    """

    path = "compiled"

    def __init__(self, form: SampledForm, loop: SampledLoop, samples: np.ndarray,
                 numpy_problem, x1: list[int]) -> None:
        self.form, self.loop, self.numpy_problem = form, loop, numpy_problem
        self.watch = numpy_problem.watch
        self.watched = bool(self.watch)
        self.samples = np.asarray(samples, dtype=float)
        self.nx = form.layout.size
        self.error_labels, self._x1 = numpy_problem.error_labels, x1

    def replay(self, t: float, z: np.ndarray, t_next: float, top: float) -> None:
        """The RK4 step from (t, z) to `t_next` on the plant's own functions (the numpy
        path's), under the held input in z: where a user function faulted in the
        compiled step, this raises its UserFunctionError at the stage that faulted."""
        lay = self.form.layout
        up = np.array(z[lay.part("up")])
        rate = self.numpy_problem.plant_rate
        RK4Stepper(lambda tt, xx: rate(tt, xx, up), t, np.array(z[:lay.n_p]), t_next,
                   top=top).advance(1)

    def start(self, x0: np.ndarray) -> np.ndarray:
        """The driver's initial state from the plant's and controller's (the held values
        zero, as the numpy path's, until the update at t0)."""
        lay = self.form.layout
        z = np.zeros(lay.size)
        n = lay.n_p + lay.n_c
        z[:n] = x0
        z[lay.part("next")] = x0[lay.n_p:]
        return z

    def run_states(self, X: np.ndarray) -> np.ndarray:
        """The plant's and controller's states (rows) of driver states `X` (rows)."""
        return X[:self.form.layout.n_p + self.form.layout.n_c]

    def cuts(self, declared: np.ndarray) -> np.ndarray:
        """The driver's cuts: the declared breakpoints that are not sample instants."""
        return np.setdiff1d(declared, self.samples)

    def choice(self, substeps: int, max_step: float | None) -> Choice:
        """The driver's stepper for this problem (``method="rk4"``, compiled)."""
        return Choice(CompiledSampledStepper, dict(form=self.form, samples=self.samples,
                                                   watched=self.watched, substeps=substeps,
                                                   max_step=max_step, replay=self.replay),
                      "rk4", takes_grid=True)

    def cut(self, t, x):
        k = int(np.searchsorted(self.samples, float(t)))
        if k == self.samples.size or self.samples[k] != float(t):     # a breakpoint
            return x
        return self.form.call("update", t, x)[0]

    def rhs(self, t, x):
        lay = self.form.layout
        dx = np.zeros(lay.size)
        dx[:lay.n_p] = self.form.call("plant_core", t, x[:lay.n_p],
                                      np.ascontiguousarray(x[lay.part("up")]))
        return dx

    def law_inputs(self, t, x) -> np.ndarray:
        return self.form.call("law_in", t, x)

    def margin(self, t, x) -> float:
        return float(self.form.call("margin_fn", t, x))

    def _plant_out(self, t, x) -> np.ndarray:
        lay = self.form.layout
        return self.form.call("plant_out", t, x[:lay.n_p], np.ascontiguousarray(x[lay.part("up")]))

    def _outputs(self, t: float, yp: np.ndarray, x: np.ndarray) -> np.ndarray:
        parts = [yp, x[self.form.layout.part("yc")]]
        if self._x1:      # e = x1 - yd, live, as closed_loop's error junction has it
            parts.append(yp[self._x1] - np.asarray(self.loop.reference(t), dtype=float))
        return np.concatenate(parts)

    def observe(self, t, x):
        y = self._outputs(float(t), self._plant_out(t, x), np.asarray(x, dtype=float))
        return y, np.zeros(0), (self.margin(t, x) if self.watched else np.inf)

    def observe_many(self, ts, X, recorded=None):
        if recorded is None:          # not from the compiled loop: one call each
            return super().observe_many(ts, X)
        YP, M = recorded
        n = M.size
        if self.watched:
            bad = np.flatnonzero(~(M > 0))
            n = int(bad[0]) + 1 if bad.size else n
        Y = np.array([self._outputs(float(t), YP[k], X[k]) for k, t in enumerate(ts[:n])])
        return Y.reshape(n, -1), np.zeros((n, 0)), M[:n].copy()
