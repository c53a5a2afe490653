"""Step 4 of :func:`~bmppc_control.ppc_design`: how much of each perturbation a design
survives, by bisection of runs (:func:`~bmppc_control.analysis.robustness.log_bisect`).

One explicit function, :func:`tolerances`, measures all three; nothing measures on
attribute access.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...analysis.robustness import log_bisect
from .. import _forked
from ..tune import Design
from .task import NOISE_SEEDS, Task
from .verify import held, run

#: The brackets bisected (log scale): sensor-noise std, sample period (s), lag (s).
BRACKETS = {"noise": (1e-9, 1e-1), "period": (1e-5, 0.1), "lag": (1e-6, 0.1)}
#: Runs per axis: a bracket of 1e8 narrows to a ratio of 1e8 ** (1 / 64) = 1.33.
RUNS = 6


@dataclass(frozen=True)
class Tolerance:
    """The bracket of one perturbation: the design held at `survived` and did not at
    `breaks` (`survived` 0.0 when nothing tried held, `breaks` inf when nothing tried
    broke: the bisection's ends are not run)."""

    survived: float
    breaks: float

    def __str__(self) -> str:
        return f"{self.survived:.3g} / {self.breaks:.3g}"


@dataclass(frozen=True)
class Tolerances:
    """What a design survives over `horizon` (s): sensor-noise std on every measured
    state (held 1 ms, every seed of :data:`~.task.NOISE_SEEDS`), the sample period of
    its sampled-data loop (s), and a first-order actuator lag (s)."""

    noise: Tolerance
    period: Tolerance
    lag: Tolerance
    horizon: float


def _holds_under(task: Task, design: Design, axis: str, value: float, horizon: float) -> bool:
    if axis == "noise":
        return all(held(run(task, design, horizon=horizon, noise_std=value, seed=s))
                   for s in NOISE_SEEDS)
    if axis == "period":
        return held(run(task, design, horizon=horizon, period=value))
    return held(run(task, design, horizon=horizon, lag=value))


def tolerance(task: Task, design: Design, axis: str, *, horizon: float | None = None,
              runs: int = RUNS) -> Tolerance:
    """The bracket of one perturbation (`axis` in :data:`BRACKETS`) that `design` holds
    its funnels under over `horizon` (default the task's T)."""
    h = task.T if horizon is None else float(horizon)
    lo, hi = BRACKETS[axis]
    th = log_bisect(lambda v: _holds_under(task, design, axis, v, h), lo, hi, runs)
    # nothing tried held: below the smallest tried; nothing broke: none found
    return Tolerance(0.0 if th.survived is None else th.survived,
                     np.inf if th.breaks is None else th.breaks)


AXES = ("noise", "period", "lag")


def tolerances(task: Task, design: Design, *, horizon: float | None = None,
               runs: int = RUNS) -> Tolerances:
    """:func:`tolerance` on every axis."""
    return measure(task, [design], horizon=horizon, runs=runs, workers=1)[0]


def measure(task: Task, designs: Sequence[Design], *, horizon: float | None = None,
            runs: int = RUNS, workers: int | None = None) -> list[Tolerances]:
    """:func:`tolerances` of each of `designs`, the bisections of every design and axis
    at once on `workers` local processes (default: one per core), forks of this process
    with the perturbed loops compiled here first; one after the other where forks are
    not to be made (:func:`~bmppc_control.design._forked.usable`)."""
    h = task.T if horizon is None else float(horizon)
    jobs = [(k, axis) for k in range(len(designs)) for axis in AXES]
    workers = min(os.cpu_count() or 1, len(jobs)) if workers is None else int(workers)
    found: dict = {}
    if designs and _forked.usable(workers):
        for what in ({"noise_std": 1e-9}, {"period": 1e-3}, {"lag": 1e-3}):
            run(task, designs[0], horizon=0.05, **what)     # each loop compiled once, here

        def job(i):
            k, axis = jobs[i]
            return i, tolerance(task, designs[k], axis, horizon=h, runs=runs)
        for i, tol in _forked.start(job, range(len(jobs)), workers):
            found[jobs[i]] = tol
    else:
        for k, axis in jobs:
            found[k, axis] = tolerance(task, designs[k], axis, horizon=h, runs=runs)
    return [Tolerances(*(found[k, axis] for axis in AXES), horizon=h)
            for k in range(len(designs))]


__all__ = ["AXES", "BRACKETS", "measure", "RUNS", "Tolerance", "tolerance", "Tolerances",
           "tolerances"]
