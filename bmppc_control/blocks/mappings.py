"""Barrier mappings T: (-1, 1) -> R used in (13) and (17).

The paper needs T(0) = 0, T(s) -> +-inf as s -> +-1 and 0 < dT/ds < inf.
Solvers probe states outside the funnel (finite-difference Jacobians,
rejected steps, python-control's zero placeholder passes), so every mapping
has a *guarded* evaluation: exact on ``|s|`` <= 1 - edge and continued linearly
(C^1, odd, increasing) beyond it up to ``|s|`` = S_MAX and constant after, hence
finite for every finite input. Real
funnel exits are detected by events in :mod:`bmppc_control.simulation`, never
hidden by the guard.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Default distance from +-1 where the linear continuation starts.
DEFAULT_EDGE = 1e-9
#: |s| beyond this is treated as this (keeps the continuation finite for any finite s).
S_MAX = 1e6


@dataclass(frozen=True)
class Mapping:
    """A barrier mapping T with its derivative and a guarded evaluation.

    Parameters
    ----------
    name : str
        Short name ("log", "tan", or a user label).
    value : callable
        ``value(s) -> T(s)`` on the open interval (-1, 1), elementwise.
    derivative : callable
        ``derivative(s) -> dT/ds`` on (-1, 1), elementwise.
    edge : float, optional
        The guard continues T linearly for ``|s| > 1 - edge``.

    Examples
    --------
    >>> from bmppc_control.blocks.mappings import get_mapping
    >>> T = get_mapping("log")
    >>> round(float(T(0.5)), 12)  # ln(3)
    1.098612288668
    >>> bool(np.isfinite(T(1.5)))
    True
    """

    name: str
    value: Callable[[np.ndarray], np.ndarray]
    derivative: Callable[[np.ndarray], np.ndarray]
    edge: float = DEFAULT_EDGE

    def __post_init__(self) -> None:
        if not 0 < self.edge < 0.5:
            raise ValueError(f"edge must be in (0, 0.5), got {self.edge}")
        s_c = 1.0 - self.edge
        object.__setattr__(self, "_s_c", s_c)
        object.__setattr__(self, "_t_c", float(self.value(np.float64(s_c))))
        object.__setattr__(self, "_d_c", float(self.derivative(np.float64(s_c))))

    @property
    def guard(self) -> tuple[float, float, float]:
        """``(s_c, T(s_c), T'(s_c))``: beyond ``|s| = s_c`` the guarded map continues
        linearly (see :func:`guarded`)."""
        return self._s_c, self._t_c, self._d_c

    def __call__(self, s: np.ndarray | float) -> np.ndarray:
        """Guarded T(s): exact inside ``|s| <= 1 - edge``, linear beyond."""
        return guarded(np.asarray(s, dtype=float), self.value, self._s_c, self._t_c, self._d_c)

    def guarded_derivative(self, s: np.ndarray | float) -> np.ndarray:
        """dT/ds of the guarded mapping (constant beyond the edge, 0 beyond S_MAX)."""
        s = np.asarray(s, dtype=float)
        a = np.abs(s)
        inside = a <= self._s_c
        s_in = np.where(inside, s, 0.0)
        return np.where(inside, self.derivative(s_in), np.where(a > S_MAX, 0.0, self._d_c))


def guarded(s: np.ndarray, value, s_c: float, t_c: float, d_c: float) -> np.ndarray:
    """The guard of :class:`Mapping`: ``value(s)`` for ``|s|`` <= s_c, else the C^1 line.

    ``t_c`` and ``d_c`` are ``value(s_c)`` and its slope; ``|s|`` is capped at
    :data:`S_MAX`. Written for numpy and numba alike (see
    :mod:`bmppc_control.simulation.compiled`).
    """
    a = np.abs(s)
    if a.size == 0 or a.max() <= s_c:  # the usual case: exact T, no guard needed
        return value(s)
    a = np.minimum(a, S_MAX)
    inside = a <= s_c
    outer = np.sign(s) * (t_c + d_c * (a - s_c))
    return np.where(inside, value(np.where(inside, s, 0.0)), outer)


def log_value(s):
    """T(s) = ln((1 + s) / (1 - s)), the paper's choice, on (-1, 1)."""
    return np.log1p(s) - np.log1p(-s)


def _log_derivative(s):
    return 2.0 / (1.0 - s * s)


def tan_value(s):
    """T(s) = tan(pi s / 2) on (-1, 1)."""
    return np.tan(0.5 * np.pi * s)


def _tan_derivative(s):
    return 0.5 * np.pi / np.cos(0.5 * np.pi * s) ** 2


#: T(s) = ln((1 + s) / (1 - s)), the paper's choice (Section IV-B).
LOG = Mapping("log", log_value, _log_derivative)
#: T(s) = tan(pi s / 2).
TAN = Mapping("tan", tan_value, _tan_derivative)

_MAPPINGS = {"log": LOG, "tan": TAN}


def get_mapping(mapping: str | Mapping) -> Mapping:
    """Return the :class:`Mapping` named by `mapping` ("log" or "tan").

    Parameters
    ----------
    mapping : str or Mapping
        A name from ``{"log", "tan"}`` or a ready :class:`Mapping`.

    Returns
    -------
    Mapping

    Raises
    ------
    ValueError
        For an unknown name.
    TypeError
        For anything that is neither a name nor a :class:`Mapping`.
    """
    if isinstance(mapping, Mapping):
        return mapping
    if isinstance(mapping, str):
        try:
            return _MAPPINGS[mapping]
        except KeyError:
            raise ValueError(
                f"unknown mapping {mapping!r}; use one of {sorted(_MAPPINGS)} "
                "or pass a bmppc_control.blocks.mappings.Mapping"
            ) from None
    raise TypeError(f"mapping must be a str or Mapping, got {type(mapping).__name__}")


__all__ = [
    "DEFAULT_EDGE", "get_mapping", "guarded", "LOG", "log_value", "Mapping", "S_MAX", "TAN",
    "tan_value",
]
