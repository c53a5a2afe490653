"""Remark 8's parameter selection procedure as a helper, verified by simulation.

:func:`tune` walks the five steps of Remark 8 in order and simulates every
candidate: the nominal loop (which must hold every funnel and keep the output
band before the faults below the target) and any fault scenarios the user
passes. It returns the parameters and a record of every trial.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from control import NonlinearIOSystem
from numpy.typing import ArrayLike

from ._validation import positive_scalar
from .analysis import feasible_rho0
from .closed_loop import closed_loop
from .law import PPCLaw, ppc_law
from .modification import SigmaGenerator, sigma_generator
from .performance import ExponentialPerformance
from .plants import StrictFeedbackPlant
from .saturation import Saturation
from .simulation import simulate

#: ``check(law, sat, sigma) -> closed loop``: a fault scenario to ride through.
Check = Callable[[PPCLaw, NonlinearIOSystem, SigmaGenerator], NonlinearIOSystem]


@dataclass
class Trial:
    """One candidate of :func:`tune` and what its simulations showed.

    Attributes
    ----------
    step : str
        The step of Remark 8 that proposed it.
    params : dict
        ``k``, ``c``, ``rho_inf`` (lists per step), ``rate``, ``beta``,
        ``mu``, ``gamma``, ``uhat``.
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
    params: dict
    outcomes: dict = field(default_factory=dict)
    band: float | None = None
    passed: bool = False
    wall_time: float = 0.0


@dataclass
class TuneResult:
    """Parameters chosen by :func:`tune`, with every trial.

    Attributes
    ----------
    met : bool
        True when a candidate passed every scenario and the band target.
    params : dict
        The last passing candidate's parameters (or the last tried one).
    trials : list of Trial
    band_target : float
    m : int
    """

    met: bool
    params: dict
    trials: list
    band_target: float
    m: int

    def rho(self) -> list[ExponentialPerformance]:
        """The performance functions rho_i(t)."""
        p = self.params
        return [ExponentialPerformance(r0, ri, p["rate"])
                for r0, ri in zip(p["rho0"], p["rho_inf"], strict=True)]

    def law(self, name: str = "ppc") -> PPCLaw:
        """The PPC law with the chosen k, c, mu and rho."""
        p = self.params
        return ppc_law(k=p["k"], c=p["c"], mu=p["mu"], rho=self.rho(), m=self.m, name=name)

    def sigma_generator(self, name: str = "sigma") -> SigmaGenerator:
        """The sigma-generator with the chosen beta, mu, gamma, uhat."""
        p = self.params
        return sigma_generator(self.m, beta=p["beta"], mu=p["mu"], gamma=p["gamma"],
                               uhat=p["uhat"], name=name)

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
    for label, ladder in (("rho_n_factors", rho_n_factors), ("c_n_values", c_n_values),
                          ("k_n_values", k_n_values), ("enhancement", enhancement)):
        arr = np.asarray(ladder, dtype=float)
        if arr.ndim != 1 or arr.size == 0 or np.any(~np.isfinite(arr)) or np.any(arr <= 0):
            raise ValueError(f"{label} must be a non-empty sequence of numbers > 0")
    if np.any(np.asarray(enhancement) >= 1):
        raise ValueError("enhancement fractions must be < 1 (condition (c1) is strict)")
    n, m = plant.n, plant.m
    x0 = np.asarray(X0, dtype=float).reshape(-1)
    yd0 = np.asarray(reference(0.0), dtype=float)
    uhat = 2.0 * float(np.sum(sat.level(0.0)))
    grid = np.linspace(0.0, T, int(100 * T) + 1)
    trials: list[Trial] = []

    def candidate(kn, rho_n, cn, gamma):
        kk = [float(k)] * (n - 1) + [float(kn)]
        rho_inf = [rho1_inf] + [10 * rho1_inf] * (n - 2) + [rho_n] if n > 1 else [rho1_inf]
        cc = [float(c1)] * (n - 1) + [float(cn)] if n > 1 else [float(c1)]
        rho0 = feasible_rho0(x0, yd0, kk, np.array(rho_inf)[:, None] * np.ones(m))
        r0 = float(np.max(rho0[0]))
        rate = float(np.log((r0 - rho1_inf) / (0.1 * rho1_inf)) / t0) if r0 > 1.1 * rho1_inf \
            else 1.0
        return {"k": kk, "c": cc, "rho_inf": rho_inf, "rho0": [float(np.max(r)) for r in rho0],
                "rate": rate, "beta": float(beta), "mu": float(mu), "gamma": float(gamma),
                "uhat": uhat}

    def evaluate(step, p) -> Trial:
        tr = Trial(step, p)
        start = _time.perf_counter()
        res = TuneResult(False, p, [], band, m)
        try:
            law, gen = res.law(), res.sigma_generator()
            loops = {"nominal": lambda: closed_loop(plant, law, sat, gen, reference=reference)}
            loops.update({name: (lambda chk=chk: chk(law, sat, gen))
                          for name, chk in checks.items()})
        except ValueError as exc:                      # e.g. (c1) violated
            tr.outcomes["build"] = str(exc)
            trials.append(tr)
            return tr
        ok = True
        for name, make in loops.items():
            try:
                resp = simulate(make(), grid, x0, on_exit="quiet", max_wall_time=max_wall_time)
            except ValueError as exc:
                tr.outcomes[name], ok = f"not run: {exc}", False
                break
            if resp.funnel_exit is not None:
                ex = resp.funnel_exit
                tr.outcomes[name] = f"exit t={ex.time:.3f} s step {ex.step}"
                ok = False
                break
            if not resp.success:
                tr.outcomes[name], ok = resp.message, False
                break
            tr.outcomes[name] = "holds"
            if name == "nominal":
                lab = resp.output_labels
                e = np.vstack([resp.outputs[lab.index(f"e[{j}]")] for j in range(m)])
                w = (resp.t >= t0) & (resp.t <= t1)
                tr.band = float(np.max(np.abs(e[:, w])))
                if tr.band >= band:
                    tr.outcomes[name] = f"holds, band {tr.band:.4g} >= {band:.4g}"
                    ok = False
                    break
        tr.passed = ok
        tr.wall_time = _time.perf_counter() - start
        trials.append(tr)
        return tr

    best = None
    for kn in (k_n_values if n > 1 else [k]):
        for f in rho_n_factors if n > 1 else [1.0]:
            for cn in c_n_values if n > 1 else [c1]:
                tr = evaluate("4: rho_n, c_n" if n > 1 else "2: c_1, beta",
                              candidate(kn, f * rho1_inf, cn, 0.0))
                if tr.passed:
                    best = tr
                    break
            if best:
                break
        if best:
            break
    if best is None:
        return TuneResult(False, trials[-1].params, trials, band, m)
    p = best.params
    bound = min(p["beta"] * ri / ci for ri, ci in zip(p["rho_inf"], p["c"], strict=True))
    for frac in enhancement:
        gamma = frac * bound * p["mu"] / p["uhat"]
        tr = evaluate(f"5: gamma uhat/mu = {frac:g} of its bound",
                      {**p, "gamma": float(gamma)})
        if not tr.passed:
            break
        best = tr
    return TuneResult(True, best.params, trials, band, m)
