""":func:`ppc_design`: the steps of :mod:`bmppc_control.design.ppc`, called in order, and the
frozen record of what they found (:class:`PPCDesignResult`)."""

from __future__ import annotations

import sys
import time as _time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from control import NonlinearIOSystem
from numpy.typing import ArrayLike

from ..._display import cell, html_table, text_table
from ..._validation import positive_scalar
from ...analysis.specification import Specification
from ...blocks.law import PPCLaw
from ...blocks.modification import SigmaGenerator
from ...blocks.plants import StrictFeedbackPlant
from ...blocks.saturation import Saturation
from ..tune import Design
from .barrier import barrier_designs, targets, top_target
from .front import FrontPoint, pareto
from .reach import DesignWarning, reach_of
from .small_signal import fmt, small_signal_design
from .task import Requirements, Task, requirements_of, task_of
from .tolerances import measure
from .verify import Verification, verify


@dataclass(frozen=True)
class Candidate:
    """One design the search made, and what its runs showed.

    Attributes
    ----------
    family : str
        ``"small-signal"`` or ``"barrier"`` (:class:`~.front.FrontPoint`).
    design : Design
    verification : Verification
    aim : float or None
        The rho_{1,inf} a barrier design was aimed at.
    """

    family: str
    design: Design
    verification: Verification = field(repr=False)
    aim: float | None = None

    @property
    def band(self) -> np.ndarray:
        return self.verification.band


@dataclass(frozen=True)
class PPCDesignResult:
    """What :func:`ppc_design` found: a frozen record (nothing is simulated on access).

    Attributes
    ----------
    design : Design or None
        The tightest verified design that meets the requirements; when none does, the
        tightest that holds its funnels (``feasible`` False); None when the actuator
        cannot reach the input tracking needs (no design was attempted).
    feasible : bool
        Whether `design` meets every requirement by its runs: its band (max ``|e_j|``
        from the band window's start to the horizon) at most the requested
        rho_{1,inf}, the specification met, and both under every perturbation asked for.
    band : ndarray, shape (m,)
        `design`'s band, from its run (inf without a design).
    verification : Verification or None
        `design`'s runs.
    front : tuple of FrontPoint
        The verified designs none of which is tighter and more robust on every count
        than another, tightest first (empty with ``front=False``).
    candidates : tuple of Candidate
        Every design tried, with its runs.
    small_signal_floor : ndarray, shape (m,) or None
        The band the law gives in its small-signal regime, predicted on the plant's
        model: the small-signal design's floor, not a limit of the law (the barrier
        regime goes below it).
    linear_floor : ndarray or None
        The same prediction on the linearization alone.
    K : ndarray or None
        The small-signal state feedback of the small-signal design.
    ideal_peak, ubar : ndarray, shape (m,)
        max ``|u_{d,j}|`` exact tracking needs, and the saturation level.
    notes : tuple of str
        What was refused, adjusted or missed, in words.
    requirements : Requirements
    task : Task
    wall_time : float
        Seconds the design took.
    """

    design: Design | None
    feasible: bool
    band: np.ndarray
    verification: Verification | None = field(repr=False)
    front: tuple
    candidates: tuple = field(repr=False)
    small_signal_floor: np.ndarray | None
    linear_floor: np.ndarray | None
    K: np.ndarray | None
    ideal_peak: np.ndarray
    ubar: np.ndarray
    notes: tuple
    requirements: Requirements = field(repr=False)
    task: Task = field(repr=False)
    wall_time: float

    # --- what the record says ---------------------------------------------------------

    @property
    def holds(self) -> bool:
        """Whether `design`'s nominal run held every funnel to the horizon with room."""
        return self.verification is not None and self.verification.holds

    @property
    def band_window(self) -> tuple:
        return self.task.window

    @property
    def horizon(self) -> float:
        return self.task.horizon

    @property
    def rho1_requested(self) -> np.ndarray | None:
        return self.requirements.rho1_inf

    @property
    def chosen(self) -> FrontPoint | None:
        """`design`'s point of the front, where it is on it."""
        return next((p for p in self.front if p.design is self.design), None)

    # --- the blocks -------------------------------------------------------------------

    def _design(self) -> Design:
        if self.design is None:
            raise ValueError("ppc_design returned no design: " + "; ".join(self.notes))
        return self.design

    def law(self, name: str = "ppc") -> PPCLaw:
        """The law (13)-(18) with the design's k, c, mu and rho (it needs no model)."""
        return self._design().law(name)

    def sigma_generator(self, name: str = "sigma") -> SigmaGenerator:
        """The sigma-generator (8) with the design's beta, mu, gamma and uhat."""
        return self._design().sigma_generator(name)

    def closed_loop(self, *, blocks: Sequence[NonlinearIOSystem] = (), plant=None,
                    sat=None) -> NonlinearIOSystem:
        """The loop with the task's plant, saturation and reference (or others given)."""
        return self.task.closed_loop(self._design(), blocks=blocks, plant=plant, sat=sat)

    def noisy_loop(self, std: float, seed: int = 0) -> NonlinearIOSystem:
        """The loop with seeded sensor noise of std `std` on every measured state, held
        1 ms, as the design was verified and measured under."""
        return self.task.loop(self._design(), noise_std=std, seed=seed)

    # --- display ----------------------------------------------------------------------

    def plot_front(self, ax=None, *, others: dict | None = None):
        """Band against noise tolerance and against safe sample period, one point per
        design of the front (the chosen one marked), and `others` (name ->
        ``(band, noise tolerance, safe period)``: the paper's design, tuned baselines) on
        the same axes. Returns the two axes."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
        pts = self.front
        for a, attr, label in ((ax[0], "noise_tolerance", "sensor-noise std survived"),
                               (ax[1], "safe_period", "sample period survived [s]")):
            for fam, marker in (("small-signal", "o"), ("barrier", "s")):
                sel = [p for p in pts if p.family == fam]
                if sel:
                    a.loglog([getattr(p, attr) for p in sel],
                             [float(np.max(p.band)) for p in sel], marker, label=f"BM-PPC, {fam}")
            if self.chosen is not None:
                a.loglog([getattr(self.chosen, attr)], [float(np.max(self.chosen.band))], "*",
                         ms=14, mfc="none", color="k", label="chosen")
            for name, (band, noise, period) in (others or {}).items():
                a.loglog([noise if attr == "noise_tolerance" else period], [band], "^",
                         label=name)
            a.set_xlabel(label)
            a.set_ylabel("late band max|e| over the horizon")
            a.grid(True, which="both", alpha=0.3)
        ax[0].legend(fontsize=8)
        return ax

    def _rows(self):
        cols = ["family", "band", "noise std", "safe period [ms]", "lag [ms]", "meets"]
        rows = [[p.family, fmt(np.max(p.band)), cell(p.noise_tolerance),
                 cell(1e3 * p.safe_period), cell(1e3 * p.lag_tolerance),
                 "yes" if p.verification.met else "no"] for p in self.front]
        return cols, rows

    def _verdict(self) -> str:
        if self.design is None:
            return "ppc_design: INFEASIBLE: no design attempted"
        hold = (f"holds every funnel for {self.horizon:g} s" if self.holds else
                "does NOT hold its funnels")
        return (f"ppc_design: {'feasible' if self.feasible else 'INFEASIBLE request'}; the "
                f"design {hold}; band {fmt(self.band)} from {self.band_window[0]:g} s to "
                f"{self.horizon:g} s (small-signal floor "
                f"{'-' if self.small_signal_floor is None else fmt(self.small_signal_floor)})")

    def _lines(self) -> list[str]:
        lines = [f"designed in {self.wall_time:.1f} s from {len(self.candidates)} candidates "
                 "(the model is used at design time only)"]
        lines += [f"note: {s}" for s in self.notes]
        d = self.design
        if d is not None:
            lines.append(f"k = {fmt(d.k)}; rates = {fmt(d.rates())}")
            for i in range(len(d.k)):
                lines.append(f"  step {i + 1}: rho_inf = {fmt(d.rho_inf[i])}, rho0 = "
                             f"{fmt(d.rho0[i])}, c = {fmt(d.c[i])}")
            lines.append(f"sigma: beta = {d.beta:g}, mu = {d.mu:g}, gamma = {d.gamma:.4g}, "
                         f"uhat = {d.uhat:g}")
        return lines

    def __str__(self) -> str:
        cols, rows = self._rows()
        return "\n".join([self._verdict(), text_table(cols, rows)] + self._lines())

    def _repr_html_(self) -> str:
        import html
        cols, rows = self._rows()
        return (f"<div><b>{html.escape(self._verdict())}</b>{html_table(cols, rows)}"
                f"<pre style='margin:0'>{html.escape(chr(10).join(self._lines()))}</pre></div>")


def _reporter(progress):
    if callable(progress):
        return progress
    if progress:
        return lambda line: print(line, file=sys.stderr, flush=True)
    return lambda line: None


def _fractions(pairs) -> None:
    for name, val, lo, hi in pairs:
        if not (isinstance(val, (int, float)) and lo < val < hi):
            raise ValueError(f"{name} must be a number in ({lo}, {hi}), got {val!r}")


def ppc_design(
    plant: StrictFeedbackPlant, X0: ArrayLike, reference: Callable[[float], np.ndarray],
    sat: Saturation, *, T: float = 20.0, rho1_inf: float | ArrayLike | None = None,
    spec: Specification | None = None, noise_std: float = 0.0,
    sample_period: float | None = None, actuator_lag: float = 0.0,
    band_window: tuple[float, float] | None = None, horizon: float | None = None,
    families: Sequence[str] = ("small-signal", "barrier"), front: bool = True,
    decay_margin: float = 0.2, bandwidth: tuple[float, float] | None = None,
    xi_inner: float = 0.3, xi_outer: float = 0.6,
    enhancement: float = 0.02, beta: float = 10.0, mu: float = 4.1, kappa: float = 1.0,
    operating_point: ArrayLike | None = None, on_infeasible: str = "warn",
    seed: int = 0, progress: bool | Callable = True,
) -> PPCDesignResult:
    """Design BM-PPC parameters for a plant, a reference and an actuator, to requirements,
    and verify every figure it reports by running what it returns.

    The design uses the plant's model (:mod:`bmppc_control.design.ppc`: the ideal input,
    a linearization, simulations); the law it returns, eqs. (12)-(18) with the
    generator (8), needs none of it. The steps:

    1. the input exact tracking needs against the actuator: a saturation below it is
       answered at once, before any design;
    2. candidates in two regimes: the *small-signal* one (wide inner funnels, the law
       nearly linear: robust, looser; its floor is the band of that regime) and the
       *barrier* one (narrow funnels, ``|xi|`` near 1: tight, fragile, as the paper's
       own design; Remark 8's procedure aimed at a ladder of rho_{1,inf} below the
       tightest of the request, the specification's band and the small-signal band);
    3. each candidate run over the verification's horizon, nominally and under every
       perturbation asked for (sensor noise on every measured state held 1 ms with two
       seeds, the sampled-data loop, an actuator lag), and judged against the request;
    4. with ``front=True``, what each candidate that holds survives (noise std, sample
       period, lag), by bisection of runs over T (:func:`~.tolerances.measure`), and
       the non-dominated set of them, the trade-off between a tight band and a design
       that survives real sensors;
    5. the tightest verified candidate that meets every requirement.

    Parameters
    ----------
    plant : StrictFeedbackPlant
    X0 : array_like, shape (n*m,)
    reference : callable
        ``yd(t) -> (m,)``, smooth.
    sat : Saturation
    T : float, optional
        Design horizon (s); the band is measured from the band window's start to
        `horizon`.
    rho1_inf : float or array_like (m,), optional
        The band asked for: max ``|e_j|`` from the band window's start to `horizon` at
        most this.
    spec : Specification, optional
        A task the verified runs must meet (e.g. ``PAPER_SPEC``).
    noise_std : float, optional
        Sensor-noise std under which the design must hold (and meet the above).
    sample_period : float, optional
        A sample period (s) at which the sampled-data loop must hold.
    actuator_lag : float, optional
        A first-order actuator lag (s) under which the loop must hold.
    band_window : (float, float), optional
        Where the small-signal design predicts its band; its start is where the
        measured band begins (default (0.75 T, T)).
    horizon : float, optional
        The verification's horizon (default 3 T).
    families : sequence of str, optional
        The regimes searched: ``"small-signal"``, ``"barrier"``.
    front : bool, optional
        Measure each candidate's tolerances and return the front (default True; False
        returns the chosen design sooner, with an empty front).
    decay_margin, bandwidth, xi_inner, xi_outer, enhancement, beta, mu, kappa, \
operating_point, seed
        The small-signal design's settings (:mod:`~.small_signal`).
    on_infeasible : {"warn", "raise"}, optional
        When no candidate meets the requirements, or the actuator cannot reach the input
        tracking needs: warn (:class:`DesignWarning`) and return the record with
        ``feasible=False``, or raise ValueError.
    progress : bool or callable, optional
        Print what it does (or pass each line to a callable).

    Returns
    -------
    PPCDesignResult
    """
    if on_infeasible not in ("warn", "raise"):
        raise ValueError(f"on_infeasible must be 'warn' or 'raise', got {on_infeasible!r}")
    task = task_of(plant, X0, reference, sat, T, band_window, horizon)
    req = requirements_of(plant.m, rho1_inf, spec, noise_std, sample_period, actuator_lag)
    unknown = set(families) - {"small-signal", "barrier"}
    if unknown or not families:
        raise ValueError(f"families must be some of 'small-signal', 'barrier', got "
                         f"{list(families)!r}")
    _fractions([("xi_inner", xi_inner, 0, 1), ("xi_outer", xi_outer, 0, 1),
                ("enhancement", enhancement, -1e-300, 1),
                ("decay_margin", decay_margin, 0, np.inf)])
    bandwidth = (1.0 / task.T, 1e3) if bandwidth is None else bandwidth
    bw = tuple(float(v) for v in np.ravel(bandwidth)) if np.size(bandwidth) == 2 else ()
    if len(bw) != 2 or not 0 < bw[0] < bw[1] < np.inf:
        raise ValueError(f"bandwidth must be (low, high) with 0 < low < high (rad/s), "
                         f"got {bandwidth!r}")
    beta, mu, kappa = (positive_scalar(v, name) for v, name in
                       ((beta, "beta"), (mu, "mu"), (kappa, "kappa")))
    say = _reporter(progress)
    start = _time.perf_counter()

    # 1. the ideal input against the actuator
    reach = reach_of(task)
    say(f"ppc_design: ideal input peak {fmt(reach.peak)} against ubar {fmt(reach.ubar)}")
    if reach.refusals:
        _infeasible(on_infeasible, list(reach.refusals))
        return PPCDesignResult(None, False, np.full(task.m, np.inf), None, (), (), None, None,
                               None, reach.peak, reach.ubar, reach.refusals, req, task,
                               _time.perf_counter() - start)

    # 2-3. the candidates, each verified by its runs
    notes: list[str] = []
    candidates: list[Candidate] = []
    small = None
    if "small-signal" in families:
        small = small_signal_design(
            task, reach.xd, reach.ud, reach.ubar, req.rho1_inf, decay_margin=decay_margin,
            bandwidth=bw, xi_inner=xi_inner, xi_outer=xi_outer, enhancement=enhancement,
            beta=beta, mu=mu, kappa=kappa, operating_point=operating_point, seed=seed,
            say=say)
        notes += small.notes
        candidates.append(Candidate("small-signal", small.design,
                                    verify(small.design, task, req)))
        say(f"ppc_design: small-signal design: {_said(candidates[-1])}")
    if "barrier" in families:
        top = top_target(req.rho1_inf, None if spec is None else spec.band,
                         candidates[0].band if candidates else np.full(task.m, np.inf))
        if not top > 0:
            raise ValueError("the barrier regime needs a band to aim at: give rho1_inf or "
                             "spec, or include the 'small-signal' family")
        for aim, design in barrier_designs(task, targets(top), say):
            candidates.append(Candidate("barrier", design, verify(design, task, req), aim))
            say(f"ppc_design: barrier design (aim {aim:.4g}): {_said(candidates[-1])}")

    # 4. what each survives, and the front
    held = [c for c in candidates if c.verification.holds]
    points: tuple = ()
    if front and held:
        say(f"ppc_design: measuring the tolerances of {len(held)} designs over {task.T:g} s")
        tols = measure(task, [c.design for c in held])
        points = pareto([FrontPoint(c.design, c.family, c.band, tol, c.verification, task)
                         for c, tol in zip(held, tols, strict=True)])

    # 5. the tightest that meets every requirement
    meeting = [c for c in candidates if c.verification.met]
    pool = meeting or held
    chosen = min(pool, key=lambda c: float(np.max(c.band))) if pool else None
    if not meeting:
        misses = [f"{c.family}{'' if c.aim is None else f' (aim {c.aim:.4g})'}: "
                  + "; ".join(c.verification.misses()) for c in candidates]
        notes.append("no design meets every requirement: " + " | ".join(misses))
        _infeasible(on_infeasible, notes[-1:])
    wall = _time.perf_counter() - start
    say(f"ppc_design: done in {wall:.1f} s; "
        + ("no design holds" if chosen is None else f"band {fmt(chosen.band)}"))
    return PPCDesignResult(
        None if chosen is None else chosen.design, bool(meeting),
        np.full(task.m, np.inf) if chosen is None else chosen.band,
        None if chosen is None else chosen.verification, points, tuple(candidates),
        None if small is None else small.floor, None if small is None else small.linear_floor,
        None if small is None else small.K, reach.peak, reach.ubar, tuple(notes), req, task,
        wall)


def _said(c: Candidate) -> str:
    v = c.verification
    if not v.holds:
        return "does not hold"
    return f"holds, band {fmt(v.band)}" + ("" if v.met else "; misses " + "; ".join(
        v.misses()))


def _infeasible(on_infeasible: str, why: list[str]) -> None:
    if on_infeasible == "raise":
        raise ValueError("ppc_design: infeasible request; " + "; ".join(why))
    for msg in why:
        warnings.warn(f"ppc_design: {msg}", DesignWarning, stacklevel=3)


__all__ = ["Candidate", "ppc_design", "PPCDesignResult"]
