"""A loop's compiled form as the driver integrates it: right-hand side, outputs and margin
from one call of the compiled core, and the outputs the compiled Radau recorded itself."""

from __future__ import annotations

import numpy as np

from ..driver import Problem
from ._loop import CompiledLoop


class CompiledProblem(Problem):
    """The same loop evaluated by its compiled form (right-hand side, outputs, margin in
    one call); the exit's details come from the blocks' own functions.

    Parameters
    ----------
    fast : CompiledLoop
    numpy_loop : Problem
        The loop's numpy problem (:class:`~bmppc_control.simulation.continuous.LoopProblem`)
        under the same parameters, with its ``model`` and ``ufun``: the laws' inputs at an
        exit are its own.
    """

    path = "compiled"

    def __init__(self, fast: CompiledLoop, numpy_loop: Problem) -> None:
        self.fast, self.numpy_loop = fast, numpy_loop
        # "Radau" on a compiled loop: the same method compiled with it (steppers.select)
        self.radau_loop = fast
        self.nx, self.watched = numpy_loop.nx, numpy_loop.watched
        # the loop's outputs read [block outputs y; block inputs C y + B u]
        self._out, self._out_u = numpy_loop.model.output_matrices()
        self._ufun = numpy_loop.ufun

    def rhs(self, t, x):
        return self.fast.rhs(t, x)

    def law_inputs(self, t, x) -> np.ndarray:
        return self.numpy_loop.law_inputs(t, x)

    def margin(self, t, x) -> float:
        return self.fast.margin(t, x)

    def observe(self, t, x):
        _, yb, mg = self.fast.evaluate(t, x)
        u = self._ufun(t)
        return self._out @ yb + self._out_u @ u, u, mg

    def observe_many(self, ts, X, recorded=None):
        if recorded is None:          # not from the compiled integrator: one call each
            return super().observe_many(ts, X)
        Yb, M = recorded              # what the compiled core gave at those times
        n = M.size
        if self.watched:
            bad = np.flatnonzero(~(M > 0))
            n = int(bad[0]) + 1 if bad.size else n
        ni = self._out_u.shape[1]
        U = np.array([self._ufun(float(tt)) for tt in ts[:n]]).reshape(n, ni) if ni else \
            np.zeros((n, 0))
        return Yb[:n] @ self._out.T + U @ self._out_u.T, U, M[:n].copy()



__all__ = [
    "CompiledProblem",
]
