"""A loop's structure, read once: :class:`LoopModel`.

What every evaluator of a loop needs to know about its wiring, and nothing
about its parameters: each block and the slices of the loop's state, block
inputs and block outputs it owns, the connection map C (block inputs from
block outputs), the input map B (block inputs from loop inputs), the output
map, the order one pass evaluates the blocks in, which blocks read which, and
which blocks are funnel laws. The numpy pass
(:class:`~bmppc_control.simulation.diagram.OrderedDiagram`), ``simulate``'s
bookkeeping, the sampled-data controller's, the funnel watch and the code
generator (:mod:`bmppc_control.simulation.compiled`) all read it from here.

A block's block-input vector is python-control's ``ulist``, ``C y + B u``
with y the block outputs (``ylist``) and u the loop inputs; the loop's
outputs are ``out_map @ [y; ulist]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem, StateSpace

from ..blocks.law import FunnelLaw


def feedthrough_inputs(sys: NonlinearIOSystem) -> np.ndarray:
    """Which inputs of `sys` its outputs may depend on directly, as a boolean mask.

    Blocks of this package declare it in a ``feedthrough`` attribute (a bool,
    or the names of the inputs that feed through); an LTI block feeds through
    the inputs with a nonzero column of D; a block whose output is its state
    feeds through none; any other block is assumed to feed through all.
    """
    declared = getattr(sys, "feedthrough", None)
    if isinstance(declared, bool):
        return np.full(sys.ninputs, declared)
    if declared is not None:
        return np.array([name in declared for name in sys.input_labels], dtype=bool)
    if isinstance(sys, StateSpace):
        return np.any(np.asarray(sys.D) != 0, axis=0).reshape(-1)
    return np.full(sys.ninputs, sys.outfcn is not None)


@dataclass(frozen=True, eq=False)
class Slot:
    """One block of a loop and where it sits.

    Attributes
    ----------
    index : int
        Its index in ``sys.syslist`` (0 for a loop that is one block).
    sys : control.NonlinearIOSystem
        The block.
    states, inputs, outputs : slice
        Its part of the loop's state, of the block inputs (``ulist``) and of the
        block outputs (``ylist``).
    feedthrough : ndarray of bool
        Which of its inputs its outputs read directly (:func:`feedthrough_inputs`).
    """

    index: int
    sys: NonlinearIOSystem
    states: slice
    inputs: slice
    outputs: slice
    feedthrough: np.ndarray


def _frozen(M) -> np.ndarray:
    out = np.array(M, dtype=float)
    out.setflags(write=False)
    return out


def _slots(systems) -> tuple[Slot, ...]:
    """Each block's slices: the one place they are counted."""
    out, xi, ui, yi = [], 0, 0, 0
    for k, sub in enumerate(systems):
        mask = feedthrough_inputs(sub)
        mask.setflags(write=False)
        out.append(Slot(k, sub, slice(xi, xi + sub.nstates), slice(ui, ui + sub.ninputs),
                        slice(yi, yi + sub.noutputs), mask))
        xi, ui, yi = xi + sub.nstates, ui + sub.ninputs, yi + sub.noutputs
    return tuple(out)


def _sources(C: np.ndarray, rows: slice, mask: np.ndarray | None, owner: np.ndarray
             ) -> frozenset:
    """The blocks whose outputs the block inputs `rows` of C read (those of `mask`)."""
    block = C[rows] if mask is None else C[rows][mask]
    return frozenset(int(owner[s]) for s in np.flatnonzero(np.any(block != 0, axis=0)))


def _evaluation_order(slots, feeds) -> tuple[tuple[int, ...] | None, str]:
    """Blocks without feedthrough first, then the feedthrough blocks in topological order
    of what their outputs read; (None, why) for an algebraic loop."""
    through = [bool(np.any(s.feedthrough)) for s in slots]
    deps = [{j for j in feeds[k] if through[j]} for k in range(len(slots))]
    order = [k for k in range(len(slots)) if not through[k]]
    pending = [k for k in range(len(slots)) if through[k]]
    done = set(order)
    while pending:
        ready = [k for k in pending if deps[k] <= done]
        if not ready:
            return None, f"algebraic loop among the blocks {[slots[k].sys.name for k in pending]}"
        for k in ready:
            order.append(k)
            done.add(k)
            pending.remove(k)
    return tuple(order), ""


def _has_law(model: LoopModel) -> bool:
    return bool(model.laws or model.nested_laws)


@dataclass(frozen=True, eq=False)
class LoopModel:
    """The structure of a loop, read once from its system (:meth:`of`); immutable.

    Attributes
    ----------
    sys : control.NonlinearIOSystem
        The loop (an interconnect, or one block).
    blocks : tuple of Slot
        Its blocks and their slices, in ``sys.syslist`` order (one for a single block).
    C, B, out_map : ndarray or None
        python-control's ``connect_map``, ``input_map`` and ``output_map`` (read only;
        None for a single block).
    ny : int
        Length of the block-output vector.
    order : tuple of int or None
        The evaluation order of one pass (blocks without feedthrough first); None for
        a single block or an algebraic loop (:attr:`why_unordered` says which).
    reads, feeds : tuple of frozenset
        Per block, the blocks its inputs read, and those its outputs read (the
        sources of its feedthrough inputs only).
    laws : tuple of int
        The funnel laws' indices (:class:`~bmppc_control.blocks.law.FunnelLaw`).
    nested_laws : tuple of str
        Names of subsystems that nest a funnel law inside another interconnect.
    why_unordered : str
        Why there is no :attr:`order` ("" when there is one).
    """

    sys: NonlinearIOSystem
    blocks: tuple[Slot, ...]
    C: np.ndarray | None
    B: np.ndarray | None
    out_map: np.ndarray | None
    ny: int
    order: tuple[int, ...] | None
    reads: tuple[frozenset, ...]
    feeds: tuple[frozenset, ...]
    laws: tuple[int, ...]
    nested_laws: tuple[str, ...]
    why_unordered: str = ""

    @classmethod
    def of(cls, sys: NonlinearIOSystem) -> LoopModel:
        """The model of `sys` (its blocks' slices counted once, here).

        Examples
        --------
        >>> from bmppc_control import paper_example
        >>> from bmppc_control.simulation.model import LoopModel
        >>> model = LoopModel.of(paper_example().closed_loop)
        >>> [model.blocks[k].sys.name for k in model.order][:2], model.ny
        (['plant', 'sigma'], 13)
        """
        if not isinstance(sys, InterconnectedSystem):
            slots = _slots([sys])
            laws = (0,) if isinstance(sys, FunnelLaw) else ()
            return cls(sys, slots, None, None, None, sys.noutputs, None, (), (), laws, (),
                       "a single block")
        slots = _slots(sys.syslist)
        C, B = _frozen(sys.connect_map), _frozen(sys.input_map)
        owner = np.concatenate([np.full(s.sys.noutputs, s.index, dtype=int) for s in slots]
                               or [np.zeros(0, int)])
        reads = tuple(_sources(C, s.inputs, None, owner) for s in slots)
        feeds = tuple(_sources(C, s.inputs, s.feedthrough, owner) if s.sys.ninputs
                      else frozenset() for s in slots)
        order, why = _evaluation_order(slots, feeds)
        nested = tuple(s.sys.name for s in slots if isinstance(s.sys, InterconnectedSystem)
                       and _has_law(LoopModel.of(s.sys)))
        laws = tuple(s.index for s in slots if isinstance(s.sys, FunnelLaw))
        ny = sum(s.sys.noutputs for s in slots)
        return cls(sys, slots, C, B, _frozen(sys.output_map), ny, order, reads, feeds, laws,
                   nested, why)

    @property
    def law_blocks(self) -> tuple[Slot, ...]:
        """The funnel laws' slots."""
        return tuple(self.blocks[k] for k in self.laws)

    def slot_of(self, block: NonlinearIOSystem) -> Slot:
        """The slot of `block` (the very object, one of ``sys.syslist``)."""
        for slot in self.blocks:
            if slot.sys is block:
                return slot
        raise KeyError(f"{block.name!r} is not a block of {self.sys.name!r}")

    def order_for(self, targets, *, own: bool = False) -> tuple[int, ...]:
        """The part of :attr:`order` that the inputs of the blocks `targets` read,
        directly or through the feedthrough inputs of other blocks, and the targets
        themselves when `own`. (The funnel laws' inputs, say, read the plant's outputs,
        its state: not the law and the saturation that feed the plant.)"""
        needed = set(targets) if own else set()
        grow = set().union(*(self.reads[k] for k in targets)) - needed
        while grow:
            needed |= grow
            grow = set().union(*(self.feeds[k] for k in grow)) - needed
        return tuple(k for k in (self.order or ()) if k in needed)

    def output_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Oy, Ou)`` with the loop's outputs ``Oy @ y + Ou @ u`` (y the block outputs,
        u the loop inputs): ``out_map @ [y; C y + B u]`` as two matrices."""
        Oy = self.out_map @ np.vstack([np.eye(self.ny), self.C])
        Ou = self.out_map @ np.vstack([np.zeros((self.ny, self.B.shape[1])), self.B])
        return Oy, Ou


__all__ = [
    "feedthrough_inputs", "LoopModel", "Slot",
]
