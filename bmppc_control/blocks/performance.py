"""Performance functions rho_{i,j}(t) of Section III-B and IV-B.

Any object with ``__call__(t) -> array`` (values, broadcastable to the
channels) and an attribute ``rho_inf`` satisfies :class:`PerformanceFunction`
and can be passed to :func:`bmppc_control.blocks.law.ppc_law`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from .._validation import finite_array


def exponential_rho(t, rho0, rho_inf, rate):
    """rho(t) = (rho0 - rho_inf) e^{-rate t} + rho_inf, eq. (19), elementwise."""
    return (rho0 - rho_inf) * np.exp(-rate * t) + rho_inf


@runtime_checkable
class PerformanceFunction(Protocol):
    """What the law needs from a performance function.

    Attributes
    ----------
    rho_inf : array_like
        Steady-state value(s) rho_{i,j,inf} > 0, used by condition (c1).
    """

    rho_inf: np.ndarray

    def __call__(self, t: float) -> np.ndarray:
        """Value(s) rho_{i,j}(t) > 0."""
        ...


class ExponentialPerformance:
    """rho(t) = (rho0 - rho_inf) exp(-rate t) + rho_inf (Section III-B).

    Parameters
    ----------
    rho0 : float or array_like
        Initial size(s) rho_{i,j,0} > rho_inf (bounds the overshoot).
    rho_inf : float or array_like
        Steady-state size(s) rho_{i,j,inf} > 0 (steady-state accuracy).
    rate : float or array_like
        Decay rate(s) l_{i,j} > 0 (minimum convergence rate).

    Scalars and length-m arrays may be mixed; values broadcast per channel.

    Examples
    --------
    >>> from bmppc_control import ExponentialPerformance
    >>> rho = ExponentialPerformance(2.01, 0.01, 1.0)   # 2 e^{-t} + 0.01
    >>> float(rho(0.0))
    2.01
    >>> round(float(rho.t_star()), 4)   # enters the 2 % band (Remark 2)
    9.2103
    """

    def __init__(self, rho0: ArrayLike, rho_inf: ArrayLike, rate: ArrayLike) -> None:
        rho0 = finite_array(rho0, "rho0")
        rho_inf = finite_array(rho_inf, "rho_inf")
        rate = finite_array(rate, "rate")
        try:
            rho0, rho_inf, rate = np.broadcast_arrays(rho0, rho_inf, rate)
        except ValueError:
            raise ValueError(
                "rho0, rho_inf and rate must be scalars or arrays of one length m, "
                f"got shapes {rho0.shape}, {rho_inf.shape}, {rate.shape}"
            ) from None
        if rho0.ndim > 1:
            raise ValueError("rho0, rho_inf and rate must be scalars or 1-D (one per channel)")
        if np.any(rho_inf <= 0):
            raise ValueError(f"rho_inf must be > 0, got {rho_inf.tolist()}")
        if np.any(rate <= 0):
            raise ValueError(f"rate must be > 0, got {rate.tolist()}")
        if np.any(rho0 <= rho_inf):
            raise ValueError(
                f"rho0 must exceed rho_inf (a shrinking funnel), got rho0={rho0.tolist()}, "
                f"rho_inf={rho_inf.tolist()}; increase rho0 (see feasible_rho0)"
            )
        self._values = tuple(_frozen(v) for v in (rho0, rho_inf, rate))
        # what __call__ passes to (19): Python floats for scalar sizes (numpy's 0-d
        # arithmetic costs microseconds per operation, and the law evaluates rho at every
        # right-hand side), else the arrays
        self._args = tuple(float(v) for v in self._values) if rho0.ndim == 0 else self._values

    @property
    def rho0(self) -> np.ndarray:
        """rho_{j,0} (read-only; build a new function to change it)."""
        return self._values[0]

    @property
    def rho_inf(self) -> np.ndarray:
        """rho_{j,inf} (read-only)."""
        return self._values[1]

    @property
    def rate(self) -> np.ndarray:
        """l_j (read-only)."""
        return self._values[2]

    def __call__(self, t: float) -> np.ndarray:
        """rho(t)."""
        return exponential_rho(t, *self._args)

    def derivative(self, t: float) -> np.ndarray:
        """d rho / dt at t (not used by the law, which needs no derivatives)."""
        return -self.rate * (self.rho0 - self.rho_inf) * np.exp(-self.rate * t)

    def t_star(self, band: float = 1.02) -> np.ndarray:
        """First time with rho(t) <= band * rho_inf (Remark 2's t_j^*)."""
        if band <= 1:
            raise ValueError(f"band must be > 1, got {band}")
        ratio = (self.rho0 - self.rho_inf) / ((band - 1.0) * self.rho_inf)
        return np.maximum(np.log(np.maximum(ratio, 1.0)) / self.rate, 0.0)

    def __repr__(self) -> str:
        def fmt(a):
            return repr(float(a)) if a.ndim == 0 else repr(a.tolist())

        return (
            f"ExponentialPerformance(rho0={fmt(self.rho0)}, rho_inf={fmt(self.rho_inf)}, "
            f"rate={fmt(self.rate)})"
        )


def _frozen(value) -> np.ndarray:
    arr = np.array(value, dtype=float)
    arr.setflags(write=False)
    return arr


def rho_grid(rho: PerformanceFunction, t: np.ndarray, m: int) -> np.ndarray:
    """rho(t_k) at every time of the grid `t`, shape (N, m).

    An :class:`ExponentialPerformance` is evaluated in one call; any other
    performance function is called at each t_k (its protocol takes a float).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    if isinstance(rho, ExponentialPerformance):
        return np.broadcast_to(rho(t[:, None]), (t.size, m))
    return np.array([np.broadcast_to(rho(tk), (m,)) for tk in t]).reshape(t.size, m)


def steady_state_time(rho: PerformanceFunction, t: np.ndarray, band: float = 1.02) -> np.ndarray:
    """t_j^* of Remark 2 for any performance function, sampled on the grid `t`.

    Returns, per channel, the first grid time with rho(t) <= band * rho_inf
    (``inf`` when the grid never enters the band).
    """
    if hasattr(rho, "t_star"):
        return np.atleast_1d(rho.t_star(band))
    vals = rho_grid(rho, t, np.atleast_1d(rho(t[0])).size)  # (N, m)
    inside = vals <= band * np.atleast_1d(rho.rho_inf)
    out = np.full(vals.shape[1], np.inf)
    for j in range(vals.shape[1]):
        idx = np.flatnonzero(inside[:, j])
        if idx.size:
            out[j] = t[idx[0]]
    return out


__all__ = [
    "exponential_rho", "ExponentialPerformance", "PerformanceFunction", "rho_grid",
    "steady_state_time",
]
