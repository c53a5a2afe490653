"""One dependency-ordered pass over an interconnected block diagram.

`control.InterconnectedSystem` evaluates every block repeatedly until its
internal signals stop changing (its code marks a faster method as a TODO).
:class:`OrderedDiagram` evaluates each block once per call instead: blocks
whose outputs do not depend on their inputs first, then the feedthrough
blocks in topological order. It calls the blocks' own update and output
functions, so every equation still lives in its block; a diagram with an
algebraic loop is left to python-control. A block of this package is called
through its :class:`~bmppc_control.blocks._bound.Bound` functions, bound once
to the parameters of the pass rather than at every call.

A pass, like a run, never changes the system it evaluates: its parameters
are given to it, and the blocks that read theirs from python-control are
evaluated on a private copy (:func:`run_copy`), so that runs on one system
object, in one thread after the other or at once, are independent.
"""

from __future__ import annotations

import copy

import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem

from ..blocks._bound import Bound, BoundBlock
from . import _control_api
from .model import LoopModel, feedthrough_inputs


def _own(sys: NonlinearIOSystem, fn, name: str) -> bool:
    """Whether `fn` (``sys.updfcn`` or ``sys.outfcn``) is still :class:`BoundBlock`'s
    callback `name` on `sys`, which calls ``sys.bind``: not replaced on a copy (as
    :func:`~bmppc_control.blocks.sampled.sampled` replaces the update), nor bound to the
    block a copy was made from, nor overridden by a subclass."""
    return isinstance(sys, BoundBlock) and getattr(fn, "__self__", None) is sys and \
        getattr(fn, "__func__", None) is getattr(BoundBlock, name)


def _copies(sys: NonlinearIOSystem) -> NonlinearIOSystem:
    """A shallow copy of `sys`, and of its blocks at every level of nesting."""
    out = copy.copy(sys)
    if isinstance(sys, InterconnectedSystem):
        out.syslist = [_copies(sub) for sub in sys.syslist]
    return out


def run_copy(sys: NonlinearIOSystem, params: dict | None = None) -> NonlinearIOSystem:
    """A private copy of `sys` that python-control evaluates under `params`.

    The copy (of `sys` and of its blocks, at every level of nesting; their
    functions, matrices and ``params`` are shared, and python-control never
    writes into them) gets python-control's own ``_update_params(params)``, so
    that its ``_rhs``, ``_out`` and ``_compute_static_io``, and each copied
    block's ``_current_params``, are those the run's parameters give. `sys`
    and its blocks are not changed.

    Parameters
    ----------
    sys : control.NonlinearIOSystem
    params : dict, optional
        The run's parameters (e.g. from
        :func:`~bmppc_control.blocks.conditions.merge_params`); None for the
        system's own.

    Returns
    -------
    control.NonlinearIOSystem
    """
    out = _copies(sys)
    _control_api.bind_params(out, params)
    return out


def _functions(sys: NonlinearIOSystem, private: NonlinearIOSystem) -> Bound:
    """`sys`'s functions under the parameters of `private`, its :func:`run_copy`: its own
    :meth:`~bmppc_control.blocks._bound.BoundBlock.bind` where its callback is its own,
    else python-control's ``_rhs`` and ``_out`` of the copy (which read them at each call)."""
    own_rate, own_out = _own(sys, sys.updfcn, "_rate"), _own(sys, sys.outfcn, "_output")
    b = sys.bind(_control_api.current_params(private)) if own_rate or own_out else None
    update = b.update if own_rate else (_control_api.rhs(private) if sys.nstates else None)
    output = b.output_or_state() if own_out else _control_api.output(private)
    return Bound(update, output, b.observed if own_out else None)


def bound(sys: NonlinearIOSystem, params: dict | None = None) -> Bound:
    """`sys`'s functions under `params` (those ``sys._update_params(params)`` would set;
    None for its own), without changing `sys`: for a block of this package, its own
    :meth:`~bmppc_control.blocks._bound.BoundBlock.bind` where its callback is its own,
    else python-control's ``_rhs`` and ``_out`` of a private copy (:func:`run_copy`)."""
    return _functions(sys, run_copy(sys, params))


def _gather(Crows: np.ndarray, Brows: np.ndarray):
    """``(y, u) -> Crows @ y + Brows @ u``, as an index gather when each row picks one signal."""
    picks_y = np.count_nonzero(Crows, axis=1)
    if Brows.size == 0 or not np.any(Brows):
        if np.all(picks_y == 1) and np.all(Crows[Crows != 0] == 1):
            idx = np.argmax(Crows != 0, axis=1)
            return lambda y, u: y[idx]
        if Crows.shape[0] == 0:
            empty = np.zeros(0)
            return lambda y, u: empty
    return lambda y, u: Crows @ y + Brows @ u


class OrderedDiagram:
    """Evaluate an `InterconnectedSystem` in one dependency-ordered pass.

    Parameters
    ----------
    sys : control.InterconnectedSystem
    params : dict, optional
        The parameters to evaluate it under, as ``sys._update_params`` takes
        them (a run's merged parameters; None for the system's own). Each
        block's functions are bound to them once, here; `sys` and its blocks
        are not changed.
    model : LoopModel, optional
        The structure of `sys` when it was read already (:meth:`LoopModel.of`).

    Raises
    ------
    ValueError
        If the feedthrough blocks form an algebraic loop (use
        python-control's own evaluation then).

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import paper_example
    >>> from bmppc_control.simulation.diagram import OrderedDiagram
    >>> loop = paper_example().closed_loop
    >>> fast = OrderedDiagram(loop)
    >>> x = np.array([-0.9, 1.5, 0.1, 0.2, 0.01])
    >>> bool(np.allclose(fast.dynamics(0.3, x, []), loop.dynamics(0.3, x, [])))
    True
    """

    def __init__(self, sys: InterconnectedSystem, params: dict | None = None,
                 model: LoopModel | None = None) -> None:
        if not isinstance(sys, InterconnectedSystem):
            raise TypeError("OrderedDiagram needs a control.InterconnectedSystem")
        self.sys = sys
        #: The loop's structure (:class:`~.model.LoopModel`), read once.
        self.model = model = LoopModel.of(sys) if model is None else model
        if model.order is None:
            raise ValueError(model.why_unordered)
        C, B = model.C, model.B
        self._order = [(k, model.blocks[k].states, model.blocks[k].outputs,
                        _gather(C[model.blocks[k].inputs], B[model.blocks[k].inputs]))
                       for k in model.order]
        # python-control's ulist = C y + B u, an index gather when each input reads one signal
        self._ulist = _gather(C, B)
        # the blocks with states: (index, state slice, input slice)
        self._rates = tuple((s.index, s.states, s.inputs) for s in model.blocks
                            if s.sys.nstates)
        # the right-hand side needs only the blocks with states and those their inputs read
        # (a block feeding only loop outputs, such as the error e = x1 - yd, is left out)
        self._dyn_order = self.order_for([s.index for s in model.blocks if s.sys.nstates],
                                         own=True)
        private = run_copy(sys, params)     # each block's parameters, as python-control sets them
        self._forms = [_functions(sub, mine) for sub, mine in zip(sys.syslist, private.syslist,
                                                                 strict=True)]
        # an output time's pass: a funnel law that gives its signals with its output gives
        # them at its place in model.laws, so that they are not evaluated again
        at = {k: i for i, k in enumerate(model.laws) if self._forms[k].observed is not None}
        self._observe_order = [(*entry, at.get(entry[0])) for entry in self._order]

    def order_for(self, targets, *, own: bool = False) -> list:
        """The part of the evaluation order that the inputs of the blocks `targets`
        (indices in ``sys.syslist``) read, directly or through the feedthrough inputs of
        other blocks, and the targets themselves when `own`
        (:meth:`~.model.LoopModel.order_for`): pass it to :meth:`signals` as ``order``."""
        needed = set(self.model.order_for(targets, own=own))
        return [entry for entry in self._order if entry[0] in needed]

    @property
    def order(self) -> list[int]:
        """The blocks' indices in ``sys.syslist``, in evaluation order."""
        return list(self.model.order)

    def signals(self, t: float, x: np.ndarray, u: np.ndarray, order: list | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """All block inputs and outputs at (t, x, u), as python-control's ulist, ylist.

        With `order` (from :meth:`order_for`) only those blocks' outputs are evaluated
        and the others are 0, so that only the inputs of the blocks it was made for hold.
        """
        return self._signals(self._forms, t, np.asarray(x, dtype=float),
                             np.asarray(u, dtype=float).reshape(-1), order)

    def _signals(self, forms, t, x, u, order=None):
        y = np.zeros(self.model.ny)
        for k, xs, ys, gather in self._order if order is None else order:
            y[ys] = forms[k].output(t, x[xs], gather(y, u))     # each output 1-D
        return self._ulist(y, u), y

    def _blocks_rhs(self, forms, t: float, x: np.ndarray, ulist: np.ndarray) -> np.ndarray:
        dx = np.empty(x.size)
        for k, xs, us in self._rates:
            dx[xs] = forms[k].update(t, x[xs], ulist[us])      # 1-D
        return dx

    def dynamics(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt of the whole diagram (``sys.dynamics(t, x, u, params)`` with the pass's params).

        For a discrete-time diagram this is the next state x[k+1].
        """
        forms, x = self._forms, np.asarray(x, dtype=float)
        ulist, _ = self._signals(forms, t, x, np.asarray(u, dtype=float).reshape(-1),
                                 self._dyn_order)
        return self._blocks_rhs(forms, t, x, ulist)

    def evaluate(self, t: float, x: np.ndarray, u: np.ndarray):
        """``(dynamics, output, ulist)`` from one pass (a sampled controller's step)."""
        forms, x = self._forms, np.asarray(x, dtype=float)
        ulist, y = self._signals(forms, t, x, np.asarray(u, dtype=float).reshape(-1))
        return self._blocks_rhs(forms, t, x, ulist), self._outputs(y, ulist), ulist

    def _outputs(self, y: np.ndarray, ulist: np.ndarray) -> np.ndarray:
        # the diagram's output map reads the block outputs, then the block inputs
        return self.model.out_map @ np.concatenate([y, ulist])

    def observe(self, t: float, x: np.ndarray, u: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, tuple]:
        """``(ulist, outputs, signals)`` at (t, x, u) from one pass: the block inputs, the
        diagram's outputs, and per funnel law (``model.laws``) the
        :class:`~bmppc_control.blocks.law.PPCSignals` its output was made of, or None
        where its functions do not give them (evaluate it from ``ulist`` then)."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float).reshape(-1)
        forms, y = self._forms, np.zeros(self.model.ny)
        known = [None] * len(self.model.laws)
        for k, xs, ys, gather, at in self._observe_order:
            if at is None:
                y[ys] = forms[k].output(t, x[xs], gather(y, u))
            else:
                y[ys], known[at] = forms[k].observed(t, x[xs], gather(y, u))
        ulist = self._ulist(y, u)
        return ulist, self._outputs(y, ulist), tuple(known)

    def inputs_and_outputs(self, t: float, x: np.ndarray, u: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
        """All block inputs (python-control's ulist) and the diagram's outputs at
        (t, x, u), from one pass."""
        ulist, y = self.signals(t, x, u)
        return ulist, self._outputs(y, ulist)

    def output(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Outputs of the whole diagram."""
        return self.inputs_and_outputs(t, x, u)[1]

    def as_system(self) -> NonlinearIOSystem:
        """A `NonlinearIOSystem` with the diagram's signals, evaluated by this pass.

        Its blocks keep the diagram's parameters (those it was made with).
        """
        s = self.sys
        return NonlinearIOSystem(
            lambda t, x, u, params: self.dynamics(t, x, u),
            lambda t, x, u, params: self.output(t, x, u),
            inputs=s.input_labels, outputs=s.output_labels, states=s.state_labels,
            name=s.name, dt=s.dt)


__all__ = [
    "bound", "feedthrough_inputs", "OrderedDiagram", "run_copy",
]
