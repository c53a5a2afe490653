"""The largest sample period at which every funnel holds, by bisection in log dt."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..blocks.sampled import SampledLoop, check_dt
from ..simulation.sampled import simulate_sampled


@dataclass
class PeriodSearch:
    """Result of :func:`largest_safe_period`.

    Attributes
    ----------
    safe : float
        The largest sample period tried at which every funnel held.
    unsafe : float
        The smallest sample period tried at which a funnel was left.
    tried : list of dict
        Every run in the order made: ``dt``, ``held``, ``exit_time``,
        ``message``, ``wall_time``.
    """

    safe: float
    unsafe: float
    tried: list

    def __str__(self) -> str:
        lines = [f"largest safe sample period: {self.safe:.4g} s (fails at {self.unsafe:.4g} s)"]
        for r in sorted(self.tried, key=lambda r: r["dt"]):
            what = "holds" if r["held"] else f"exit at t = {r['exit_time']:.4g} s" \
                if r["exit_time"] is not None else r["message"]
            lines.append(f"  dt = {r['dt']:.4g} s: {what} ({r['wall_time']:.1f} s wall)")
        return "\n".join(lines)


def largest_safe_period(
    make_loop: Callable[[float], SampledLoop], T: ArrayLike, X0: ArrayLike, *,
    dt_min: float, dt_max: float, rel_tol: float = 0.05, **simulate_options,
) -> PeriodSearch:
    """Bisect (in log dt) for the largest sample period at which every funnel holds.

    Parameters
    ----------
    make_loop : callable
        ``make_loop(dt) -> SampledLoop``.
    T, X0
        Passed to :func:`simulate_sampled`.
    dt_min, dt_max : float
        A period that holds and one that does not (both are simulated first
        and a ValueError says which assumption failed).
    rel_tol : float, optional
        Stop when unsafe / safe - 1 <= rel_tol (default 5%).
    **simulate_options
        Passed to :func:`simulate_sampled` (``on_exit`` is "quiet").

    Returns
    -------
    PeriodSearch
        The bracket [safe, unsafe] and every run. Bisection assumes that
        the loop holds for every period below the threshold; the runs in
        ``tried`` are the evidence for the periods actually simulated.
    """
    lo, hi = check_dt(dt_min), check_dt(dt_max)
    if not lo < hi:
        raise ValueError(f"dt_min must be < dt_max, got {lo} and {hi}")
    if not (np.isscalar(rel_tol) and 0 < rel_tol < 1):
        raise ValueError(f"rel_tol must be in (0, 1), got {rel_tol!r}")
    tried: list = []

    def holds(dt: float) -> bool:
        resp = simulate_sampled(make_loop(dt), T, X0, **{**simulate_options, "on_exit": "quiet"})
        ex = resp.funnel_exit
        tried.append({"dt": dt, "held": bool(resp.success), "message": resp.message,
                      "exit_time": None if ex is None else ex.time,
                      "wall_time": resp.solver_stats.wall_time})
        if not resp.success and ex is None:
            raise ValueError(f"the run at dt = {dt:g} s failed without a funnel exit: "
                             f"{resp.message}")
        return bool(resp.success)

    if not holds(lo):
        raise ValueError(f"a funnel is left already at dt_min = {lo:g} s; lower dt_min")
    if holds(hi):
        raise ValueError(f"every funnel holds at dt_max = {hi:g} s; raise dt_max")
    while hi / lo - 1 > rel_tol:
        mid = float(np.sqrt(lo * hi))
        if holds(mid):
            lo = mid
        else:
            hi = mid
    return PeriodSearch(lo, hi, tried)


__all__ = [
    "largest_safe_period", "PeriodSearch",
]
