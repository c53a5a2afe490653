"""Step 3 of :func:`~bmppc_control.ppc_design`: a candidate run on the task, judged by what
its runs show (never by what it was designed to do).

:func:`run` is the one place a design's loop is simulated, nominal or perturbed (sensor
noise, a sample period, an actuator lag); :func:`verify` judges the nominal run over the
verification's horizon and every perturbation the requirements ask for.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..._errors import NoCompiledForm
from ...analysis.reports import constraint_report
from ...analysis.specification import true_error
from ...blocks.linear import loop_initial_state
from ...simulation import SimulationResponse, simulate
from ...simulation.sampled import simulate_sampled
from ..tune import Design
from .task import Requirements, Task

#: A nominal run holds with room only while every ``|xi_{i,j}|`` stays below this: a run
#: that ends without an exit but rides its boundary (``|xi|`` within 1e-8 of 1, as the
#: mass-spring-damper's first design did) exits under the slightest noise.
XI_HOLD = 0.95
#: Wall-time budget of one run (s): a run past it counts as not holding.
RUN_BUDGET = 300.0


def run(task: Task, design: Design, *, horizon: float | None = None, noise_std: float = 0.0,
        seed: int = 0, lag: float = 0.0, period: float | None = None) -> SimulationResponse:
    """`design` on `task` over `horizon` (default the verification's), compiled where the
    loop has a compiled form: nominal, or with sensor noise, an actuator lag or sampled at
    `period` (s)."""
    grid = task.grid(horizon)
    if period is not None:
        loop, x0, sim = task.sampled(design, period), task.X0, simulate_sampled
    else:
        loop, sim = task.loop(design, noise_std=noise_std, seed=seed, lag=lag), simulate
        # the plant at X0 (its states come first), sigma and a lag at rest
        x0 = loop_initial_state(loop, task.yd0, task.X0)
    try:
        return sim(loop, grid, x0, on_exit="quiet", compiled=True, max_wall_time=RUN_BUDGET)
    except NoCompiledForm:      # a plant numba cannot take (np.linalg.inv, say): numpy
        return sim(loop, grid, x0, on_exit="quiet", compiled=False, max_wall_time=RUN_BUDGET)


def held(resp: SimulationResponse) -> bool:
    """Whether a run reached its end with every funnel held (no exit, no stop)."""
    return bool(resp.success and resp.funnel_exit is None)


def peaks(resp: SimulationResponse, design: Design) -> tuple[np.ndarray, np.ndarray]:
    """``(max_t |xi_{i,j}| (n, m), the time of each step's largest (n,))`` of a run, up
    to its end or exit."""
    rep = constraint_report(resp, design.law(), final_time=float(resp.time[-1]))
    xi = np.nan_to_num(np.abs(rep.xi), nan=1.0)
    t_peak = np.asarray(rep.time)[np.argmax(np.max(xi, axis=1), axis=1)]
    return np.nan_to_num(rep.max_abs_xi, nan=1.0), t_peak


def held_with_room(resp: SimulationResponse, xi_max: np.ndarray) -> bool:
    """:func:`held`, and room left: every ``|xi|`` below :data:`XI_HOLD`."""
    return held(resp) and bool(np.max(xi_max) < XI_HOLD)


def late_band(resp: SimulationResponse, start: float) -> np.ndarray:
    """max ``|e_j|`` of the true errors (the plant's, under sensor noise) from `start` to
    the run's end, per channel; inf for a run that did not hold."""
    e = true_error(resp)
    if not held(resp):
        return np.full(e.shape[0], np.inf)
    t = np.asarray(resp.time)
    return np.max(np.abs(e[:, t >= start]), axis=1)


@dataclass(frozen=True)
class Check:
    """One requirement and whether the runs met it."""

    label: str
    met: bool
    detail: str


@dataclass(frozen=True)
class Verification:
    """What the runs of one candidate showed.

    Attributes
    ----------
    holds : bool
        The nominal run held every funnel to the horizon.
    room : bool
        ... with every ``|xi|`` below :data:`XI_HOLD` (a barrier-regime design works
        with ``|xi|`` near 1: what that costs shows in its tolerances).
    band : ndarray, shape (m,)
        Its max ``|e_j|`` from the band window's start to the horizon (inf where it did
        not hold).
    spec_score : float
        The specification's score of the nominal run (< 1 meets it; nan without one).
    checks : tuple of Check
        Each requirement, nominal and perturbed.
    response : SimulationResponse
        The nominal run.
    """

    holds: bool
    room: bool
    band: np.ndarray
    spec_score: float
    checks: tuple
    response: SimulationResponse = field(repr=False)

    @property
    def met(self) -> bool:
        """Whether every requirement was met."""
        return self.holds and all(c.met for c in self.checks)

    def misses(self) -> list[str]:
        """The requirements not met, in words."""
        out = [] if self.holds else ["the nominal run does not hold its funnels"]
        return out + [f"{c.label}: {c.detail}" for c in self.checks if not c.met]


def _judge(label: str, resp: SimulationResponse, task: Task, req: Requirements) -> Check:
    if not held(resp):
        why = resp.funnel_exit or resp.message
        return Check(label, False, f"does not hold ({why})")
    band = late_band(resp, task.window[0])
    if req.rho1_inf is not None and np.any(band > req.rho1_inf):
        return Check(label, False, f"band {np.round(band, 6).tolist()} above the requested "
                                   f"{req.rho1_inf.tolist()}")
    if req.spec is not None and not req.spec.meets(resp):
        return Check(label, False, f"specification: {req.spec.miss(resp)}")
    return Check(label, True, f"holds, band {np.round(band, 6).tolist()}")


def verify(design: Design, task: Task, req: Requirements) -> Verification:
    """Run `design` nominally and under every perturbation `req` asks for, over the
    verification's horizon, and judge each run against `req`."""
    nominal = run(task, design)
    holds = held(nominal)
    room = held_with_room(nominal, peaks(nominal, design)[0])
    band = late_band(nominal, task.window[0])
    score = float(req.spec.score(nominal)) if req.spec is not None else float("nan")
    checks = [_judge("nominal", nominal, task, req)]
    if holds:           # a design that does not hold nominally is not run perturbed
        checks += [_judge(label, run(task, design, **what), task, req)
                   for label, what in req.perturbations()]
    return Verification(holds, room, band, score, tuple(checks), nominal)


__all__ = ["Check", "held", "held_with_room", "late_band", "peaks", "run", "Verification",
           "verify", "XI_HOLD"]
