"""The tuning protocol: every controller of a comparison tuned the same way.

A comparison is only as fair as the care given to each side. The protocol
gives every controller the same search over its own few parameters (a
log-spaced grid, :data:`TUNING_BUDGET` simulations in all, split evenly over
its parameters, then as many on a finer grid around the best of those),
scores each run with the same
:class:`~bmppc_control.analysis.specification.Specification`, and keeps,
among the runs that meet it with 10 % to spare (score < :data:`MARGIN`), the
one with the least steady error (``spec.steady``); when none does, the one
with the lowest score. The margin keeps the search off the edge where the
next grid point would fail. The
transient alone does not decide: under a tight saturation every good tuning
reaches the same actuator-limited peak ratio. The search, its budget and
every trial are in the result, so a table can say how each controller was
tuned and a test can check that a tuning has not regressed.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from .._display import cell, html_table, text_table
from ..analysis.specification import Specification
from ..blocks.sampled import SampledLoop
from ..simulation import BMPPCWarning

#: Simulations per controller in :func:`tune_baseline` (the same for every controller):
#: half on a grid over the whole space, half on a finer grid around the best of those.
TUNING_BUDGET = 32
#: The score a kept tuning must stay below: the task met with 10 % to spare.
MARGIN = 0.9


_HEAD = ["parameters", "score", "steady"]


def ranking(score: float, steady: float) -> tuple:
    """The protocol's order: runs that meet the task with :data:`MARGIN` to spare first,
    by steady ratio; then the others by score."""
    return (0, steady, score) if score < MARGIN else (1, score, steady)


@dataclass(frozen=True)
class BaselineTuning:
    """What :func:`tune_baseline` tried and what it kept.

    Attributes
    ----------
    name : str
        The controller.
    space : dict
        Parameter -> (low, high), searched on a log scale.
    trials : tuple of (dict, float, float)
        Every parameter set tried, its score and its steady ratio, in the order tried.
    best : dict
        The parameters kept (the first of equal ones).
    score : float
        Its score (< 1: meets the specification).
    steady : float
        Its max ``|e|`` / band over t >= t*.
    """

    name: str
    space: dict
    trials: tuple
    best: dict
    score: float
    steady: float
    spec: Specification = field(repr=False)

    @property
    def meets(self) -> bool:
        """Whether the kept parameters meet the specification."""
        return self.score < 1.0

    def _rows(self):
        return [[", ".join(f"{k}={v:.4g}" for k, v in p.items()), cell(s), cell(q)]
                for p, s, q in self.trials]

    def __str__(self) -> str:
        head = (f"{self.name}: {len(self.trials)} runs over "
                + ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in self.space.items())
                + f"; kept {self.best}: score {self.score:.3g}, steady {self.steady:.3g} "
                + ("(meets the specification)" if self.meets else
                   f"(misses it by {100 * (self.score - 1):.0f} %)"))
        return head + "\n" + text_table(_HEAD, self._rows())

    def _repr_html_(self) -> str:
        return f"<p>{str(self).splitlines()[0]}</p>" + html_table(_HEAD, self._rows())


def grid(space: Mapping[str, tuple[float, float]], budget: int = TUNING_BUDGET // 2
         ) -> list[dict]:
    """The protocol's candidates: floor(budget^(1/p)) log-spaced values per parameter.

    Examples
    --------
    >>> from bmppc_control.design.protocol import grid
    >>> [round(p["w"], 3) for p in grid({"w": (1.0, 100.0)}, budget=3)]
    [1.0, 10.0, 100.0]
    >>> len(grid({"a": (1.0, 2.0), "b": (1.0, 2.0)}, budget=16))
    16
    >>> refine({"a": (1.0, 1000.0)}, {"a": 10.0}, per=4)   # one coarse step either side
    {'a': (1.0, 100.0)}
    """
    if not space:
        raise ValueError("space must name at least one parameter and its (low, high) range")
    for name, rng in space.items():
        lo, hi = (float(v) for v in rng)
        if not (0 < lo <= hi and math.isfinite(hi)):
            raise ValueError(f"space[{name!r}] must be (low, high) with 0 < low <= high, "
                             f"got {rng!r}")
    per = max(1, int(math.floor(budget ** (1.0 / len(space)) + 1e-9)))
    axes = [np.geomspace(float(lo), float(hi), per) if per > 1 else [math.sqrt(lo * hi)]
            for lo, hi in space.values()]
    return [dict(zip(space, map(float, vals), strict=True))
            for vals in itertools.product(*axes)]


def refine(space: Mapping[str, tuple[float, float]], best: Mapping[str, float], per: int
           ) -> dict:
    """The second stage's space: one coarse grid step (of `per` points) either side of
    `best` on the log scale, within `space`."""
    out = {}
    for name, (lo, hi) in space.items():
        step = (math.log(hi) - math.log(lo)) / max(per - 1, 1)
        c = math.log(best[name])
        out[name] = (round(math.exp(max(math.log(lo), c - step)), 12),
                     round(math.exp(min(math.log(hi), c + step)), 12))
    return out


def tune_baseline(name: str, build: Callable[..., object], space: Mapping[str, tuple],
                  spec: Specification, *, budget: int = TUNING_BUDGET,
                  simulate_options: Mapping | None = None) -> BaselineTuning:
    """Tune one controller by the protocol: the grid of :func:`grid`, scored by `spec`.

    Parameters
    ----------
    name : str
        The controller's name (for the record).
    build : callable
        ``build(**params) -> scenario`` with ``closed_loop`` and ``X0``
        (a :class:`~bmppc_control.Scenario`). A parameter set that the blocks'
        own checks refuse (a ValueError from the build or the run's start:
        (c1), an initial state outside a funnel) scores inf.
    space : mapping
        Parameter -> (low, high), searched log-spaced.
    spec : Specification
        The task every controller is scored against.
    budget : int, optional
        Simulations in all (default :data:`TUNING_BUDGET`, the same for every
        controller of a comparison).
    simulate_options : mapping, optional
        Options of :func:`~bmppc_control.simulate` (``on_exit="quiet"`` is set, and
        ``compiled=False``: every run takes the numpy path, so that the search's near
        ties do not fall with what the compile cache holds).

    Returns
    -------
    BaselineTuning
    """
    t = np.linspace(0.0, spec.T, int(round(100 * spec.T)) + 1)
    options = {"on_exit": "quiet", **dict(simulate_options or {})}
    trials: list = []
    coarse = grid(space, budget // 2)
    per = max(1, int(math.floor((budget // 2) ** (1.0 / len(space)) + 1e-9)))
    for params in _staged(coarse, lambda: grid(refine(space, _kept(trials), per),
                                               budget - len(coarse)), trials):
        try:
            sc = build(**params)
            # one path for every run (the numpy one), so that a near tie does not fall
            # differently with the loops the disk cache happens to hold
            opts = options if isinstance(sc.closed_loop, SampledLoop) else \
                {"compiled": False, **options}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", BMPPCWarning)
                resp = sc.simulate(t, **opts)
        except ValueError:            # refused by the blocks' own checks: (c1), X0 outside
            trials.append((params, float("inf"), float("inf")))
            continue
        trials.append((params, spec.score(resp), spec.steady(resp)))
    best = min(range(len(trials)), key=lambda k: ranking(*trials[k][1:]))
    return BaselineTuning(name, {k: tuple(map(float, v)) for k, v in space.items()},
                          tuple(trials), trials[best][0], *trials[best][1:], spec)


def _kept(trials: list) -> dict:
    return min(trials, key=lambda tr: ranking(*tr[1:]))[0]


def _staged(first: list, then, trials: list):
    """The first stage's candidates, then (once they are scored) the second's, without
    those already tried."""
    yield from first
    seen = [tuple(p.values()) for p, *_ in trials]
    for p in then():
        if not any(np.allclose(tuple(p.values()), q, rtol=1e-9) for q in seen):
            yield p


__all__ = [
    "BaselineTuning", "grid", "MARGIN", "ranking", "refine", "TUNING_BUDGET", "tune_baseline",
]
