"""Barrier mappings T: (-1, 1) -> R used in (13) and (17).

The paper needs T(0) = 0, T(s) -> +-inf as s -> +-1 and 0 < dT/ds < inf.
Solvers probe states outside the funnel (finite-difference Jacobians,
rejected steps, python-control's zero placeholder passes), so every mapping
has a *guarded* evaluation: exact on ``|s|`` <= 1 - edge and held at
``+-T(1 - edge)`` beyond it (continuous, odd, non-decreasing), hence finite for
every finite input.

Why a constant and not a steeper continuation: the guard must keep the
right-hand side bounded, so that a solver can take the step that crosses a
funnel boundary and the driver can locate the crossing by root finding on the
margin (:func:`~bmppc_control.blocks.law.funnel_margin`, which reads xi, never the
guard). A continuation with the slope of T at the edge (about 1/edge) made every
step across a crossing fail, so that a real exit came back as a solver failure.
The edge is tiny (1e-15 of |s|), so a loop that rides its boundary at a margin of
1e-9, as BM-PPC does in deep saturation, stays on the exact T. Real funnel exits
are detected by events in :mod:`bmppc_control.simulation`, never hidden by the
guard.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Default distance from +-1 beyond which the guard holds T constant.
DEFAULT_EDGE = 1e-15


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
        The guard holds T at ``+-T(1 - edge)`` for ``|s| > 1 - edge``.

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

    @property
    def guard(self) -> float:
        """``s_c = 1 - edge``: beyond ``|s| = s_c`` the guarded map is ``+-T(s_c)`` (see
        :func:`guarded`)."""
        return self._s_c

    def __call__(self, s: np.ndarray | float) -> np.ndarray:
        """Guarded T(s): exact inside ``|s| <= 1 - edge``, constant beyond."""
        return guarded(np.asarray(s, dtype=float), self.value, self._s_c)

    def guarded_derivative(self, s: np.ndarray | float) -> np.ndarray:
        """dT/ds of the guarded mapping (0 beyond the edge)."""
        s = np.asarray(s, dtype=float)
        inside = np.abs(s) <= self._s_c
        return np.where(inside, self.derivative(np.where(inside, s, 0.0)), 0.0)


def guarded(s: np.ndarray, value, s_c: float) -> np.ndarray:
    """The guard of :class:`Mapping`: ``value(s)`` with s clipped to ``[-s_c, s_c]``.

    Written for numpy and numba alike (see :mod:`bmppc_control.simulation.compiled`).
    """
    # exact inside, where the clip is the identity (two ufuncs: cheaper on the few entries
    # of a step than testing whether the clip is needed, and the same for numba)
    return value(np.minimum(np.maximum(s, -s_c), s_c))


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
    "DEFAULT_EDGE", "get_mapping", "guarded", "LOG", "log_value", "Mapping", "TAN",
    "tan_value",
]
