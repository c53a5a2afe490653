"""The task a comparison scores every controller against, whatever its structure.

A comparison is fair when every controller is asked for the same thing. A
:class:`Specification` says what that is for a tracking task: keep every
error inside the nominal funnel, ``|e_j(t)|`` < rho_1(t), and inside the
steady band ``|e_j|`` < band once the funnel has settled (t >= t*). Its
:meth:`~Specification.score` is one number per run, the worst ratio of the
error to what is allowed: below 1 the run meets the task, and 1.3 says it
misses by 30 %. The tuning protocol (:func:`~bmppc_control.design.tune_baseline`)
asks every controller, with the same budget, to meet the task (score < 1) with the
least steady error (:meth:`~Specification.steady`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from control import TimeResponseData

from .._validation import positive_scalar
from ..blocks.performance import PerformanceFunction, steady_state_time
from .reports import vector_signal


def true_error(resp: TimeResponseData) -> np.ndarray:
    """The true tracking errors e_j = x_{1,j} - y_{d,j} of a run, shape (m, len(t)).

    With a sensor-noise block the loop's ``e[j]`` is built from the measured
    ``x1[j]``; when the plant's own ``xp1[j]`` are outputs too, the true error
    ``e[j] - x1[j] + xp1[j]`` is returned: a specification judges the plant, not
    what the sensor says.
    """
    labels = list(resp.output_labels)
    m = sum(1 for s in labels if s.startswith("e["))
    if m == 0:
        raise ValueError(f"the response has no outputs e[j] (the tracking errors) among "
                         f"{labels}; build the loop with closed_loop, which adds them")
    e = vector_signal(resp, "e", m)
    if all(f"xp1[{j}]" in labels and f"x1[{j}]" in labels for j in range(m)):
        e = e - (vector_signal(resp, "x1", m) - vector_signal(resp, "xp1", m))
    return e


@dataclass(frozen=True)
class Specification:
    """A tracking task's requirement on the errors e_j = x_{1,j} - y_{d,j}.

    Attributes
    ----------
    rho : PerformanceFunction
        The nominal funnel rho_1(t): ``|e_j(t)|`` < rho_1(t) on the whole run.
    band : float
        The steady band: ``|e_j(t)|`` < band for t >= t*.
    T : float
        Final time: a run that ends earlier does not meet the task.
    settle : float, optional
        t* is where rho_1 is within this factor of rho_inf (default 1.02, Remark 2).

    Examples
    --------
    >>> from bmppc_control import ExponentialPerformance
    >>> from bmppc_control.analysis.specification import Specification
    >>> spec = Specification(ExponentialPerformance(2.01, 0.01, 1.0), band=0.01, T=20.0)
    >>> round(spec.t_star, 2)
    9.21
    """

    rho: PerformanceFunction
    band: float
    T: float
    settle: float = 1.02

    def __post_init__(self) -> None:
        if not isinstance(self.rho, PerformanceFunction):
            raise TypeError(f"rho must be a PerformanceFunction (the nominal rho_1), got "
                            f"{type(self.rho).__name__}")
        positive_scalar(self.band, "band")
        positive_scalar(self.T, "T")
        if not self.settle > 1:
            raise ValueError(f"settle must be > 1 (a factor over rho_inf), got {self.settle!r}")

    @property
    def t_star(self) -> float:
        """The instant from which the steady band applies."""
        t = np.linspace(0.0, self.T, 20001)
        return float(np.min(steady_state_time(self.rho, t, self.settle)))

    def ratios(self, resp: TimeResponseData) -> tuple[np.ndarray, np.ndarray]:
        """(t, r): r(t) = max_j ``|e_j(t)|`` / allowed(t), the allowed error being rho_1(t),
        and min(rho_1(t), band) from t*."""
        t = np.asarray(resp.time, dtype=float)
        e = np.abs(true_error(resp))
        m = e.shape[0]
        allowed = np.array([np.min(np.broadcast_to(self.rho(tk), (m,))) for tk in t])
        allowed = np.where(t >= self.t_star, np.minimum(allowed, self.band), allowed)
        return t, np.max(e, axis=0) / allowed

    def score(self, resp: TimeResponseData) -> float:
        """The worst ratio of ``|e|`` to what the task allows (< 1: the run meets it); inf for
        a run that stopped before T (an exit, a stall, a budget) or has no time points."""
        t, r = self.ratios(resp)
        if t.size == 0 or t[-1] < self.T * (1 - 1e-9) or not getattr(resp, "success", True):
            return float("inf")
        return float(np.max(r))

    def steady(self, resp: TimeResponseData) -> float:
        """max ``|e_j|`` / band over t >= t*: how much of the steady band a run uses (inf for a
        run that stopped before T). Among runs that meet the task, the tuning protocol
        keeps the one with the least."""
        t = np.asarray(resp.time, dtype=float)
        if not np.isfinite(self.score(resp)):
            return float("inf")
        e = np.max(np.abs(true_error(resp)), axis=0)
        return float(np.max(e[t >= self.t_star]) / self.band)

    def meets(self, resp: TimeResponseData) -> bool:
        """Whether the run meets the task (score < 1)."""
        return self.score(resp) < 1.0

    __call__ = meets

    def ratio(self, resp: TimeResponseData) -> tuple[float, float]:
        """(the worst ratio over the run's own span, the first time it reaches 1, or nan):
        how a run that does not meet the task breaks it."""
        t, r = self.ratios(resp)
        over = np.nonzero(r >= 1.0)[0]
        return float(np.max(r)), float(t[over[0]]) if over.size else float("nan")

    def __str__(self) -> str:
        return (f"|e_j(t)| < {self.rho!r} for {self.T:g} s, and < {self.band:g} from "
                f"t* = {self.t_star:.3g} s")

    def miss(self, resp: TimeResponseData) -> str:
        """In words: "meets it (score 0.62)" or "misses it by 43 %" or "ended at 0.33 s"."""
        s = self.score(resp)
        if not np.isfinite(s):
            return f"ended at {float(np.asarray(resp.time)[-1]):.3g} s"
        return f"meets it (score {s:.2f})" if s < 1 else f"misses it by {100 * (s - 1):.0f} %"


__all__ = ["Specification", "true_error"]
