"""The funnel watch: one margin, one initial check, one exit record for every run.

A law's margin is 1 - max ``|xi_{i,j}|`` over the steps that count
(:func:`~bmppc_control.blocks.law.funnel_margin`, after (12)/(15): each channel's steps
up to its first one out of its funnel); a loop's is the smallest over its funnel laws,
so the run stops at the first law to leave its funnel. The initial check reads the
same rule: an initial state is refused exactly where a run would record an exit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..blocks.conditions import initial_violations
from ..blocks.law import FunnelExit, FunnelLaw, exit_at, funnel_margin


class FunnelWatch:
    """The funnel laws of a run, their evaluators under the run's parameters, and where
    each one's input vector sits in the vector of all block inputs.

    Parameters
    ----------
    laws : sequence of FunnelLaw
    slices : sequence of slice
        Each law's inputs within the block-input vector given to :meth:`worst`.
    params : dict
        The run's effective parameters.
    """

    def __init__(self, laws: Sequence[FunnelLaw], slices: Sequence[slice], params: dict) -> None:
        self.laws, self.slices, self.params = list(laws), list(slices), params
        self._evaluate = [law.prepare(params) for law in self.laws]

    def __bool__(self) -> bool:
        return bool(self.laws)

    def worst(self, t: float, inputs: np.ndarray, known: tuple | None = None):
        """``(margin, law, signals)`` of the law nearest its funnel boundary; `known` has,
        per law, its signals at (t, inputs) where they were evaluated already (None: not)."""
        worst = (np.inf, None, None)
        for i, (law, cut, evaluate) in enumerate(zip(self.laws, self.slices, self._evaluate,
                                                     strict=True)):
            sig = known[i] if known is not None and known[i] is not None else \
                evaluate(t, inputs[cut])
            val = float(funnel_margin(sig.xi, sig.funnel))
            if val < worst[0]:
                worst = (val, law, sig)
        return worst

    def exit(self, t: float, inputs: np.ndarray) -> FunnelExit:
        """The :class:`~bmppc_control.blocks.law.FunnelExit` at `t` (the worst law's worst
        (i, j))."""
        _, law, sig = self.worst(t, inputs)
        return exit_at(t, law, sig)

    def check_initial(self, t0: float, inputs: np.ndarray) -> None:
        """Raise ValueError when the initial state is outside a funnel (``|xi(0)| >= 1``)."""
        problems = [f"{law.name}: {p}"
                    for law, cut in zip(self.laws, self.slices, strict=True)
                    for p in initial_violations(law, t0, inputs[cut], self.params)]
        if problems:
            raise ValueError(
                "the initial state is outside the funnels (|xi(0)| >= 1) at "
                + "; ".join(problems) + ". Increase rho_{i,j}(0) (see feasible_rho0) "
                "or start closer to the reference")


__all__ = [
    "FunnelWatch",
]
