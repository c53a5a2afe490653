"""Step 2 of :func:`~bmppc_control.ppc_design` in the barrier regime: narrow funnels on every
step, ``|xi|`` near 1 where the law works, as the paper's own design (Section V); tight
and fragile. The designs are Remark 8's procedure (:func:`~bmppc_control.tune`) aimed at a
ladder of rho_{1,inf}."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..tune import Design, tune
from .task import Task

#: The ladder below the top target: each rho_{1,inf} aimed at is this fraction of it.
LADDER = (1.0, 0.5, 0.25, 0.125)
#: Wall-time budget (s) of each of tune's runs.
RUN_BUDGET = 30.0


def targets(top: float, ladder: Sequence[float] = LADDER) -> tuple[float, ...]:
    """The rho_{1,inf} aimed at: `top` times each rung of `ladder`."""
    return tuple(float(top) * float(f) for f in ladder)


def barrier_designs(task: Task, aims: Sequence[float], say: Callable
                    ) -> list[tuple[float, Design]]:
    """``(rho_{1,inf} aimed at, design)`` for each aim where Remark 8's procedure found a
    design that holds over T with its band below the aim (over the last three quarters
    of T, where its funnel has settled)."""
    out = []
    for aim in aims:
        res = tune(task.plant, task.X0, task.reference, task.sat, float(aim), T=task.T,
                   band_window=(task.T / 4.0, task.T), max_wall_time=RUN_BUDGET)
        last = res.trials[-1] if res.trials else None
        say(f"ppc_design: barrier regime, rho1_inf {aim:.4g}: "
            + ("found" if res.met else f"none ({'no trial' if last is None else last.outcomes})"))
        if res.met:
            out.append((float(aim), res.design))
    return out


def top_target(request: np.ndarray | None, spec_band: float | None, band: np.ndarray) -> float:
    """The ladder's top: the tightest of the request, the specification's steady band and
    `band` (the small-signal design's, when it held)."""
    tops = [float(np.min(request))] if request is not None else []
    tops += [float(spec_band)] if spec_band is not None else []
    tops += [float(np.max(band))] if np.all(np.isfinite(band)) else []
    return min(tops) if tops else 0.0


__all__ = ["barrier_designs", "LADDER", "RUN_BUDGET", "targets", "top_target"]
