"""The reference y_d(t) as a block: a static system with outputs yd[j]."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from control import NonlinearIOSystem

from .._errors import checked_call
from .._signals import vector
from .._validation import check_int, not_a_system
from ._bound import Bound, BoundBlock


class ReferenceSignal(BoundBlock, NonlinearIOSystem):
    """Static block ``yd[j] = yd(t)[j]``; created by :func:`reference_signal`.

    Parameters
    ----------
    yd : callable
        The desired trajectory ``yd(t) -> (m,)`` (checked at t = 0), kept as
        :attr:`yd`.
    m : int
        Channels.
    name : str
        Block name.
    """

    feedthrough = False

    def __init__(self, yd: Callable[[float], np.ndarray], m: int, name: str) -> None:
        super().__init__(None, self._output, inputs=0, outputs=vector("yd", m), name=name)
        self.yd, self.m = yd, m

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """The jumps of y_d in (t0, t1) that `yd` declares (a ``breakpoints(t0, t1)``
        method, as :func:`~bmppc_control.blocks.faults.step_change` has), so that a run
        restarts its solver there and checks the funnels at the jump itself."""
        bp = getattr(self.yd, "breakpoints", None)
        return np.asarray(bp(t0, t1), dtype=float).reshape(-1) if callable(bp) else np.zeros(0)

    def bind(self, params: dict) -> Bound:
        """:meth:`~bmppc_control.blocks._bound.BoundBlock.bind`: yd(t), checked (the name
        its errors give is made here, once)."""
        block, shape = f"reference {self.name!r}", (self.m,)
        return Bound(None, lambda t, x, u: checked_call(self.yd, block, "yd", t, None, shape))


def reference_signal(yd: Callable[[float], np.ndarray], m: int,
                     name: str = "reference") -> ReferenceSignal:
    """Create a static block with no inputs and outputs ``yd[j] = yd(t)[j]``.

    Parameters
    ----------
    yd : callable
        ``yd(t) -> (m,)``: the desired trajectory (Assumption 3). Its
        derivative is never used by the law.
    m : int
        Number of channels.
    name : str, optional
        Block name (default ``"reference"``).

    Returns
    -------
    ReferenceSignal
        A static `control.NonlinearIOSystem` with no inputs and outputs ``yd[j]``.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import reference_signal
    >>> ref = reference_signal(lambda t: np.array([np.sin(t), np.cos(t)]), 2)
    >>> ref.output(0.0, [], []).tolist()
    [0.0, 1.0]
    """
    m = check_int(m, "m")
    check_reference(yd)
    val = np.asarray(yd(0.0), dtype=float)
    if val.shape != (m,):
        raise ValueError(f"reference yd(t) must return shape ({m},), got {val.shape} at t=0")
    if not np.all(np.isfinite(val)):
        raise ValueError(f"reference yd(0) is not finite: {val.tolist()}")

    return ReferenceSignal(yd, m, name)


def check_reference(yd) -> None:
    """Refuse a `yd` that is not a function of time: not callable, or a python-control
    system, which is callable but, called with t, evaluates its output at the input t (a
    reference block would give its yd(0) at every t), with a TypeError saying what to pass."""
    not_a_system(yd, "reference yd(t) -> array of shape (m,)",
                 " (a reference_signal block's is its .yd)" if isinstance(yd, ReferenceSignal)
                 else "")
    if not callable(yd):
        raise TypeError("reference must be a callable yd(t) -> array of shape (m,), got "
                        f"{type(yd).__name__}")


__all__ = ["check_reference", "ReferenceSignal", "reference_signal"]
