"""Step 1 of :func:`~bmppc_control.ppc_design`: the input exact tracking needs, and whether
the actuator reaches it (answered before any design is attempted)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import savgol_filter

from ..._warnings import BMPPCWarning
from ...blocks.plants import StrictFeedbackPlant
from .task import Task


class DesignWarning(BMPPCWarning):
    """:func:`ppc_design` was asked for what the plant cannot give (a saturation below
    the input exact tracking needs, a funnel below the tracking floor); it returns the
    best design that holds its funnels, and says so."""


# --- 1. the ideal input ------------------------------------------------------------------

def ideal_input(plant: StrictFeedbackPlant, reference: Callable[[float], np.ndarray],
                t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The states and input exact tracking of `reference` needs, by inverting eq. (1).

    x_{1,d} = y_d, x_{i+1,d} = g_i^{-1} (dx_{i,d}/dt - f_i(tilde x_{i,d}, t)) and
    u_d = g_n^{-1} (dx_{n,d}/dt - f_n(tilde x_{n,d}, t)), the derivatives taken
    numerically (local polynomial fits of degree 5 over 0.1 s, the grid's ends
    included). This is a design-time use of the model; the law never reads it.

    Parameters
    ----------
    plant : StrictFeedbackPlant
    reference : callable
        ``yd(t) -> (m,)``, smooth (Assumption 3, n - 1 more times).
    t : array_like
        A uniform grid (s), spacing at most 0.01 s recommended.

    Returns
    -------
    xd : ndarray, shape (n, m, N)
    ud : ndarray, shape (m, N)

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import strict_feedback_plant
    >>> from bmppc_control.design.ppc import ideal_input
    >>> plant = strict_feedback_plant([lambda t, x: np.zeros(1), lambda t, x: -x[1:2]],
    ...                               [lambda t, x: np.eye(1)] * 2, m=1)
    >>> t = np.arange(0, 10, 0.01)
    >>> xd, ud = ideal_input(plant, lambda t: np.array([np.sin(t)]), t)
    >>> bool(np.allclose(ud[0], -np.sin(t) + np.cos(t), atol=1e-6))   # yd'' + yd'
    True
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size < 16 or np.any(np.diff(t) <= 0) or np.ptp(np.diff(t)) > 1e-9 * t[-1]:
        raise ValueError("t must be a uniform increasing grid of at least 16 points")
    n, m, h = plant.n, plant.m, float(t[1] - t[0])
    half = max(4, int(round(0.05 / h)))
    width = min(2 * half + 1, t.size - (1 - t.size % 2))
    xs = [np.array([np.asarray(reference(tk), dtype=float).reshape(m) for tk in t]).T]
    f, g = plant.functions()                 # under the plant's own params
    for i in range(n):                       # eq. (1), step i + 1, solved for its drive
        rate = savgol_filter(xs[-1], width, 5, deriv=1, delta=h, axis=-1, mode="interp")
        drive = np.empty((m, t.size))
        for kk, tk in enumerate(t):
            xb = np.concatenate([x[:, kk] for x in xs])
            drive[:, kk] = np.linalg.solve(np.asarray(g[i](tk, xb), dtype=float),
                                           rate[:, kk] - np.asarray(f[i](tk, xb)))
        xs.append(drive)
    return np.array(xs[:-1]), xs[-1]


@dataclass(frozen=True)
class Reach:
    """The ideal trajectory over T (every 10 ms) and the actuator's reach.

    Attributes
    ----------
    t : ndarray
    xd : ndarray, shape (n, m, N)
    ud : ndarray, shape (m, N)
    peak : ndarray, shape (m,)
        max_t ``|u_{d,j}(t)|``.
    ubar : ndarray, shape (m,)
        The least saturation level over T.
    refusals : tuple of str
        Per channel whose level is below the peak, in words with the numbers.
    """

    t: np.ndarray
    xd: np.ndarray
    ud: np.ndarray
    peak: np.ndarray
    ubar: np.ndarray
    refusals: tuple


def reach_of(task: Task) -> Reach:
    """:class:`Reach` of `task`'s reference with its actuator."""
    t = np.arange(0.0, task.T + 1e-9, 0.01)
    xd, ud = ideal_input(task.plant, task.reference, t)
    peak = np.max(np.abs(ud), axis=1)
    ubar = np.min([task.sat.level(tk) for tk in t[:: max(1, t.size // 200)]], axis=0)
    refusals = tuple(
        f"channel {j}: the saturation ubar = {ubar[j]:.4g} is below the peak input exact "
        f"tracking needs, {peak[j]:.4g} (raise ubar above it, or slow the reference)"
        for j in np.flatnonzero(peak >= ubar))
    return Reach(t, xd, ud, peak, ubar, refusals)


__all__ = ["DesignWarning", "ideal_input", "Reach", "reach_of"]
