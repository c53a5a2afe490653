"""Robustness of every controller of a comparison, side by side (issue 26).

For each controller, given as a :class:`~bmppc_control.Scenario`, :func:`robustness`
finds by simulation the largest value it survives of

- sensor noise: the standard deviation of held Gaussian noise on every measured
  state (:func:`~bmppc_control.blocks.faults.sensor_noise`);
- actuator lag: the time constant of a first-order lag between the saturation
  and the plant (:func:`~bmppc_control.blocks.faults.actuator_lag`);
- sample-and-hold: the period of the controller run in discrete time
  (:func:`~bmppc_control.sampled_loop`, :func:`~bmppc_control.simulate_sampled`);
- plant spread: p such that every corner of a fixed set of draws of the plant
  coefficients scaled by 1 +- p still holds;

and, for controllers that are linear, the gain, phase and delay margins of the loop
broken at the plant input (:func:`loop_margins`).

"Survives" means the run reaches the final time with no funnel exit and no solver
failure and the specification holds (a
:class:`~bmppc_control.Specification`, judged on the *true* tracking error when the
measurement is noisy).

Each search is a bisection in the logarithm of the value (:func:`log_bisect`) with a
fixed number of simulations per axis (:data:`AXES`), so the cost of the table is
known in advance; the ends of each bracket are not simulated (the lower end is
assumed to hold, the upper to fail) and the result says when a search never saw a
pass or a fail.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial

import control as ct
import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem, StateSpace

from .._display import cell, csv_text, html_table, text_table
from .._errors import NoCompiledForm, UserFunctionError
from .._signals import vector
from ..blocks.baselines import ReferenceModification
from ..blocks.faults import actuator_lag, sensor_noise
from ..blocks.law import FunnelLaw
from ..blocks.linear import loop_initial_state
from ..blocks.modification import SigmaGenerator
from ..blocks.plants import StrictFeedbackPlant, strict_feedback_plant
from ..blocks.sampled import SampledLoop, sampled_loop
from ..blocks.wiring import closed_loop
from .specification import Specification

# ---------------------------------------------------------------------------------------
# bisection
# ---------------------------------------------------------------------------------------

@dataclass
class Threshold:
    """Result of :func:`log_bisect`: the final bracket [survived, breaks].

    Attributes
    ----------
    survived : float or None
        The largest value tried that passed; None when no value tried passed
        (the threshold is then below `breaks`).
    breaks : float or None
        The smallest value tried that failed; None when none failed (the
        threshold is then above `survived`).
    tried : list of (float, bool)
        Every value tried and whether it passed, in order.
    resolution : float
        The bracket ratio the budget reaches, (hi / lo) ** (2 ** -runs).
    why : str
        How the run at `breaks` failed ("" when none failed).
    """

    survived: float | None
    breaks: float | None
    tried: list
    resolution: float
    why: str = ""

    def cell(self, scale: float = 1.0) -> str:
        """``"survived / breaks"``, ``"< breaks"`` or ``">= survived"``."""
        def f(v):
            return f"{v * scale:.3g}"
        if self.survived is None and self.breaks is None:
            return "-"
        if self.survived is None:
            return f"< {f(self.breaks)}"
        if self.breaks is None:
            return f">= {f(self.survived)}"
        return f"{f(self.survived)} / {f(self.breaks)}"


def log_bisect(passes: Callable[[float], bool | tuple[bool, str]], lo: float, hi: float,
               runs: int) -> Threshold:
    """Bisect in log value for the largest value at which `passes` holds.

    The bracket ends are not evaluated: `lo` is assumed to pass and `hi`
    to fail; `passes` is called exactly `runs` times, at geometric midpoints,
    so the final bracket has ratio ``(hi / lo) ** (2 ** -runs)``. Assumes a
    monotone pass/fail (passes below a threshold, fails above).

    Parameters
    ----------
    passes : callable
        ``passes(value) -> bool`` or ``(bool, why)``.
    lo, hi : float
        The bracket, 0 < lo < hi.
    runs : int
        Number of evaluations (>= 1).

    Returns
    -------
    Threshold

    Examples
    --------
    >>> from bmppc_control.analysis.robustness import log_bisect
    >>> th = log_bisect(lambda v: v <= 0.3, 0.01, 1.0, 10)
    >>> th.survived <= 0.3 < th.breaks, th.breaks / th.survived <= th.resolution * (1 + 1e-12)
    (True, True)
    """
    if not (np.isscalar(lo) and np.isscalar(hi) and 0 < lo < hi and np.isfinite(hi)):
        raise ValueError(f"the bracket must satisfy 0 < lo < hi < inf, got lo = {lo!r}, "
                         f"hi = {hi!r}")
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ValueError(f"runs must be an int >= 1 (simulations per axis), got {runs!r}")
    a, b = float(lo), float(hi)
    tried, survived, breaks, why = [], None, None, ""
    for _ in range(int(runs)):
        mid = float(np.sqrt(a * b))
        out = passes(mid)
        ok, reason = (out if isinstance(out, tuple) else (out, ""))
        tried.append((mid, bool(ok)))
        if ok:
            a, survived = mid, mid
        else:
            b, breaks, why = mid, mid, reason
    return Threshold(survived, breaks, tried, float((hi / lo) ** (2.0 ** -runs)), why)


# ---------------------------------------------------------------------------------------
# margins
# ---------------------------------------------------------------------------------------

@dataclass
class Margins:
    """Loop-at-a-time margins at the plant input (worst channel).

    Attributes
    ----------
    gain : float
        Gain margin (factor; inf when the Nyquist curve never crosses the
        negative real axis).
    phase : float
        Phase margin (deg).
    delay : float
        Delay margin (s): phase margin / crossover frequency.
    crossover : float
        Gain crossover frequency (rad/s) of the channel with the least phase margin.
    per_channel : list of dict
        ``gm``, ``pm``, ``wpc``, ``wgc``, ``delay`` of each channel.
    """

    gain: float
    phase: float
    delay: float
    crossover: float
    per_channel: list

    @property
    def gain_db(self) -> float:
        """The gain margin in dB."""
        return float(20 * np.log10(self.gain)) if np.isfinite(self.gain) else float("inf")


#: Block kinds whose loop is not a linear one: margins are not given for them.
NONLINEAR_KINDS = (FunnelLaw, SigmaGenerator, ReferenceModification)


def _identity(m: int) -> StateSpace:
    return ct.ss([], [], [], np.eye(m), inputs=vector("u", m), outputs=vector("usat", m),
                 name="unsaturated")


def _linear_controller(scenario, m: int) -> InterconnectedSystem:
    blocks = [scenario.law, *scenario.blocks, _identity(m)]
    produced = {s for b in blocks for s in b.output_labels}
    inputs = list(dict.fromkeys(s for b in blocks for s in b.input_labels if s not in produced))
    return ct.interconnect(blocks, inplist=inputs, inputs=inputs, outlist=vector("usat", m),
                           outputs=vector("usat", m), name="controller")


def _linearity_error(sys, lin, rng) -> float:
    """Largest relative mismatch of `sys` and its linearization `lin` (at the origin) at
    a few random points of unit size."""
    worst = 0.0
    f0 = np.asarray(sys.dynamics(0.0, np.zeros(sys.nstates), np.zeros(sys.ninputs))) \
        if sys.nstates else np.zeros(0)
    y0 = np.asarray(sys.output(0.0, np.zeros(sys.nstates), np.zeros(sys.ninputs)))
    for _ in range(4):
        x, u = rng.standard_normal(sys.nstates), rng.standard_normal(sys.ninputs)
        y = np.asarray(sys.output(0.0, x, u)) - y0
        yl = lin.C @ x + lin.D @ u
        err = [np.max(np.abs(y - yl)) / (1 + np.max(np.abs(yl)))]
        if sys.nstates:
            f = np.asarray(sys.dynamics(0.0, x, u)) - f0
            fl = lin.A @ x + lin.B @ u
            err.append(np.max(np.abs(f - fl)) / (1 + np.max(np.abs(fl))))
        worst = max(worst, *err)
    return float(worst)


def loop_margins(scenario, *, x_eq: np.ndarray | None = None, t: float = 0.0
                 ) -> tuple[Margins | None, str]:
    """Gain, phase and delay margins of a linear controller's loop, broken at the plant input.

    The plant is linearized with `control.linearize` at (x_eq, u = 0, t)
    (default the origin), the controller (law, the scenario's further
    blocks, and the saturation replaced by its linear region usat = u) at
    zero state and input. Each channel k is broken in turn at the plant
    input with the other channels closed (loop at a time), and
    `control.stability_margins` is applied to its return ratio
    L_k = -(w_k -> u_k). The margins given are the worst over the channels.

    Parameters
    ----------
    scenario : Scenario
        Any object with ``plant``, ``law``, ``sigma`` and ``blocks``.
    x_eq : array_like, optional
        Plant state of the linearization (default zero).
    t : float, optional
        Time of the linearization (default 0).

    Returns
    -------
    (Margins or None, str)
        The margins and "" for a linear controller; None and the reason for
        a funnel law, a modification block or a controller that is not linear.

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> from bmppc_control.analysis.robustness import loop_margins
    >>> mg, why = loop_margins(paper_example("lqr"))
    >>> round(mg.phase, 1) > 60, why
    (True, '')
    >>> loop_margins(paper_example("bmppc"))[0] is None
    True
    """
    kinds = [b for b in (scenario.law, scenario.sigma, *scenario.blocks)
             if isinstance(b, NONLINEAR_KINDS)]
    if kinds:
        names = ", ".join(f"{b.name!r} ({type(b).__name__})" for b in kinds)
        return None, (f"not a linear loop: {names} (a funnel law is nonlinear and "
                      "time-varying in e / rho(t); margins of a linearization do not bound it)")
    plant = scenario.plant
    m = scenario.law.noutputs
    nx = plant.nstates
    x_eq = np.zeros(nx) if x_eq is None else np.asarray(x_eq, dtype=float).reshape(-1)
    ctrl = _linear_controller(scenario, m)
    clin = ct.linearize(ctrl, np.zeros(ctrl.nstates), np.zeros(ctrl.ninputs), t=t)
    mismatch = _linearity_error(ctrl, clin, np.random.default_rng(0))
    if mismatch > 1e-6:
        return None, (f"the controller is not linear (relative mismatch {mismatch:.2g} with its "
                      "linearization at the origin)")
    plin = ct.linearize(plant, x_eq, np.zeros(plant.ninputs), t=t)
    if np.any(plin.D):
        return None, "the plant has direct feedthrough; break the loop elsewhere"
    if list(plant.input_labels) != vector("usat", m):
        return None, f"the plant's inputs are {plant.input_labels}, not usat[0..{m - 1}]"
    ylab = list(plant.output_labels)
    # the controller's inputs: plant outputs (feedback) and the rest (yd, set to zero)
    cols = [k for k, s in enumerate(ctrl.input_labels) if s in ylab]
    pick = np.zeros((len(cols), len(ylab)))
    for r, k in enumerate(cols):
        pick[r, ylab.index(ctrl.input_labels[k])] = 1.0
    Ac, Bc, Cc, Dc = clin.A, clin.B[:, cols], clin.C, clin.D[:, cols]
    A, B, C = plin.A, plin.B, pick @ plin.C
    nc = Ac.shape[0]
    # u = Cu X with X = [xp, xc]: u = Dc C xp + Cc xc
    Cu = np.hstack([Dc @ C, Cc])
    Aol = np.block([[A, np.zeros((nx, nc))], [Bc @ C, Ac]])
    per = []
    for k in range(m):
        S = np.eye(m)
        S[k, k] = 0.0
        Acl = Aol + np.vstack([B @ S, np.zeros((nc, m))]) @ Cu
        Bk = np.vstack([B[:, [k]], np.zeros((nc, 1))])
        L = ct.ss(Acl, Bk, -Cu[[k], :], 0.0)
        gm, pm, _, wpc, wgc, _ = ct.stability_margins(L)
        delay = np.deg2rad(pm) / wgc if np.isfinite(pm) and wgc > 0 else float("inf")
        per.append({"gm": float(gm), "pm": float(pm), "wpc": float(wpc), "wgc": float(wgc),
                    "delay": float(delay)})
    worst_pm = min(per, key=lambda r: r["pm"])
    return Margins(gain=min(r["gm"] for r in per), phase=worst_pm["pm"],
                   delay=min(r["delay"] for r in per), crossover=worst_pm["wgc"],
                   per_channel=per), ""


# ---------------------------------------------------------------------------------------
# the searches
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Axis:
    """One robustness axis: a bracket searched by :func:`log_bisect` with `runs` steps."""

    name: str
    lo: float
    hi: float
    runs: int
    unit: str
    meaning: str


#: The axes and their budgets (bisection steps). Noise runs each step on every seed of
#: `noise_seeds` and spread on every corner of `corners` (each stops at the first fail).
AXES = {
    "noise": Axis("noise", 1e-9, 1.0, 8, "", "std of held N(0, std^2) noise on every "
                  "measured state"),
    "lag": Axis("lag", 1e-5, 1.0, 6, "s", "time constant of a first-order actuator lag"),
    "sampling": Axis("sampling", 1e-4, 1e-1, 6, "s", "sample-and-hold period of the "
                     "whole controller"),
    "spread": Axis("spread", 1e-3, 0.9, 6, "", "p: every plant coefficient scaled by "
                   "1 +- p, worst over the corners"),
}

def spread_corners(k: int, count: int = 8, seed: int = 0) -> np.ndarray:
    """`count` sign vectors in {-1, +1}^k: all -1, all +1 and `count` - 2 seeded draws."""
    rng = np.random.default_rng(seed)
    rows = [-np.ones(k), np.ones(k)]
    seen = {tuple(r) for r in rows}
    while len(rows) < min(count, 2**k):
        r = rng.choice([-1.0, 1.0], size=k)
        if tuple(r) not in seen:
            seen.add(tuple(r))
            rows.append(r)
    return np.array(rows)


def plant_factory_of(plant: NonlinearIOSystem) -> Callable[..., NonlinearIOSystem]:
    """``factory(input=..., output=...)``: the same strict-feedback plant with other signal
    names (for the lag and noise blocks), rebuilt from its own f_i and g_i."""
    if not isinstance(plant, StrictFeedbackPlant):
        raise TypeError(f"the scenario's plant {plant.name!r} is a {type(plant).__name__}, not "
                        "a StrictFeedbackPlant: pass plant=, a factory plant(input=..., "
                        "output=..., **coefficients) of it")

    def factory(*, input: str = "usat", output: str = "x") -> NonlinearIOSystem:
        # the parameters by their declared bare names (plant.params holds the keys)
        return strict_feedback_plant(plant.f, plant.g, plant.m, name=plant.name, input=input,
                                     output=output, disturbance=plant.disturbance,
                                     params=plant.values())

    return factory


def _continuous(plant, blocks) -> NonlinearIOSystem:
    """The plant with scenario blocks (noise, lag) wired to it by signal name, as one
    continuous system for a sampled loop: its inputs are what no block writes, its
    outputs every block's and the plant's."""
    if not blocks:
        return plant
    parts = [plant, *blocks]
    produced = {s for b in parts for s in b.output_labels}
    inputs = list(dict.fromkeys(s for b in parts for s in b.input_labels if s not in produced))
    outputs = list(dict.fromkeys(s for b in blocks for s in b.output_labels)) + [
        s for s in plant.output_labels]
    return ct.interconnect(parts, inplist=inputs, inputs=inputs, outlist=outputs,
                           outputs=outputs, name=f"{plant.name}+scenario")


class _Runner:
    """Runs one controller's loops and judges them against the specification."""

    def __init__(self, scenario, spec, T: float, plant_factory, coefficients, noise_dt,
                 compiled, max_wall_time) -> None:
        self.sc, self.spec, self.T = scenario, spec, float(T)
        self.t = np.linspace(0.0, self.T, int(round(100 * self.T)) + 1)
        self.plant_factory, self.coefficients = plant_factory, dict(coefficients)
        self.noise_dt, self.compiled, self.max_wall_time = noise_dt, compiled, max_wall_time
        self.runs = 0
        self.m = scenario.law.noutputs
        self.n = scenario.plant.nstates // self.m

    def loop(self, plant, blocks=()):
        sc = self.sc
        if isinstance(sc.closed_loop, SampledLoop):
            # a sampled controller (the MPC) keeps its discrete part; the scenario blocks
            # join the plant on the continuous side
            return SampledLoop(_continuous(plant, blocks), sc.closed_loop.controller)
        return closed_loop(plant, sc.law, sc.saturation, sc.sigma, reference=sc.reference,
                           blocks=[*sc.blocks, *blocks])

    def judge(self, resp) -> tuple[bool, str]:
        self.runs += 1
        if isinstance(resp, UserFunctionError):
            return False, f"diverged at {resp.time:.3g} s ({resp.function} not finite)"
        ex = getattr(resp, "funnel_exit", None)
        if ex is not None:
            return False, f"funnel exit (step {ex.step}) at {ex.time:.3g} s"
        if not resp.success or resp.time[-1] < self.T * (1 - 1e-9):
            return False, f"run stopped at {resp.time[-1]:.3g} s: {resp.message}"
        ok = bool(self.spec(resp))
        if ok:
            return True, ""
        if hasattr(self.spec, "ratio"):
            r, t1 = self.spec.ratio(resp)
            return False, f"|e| above what the task allows at {t1:.3g} s (ratio {r:.3g})"
        return False, "specification not held"

    def x0(self, loop):
        """The loop's initial state: the scenario's plant state, derivative filters at rest
        on y_d(0) (a loop with other blocks has other states than the scenario's)."""
        n = self.sc.plant.nstates
        return loop_initial_state(loop, self.sc.reference(0.0), np.asarray(self.sc.X0)[:n])

    def simulate(self, loop, compiled):
        try:
            return self._simulate(loop, compiled)
        except UserFunctionError as err:     # the plant blew up: a failed run, not an error
            return err

    def _simulate(self, loop, compiled):
        from ..simulation import simulate

        opts = {"on_exit": "quiet", "max_wall_time": self.max_wall_time}
        if isinstance(loop, SampledLoop):
            return self.simulate_sampled(loop)
        if compiled:
            try:
                return simulate(loop, self.t, self.x0(loop), compiled=True, **opts)
            except NoCompiledForm:          # the numpy path
                pass
        return simulate(loop, self.t, self.x0(loop), compiled=False, **opts)

    def simulate_sampled(self, loop):
        from ..simulation.sampled import simulate_sampled

        n, yd0 = self.sc.plant.nstates, self.sc.reference(0.0)
        return simulate_sampled(
            loop, self.t, loop_initial_state(loop.plant, yd0, np.asarray(self.sc.X0)[:n]),
            on_exit="quiet", method="Radau",
            controller_X0=loop_initial_state(loop.controller, yd0),
            max_wall_time=self.max_wall_time)

    def nominal(self):
        return self.judge(self.simulate(self.sc.closed_loop, self.compiled))

    def noise(self, std: float, seeds: Sequence[int]):
        plant = self.plant_factory(output="xp", **self.coefficients)
        for seed in seeds:
            block = sensor_noise(std, self.n, self.m, dt=self.noise_dt, seed=int(seed))
            ok, why = self.judge(self.simulate(self.loop(plant, [block]), self.compiled))
            if not ok:
                return False, f"seed {seed}: {why}"
        return True, ""

    def lag(self, tau: float):
        # every time constant runs on one compiled loop (an LTI block's matrices are
        # run-time values); the numpy path takes 5-60 s per run here
        plant = self.plant_factory(input="ua", **self.coefficients)
        lag = actuator_lag(tau, self.m, name="robustness_lag")
        return self.judge(self.simulate(self.loop(plant, [lag]), self.compiled))

    def sampling(self, dt: float):
        sc = self.sc
        loop = sampled_loop(self.plant_factory(**self.coefficients), sc.law, sc.saturation,
                            sc.sigma, sc.reference, dt=dt, blocks=sc.blocks)
        return self.judge(self.simulate(loop, False))

    def spread(self, p: float, corners: np.ndarray):
        names = list(self.coefficients)
        for signs in corners:
            coeff = {c: v * (1 + p * s) for c, v, s in
                     zip(names, self.coefficients.values(), signs, strict=True)}
            ok, why = self.judge(self.simulate(self.loop(self.plant_factory(**coeff)),
                                               self.compiled))
            if not ok:
                corner = " ".join(f"{c}{'+' if s > 0 else '-'}" for c, s in
                                  zip(names, signs, strict=True))
                return False, f"corner [{corner}]: {why}"
        return True, ""


# ---------------------------------------------------------------------------------------
# the table
# ---------------------------------------------------------------------------------------

#: Columns of :class:`RobustnessTable`, with their meaning.
COLUMNS = {
    "controller": "scenario name",
    "nominal": "the unperturbed run holds the specification (else how it fails)",
    "noise std": "largest noise std survived / smallest that broke the run",
    "lag tau [ms]": "largest actuator lag time constant survived / smallest that broke it",
    "sample period [ms]": "largest sample-and-hold period survived / smallest that broke it",
    "plant spread [%]": "largest +-p on the plant coefficients survived / smallest that broke",
    "gain margin [dB]": "loop at a time at the plant input, worst channel (linear loops)",
    "phase margin [deg]": "the same",
    "delay margin [ms]": "phase margin / gain crossover frequency",
    "runs": "simulations made",
    "wall [s]": "wall time of this controller's row",
}

_AXIS_COLUMN = {"noise": ("noise std", 1.0), "lag": ("lag tau [ms]", 1e3),
                "sampling": ("sample period [ms]", 1e3), "spread": ("plant spread [%]", 100.0)}


def _margin(v: float) -> str:
    """A margin cell: "inf" for an infinite one (no crossover), else as :func:`cell`."""
    return "inf" if np.isposinf(v) else cell(v)


@dataclass
class RobustnessRow:
    """The robustness of one controller.

    Attributes
    ----------
    controller : str
    nominal : bool
        Whether the unperturbed run holds the specification.
    nominal_why : str
        How it fails, if it does.
    axes : dict of str to Threshold or None
        Per axis of :data:`AXES`; None when not searched (nominal failure or not asked).
    margins : Margins or None
    margins_why : str
        Why there are no margins.
    runs : int
    wall_time : float
    """

    controller: str
    nominal: bool
    nominal_why: str
    axes: dict
    margins: Margins | None
    margins_why: str
    runs: int
    wall_time: float


@dataclass
class RobustnessTable:
    """One row per controller; prints in a terminal, renders in Jupyter, writes CSV.

    Attributes
    ----------
    rows : list of RobustnessRow
    spec : str
        The specification the runs were judged against.
    settings : dict
        Horizon, axes with brackets and budgets, seeds, corners.
    wall_time : float
        Wall time of the whole table (s).
    """

    rows: list[RobustnessRow] = field(default_factory=list)
    spec: str = ""
    settings: dict = field(default_factory=dict)
    wall_time: float = 0.0

    @property
    def columns(self) -> list[str]:
        """Column names."""
        return list(COLUMNS)

    def __getitem__(self, name: str) -> RobustnessRow:
        for row in self.rows:
            if row.controller == name:
                return row
        raise KeyError(f"no controller named {name!r}; rows are "
                       f"{[r.controller for r in self.rows]}")

    def __len__(self) -> int:
        return len(self.rows)

    def _cells(self) -> list[list[str]]:
        out = []
        for r in self.rows:
            c = [r.controller, "holds" if r.nominal else "fails"]
            for axis, (_, scale) in _AXIS_COLUMN.items():
                th = r.axes.get(axis)
                c.append("-" if th is None else th.cell(scale))
            mg = r.margins
            c += ["-", "-", "-"] if mg is None else [
                _margin(mg.gain_db), _margin(mg.phase), _margin(1e3 * mg.delay)]
            c += [cell(r.runs), f"{r.wall_time:.1f}"]
            out.append(c)
        return out

    def notes(self) -> list[str]:
        """Where each controller breaks, and why margins are missing."""
        lines = []
        for r in self.rows:
            if not r.nominal:
                lines.append(f"{r.controller}: fails nominally: {r.nominal_why}")
            for axis, th in r.axes.items():
                if th is not None and th.why:
                    col, scale = _AXIS_COLUMN[axis]
                    lines.append(f"{r.controller}: {col.split(' [')[0]} "
                                 f"{th.breaks * scale:.3g}: {th.why}")
            if r.margins is None and r.margins_why:
                lines.append(f"{r.controller}: no margins: {r.margins_why}")
        return lines

    def __str__(self) -> str:
        head = f"Robustness against {self.spec} (survived / broke)"
        return "\n".join([head, text_table(self.columns, self._cells()), *self.notes()])

    def __repr__(self) -> str:
        return str(self)

    def _repr_html_(self) -> str:
        import html

        notes = "".join(f"<li>{html.escape(s)}</li>" for s in self.notes())
        return (f"<div><b>Robustness against {html.escape(self.spec)}</b> (survived / broke)"
                + html_table(self.columns, self._cells()) + f"<ul>{notes}</ul></div>")

    def records(self) -> list[dict]:
        """The table as flat dicts of raw numbers (what :meth:`to_csv` writes)."""
        out = []
        for r in self.rows:
            d = {"controller": r.controller, "nominal": r.nominal, "nominal_why": r.nominal_why}
            for axis in AXES:
                th = r.axes.get(axis)
                d[f"{axis}_survived"] = None if th is None else th.survived
                d[f"{axis}_breaks"] = None if th is None else th.breaks
                d[f"{axis}_why"] = None if th is None else th.why
            mg = r.margins
            d.update({"gain_margin": None if mg is None else mg.gain,
                      "phase_margin_deg": None if mg is None else mg.phase,
                      "delay_margin_s": None if mg is None else mg.delay,
                      "margins_why": r.margins_why, "runs": r.runs, "wall_time": r.wall_time})
            out.append(d)
        return out

    def to_csv(self, path=None) -> str:
        """Write the table as CSV (raw numbers, SI units) to `path` and return the text."""
        recs = self.records()
        return csv_text(list(recs[0]) if recs else ["controller"], recs, path)


def robustness(
    scenarios: Mapping[str, object], *, spec: Specification | Callable[[object], bool],
    T: float | None = None, axes: Sequence[str] | Mapping = tuple(AXES),
    noise_seeds: Sequence[int] = (0, 1), noise_dt: float = 0.01, corners: int = 8,
    plant: Callable[..., NonlinearIOSystem] | None = None,
    coefficients: Mapping[str, float] | None = None, compiled: bool = True,
    max_wall_time: float | None = 300.0, margins: bool = True, progress: bool = False,
) -> RobustnessTable:
    """The largest noise, lag, sample period and plant spread each controller survives.

    For each scenario the unperturbed run is checked first; a controller
    that fails it is not searched (every perturbation would be judged
    against a specification it already misses). Otherwise each axis of
    :data:`AXES` is bisected in log value with its fixed budget of steps
    (:func:`log_bisect`): sensor noise (every seed of `noise_seeds` at each
    step), actuator lag (every time constant on the one compiled loop of its
    structure), sample-and-hold
    (:func:`~bmppc_control.simulate_sampled`) and plant spread (every corner
    at each step). A run survives when it reaches `T` with no funnel exit or
    solver failure and ``spec(resp)`` holds. Margins (:func:`loop_margins`)
    are given for linear controllers.

    Parameters
    ----------
    scenarios : mapping of str to Scenario
        The controllers, e.g. ``{n: paper_example(n) for n in CONTROLLERS}``.
        Each loop is rebuilt around perturbed plants with
        ``closed_loop(plant, law, saturation, sigma, reference=..., blocks=[*blocks, ...])``.
    spec : Specification or callable
        The task (a :class:`~bmppc_control.Specification`, for Section V
        ``PAPER_SPEC``), or any ``spec(resp) -> bool`` on a completed run.
    T : float, optional
        Horizon (s; default ``spec.T``); outputs on a grid of 100 points per second.
    axes : sequence of str or mapping of str to Axis, optional
        Which axes to search (names of :data:`AXES`; default all but
        "spread", which needs `plant` and `coefficients`), or axes with
        other brackets and budgets.
    noise_seeds : sequence of int, optional
        Seeds of the noise; a step passes only if every seed passes.
    noise_dt : float, optional
        Hold period of the noise samples (s).
    corners : int, optional
        Number of spread corners (:func:`spread_corners`: all -, all + and
        seeded draws).
    plant : callable, optional
        The scenarios' plant factory, ``plant(input=..., output=..., **coefficients)``,
        e.g. :func:`~bmppc_control.paper_plant` (default: each scenario's own
        :class:`~bmppc_control.StrictFeedbackPlant`, rebuilt from its f_i and g_i;
        the spread axis then needs `plant` and is skipped).
    coefficients : mapping, optional
        The factory's nominal coefficients, each spread by +-p (required with
        `plant` for the spread axis), e.g.
        :data:`~bmppc_control.paper.studies.NOMINAL`.
    compiled : bool, optional
        Use the compiled path where the loop compiles (default True).
    max_wall_time : float, optional
        Cap of one run's wall time (s); a run that hits it counts as failed.
    margins : bool, optional
        Compute :func:`loop_margins` (default True).
    progress : bool, optional
        Print one line per finished axis.

    Returns
    -------
    RobustnessTable

    Examples
    --------
    >>> from bmppc_control import ExponentialPerformance, Specification, paper_example
    >>> from bmppc_control.analysis.robustness import robustness
    >>> spec = Specification(ExponentialPerformance(2.01, 0.01, 1.0), band=0.01, T=1.0)
    >>> table = robustness({"pid": paper_example("pid")}, spec=spec, axes=())
    >>> table["pid"].nominal, round(table["pid"].margins.phase) > 0
    (True, True)
    """
    if not isinstance(scenarios, Mapping) or not scenarios:
        raise TypeError("scenarios must be a non-empty mapping of name to Scenario, e.g. "
                        "{name: paper_example(name) for name in CONTROLLERS}")
    for name, sc in scenarios.items():
        missing = [a for a in ("plant", "law", "saturation", "sigma", "reference",
                               "closed_loop", "X0") if not hasattr(sc, a)]
        if missing:
            raise TypeError(f"scenarios[{name!r}] must be a Scenario (paper_example(...) or "
                            f"one built alike); it has no {missing}")
    if not callable(spec):
        raise TypeError(f"spec must be a callable spec(resp) -> bool, got {type(spec).__name__}")
    if T is None:
        T = getattr(spec, "T", None)
    if T is None or not (np.isscalar(T) and np.isfinite(T) and T > 0):
        raise ValueError(f"T must be a horizon > 0 (s), got {T!r} (it defaults to spec.T)")
    if isinstance(axes, Mapping):
        chosen = dict(axes)
    else:
        unknown = [a for a in axes if a not in AXES]
        if unknown:
            raise ValueError(f"unknown axes {unknown}; available: {list(AXES)}")
        chosen = {a: AXES[a] for a in axes}
    bad = [a for a in chosen if a not in AXES or not isinstance(chosen[a], Axis)]
    if bad:
        raise ValueError(f"axes {bad}: give names of {list(AXES)} mapped to Axis objects")
    seeds = [int(s) for s in noise_seeds]
    if not seeds:
        raise ValueError("noise_seeds must hold at least one seed")
    if plant is not None and not callable(plant):
        raise TypeError(f"plant must be a factory plant(input=..., output=..., "
                        f"**coefficients), got {type(plant).__name__}")
    coefficients = dict(coefficients or {})
    if "spread" in chosen and (plant is None or not coefficients):
        raise ValueError("the spread axis needs plant= (a factory of the scenarios' plant) and "
                         "coefficients= (its nominal coefficients, e.g. paper_plant and "
                         "bmppc_control.paper.studies.NOMINAL); or leave 'spread' out of axes")
    signs = spread_corners(len(coefficients), corners) if coefficients else np.zeros((0, 0))
    table = RobustnessTable(spec=str(spec), settings={
        "T": float(T), "axes": chosen, "noise_seeds": seeds, "noise_dt": noise_dt,
        "corners": signs, "coefficients": coefficients})
    start = time.perf_counter()
    for name, sc in scenarios.items():
        t0 = time.perf_counter()
        factory = plant if plant is not None else plant_factory_of(sc.plant)
        run = _Runner(sc, spec, T, factory, coefficients, noise_dt, compiled, max_wall_time)
        ok, why = run.nominal()
        found = dict.fromkeys(chosen)
        if ok:
            tests = {"noise": partial(run.noise, seeds=seeds), "lag": run.lag,
                     "sampling": run.sampling, "spread": partial(run.spread, corners=signs)}
            for axis, ax in chosen.items():
                if axis == "sampling" and isinstance(sc.closed_loop, SampledLoop):
                    continue          # a sampled controller's period is part of its design
                found[axis] = log_bisect(tests[axis], ax.lo, ax.hi, ax.runs)
                if progress:
                    print(f"{name}: {axis} {found[axis].cell()} "
                          f"({time.perf_counter() - t0:.1f} s)", flush=True)
        mg, mwhy = loop_margins(sc) if margins else (None, "not asked")
        table.rows.append(RobustnessRow(name, ok, why, found, mg, mwhy, run.runs,
                                        time.perf_counter() - t0))
    table.wall_time = time.perf_counter() - start
    return table


__all__ = [
    "AXES", "Axis", "COLUMNS", "log_bisect", "loop_margins", "Margins", "plant_factory_of",
    "robustness", "RobustnessRow", "RobustnessTable", "spread_corners", "Threshold",
]
