"""Input saturation (2) as a static python-control block."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from control import NonlinearIOSystem

from .._signals import param_key, vector
from .._validation import channel_form, check_int, not_a_system, positive_vector
from ._bound import Bound, BoundBlock

SaturationLevel = float | np.ndarray | Callable[[float], np.ndarray]


def saturate(u: np.ndarray, ubar: np.ndarray) -> np.ndarray:
    """sat(u_j) = u_j if ``|u_j|`` < ubar_j else ubar_j sgn(u_j), eq. (2)."""
    return np.minimum(np.maximum(u, -ubar), ubar)    # np.clip, without its Python wrapper


class Saturation(BoundBlock, NonlinearIOSystem):
    """Static block ``usat = sat(u)``, eq. (2); created by :func:`saturation`.

    Parameters
    ----------
    m : int
        Channels.
    level_key : str
        The name of the level ubar in ``params``.
    level : ndarray or callable
        ubar (checked): a length-m vector of levels > 0, or ``ubar(t)``.
    name : str
        Block name.
    """

    def __init__(self, m: int, level_key: str, level, name: str) -> None:
        super().__init__(None, self._output, inputs=vector("u", m), outputs=vector("usat", m),
                         params={level_key: level}, name=name)
        self.m, self.level_key = m, level_key

    def bind(self, params: dict) -> Bound:
        """:meth:`~bmppc_control.blocks._bound.BoundBlock.bind`: eq. (2) at the level
        ``params[level_key]`` (a callable level is read at each t)."""
        level, m = params[self.level_key], self.m
        if callable(level):
            return Bound(None, lambda t, x, u: saturate(u, _level(level, t, m)))
        ubar = channel_form(level, self.level_key, m)   # the checked path's reading, unchecked
        return Bound(None, lambda t, x, u: saturate(u, ubar))

    def checked_params(self, params: dict | None = None) -> dict:
        """This block's ``params`` under `params`, checked as :func:`saturation` checks
        them: a callable level at t = 0, a value as a length-m vector of levels > 0."""
        p = self.params if params is None else {**self.params, **params}
        ubar = p[self.level_key]
        if callable(ubar):
            _level(ubar, 0.0, self.m)
            return {self.level_key: ubar}
        return {self.level_key: positive_vector(ubar, self.level_key, self.m)}

    def level(self, t: float, params: dict | None = None) -> np.ndarray:
        """Saturation levels ubar_j(t) (length m) under `params`."""
        p = self.params if params is None else {**self.params, **params}
        return _level(p[self.level_key], t, self.m, self.level_key)


def _level(ubar: SaturationLevel, t: float, m: int, name: str = "ubar") -> np.ndarray:
    """The levels (m,) at t: a callable's value, checked, or a value's per-channel form."""
    if callable(ubar):
        val = np.asarray(ubar(t), dtype=float)
        if val.shape == ():
            val = np.full(m, float(val))
        if val.shape != (m,) or not np.all(np.isfinite(val)) or np.any(val <= 0):
            raise ValueError(
                f"the saturation level callable must return {m} finite levels > 0; "
                f"at t={t} it returned {val!r}"
            )
        return val
    return channel_form(ubar, name, m)


def saturation(ubar: SaturationLevel, *, m: int | None = None, name: str = "sat") -> Saturation:
    """Create the per-channel saturation block of eq. (2).

    Parameters
    ----------
    ubar : float, array_like or callable
        Saturation level(s) ubar_j > 0: a scalar (same for every channel),
        a length-m array, or a callable ``ubar(t) -> (m,)`` for time-varying
        levels. The controller never reads this value: the sigma-generator
        measures ``usat`` instead (no prior knowledge of ubar).
    m : int, optional
        Number of channels; required when `ubar` is a scalar or callable
        returning a scalar, otherwise inferred.
    name : str, optional
        Block name (default ``"sat"``); the level is stored in ``params``
        under ``"<name>.ubar"``.

    Returns
    -------
    Saturation
        A static `control.NonlinearIOSystem` with inputs ``u[j]`` and
        outputs ``usat[j]``.

    Examples
    --------
    >>> from bmppc_control import saturation
    >>> sat = saturation(5.0, m=2)
    >>> sat.output(0.0, [], [7.0, -1.0]).tolist()
    [5.0, -1.0]
    """
    if callable(ubar):
        not_a_system(ubar, "a saturation level ubar(t)")
        if m is None:
            probe = np.asarray(ubar(0.0), dtype=float)
            if probe.ndim != 1:
                raise ValueError("ubar(t) returns a scalar, so pass m=... (number of channels)")
            m = probe.shape[0]
        m = check_int(m, "m")
        _level(ubar, 0.0, m)  # validates shape and sign at t = 0
        level: SaturationLevel = ubar
    else:
        m = None if m is None else check_int(m, "m")
        level = positive_vector(ubar, "ubar", m)
        m = level.shape[0]
    return Saturation(m, param_key(name, "ubar"), level, name)


__all__ = [
    "saturate", "Saturation", "saturation", "SaturationLevel",
]
