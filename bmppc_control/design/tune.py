"""Remark 8's parameter selection procedure as a helper, verified by simulation.

:func:`tune` walks the five steps of Remark 8 in order and simulates every
candidate: the nominal loop (which must hold every funnel and keep the output
band before the faults below the target) and any fault scenarios the user
passes. It returns the parameters and a record of every trial.
"""

from __future__ import annotations

import dataclasses
import time as _time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from control import NonlinearIOSystem
from numpy.typing import ArrayLike

from .._validation import positive_scalar
from ..analysis.reports import output_band
from ..blocks.conditions import feasible_rho0
from ..blocks.law import PPCLaw, ppc_law
from ..blocks.modification import SigmaGenerator, sigma_generator
from ..blocks.performance import ExponentialPerformance
from ..blocks.plants import StrictFeedbackPlant
from ..blocks.saturation import Saturation
from ..blocks.wiring import closed_loop
from ..simulation import simulate

#: ``check(law, sat, sigma) -> closed loop``: a fault scenario to ride through.
Check = Callable[[PPCLaw, NonlinearIOSystem, SigmaGenerator], NonlinearIOSystem]


@dataclass(frozen=True)
class Design:
    """A BM-PPC parameter set: the record :func:`tune` proposes, checks and returns.

    It builds the law and the sigma-generator it describes, so a tuned
    design, a published one (:data:`~bmppc_control.paper.studies.TUNED_PAPER`)
    and a test's blocks come from the same numbers the same way.

    Attributes
    ----------
    k : tuple of float
        Per step i: the gain k_i.
    c, rho_inf, rho0 : tuple
        Per step i: c_{i,j}, rho_{i,j,inf} and rho_{i,j}(0), each a float (equal over
        j) or a tuple of m floats (one per channel, as :func:`ppc_design` gives them).
    rate : float or tuple of float
        The decay rate l_i of rho_i(t), eq. (19): one for every step, or one per step.
    beta, mu, gamma, uhat : float
        The sigma-generator's constants, eq. (8).
    m : int
        Channels.
    """

    k: tuple
    c: tuple
    rho_inf: tuple
    rho0: tuple
    rate: float
    beta: float
    mu: float
    gamma: float
    uhat: float
    m: int

    @classmethod
    def from_params(cls, params: Mapping, m: int) -> Design:
        """The design of a ``params`` dict (as :attr:`params` gives it)."""
        rate = params["rate"]
        return cls(k=tuple(float(v) for v in params["k"]),
                   **{key: tuple(_entry(v) for v in params[key])
                      for key in ("c", "rho_inf", "rho0")},
                   rate=float(rate) if np.ndim(rate) == 0 else tuple(float(v) for v in rate),
                   **{key: float(params[key]) for key in ("beta", "mu", "gamma", "uhat")},
                   m=int(m))

    @property
    def params(self) -> dict:
        """The parameters as a dict of lists and floats (``k``, ``c``, ``rho_inf``,
        ``rho0``, ``rate``, ``beta``, ``mu``, ``gamma``, ``uhat``)."""
        def listed(v):
            return list(v) if isinstance(v, tuple) else v

        return {"k": list(self.k), "c": [listed(v) for v in self.c],
                "rho_inf": [listed(v) for v in self.rho_inf],
                "rho0": [listed(v) for v in self.rho0], "rate": listed(self.rate),
                "beta": self.beta, "mu": self.mu, "gamma": self.gamma, "uhat": self.uhat}

    def replace(self, **changes) -> Design:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def rates(self) -> tuple:
        """The decay rate l_i of each step's rho_i(t)."""
        return self.rate if isinstance(self.rate, tuple) else (self.rate,) * len(self.k)

    def rho(self) -> list[ExponentialPerformance]:
        """The performance functions rho_i(t), eq. (19)."""
        return [ExponentialPerformance(r0, ri, li)
                for r0, ri, li in zip(self.rho0, self.rho_inf, self.rates(), strict=True)]

    def law(self, name: str = "ppc") -> PPCLaw:
        """The PPC law with this k, c, mu and rho."""
        c = np.array([np.broadcast_to(ci, (self.m,)) for ci in self.c], dtype=float)
        return ppc_law(k=list(self.k), c=c, mu=self.mu, rho=self.rho(), m=self.m, name=name)

    def sigma_generator(self, name: str = "sigma") -> SigmaGenerator:
        """The sigma-generator with this beta, mu, gamma, uhat."""
        return sigma_generator(self.m, beta=self.beta, mu=self.mu, gamma=self.gamma,
                               uhat=self.uhat, name=name)

    def enhancement_bound(self) -> float:
        """min_i beta rho_{i,inf} / c_i: gamma uhat / mu must stay below it, (c1)."""
        return float(min(np.min(self.beta * np.asarray(ri, float) / np.asarray(ci, float))
                         for ri, ci in zip(self.rho_inf, self.c, strict=True)))


@dataclass
class Trial:
    """One candidate of :func:`tune` and what its simulations showed.

    Attributes
    ----------
    step : str
        The step of Remark 8 that proposed it.
    design : Design
        The candidate (``params`` gives it as a dict).
    outcomes : dict
        Per simulated scenario ("nominal" first): "holds", the exit, or the
        reason it could not run. Scenarios after the first failure are skipped.
    band : float or None
        max ``|e_j|`` of the nominal run on the band window.
    passed : bool
        Every scenario held and the band met the target.
    wall_time : float
        Seconds spent on this trial.
    """

    step: str
    design: Design
    outcomes: dict = field(default_factory=dict)
    band: float | None = None
    passed: bool = False
    wall_time: float = 0.0

    @property
    def params(self) -> dict:
        """The candidate's parameters (:attr:`Design.params`)."""
        return self.design.params


@dataclass
class TuneResult:
    """Parameters chosen by :func:`tune`, with every trial.

    Attributes
    ----------
    met : bool
        True when a candidate passed every scenario and the band target.
    design : Design
        The last passing candidate (or the last tried one); ``params`` gives it
        as a dict, and :meth:`law` and :meth:`sigma_generator` build its blocks.
    trials : list of Trial
    band_target : float
    """

    met: bool
    design: Design
    trials: list
    band_target: float

    @property
    def params(self) -> dict:
        """The chosen parameters (:attr:`Design.params`)."""
        return self.design.params

    @property
    def m(self) -> int:
        """Channels."""
        return self.design.m

    def rho(self) -> list[ExponentialPerformance]:
        """The performance functions rho_i(t)."""
        return self.design.rho()

    def law(self, name: str = "ppc") -> PPCLaw:
        """The PPC law with the chosen k, c, mu and rho."""
        return self.design.law(name)

    def sigma_generator(self, name: str = "sigma") -> SigmaGenerator:
        """The sigma-generator with the chosen beta, mu, gamma, uhat."""
        return self.design.sigma_generator(name)

    def __str__(self) -> str:
        head = "met" if self.met else "NOT met"
        lines = [f"tune: goal {head}; band target {self.band_target:.4g}; "
                 f"{len(self.trials)} trials"]
        for k, tr in enumerate(self.trials):
            p = tr.params
            band = "-" if tr.band is None else f"{tr.band:.4g}"
            outs = "; ".join(f"{n}: {o}" for n, o in tr.outcomes.items())
            lines.append(
                f"  {k:2d} [{tr.step}] k={_short(p['k'])} c={_short(p['c'])} "
                f"rho_inf={_short(p['rho_inf'])} gamma={p['gamma']:.4g} -> "
                f"{'PASS' if tr.passed else 'fail'} (band {band}; {outs})")
        return "\n".join(lines)


def _entry(v):
    """A per-step entry of :class:`Design`: a float, or a tuple of per-channel floats."""
    return float(v) if np.ndim(v) == 0 else tuple(float(x) for x in np.ravel(v))


def _short(v) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in np.ravel(v)) + "]"


def tune(
    plant: StrictFeedbackPlant, X0: ArrayLike, reference: Callable[[float], np.ndarray],
    sat: Saturation, rho1_inf: float, *, checks: Mapping[str, Check] | None = None,
    T: float = 20.0, band_window: tuple[float, float] = (4.0, 5.0),
    band: float | None = None, c1: float = 0.8, beta: float = 10.0, mu: float = 4.1,
    k: float = 1.0, rho_n_factors: Sequence[float] = (10, 20, 50, 100),
    c_n_values: Sequence[float] = (1, 2, 5, 10, 20), k_n_values: Sequence[float] = (1, 3, 10),
    enhancement: Sequence[float] = (0.25, 0.5, 0.75, 0.9), max_wall_time: float = 120.0,
) -> TuneResult:
    """Pick BM-PPC parameters by Remark 8's procedure, verifying each by simulation.

    The steps, in Remark 8's order (values not named by the paper are ours):

    1. gamma uhat / mu = 0, so (c1) holds.
    2. rho_{1,inf} is given; c_1 and beta are taken as given (`c1`, `beta`).
       All rho_i(t) decay at the rate that brings rho_1 to 1.1 rho_{1,inf}
       at the start of `band_window`; rho_{i,j}(0) come from
       :func:`~bmppc_control.feasible_rho0` (``|xi(0)|`` <= 0.5).
    3. Intermediate steps 2..n-1 get c_i = c_1 and rho_{i,inf} =
       10 rho_{1,inf}, so beta rho_{i,inf} / c_i >= beta rho_{1,inf} / c_1.
    4. rho_{n,inf} = f rho_{1,inf} for f in `rho_n_factors`, and for each,
       c_n increased through `c_n_values` until every scenario holds
       (the spirit of (c2), which involves unknown constants). If none
       does, the last gain k_n is raised through `k_n_values` (not part of
       Remark 8) and step 4 is repeated.
    5. gamma uhat / mu raised through the fractions `enhancement` of its
       bound min_i beta rho_{i,inf} / c_i ((c1)), with uhat = 2 sum(ubar)
       so that the enhancement term is always active, keeping the largest
       fraction that still passes.

    A candidate passes when the nominal loop and every scenario in
    `checks` hold all funnels over [0, T] and the nominal output band
    max ``|e_j|`` over `band_window` is below `band`.

    Parameters
    ----------
    plant : StrictFeedbackPlant
        Used only to simulate the nominal loop (the law never reads it).
    X0 : array_like
        Plant initial state.
    reference : callable
        ``yd(t) -> (m,)``.
    sat : Saturation
        The nominal saturation.
    rho1_inf : float
        Desired steady-state accuracy rho_{1,inf}.
    checks : mapping of str to callable, optional
        Fault scenarios: ``check(law, sat, sigma) -> closed loop`` built
        with the candidate's blocks (see ``docs/scenarios.md``).
    T : float, optional
        Simulated horizon (s) of every run.
    band_window : (float, float), optional
        Window (s) where the nominal output band is measured.
    band : float, optional
        Band target (default `rho1_inf`).
    c1, beta, mu, k : float, optional
        c_{1,j}, beta, mu (a scale only: eta sigma does not depend on it)
        and the gains k_1..k_{n-1}.
    rho_n_factors, c_n_values, k_n_values, enhancement : sequence of float
        The ladders of steps 4 and 5.
    max_wall_time : float, optional
        Wall-time budget (s) of each simulation.

    Returns
    -------
    TuneResult
        ``met`` says whether the goal was reached; ``trials`` shows all.

    Raises
    ------
    TypeError, ValueError
        For a plant that is not a :func:`strict_feedback_plant`, a bad
        `rho1_inf`, window, ladder or check.
    """
    rho1_inf, band, T, window, checks = _checked(plant, sat, rho1_inf, band, T, band_window,
                                                 checks, rho_n_factors, c_n_values, k_n_values,
                                                 enhancement)
    x0 = np.asarray(X0, dtype=float).reshape(-1)
    spec = _Spec(plant.n, plant.m, x0, np.asarray(reference(0.0), dtype=float), rho1_inf,
                 float(k), float(c1), float(beta), float(mu),
                 2.0 * float(np.sum(sat.level(0.0))), window[0])
    goal = _Goal(plant, x0, reference, sat, checks, np.linspace(0.0, T, int(100 * T) + 1),
                 window, band, max_wall_time)
    # steps 1-4: the first candidate of the ladders that passes
    step = "4: rho_n, c_n" if spec.n > 1 else "2: c_1, beta"
    trials: list[Trial] = []
    for design in spec.step4(rho_n_factors, c_n_values, k_n_values):
        trials.append(goal.verify(step, design))
        if trials[-1].passed:
            break
    else:
        return TuneResult(False, trials[-1].design, trials, band)
    # step 5: the largest enhancement fraction that still passes
    best = trials[-1]
    bound, d = best.design.enhancement_bound(), best.design
    for frac in enhancement:
        trials.append(goal.verify(f"5: gamma uhat/mu = {frac:g} of its bound",
                                  d.replace(gamma=float(frac * bound * d.mu / d.uhat))))
        if not trials[-1].passed:
            break
        best = trials[-1]
    return TuneResult(True, best.design, trials, band)


def _checked(plant, sat, rho1_inf, band, T, band_window, checks, *ladders):
    """tune's arguments checked: ``(rho1_inf, band, T, window, checks)``."""
    if not isinstance(plant, StrictFeedbackPlant):
        raise TypeError("plant must come from strict_feedback_plant (tune reads its n and m)")
    if not isinstance(sat, Saturation):
        raise TypeError("sat must come from saturation(...) (uhat is derived from its level)")
    rho1_inf = positive_scalar(rho1_inf, "rho1_inf")
    band = rho1_inf if band is None else positive_scalar(band, "band")
    T = positive_scalar(T, "T")
    t0, t1 = (float(v) for v in band_window)
    if not 0 < t0 < t1 <= T:
        raise ValueError(f"band_window must satisfy 0 < start < end <= T, got {band_window}")
    checks = dict(checks or {})
    for name, chk in checks.items():
        if not callable(chk):
            raise TypeError(f"checks[{name!r}] must be callable check(law, sat, sigma)")
    for label, ladder in zip(("rho_n_factors", "c_n_values", "k_n_values", "enhancement"),
                             ladders, strict=True):
        arr = np.asarray(ladder, dtype=float)
        if arr.ndim != 1 or arr.size == 0 or np.any(~np.isfinite(arr)) or np.any(arr <= 0):
            raise ValueError(f"{label} must be a non-empty sequence of numbers > 0")
    if np.any(np.asarray(ladders[-1]) >= 1):
        raise ValueError("enhancement fractions must be < 1 (condition (c1) is strict)")
    return rho1_inf, band, T, (t0, t1), checks


@dataclass(frozen=True)
class _Spec:
    """What Remark 8's steps 2-4 fix before the ladders: the candidates' common part."""

    n: int
    m: int
    x0: np.ndarray
    yd0: np.ndarray
    rho1_inf: float
    k: float
    c1: float
    beta: float
    mu: float
    uhat: float
    t0: float

    def design(self, kn: float, rho_n: float, cn: float) -> Design:
        """Steps 2-3 with the last step's k_n, rho_{n,inf} and c_n: intermediate steps
        get c_1 and 10 rho_{1,inf}; rho_i(0) from feasible_rho0 (|xi(0)| <= 0.5), and
        the rate that brings rho_1 to 1.1 rho_{1,inf} at t0."""
        n, r1 = self.n, self.rho1_inf
        kk = [self.k] * (n - 1) + [float(kn)]
        rho_inf = [r1] + [10 * r1] * (n - 2) + [rho_n] if n > 1 else [r1]
        cc = [self.c1] * (n - 1) + [float(cn)] if n > 1 else [self.c1]
        rho0 = feasible_rho0(self.x0, self.yd0, kk, np.array(rho_inf)[:, None] * np.ones(self.m))
        r0 = float(np.max(rho0[0]))
        rate = float(np.log((r0 - r1) / (0.1 * r1)) / self.t0) if r0 > 1.1 * r1 else 1.0
        return Design(tuple(kk), tuple(cc), tuple(float(v) for v in rho_inf),
                      tuple(float(np.max(r)) for r in rho0), rate, self.beta, self.mu, 0.0,
                      self.uhat, self.m)

    def step4(self, rho_n_factors, c_n_values, k_n_values) -> Iterator[Design]:
        """Step 4's candidates in order: c_n up its ladder for each rho_{n,inf}, then the
        next gain k_n (step 1: gamma = 0 throughout)."""
        if self.n == 1:
            yield self.design(self.k, self.rho1_inf, self.c1)
            return
        for kn in k_n_values:
            for f in rho_n_factors:
                for cn in c_n_values:
                    yield self.design(kn, f * self.rho1_inf, cn)


@dataclass(frozen=True)
class _Goal:
    """What every candidate is verified against: the nominal loop and the checks."""

    plant: StrictFeedbackPlant
    x0: np.ndarray
    reference: Callable
    sat: Saturation
    checks: dict
    grid: np.ndarray
    window: tuple
    band: float
    max_wall_time: float

    def verify(self, step: str, design: Design) -> Trial:
        """Simulate `design` on the nominal loop, then each check, up to the first
        failure; the nominal run's band over the window must stay below the target."""
        tr = Trial(step, design)
        start = _time.perf_counter()
        try:
            law, gen = design.law(), design.sigma_generator()
        except ValueError as exc:                      # e.g. (c1) violated
            tr.outcomes["build"] = str(exc)
            return tr
        loops = {"nominal": lambda: closed_loop(self.plant, law, self.sat, gen,
                                                reference=self.reference)}
        loops.update({name: (lambda chk=chk: chk(law, self.sat, gen))
                      for name, chk in self.checks.items()})
        tr.passed = all(self._holds(tr, name, make) for name, make in loops.items())
        tr.wall_time = _time.perf_counter() - start
        return tr

    def _holds(self, tr: Trial, name: str, make) -> bool:
        """Run one scenario of `tr`, record its outcome, and say whether it passed."""
        try:
            resp = simulate(make(), self.grid, self.x0, on_exit="quiet",
                            max_wall_time=self.max_wall_time)
        except ValueError as exc:
            tr.outcomes[name] = f"not run: {exc}"
            return False
        if resp.funnel_exit is not None:
            ex = resp.funnel_exit
            tr.outcomes[name] = f"exit t={ex.time:.3f} s step {ex.step}"
            return False
        if not resp.success:
            tr.outcomes[name] = resp.message
            return False
        tr.outcomes[name] = "holds"
        if name == "nominal":
            tr.band = output_band(resp, tr.design.m, self.window)
            if tr.band >= self.band:
                tr.outcomes[name] = f"holds, band {tr.band:.4g} >= {self.band:.4g}"
                return False
        return True


__all__ = [
    "Check", "Design", "Trial", "tune", "TuneResult",
]
