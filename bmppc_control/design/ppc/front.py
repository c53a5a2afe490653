"""Step 5 of :func:`~bmppc_control.ppc_design`: the trade-off between a tight band and a
design that survives real sensors, sampling and actuators, as a set of verified designs
none of which is better on every count (a Pareto front)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from control import NonlinearIOSystem

from ...blocks.law import PPCLaw
from ...blocks.modification import SigmaGenerator
from ..tune import Design
from .task import Task
from .tolerances import Tolerances
from .verify import Verification


@dataclass(frozen=True)
class FrontPoint:
    """One verified design and what it survives.

    Attributes
    ----------
    design : Design
        The BM-PPC parameters.
    family : str
        The regime it was designed in: ``"small-signal"`` (wide inner funnels, the law
        nearly linear: looser, robust) or ``"barrier"`` (narrow funnels, ``|xi|`` near 1:
        tight, fragile; Remark 8's procedure, :func:`~bmppc_control.tune`).
    band : ndarray, shape (m,)
        max ``|e_j|`` of the nominal run from the band window's start to the
        verification's horizon.
    noise_tolerance, safe_period, lag_tolerance : float
        The largest sensor-noise std, sample period (s) and actuator lag (s) under which
        it held every funnel (:class:`~.tolerances.Tolerances`, whose brackets say where
        it broke).
    tolerances : Tolerances
    verification : Verification
    """

    design: Design
    family: str
    band: np.ndarray
    tolerances: Tolerances
    verification: Verification = field(repr=False)
    task: Task = field(repr=False)

    @property
    def noise_tolerance(self) -> float:
        return self.tolerances.noise.survived

    @property
    def safe_period(self) -> float:
        return self.tolerances.period.survived

    @property
    def lag_tolerance(self) -> float:
        return self.tolerances.lag.survived

    def law(self, name: str = "ppc") -> PPCLaw:
        """The law (13)-(18) with this design's k, c, mu and rho (it needs no model)."""
        return self.design.law(name)

    def sigma_generator(self, name: str = "sigma") -> SigmaGenerator:
        """The sigma-generator (8) with this design's beta, mu, gamma and uhat."""
        return self.design.sigma_generator(name)

    def closed_loop(self, *, blocks: Sequence[NonlinearIOSystem] = (), plant=None,
                    sat=None) -> NonlinearIOSystem:
        """The loop with the task's plant, saturation and reference (or others given)."""
        return self.task.closed_loop(self.design, blocks=blocks, plant=plant, sat=sat)

    def scores(self) -> np.ndarray:
        """What the front compares, each to be made small: the worst channel's band, and
        the reciprocals of the three tolerances."""
        inv = [1.0 / v if v > 0 else np.inf for v in
               (self.noise_tolerance, self.safe_period, self.lag_tolerance)]
        return np.array([float(np.max(self.band)), *inv])


def dominates(a: FrontPoint, b: FrontPoint) -> bool:
    """Whether `a` is at least as good as `b` on every count and better on one."""
    sa, sb = a.scores(), b.scores()
    return bool(np.all(sa <= sb) and np.any(sa < sb))


def pareto(points: Sequence[FrontPoint]) -> tuple[FrontPoint, ...]:
    """The points no other point dominates, tightest band first."""
    kept = [p for p in points if not any(dominates(q, p) for q in points if q is not p)]
    return tuple(sorted(kept, key=lambda p: float(np.max(p.band))))


__all__ = ["dominates", "FrontPoint", "pareto"]
