"""Errors raised during a run by code the user gave us (one module below every layer)."""

from __future__ import annotations

import math

import numpy as np

#: Up to this many entries the finiteness check (run at every call of a user function)
#: takes Python floats: a third to a half of the cost of two ufunc calls on the few
#: entries of a typical f_i, g_i or yd.
_FEW = 16
#: ``ndarray.all`` without its Python-level wrapper, for the check of larger values
_all = np.logical_and.reduce


class NoCompiledForm(ValueError):
    """``compiled=True`` was asked of a loop that has no compiled form; the message says
    why, and that ``compiled=None`` runs it on the numpy path."""


class UserFunctionError(RuntimeError):
    """A user function (a plant's f_i or g_i, a reference yd) raised, or returned a value
    of the wrong shape or not finite, during a run.

    The original exception, if any, is chained (``__cause__``).

    Attributes
    ----------
    block : str
        The block whose function it is.
    function : str
        Which function (``"f[1]"``, ``"g[0]"``, ``"yd"``).
    time : float
        The time of the call (s).
    state : ndarray
        The argument it was called with (xbar for f_i and g_i, empty for yd).
    response : TimeResponseData or None
        The run up to the last accepted solver step, set by
        :func:`~bmppc_control.simulate`.
    """

    def __init__(self, block: str, function: str, time: float, state, problem: str) -> None:
        self.block, self.function, self.time = block, function, float(time)
        self.state = np.array(state, dtype=float).reshape(-1)
        self.response = None
        where = f" at xbar = {self.state.tolist()}" if self.state.size else ""
        super().__init__(f"{function} of {block} {problem} at t = {self.time:.6g} s{where}")


def checked_call(fun, block: str, function: str, t: float, arg, shape: tuple):
    """``fun(t, arg)`` (or ``fun(t)`` when `arg` is None) as a finite float array of
    `shape`, else a :class:`UserFunctionError` saying what came back."""
    state = () if arg is None else arg
    try:
        val = fun(t) if arg is None else fun(t, arg)
        out = np.asarray(val, dtype=float)
    except Exception as exc:  # noqa: BLE001 - re-raised with the block, the time and the state
        raise UserFunctionError(block, function, t, state,
                                f"raised {type(exc).__name__}: {exc}") from exc
    if out.shape != shape:
        raise UserFunctionError(block, function, t, state,
                                f"returned shape {out.shape}, not {shape}")
    if not _finite(out):
        raise UserFunctionError(block, function, t, state, f"returned NaN or inf: {val!r}")
    return out


def _finite(out: np.ndarray) -> bool:
    """Whether every entry of `out` is finite, entry by entry (no sum or dot: large
    finite entries must neither overflow nor warn)."""
    if out.size <= _FEW:
        return all(map(math.isfinite, out.ravel().tolist()))
    return bool(_all(np.isfinite(out), None))
