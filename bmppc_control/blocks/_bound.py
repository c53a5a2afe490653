"""A block's update and output functions with its parameters read once.

python-control calls ``updfcn(t, x, u, params)`` and ``outfcn(t, x, u, params)``
with the merged parameter dict at every evaluation, so a block would look up
and broadcast its gains at every call. The blocks of this package say instead
what they compute for one dict: ``bind(params)`` returns :class:`Bound`
functions of ``(t, x, u)`` with the parameters read once. Their python-control
callbacks are those functions bound at each call (:class:`BoundBlock`), so a
block has one implementation, and
:class:`~bmppc_control.simulation.diagram.OrderedDiagram` binds each block once
per parameter dict instead of once per call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

#: ``(t, x, u) -> 1-D array``: a block function with its parameters bound.
BlockFunction = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


class Bound(NamedTuple):
    """A block's functions under one parameter dict.

    Attributes
    ----------
    update : callable or None
        ``(t, x, u) -> dx/dt`` (1-D); None for a static block.
    output : callable or None
        ``(t, x, u) -> y`` (1-D); None when the output is the state.
    observed : callable or None
        A funnel law's ``(t, x, u) -> (y, signals)``: its output and the
        :class:`~bmppc_control.blocks.law.PPCSignals` the output is made of, from one
        evaluation (an output time needs both); None for other blocks.
    """

    update: BlockFunction | None
    output: BlockFunction | None
    observed: Callable | None = None

    def output_or_state(self) -> BlockFunction:
        """:attr:`output`, or ``(t, x, u) -> x`` when the output is the state."""
        return self.output or _state


def _state(t, x, u):
    return x


class BoundBlock:
    """Mixin of the blocks that define :meth:`bind`; its python-control callbacks
    ``_rate`` and ``_output`` bind at each call."""

    def bind(self, params: dict) -> Bound:
        """The block's :class:`Bound` functions under `params` (the merged dict
        python-control passes; checked when the loop was built or run)."""
        raise NotImplementedError

    def _rate(self, t, x, u, params):
        return self.bind(params).update(t, x, u)

    def _output(self, t, x, u, params):
        return self.bind(params).output_or_state()(t, x, u)


__all__ = ["BlockFunction", "Bound", "BoundBlock"]
