"""A BM-PPC design for a given plant, reference and actuator, with its floor and feasibility.

:func:`ppc_design` reads the plant's model at design time (a linearization,
the ideal input along the reference, simulations); the law it returns needs
none of it. The procedure rests on the small-signal picture of the law
(13)-(18): near xi = 0, alpha_i = -k_i T(xi_i) ~ -G_i (x_i - alpha_{i-1}) with
G_i = 2 k_i / (rho_i + eta_i sigma), so u ~ -sum_i K_i (x_i - delta_{i1} y_d)
with K_i = G_i G_{i+1} ... G_n (per channel). The law has no reference
feed-forward, so a non-zero tracking error is the price of following y_d:
the *floor*. The steps:

1. the ideal input u_d, by inverting the strict-feedback chain (1) along y_d
   (:func:`ideal_input`): its peak against ubar says whether tracking is
   possible at all;
2. positive small-signal gains K on the linearization, chosen for the
   smallest predicted late tracking error under a decay margin that must
   survive what the law does to its gains: the saturation (a loop gain in
   (0, 1]), a wide early funnel (a low K_1 at the start), the log map's boost
   at the funnels' design ``|xi|`` and the variation of sigma around its
   steady state;
3. the small-signal law simulated on the plant's model with the saturation
   in the loop: its late band is the floor, its inner errors size the funnels;
4. the funnels: inner ones constant, a few times the inner errors
   (``|xi| ~ xi_inner``); the outer one an exponential, eq. (19), around the
   simulated ``|e|`` (``|xi_1| ~ xi_outer`` late); k_i from G_i and the funnel
   widths; c_i proportional to beta rho_{i,inf} / ubar; gamma a fraction of
   its (c1) bound; then the actual law is simulated and its funnels are
   adjusted where its ``|xi|`` differ from the design's;
5. the verification: the actual loop over a horizon longer than T.
"""

from __future__ import annotations

import sys
import time as _time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from math import comb

import control as ct
import numpy as np
from control import NonlinearIOSystem
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp
from scipy.optimize import differential_evolution, minimize
from scipy.signal import lfilter, savgol_filter

from .._display import cell, html_table, text_table
from .._validation import finite_array, positive_scalar
from .._warnings import BMPPCWarning
from ..analysis.reports import constraint_report, vector_signal
from ..blocks.faults import sensor_noise
from ..blocks.law import PPCLaw
from ..blocks.mappings import LOG
from ..blocks.modification import SigmaGenerator
from ..blocks.plants import StrictFeedbackPlant, strict_feedback_plant
from ..blocks.reference import check_reference
from ..blocks.saturation import Saturation, saturate
from ..blocks.wiring import closed_loop
from ..simulation import SimulationResponse, simulate
from .tune import Design


class DesignWarning(BMPPCWarning):
    """:func:`ppc_design` was asked for what the plant cannot give (a saturation below
    the input exact tracking needs, a funnel below the tracking floor); it returns the
    best design that holds its funnels, and says so."""


def log_boost(xi: float) -> float:
    """The describing-function gain of the log map T of (13) at amplitude ``|xi|``, over
    its small-signal slope 2: (1 / (2 pi xi)) int_0^{2 pi} T(xi sin th) sin th dth.

    It says how much the law's gain on a sinusoid of that amplitude exceeds its
    small-signal value 2 k / (rho + eta sigma).

    Examples
    --------
    >>> from bmppc_control.design.ppc_design import log_boost
    >>> round(log_boost(1e-6), 6), round(log_boost(0.6), 3)
    (1.0, 1.111)
    """
    xi = float(xi)
    if not 0 <= xi < 1:
        raise ValueError(f"xi must be in [0, 1), got {xi}")
    if xi < 1e-8:
        return 1.0
    th = (np.arange(2048) + 0.5) * (2.0 * np.pi / 2048)
    s = np.sin(th)
    return float(np.mean(LOG.value(xi * s) * s) / xi)


# --- 1. the ideal input ------------------------------------------------------------------

def ideal_input(plant: StrictFeedbackPlant, reference: Callable[[float], np.ndarray],
                t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The states and input exact tracking of `reference` needs, by inverting eq. (1).

    x_{1,d} = y_d, x_{i+1,d} = g_i^{-1} (dx_{i,d}/dt - f_i(tilde x_{i,d}, t)) and
    u_d = g_n^{-1} (dx_{n,d}/dt - f_n(tilde x_{n,d}, t)), the derivatives taken
    numerically (local polynomial fits of degree 5 over 0.1 s, the grid's ends
    included). This is a design-time use of the model; the law never reads it.

    Parameters
    ----------
    plant : StrictFeedbackPlant
    reference : callable
        ``yd(t) -> (m,)``, smooth (Assumption 3, n - 1 more times).
    t : array_like
        A uniform grid (s), spacing at most 0.01 s recommended.

    Returns
    -------
    xd : ndarray, shape (n, m, N)
    ud : ndarray, shape (m, N)

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import strict_feedback_plant
    >>> from bmppc_control.design.ppc_design import ideal_input
    >>> plant = strict_feedback_plant([lambda t, x: np.zeros(1), lambda t, x: -x[1:2]],
    ...                               [lambda t, x: np.eye(1)] * 2, m=1)
    >>> t = np.arange(0, 10, 0.01)
    >>> xd, ud = ideal_input(plant, lambda t: np.array([np.sin(t)]), t)
    >>> bool(np.allclose(ud[0], -np.sin(t) + np.cos(t), atol=1e-6))   # yd'' + yd'
    True
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size < 16 or np.any(np.diff(t) <= 0) or np.ptp(np.diff(t)) > 1e-9 * t[-1]:
        raise ValueError("t must be a uniform increasing grid of at least 16 points")
    n, m, h = plant.n, plant.m, float(t[1] - t[0])
    half = max(4, int(round(0.05 / h)))
    width = min(2 * half + 1, t.size - (1 - t.size % 2))
    xs = [np.array([np.asarray(reference(tk), dtype=float).reshape(m) for tk in t]).T]
    f, g = plant.functions()                 # under the plant's own params
    for i in range(n):                       # eq. (1), step i + 1, solved for its drive
        rate = savgol_filter(xs[-1], width, 5, deriv=1, delta=h, axis=-1, mode="interp")
        drive = np.empty((m, t.size))
        for kk, tk in enumerate(t):
            xb = np.concatenate([x[:, kk] for x in xs])
            drive[:, kk] = np.linalg.solve(np.asarray(g[i](tk, xb), dtype=float),
                                           rate[:, kk] - np.asarray(f[i](tk, xb)))
        xs.append(drive)
    return np.array(xs[:-1]), xs[-1]


# --- 2. small-signal gains on the linearization ------------------------------------------

def gains_from_K(K: np.ndarray) -> np.ndarray:
    """The per-step small-signal gains G_i = K_i / K_{i+1} (G_n = K_n), shape (n, m)."""
    G = np.array(K, dtype=float)
    G[:-1] = K[:-1] / K[1:]
    return G


def K_from_gains(G: np.ndarray) -> np.ndarray:
    """K_i = G_i G_{i+1} ... G_n, the small-signal state feedback of the law (13)-(18)."""
    return np.cumprod(np.asarray(G, dtype=float)[::-1], axis=0)[::-1]


@dataclass
class _Linear:
    """The design-time linear model of the error x~ = x - x_d around the ideal
    trajectory (x_d, u_d) of step 1: x~' = A x~ + B (u - u_d), on the grid `t`.

    A, B are the Jacobians' mean along the trajectory (they predict the band);
    As, Bs the Jacobians at sample points of it (the decay margin must hold on each).
    """

    A: np.ndarray
    B: np.ndarray
    As: np.ndarray          # (S, nm, nm)
    Bs: np.ndarray          # (S, nm, m)
    n: int
    m: int
    t: np.ndarray
    xd: np.ndarray          # (nm, N), x_{1,d} = y_d
    ud: np.ndarray          # (m, N)
    window: np.ndarray      # bool (N,)
    x0: np.ndarray          # x~(0) = X0 - x_d(0)

    def feedback(self, K: np.ndarray) -> np.ndarray:
        """The (m, nm) matrix of u = -sum_i K_i x_i (per channel)."""
        n, m = self.n, self.m
        Kf = np.zeros((m, n * m))
        for i in range(n):
            Kf[np.arange(m), i * m + np.arange(m)] = K[i]
        return Kf

    def decay(self, cases: Sequence[tuple[np.ndarray, bool]]) -> np.ndarray:
        """max Re of the eigenvalues of A - B K for each ``(K, samples)`` of `cases` (with
        `samples`: the largest over the sample points A_s - B_s K). All the closed-loop
        matrices go to one batched eigenvalue call: the gain search makes thousands."""
        mats, owner = [], []
        for c, (K, samples) in enumerate(cases):
            Kf = self.feedback(K)
            if samples:
                mats.append(self.As - self.Bs @ Kf)
                owner += [c] * self.As.shape[0]
            else:
                mats.append((self.A - self.B @ Kf)[None])
                owner.append(c)
        re = np.max(np.linalg.eigvals(np.concatenate(mats)).real, axis=1)
        out = np.full(len(cases), -np.inf)
        np.maximum.at(out, np.asarray(owner), re)
        return out

    def run(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(e (m, N), u (m, N))`` of the linear loop u = -K (x - e_1 y_d) from X0.

        With x = x_d + x~ the law reads u - u_d = -K x~ - (u_d + sum_{i>=2} K_i x_{i,d}):
        the bracket, the law's missing feed-forward, drives the error (the floor).
        Exact per mode for inputs linear between the grid points (trapezoidal hold)."""
        nm, m, h = self.n * self.m, self.m, float(self.t[1] - self.t[0])
        Kf = self.feedback(K)
        Acl = self.A - self.B @ Kf
        v = -(self.ud + Kf[:, m:] @ self.xd[m:])          # u - u_d at x~ = 0
        w = self.B @ v
        lam, V = np.linalg.eig(Acl)
        try:
            Vi = np.linalg.inv(V)
        except np.linalg.LinAlgError:
            inf = np.full((m, self.t.size), np.inf)
            return inf, inf
        q0, bw = Vi @ self.x0, Vi @ w
        p = np.exp(lam * h)
        small = np.abs(lam) < 1e-12
        gain = np.where(small, h, (p - 1) / np.where(small, 1.0, lam))
        q = np.empty((nm, self.t.size), complex)
        with np.errstate(all="ignore"):         # an unstable K diverges: inf, then refused
            for k in range(nm):
                drive = gain[k] * 0.5 * (bw[k, 1:] + bw[k, :-1])
                q[k, 0] = q0[k]
                q[k, 1:] = lfilter([1.0], [1.0, -p[k]], drive, zi=[p[k] * q0[k]])[0]
            xt = (V @ q).real
            return xt[:m], self.ud + v - Kf @ xt

    def band(self, K: np.ndarray) -> np.ndarray:
        """max ``|e_j|`` over the window of the linear loop (:meth:`run`)."""
        e, _ = self.run(K)
        return np.max(np.abs(e[:, self.window]), axis=1)


@dataclass(frozen=True)
class _Robustness:
    """The gain changes the law makes, which the decay margin must survive (step 2),
    and the actuator's reach, which the small-signal input must respect."""

    delta: float
    boost: np.ndarray       # (n,): the largest factor on G_i (log map x sigma)
    low_start: float        # the smallest factor on K_1 (the wide early funnel)
    ubar: np.ndarray        # (m,)
    scales: tuple = (0.01, 0.03, 0.1, 0.3, 0.6, 1.0)     # the saturation as a loop gain
    reach: float = 100.0    # the linear loop's input may reach reach * ubar

    def cases(self, K):
        """(scale, K', on every sample point) triples: each must have max Re <=
        -delta * scale. The law's own gain changes (the log map's boost, sigma) are
        checked on the Jacobians at every sample point of the trajectory, the
        saturation and the wide early funnel (which act while the state is far from
        the trajectory) on their mean."""
        out = [(lam, lam * K, False) for lam in self.scales]
        if K.shape[1] > 1:              # (2) clips each channel alone: one saturated at a time
            for j in range(K.shape[1]):
                for lam in self.scales[:-1]:
                    Kj = K.copy()
                    Kj[:, j] *= lam
                    out.append((lam, Kj, False))
        G = gains_from_K(K)
        out.append((1.0, K, True))
        for i in range(K.shape[0]):
            Gb = G.copy()
            Gb[i] *= self.boost[i]
            out.append((1.0, K_from_gains(Gb), True))
        out.append((1.0, K_from_gains(G * self.boost[:, None]), True))
        for a in np.geomspace(self.low_start, 1.0, 4)[:-1]:
            Ka = K.copy()
            Ka[0] *= a
            out.append((float(a), Ka, False))
        return out

    def violation(self, lin: _Linear, K: np.ndarray) -> float:
        """0 when K is admissible: every case keeps its decay margin; the linear loop's
        input stays below ubar over the band window (the steady state is unsaturated,
        so the floor is the linear loop's) and below reach * ubar throughout (with
        reach <= 1 / scales[0], the saturation's describing-function gain, ~ubar / ``|u|``,
        stays among the cases)."""
        cases = self.cases(K)
        decay = lin.decay([(Ks, every) for _, Ks, every in cases])
        v = sum(max(0.0, float(d) + self.delta * sc)
                for d, (sc, _, _) in zip(decay, cases, strict=True))
        _, u = lin.run(K)
        if not np.all(np.isfinite(u)):
            return v + 1e3
        late = np.max(np.abs(u[:, lin.window]), axis=1) / self.ubar
        peak = np.max(np.abs(u), axis=1) / (self.reach * self.ubar)
        return float(v + np.sum(np.maximum(0.0, late - 0.95))
                     + np.sum(np.maximum(0.0, np.log(np.maximum(peak, 1e-300)))))


def _chain_gains(plant: StrictFeedbackPlant, xeq: np.ndarray) -> np.ndarray:
    """``|diag g_i|`` at the operating point, (n, m): the scale of each step's drive."""
    m, g = plant.m, plant.functions()[1]
    out = np.array([np.abs(np.diag(np.asarray(g[i](0.0, xeq[: m * (i + 1)]), float)))
                    for i in range(plant.n)])
    return np.maximum(out, 1e-9)


def _linear_model(plant: StrictFeedbackPlant, xd: np.ndarray, ud: np.ndarray, t: np.ndarray,
                  window, x0: np.ndarray, operating_point, samples: int = 8) -> _Linear:
    """The error model of :class:`_Linear`: Jacobians of (1) at `samples` points of the
    ideal trajectory over the band window (or at `operating_point`, u = 0, t = 0),
    the grid every 0.05 s."""
    n, m = plant.n, plant.m
    xdf = xd.reshape(n * m, -1)
    if operating_point is None:
        idx = np.flatnonzero((t >= window[0]) & (t <= window[1]))
        idx = idx[np.linspace(0, idx.size - 1, samples).round().astype(int)]
        pts = [(xdf[:, k], ud[:, k], float(t[k])) for k in idx]
    else:
        pts = [(finite_array(operating_point, "operating_point").reshape(n * m),
                np.zeros(m), 0.0)]
    lins = [ct.linearize(plant, x, u, t=tk) for x, u, tk in pts]
    As = np.array([np.asarray(s.A, float) for s in lins])
    Bs = np.array([np.asarray(s.B, float) for s in lins])
    sub = slice(None, None, 5)
    ts = t[sub]
    return _Linear(As.mean(axis=0), Bs.mean(axis=0), As, Bs, n, m, ts, xdf[:, sub], ud[:, sub],
                   (ts >= window[0]) & (ts <= window[1]), x0 - xdf[:, 0])


def small_signal_gains(lin: _Linear, rob: _Robustness, scale: np.ndarray,
                       bandwidth: tuple[float, float] = (0.1, 300.0),
                       seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Positive K minimizing the predicted late band under the robust decay margin.

    The search is over each step's local bandwidth omega_{i,j} = ``|g_{i,jj}|`` G_{i,j}
    (the pole of x_i' = g_i x_{i+1}, x_{i+1} = -G_i x_i alone), kept inside
    `bandwidth`: that floor on each G_i keeps every step a feedback (a G_i near 0
    leaves its step open and its funnel must grow without bound), the ceiling keeps
    the law's gains realizable. A scan of binomial chains (all poles at -omega)
    gives the start, a differential evolution over one omega per step (shared by
    the channels) the optimum, polished per channel when m > 1.
    Returns ``(K, predicted band (m,))``.
    """
    n, m = lin.n, lin.m
    lo, hi = np.log(bandwidth[0]), np.log(bandwidth[1])

    def cost_K(K):
        v = rob.violation(lin, K)
        if v > 0 or not np.all(np.isfinite(K)):
            return 1e3 * (1.0 + v)
        return float(np.max(lin.band(K)))

    def K_of(lw):
        lw = np.clip(np.asarray(lw, dtype=float), lo, hi)
        om = np.exp(lw.reshape(n, -1)) * np.ones((n, m))
        return K_from_gains(om / scale)

    best = None
    for om in np.geomspace(0.03, 300.0, 60):
        kap = np.array([comb(n, i) * om ** (n - i) for i in range(n)])   # prod_{l>=i} omega_l
        lw = np.log(np.append(kap[:-1] / kap[1:], kap[-1]))
        c = cost_K(K_of(lw))
        if best is None or c < best[0]:
            best = (c, np.clip(lw, lo, hi))
    lw0 = best[1]
    res = differential_evolution(lambda lw: cost_K(K_of(lw)), [(lo, hi)] * n, x0=lw0,
                                 seed=seed, popsize=8, maxiter=60 + 10 * n, tol=1e-7,
                                 polish=False)
    lw = res.x if res.fun <= best[0] else lw0
    pol = minimize(lambda v: cost_K(K_of(v)), lw, method="Nelder-Mead",
                   options={"maxfev": 200 * n, "xatol": 1e-4, "fatol": 1e-8})
    lw = np.clip(pol.x, lo, hi) if pol.fun <= cost_K(K_of(lw)) else lw
    if m > 1:
        full = np.repeat(lw[:, None], m, axis=1).ravel()
        pol = minimize(lambda v: cost_K(K_of(v)), full, method="Nelder-Mead",
                       options={"maxfev": 150 * n * m, "xatol": 1e-3, "fatol": 1e-7})
        lw = np.clip(pol.x, lo, hi) if pol.fun <= cost_K(K_of(full)) else full
    K = K_of(lw)
    return K, lin.band(K)


# --- 3. the small-signal law on the plant's model ----------------------------------------

def small_signal_run(plant: StrictFeedbackPlant, K: np.ndarray, sat: Saturation,
                     reference: Callable, X0: np.ndarray, t: np.ndarray):
    """The law's small-signal form u = -sum_i K_i (x_i - delta_{i1} y_d) through the
    saturation (2), on the plant (1): ``(x (n, m, N), u (m, N), z (n, m, N))`` with
    z_i = x_i - alpha_{i-1}, alpha_i = -G_i (x_i - alpha_{i-1}) (the linear (13)-(18))."""
    n, m = plant.n, plant.m
    G = gains_from_K(K)

    def command(tk, x):
        prev = np.asarray(reference(tk), dtype=float)
        xs = x.reshape(n, m)
        for i in range(n):
            prev = -G[i] * (xs[i] - prev)
        return prev

    def rhs(tk, x):
        return plant.dynamics(tk, x, saturate(command(tk, x), sat.level(tk)))

    sol = solve_ivp(rhs, (t[0], t[-1]), X0, t_eval=t, method="LSODA", rtol=1e-7, atol=1e-9)
    if not sol.success or sol.y.shape[1] != t.size:
        raise ValueError(f"the small-signal loop of ppc_design could not be simulated "
                         f"({sol.message}); check the plant and reference")
    x = sol.y.reshape(n, m, -1)
    z = np.empty_like(x)
    u = np.empty((m, t.size))
    for kk, tk in enumerate(t):
        prev = np.asarray(reference(tk), dtype=float)
        for i in range(n):
            z[i, :, kk] = x[i, :, kk] - prev
            prev = -G[i] * z[i, :, kk]
        u[:, kk] = prev
    return x, u, z


# --- the result --------------------------------------------------------------------------

@dataclass
class PPCDesignResult:
    """What :func:`ppc_design` found, and what it promises.

    Attributes
    ----------
    design : Design
        The BM-PPC parameters (per-channel funnels and per-step rates).
    floor : ndarray, shape (m,)
        The predicted late tracking band max ``|e_j|`` over `band_window`: the
        small-signal law's on the plant's model (the law has no reference
        feed-forward, so this is what its gains can give).
    linear_floor : ndarray, shape (m,)
        The same prediction on the linearization alone.
    ideal_peak : ndarray, shape (m,)
        max_t ``|u_{d,j}(t)|``: the input exact tracking of the reference needs.
    ubar : ndarray, shape (m,)
        The saturation level the design was made for.
    feasible : bool
        Whether the saturation leaves room to track (ideal peak < ubar) and the
        requested rho_{1,inf} (if any) is above the floor.
    notes : list of str
        What was infeasible or adjusted, in words.
    verification : SimulationResponse
        The loop simulated over `horizon` (longer than T).
    band : ndarray, shape (m,)
        max ``|e_j|`` of the verification over `band_window`.
    K : ndarray, shape (n, m)
        The small-signal state feedback the law realizes, K_i = G_i ... G_n.
    decay_margin : float
    band_window : (float, float)
    horizon : float
    wall_time : float
        Seconds the design took (without the noise tolerance, found on first use).
    rho1_requested : ndarray or None
    """

    design: Design
    floor: np.ndarray
    linear_floor: np.ndarray
    ideal_peak: np.ndarray
    ubar: np.ndarray
    feasible: bool
    notes: list
    verification: SimulationResponse
    band: np.ndarray
    K: np.ndarray
    decay_margin: float
    band_window: tuple
    horizon: float
    wall_time: float
    rho1_requested: np.ndarray | None
    plant: StrictFeedbackPlant = field(repr=False)
    reference: Callable = field(repr=False)
    sat: Saturation = field(repr=False)
    X0: np.ndarray = field(repr=False)
    noise_seed: int = 0
    noise_dt: float = 1e-3

    @property
    def holds(self) -> bool:
        """Whether the verification held every funnel to its horizon with room (every
        ``|xi|`` below :data:`XI_HOLD`)."""
        return _held(self.verification, _peaks(self.verification, self.design)[0])

    def law(self, name: str = "ppc") -> PPCLaw:
        """The law (13)-(18) with the design's k, c, mu and rho (needs no model)."""
        return self.design.law(name)

    def sigma_generator(self, name: str = "sigma") -> SigmaGenerator:
        """The sigma-generator (8) with the design's beta, mu, gamma, uhat."""
        return self.design.sigma_generator(name)

    def closed_loop(self, *, blocks: Sequence[NonlinearIOSystem] = (), plant=None,
                    sat=None) -> NonlinearIOSystem:
        """The loop with the user's plant, saturation and reference (or others given)."""
        return closed_loop(self.plant if plant is None else plant, self.law(),
                           self.sat if sat is None else sat, self.sigma_generator(),
                           reference=self.reference, blocks=blocks)

    def noisy_loop(self, std: float, seed: int | None = None,
                   dt: float | None = None) -> NonlinearIOSystem:
        """The loop with seeded sensor noise of standard deviation `std` on every measured
        state, held for `dt` (default 1 ms): :func:`~bmppc_control.sensor_noise`."""
        p = self.plant
        # its parameters by the bare names they were declared with (p.params holds its keys)
        noisy = strict_feedback_plant(p.f, p.g, p.m, name=p.name, output="xp",
                                      params=p.values())
        noise = sensor_noise(float(std), p.n, p.m, dt=self.noise_dt if dt is None else dt,
                             seed=self.noise_seed if seed is None else seed)
        return self.closed_loop(blocks=[noise], plant=noisy)

    def holds_with_noise(self, std: float, *, seed: int | None = None,
                         horizon: float | None = None) -> bool:
        """Whether the loop keeps every funnel over `horizon` (default the verification's)
        with sensor noise `std` (as :meth:`noisy_loop`)."""
        T = self.horizon if horizon is None else float(horizon)
        resp = simulate(self.noisy_loop(std, seed), np.linspace(0, T, int(100 * T) + 1),
                        self.X0, on_exit="quiet", compiled=True, max_wall_time=600.0)
        return _held(resp, _peaks(resp, self.design)[0])

    def find_noise_tolerance(self, *, low: float = 1e-6, high: float = 1e-1,
                             ratio: float = 1.3, horizon: float | None = None,
                             progress: bool | Callable = False) -> tuple[float, float]:
        """The bracket ``(holds, fails)`` of sensor-noise std, found by bisection in log
        scale to within `ratio`: the loop holds at the first and fails at the second
        (0.0 when it fails at `low`, inf when it holds at `high`)."""
        say = _reporter(progress)
        if not self.holds_with_noise(low, horizon=horizon):
            return 0.0, low
        if self.holds_with_noise(high, horizon=horizon):
            return high, np.inf
        lo, hi = low, high
        while hi / lo > ratio:
            mid = float(np.sqrt(lo * hi))
            ok = self.holds_with_noise(mid, horizon=horizon)
            say(f"  noise std {mid:.3g}: {'holds' if ok else 'exits'}")
            lo, hi = (mid, hi) if ok else (lo, mid)
        return lo, hi

    @cached_property
    def noise_bracket(self) -> tuple[float, float]:
        """:meth:`find_noise_tolerance` with its defaults (computed on first use)."""
        return self.find_noise_tolerance()

    @property
    def noise_tolerance(self) -> float:
        """The largest sensor-noise std (every measured state, held 1 ms, seed
        `noise_seed`) under which the verification still holds, to within 30 %
        (found by simulation on first use: tens of seconds)."""
        return self.noise_bracket[0]

    def _rows(self):
        cols = ["channel", "ideal peak", "ubar", "floor", "rho1_inf", "band"]
        rows = []
        for j in range(self.ubar.size):
            rows.append([str(j), cell(float(self.ideal_peak[j])), cell(float(self.ubar[j])),
                         cell(float(self.floor[j])),
                         cell(float(np.ravel(self.design.rho_inf[0])[min(j, np.size(
                             self.design.rho_inf[0]) - 1)])),
                         cell(float(self.band[j]))])
        return cols, rows

    def _verdict(self) -> str:
        v = self.verification
        hold = (f"holds every funnel for {self.horizon:g} s" if self.holds else
                f"does NOT hold: {v.funnel_exit or v.message}")
        return (f"ppc_design: {'feasible' if self.feasible else 'INFEASIBLE request'}; "
                f"the design {hold}; late band {_fmt(self.band)} against a predicted floor "
                f"{_fmt(self.floor)} over {self.band_window[0]:g}-{self.band_window[1]:g} s")

    def _lines(self) -> list[str]:
        d = self.design
        lines = [f"n = {len(d.k)} steps, m = {d.m} channels; designed in "
                 f"{self.wall_time:.1f} s (the model is used at design time only)"]
        lines += [f"note: {s}" for s in self.notes]
        lines.append(f"small-signal K = {_fmt(self.K.ravel())} (decay margin "
                     f"{self.decay_margin:g}); linear floor {_fmt(self.linear_floor)}")
        lines.append(f"k = {_fmt(d.k)}; rates = {_fmt(d.rates())}")
        for i in range(len(d.k)):
            lines.append(f"  step {i + 1}: rho_inf = {_fmt(d.rho_inf[i])}, rho0 = "
                         f"{_fmt(d.rho0[i])}, c = {_fmt(d.c[i])}")
        lines.append(f"sigma: beta = {d.beta:g}, mu = {d.mu:g}, gamma = {d.gamma:.4g}, "
                     f"uhat = {d.uhat:g}")
        if "noise_bracket" in self.__dict__:
            lo, hi = self.noise_bracket
            lines.append(f"sensor-noise tolerance: holds at std {lo:.3g}, exits at {hi:.3g}")
        else:
            lines.append("sensor-noise tolerance: not computed yet (.noise_tolerance)")
        return lines

    def __str__(self) -> str:
        cols, rows = self._rows()
        return "\n".join([self._verdict(), text_table(cols, rows)] + self._lines())

    def _repr_html_(self) -> str:
        import html
        cols, rows = self._rows()
        return (f"<div><b>{html.escape(self._verdict())}</b>{html_table(cols, rows)}"
                f"<pre style='margin:0'>{html.escape(chr(10).join(self._lines()))}</pre></div>")


def _flat(v) -> list[float]:
    """Numbers of a float, array or nested tuple, flattened."""
    if isinstance(v, (tuple, list)):
        return [x for a in v for x in _flat(a)]
    return [float(x) for x in np.ravel(v)]


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in _flat(v)) + "]"


def _reporter(progress):
    if callable(progress):
        return progress
    if progress:
        return lambda msg: print(msg, file=sys.stdout, flush=True)
    return lambda msg: None


# --- the entry point ---------------------------------------------------------------------

def _checked_inputs(plant, X0, reference, sat, T, band_window, horizon, rho1_inf, fracs):
    if not isinstance(plant, StrictFeedbackPlant):
        raise TypeError("plant must come from strict_feedback_plant (ppc_design inverts and "
                        "linearizes its f_i and g_i at design time)")
    if not isinstance(sat, Saturation):
        raise TypeError("sat must come from saturation(...) (its level is the actuator's reach)")
    check_reference(reference)
    n, m = plant.n, plant.m
    x0 = finite_array(X0, "X0").reshape(-1)
    if x0.size != n * m:
        raise ValueError(f"X0 must hold the plant's n*m = {n * m} states, got {x0.size}")
    yd0 = np.asarray(reference(0.0), dtype=float)
    if yd0.shape != (m,) or not np.all(np.isfinite(yd0)):
        raise ValueError(f"reference(0) must return {m} finite values, got {yd0!r}")
    if sat.m != m:
        raise ValueError(f"sat has {sat.m} channels but the plant has m = {m}")
    T = positive_scalar(T, "T")
    if T < 1.0:
        raise ValueError(f"T must be >= 1 s (the design horizon), got {T}")
    window = (0.75 * T, T) if band_window is None else tuple(float(v) for v in band_window)
    if len(window) != 2 or not 0 <= window[0] < window[1] <= T:
        raise ValueError(f"band_window must satisfy 0 <= start < end <= T, got {band_window}")
    horizon = 3.0 * T if horizon is None else positive_scalar(horizon, "horizon")
    if horizon < T:
        raise ValueError(f"horizon must be >= T = {T} (a design is judged over longer than "
                         f"it was made for), got {horizon}")
    req = None
    if rho1_inf is not None:
        req = np.broadcast_to(finite_array(rho1_inf, "rho1_inf"), (m,)).astype(float)
        if np.any(req <= 0):
            raise ValueError(f"rho1_inf must be > 0, got {req.tolist()}")
    for name, val, lo, hi in fracs:
        if not (isinstance(val, (int, float)) and lo < val < hi):
            raise ValueError(f"{name} must be a number in ({lo}, {hi}), got {val!r}")
    return x0, yd0, T, window, horizon, req


def ppc_design(
    plant: StrictFeedbackPlant, X0: ArrayLike, reference: Callable[[float], np.ndarray],
    sat: Saturation, *, T: float = 20.0, rho1_inf: float | ArrayLike | None = None,
    band_window: tuple[float, float] | None = None, horizon: float | None = None,
    decay_margin: float = 0.2, bandwidth: tuple[float, float] | None = None,
    xi_inner: float = 0.3, xi_outer: float = 0.6,
    enhancement: float = 0.02, beta: float = 10.0, mu: float = 4.1, kappa: float = 1.0,
    operating_point: ArrayLike | None = None, on_infeasible: str = "warn",
    compiled: bool | None = True, seed: int = 0, progress: bool | Callable = True,
) -> PPCDesignResult:
    """Design BM-PPC parameters for a plant, a reference and an actuator, and verify them.

    The design uses the plant's model (the procedure of
    :mod:`bmppc_control.design.ppc_design`: the ideal input, a linearization,
    simulations); the law it returns, eqs. (12)-(18) with the generator (8),
    needs none of it. Unlike :func:`~bmppc_control.tune` (Remark 8's
    procedure, which needs a rho_{1,inf} to aim at and searches ladders), it
    says what tracking band the plant allows (:attr:`PPCDesignResult.floor`)
    and whether the actuator can track at all.

    Parameters
    ----------
    plant : StrictFeedbackPlant
        The plant (1) (its f_i and g_i are evaluated at design time).
    X0 : array_like, shape (n*m,)
        Initial state.
    reference : callable
        ``yd(t) -> (m,)``, smooth.
    sat : Saturation
        The actuator, eq. (2).
    T : float, optional
        Design horizon (s); the band is measured over `band_window`.
    rho1_inf : float or array_like (m,), optional
        Requested steady-state funnel rho_{1,j,inf}; default: the floor / `xi_outer`.
        A request below the floor is infeasible (see `on_infeasible`).
    band_window : (float, float), optional
        Where the late band is predicted and measured (default (0.75 T, T)).
    horizon : float, optional
        The verification's horizon (default 3 T).
    decay_margin : float, optional
        delta: every gain change of step 2 must keep max Re(eig) <= -delta (times
        the change's scale).
    bandwidth : (float, float), optional
        The range (rad/s) of each step's small-signal bandwidth ``|g_{i,jj}|`` G_{i,j}
        searched in step 2: a floor on every G_i, so that no step is left open
        (its funnel and k_i would grow without bound), and a ceiling, so that the
        gains stay realizable. Default (1 / T, 1000): no step slower than the
        design horizon, none faster than a 1 ms sampled implementation can realize.
    xi_inner, xi_outer : float, optional
        The design's ``|xi|`` on the inner funnels (their peak) and on the outer one
        (late).
    enhancement : float, optional
        gamma as this fraction of its (c1) bound (Remark 8's step 5). Kept small by
        default: the enhancement tightens every funnel together with ``||u||_1``, which
        here is a modulation of all G_i at twice the reference's frequency; on the
        flexible joint it raised the late band from 0.042 (0.02) to 0.060 (0.1).
    beta, mu, kappa : float, optional
        The generator's beta and mu (8); c_{i,j} = kappa beta rho_{i,j,inf} / sum(ubar).
    operating_point : array_like, optional
        Where the plant is linearized (default the origin).
    on_infeasible : {"warn", "raise"}, optional
        For an actuator below the ideal peak or a request below the floor: warn
        (:class:`DesignWarning`) and return the best design that holds its funnels,
        or raise ValueError at once.
    compiled : bool or None, optional
        Passed to :func:`~bmppc_control.simulate` (True: the runs are compiled once
        per plant, then take milliseconds).
    seed : int, optional
        Seed of the gain search.
    progress : bool or callable, optional
        Print what it does (or pass each line to a callable).

    Returns
    -------
    PPCDesignResult

    Raises
    ------
    TypeError, ValueError
        For bad arguments; ValueError for an infeasible request with
        ``on_infeasible="raise"``, or when no design holds its funnels.
    """
    if on_infeasible not in ("warn", "raise"):
        raise ValueError(f"on_infeasible must be 'warn' or 'raise', got {on_infeasible!r}")
    x0, yd0, T, window, horizon, req = _checked_inputs(
        plant, X0, reference, sat, T, band_window, horizon, rho1_inf,
        [("xi_inner", xi_inner, 0, 1), ("xi_outer", xi_outer, 0, 1),
         ("enhancement", enhancement, -1e-300, 1), ("decay_margin", decay_margin, 0, np.inf)])
    bandwidth = (1.0 / float(T), 1e3) if bandwidth is None else bandwidth
    bw = tuple(float(v) for v in np.ravel(bandwidth)) if np.size(bandwidth) == 2 else ()
    if len(bw) != 2 or not 0 < bw[0] < bw[1] < np.inf:
        raise ValueError(f"bandwidth must be (low, high) with 0 < low < high (rad/s), "
                         f"got {bandwidth!r}")
    beta, mu, kappa = (positive_scalar(v, name) for v, name in
                       ((beta, "beta"), (mu, "mu"), (kappa, "kappa")))
    say = _reporter(progress)
    start = _time.perf_counter()
    n, m = plant.n, plant.m
    notes: list[str] = []

    # 1. the ideal input and the actuator's reach
    t = np.arange(0.0, T + 1e-9, 0.01)
    xd, ud, peak, ubar, infeasible = _reach(plant, reference, sat, t, on_infeasible, say)

    # 2. small-signal gains on the linearization about the ideal trajectory
    lin = _linear_model(plant, xd, ud, t, window, x0, operating_point)
    uhat = 2.0 * float(np.sum(ubar))
    late = (t >= window[0]) & (t <= window[1])
    unorm = np.sum(np.abs(ud[:, late]), axis=0)

    def r_of(norm):          # (rho + eta sigma) / rho at the steady sigma of (8), c from kappa
        return 1.0 - enhancement * (1.0 - np.minimum(norm, uhat) / uhat)

    r_ss = float(r_of(np.mean(unorm)))
    s_var = r_ss / float(r_of(np.min(unorm)))
    boost = np.array([log_boost(xi_outer)] + [log_boost(xi_inner)] * (n - 1)) * s_var
    # 2-3. the gains, then the small-signal law on the model (the floor, the inner errors).
    # Its steady state must be unsaturated, as the linear loop's is; where the actuator
    # saturates there (its linear region, ubar / K, too small for the transient it met),
    # the allowance on the linear loop's transient input is cut and the search repeated.
    th = np.arange(0.0, horizon + 1e-9, 0.01)
    last = th >= horizon - (window[1] - window[0])         # the steady state: the last window
    for reach in (100.0, 30.0, 10.0, 3.0):
        rob = _Robustness(float(decay_margin), boost, 0.1, ubar, reach=reach)
        say(f"ppc_design: small-signal gains (n = {n}, m = {m}, decay margin "
            f"{decay_margin:g}, transient input up to {reach:g} ubar)")
        K, lin_floor = small_signal_gains(lin, rob, _chain_gains(plant, xd[:, :, 0].ravel()),
                                          bw, seed)
        xs, us, zh = small_signal_run(plant, K, sat, reference, x0, th)
        if np.all(np.max(np.abs(us[:, last]), axis=1) < ubar):
            break
        say("ppc_design: the small-signal loop is still saturated in its steady state")
    else:
        notes.append("the small-signal loop stays saturated in its steady state even with "
                     "its transient input within 3 ubar: the floor is that of a saturated loop")
    if rob.violation(lin, K) > 0:
        notes.append("no small-signal gains with step bandwidths in "
                     f"[{bw[0]:g}, {bw[1]:g}] rad/s meet the decay margin and keep the "
                     "linear loop's input below ubar; the best found is used (a looser "
                     "bandwidth range or a smaller decay_margin may do better)")
    eh = xs[0] - np.array([np.asarray(reference(tk), float) for tk in th]).T
    floor = np.max(np.abs(eh[:, last]), axis=1)
    z, e = zh[..., : t.size], eh[:, : t.size]
    say(f"ppc_design: predicted floor {_fmt(floor)} (linearization {_fmt(lin_floor)})")
    if req is not None and np.any(req < floor):
        for j in np.flatnonzero(req < floor):
            infeasible.append(f"channel {j}: the requested rho1_inf = {req[j]:.4g} is below the "
                              f"tracking floor {floor[j]:.4g} (the band the law's gains can "
                              "give on this plant and reference); it would leave its funnel")
        if on_infeasible == "raise":
            raise ValueError("ppc_design: infeasible request; " + "; ".join(infeasible))
    for msg in infeasible:
        warnings.warn(f"ppc_design: {msg}; returning the best design that holds its funnels",
                      DesignWarning, stacklevel=2)
    notes += infeasible
    rho1 = floor / xi_outer if req is None else np.where(req < floor, floor / xi_outer, req)

    # 4. the funnels, then the actual law simulated and its funnels adjusted
    shape = _Shape(n, m, K, ubar, uhat, r_ss, beta, mu, kappa, enhancement, xi_inner, xi_outer)
    design = shape.design(rho1, z, e, t, x0, yd0, window[0])
    if req is not None:                 # k_1 is shared: a channel may get more than it asked
        got = np.asarray(design.rho_inf[0], dtype=float)
        for j in np.flatnonzero(got > 1.01 * rho1):
            notes.append(f"channel {j}: rho1_inf is {got[j]:.4g}, above the {rho1[j]:.4g} "
                         "asked for: k_1 is one number for all channels (13) and another "
                         "channel's funnel sets it")
    grid = np.linspace(0.0, horizon, int(100 * horizon) + 1)
    for rnd in range(6):
        resp = _run(plant, design, sat, reference, x0, grid, compiled)
        xi_max, t_peak = _peaks(resp, design)
        held = _held(resp, xi_max)
        verdict = ("holds" if held else resp.funnel_exit or
                   (resp.message if not resp.success else f"rides its boundary (max |xi| "
                    f"{np.max(xi_max):.6g} >= {XI_HOLD:g})"))
        say(f"ppc_design: round {rnd + 1}: {verdict}; "
            f"max |xi_i| {_fmt(np.max(xi_max, axis=1))}")
        new = shape.adjusted(design, resp, xi_max, t_peak, held)
        if new is None:
            break
        design = new

    # 5. the verification over the longer horizon
    say(f"ppc_design: verifying over {horizon:g} s")
    ver, band = _verify(plant, design, sat, reference, x0, horizon, window, compiled,
                        infeasible, notes)
    wall = _time.perf_counter() - start
    say(f"ppc_design: done in {wall:.1f} s; late band {_fmt(band)}")
    return PPCDesignResult(design, floor, lin_floor, peak, ubar, not infeasible, notes, ver,
                           band, K, float(decay_margin), window, horizon, wall, req, plant,
                           reference, sat, x0)


def _reach(plant, reference, sat, t, on_infeasible, say):
    """Step 1: ``(x_d, u_d, peak |u_d| (m,), ubar (m,), what is infeasible)``; raises for
    an actuator below the ideal peak with ``on_infeasible="raise"``."""
    xd, ud = ideal_input(plant, reference, t)
    peak = np.max(np.abs(ud), axis=1)
    ubar = np.min([sat.level(tk) for tk in t[:: max(1, t.size // 200)]], axis=0)
    say(f"ppc_design: ideal input peak {_fmt(peak)} against ubar {_fmt(ubar)}")
    infeasible = []
    for j in np.flatnonzero(peak >= ubar):
        infeasible.append(f"channel {j}: the saturation ubar = {ubar[j]:.4g} is below the peak "
                          f"input exact tracking needs, {peak[j]:.4g} (raise ubar above it, or "
                          "slow the reference)")
    if infeasible and on_infeasible == "raise":
        raise ValueError("ppc_design: infeasible request; " + "; ".join(infeasible))
    return xd, ud, peak, ubar, infeasible


def _verify(plant, design, sat, reference, x0, horizon, window, compiled, infeasible,
            notes):
    """Step 5: the run over `horizon` and its late band; ValueError when it does not hold
    with room (:func:`_held`). Appends to `notes` when rho_1 settles late."""
    vgrid = np.linspace(0.0, horizon, int(100 * horizon) + 1)
    ver = _run(plant, design, sat, reference, x0, vgrid, compiled)
    ver_xi, _ = _peaks(ver, design)
    if not _held(ver, ver_xi):
        last = ver.funnel_exit or (ver.message if not ver.success else
                                   f"max |xi| {np.max(ver_xi):.6g}, at or above {XI_HOLD:g}")
        raise ValueError(f"ppc_design: no design found holds its funnels with room over "
                         f"{horizon:g} s (the last one: {last}). "
                         + ("; ".join(infeasible) if infeasible else
                            "Try a larger decay_margin or smaller xi_inner / xi_outer"))
    t_star = float(np.max(design.rho()[0].t_star()))               # Remark 2's t*
    if t_star > window[0]:
        notes.append(f"rho_1 settles (within 2 % of rho_1_inf, Remark 2) only at t* = "
                     f"{t_star:.3g} s, after the band window starts at {window[0]:g} s: the "
                     "band there is still the funnel's transient, not the floor (a longer "
                     "T lets it settle)")
    return ver, _band(ver, plant.m, window)


def _band(resp, m: int, window) -> np.ndarray:
    """max ``|e_j|`` over `window`, per channel (the output band of
    :func:`~bmppc_control.analysis.reports.output_band`, channel by channel)."""
    t = np.asarray(resp.time)
    inside = (t >= window[0]) & (t <= window[1])
    return np.max(np.abs(vector_signal(resp, "e", m)[:, inside]), axis=1)


def _run(plant, design, sat, reference, x0, grid, compiled):
    loop = closed_loop(plant, design.law(), sat, design.sigma_generator(), reference=reference)
    return simulate(loop, grid, x0, on_exit="quiet", compiled=compiled, max_wall_time=300.0)


#: A run holds with room only while every ``|xi_{i,j}|`` stays below this: a run that
#: ends without an exit but rides its boundary (|xi| within 1e-8 of 1, as the
#: mass-spring-damper's first design did) exits under the slightest noise.
XI_HOLD = 0.95


def _peaks(resp, design) -> tuple[np.ndarray, np.ndarray]:
    """``(max_t |xi_{i,j}| (n, m), the time of each step's largest (n,))`` of a run, up
    to its end or exit."""
    rep = constraint_report(resp, design.law(), final_time=float(resp.time[-1]))
    xi = np.nan_to_num(np.abs(rep.xi), nan=1.0)
    t_peak = np.asarray(rep.time)[np.argmax(np.max(xi, axis=1), axis=1)]
    return np.nan_to_num(rep.max_abs_xi, nan=1.0), t_peak


def _held(resp, xi_max) -> bool:
    """No exit, and room left: every ``|xi|`` below :data:`XI_HOLD`."""
    return bool(resp.success and resp.funnel_exit is None and np.max(xi_max) < XI_HOLD)


@dataclass(frozen=True)
class _Shape:
    """Step 4: funnels, k and c from the small-signal gains (the numbers fixed before)."""

    n: int
    m: int
    K: np.ndarray
    ubar: np.ndarray
    uhat: float
    r_ss: float
    beta: float
    mu: float
    kappa: float
    enhancement: float
    xi_inner: float
    xi_outer: float

    def design(self, rho1, z, e, t, x0, yd0, t_band) -> Design:
        n, m, G, r = self.n, self.m, gains_from_K(self.K), self.r_ss
        k = np.empty(n)
        rho_inf = np.empty((n, m))
        # step 1: k_1 = G_1 rho_1 r / 2 (13). k_1 is one number for all channels, so each
        # channel's funnel is 2 k_1 / (G_{1,j} r): k_1 from the channel that needs the
        # largest, so that no funnel is below its rho1 (floor / xi_outer, or the request);
        # with the smallest, a channel of large G_{1,j} got a funnel below its own floor
        # (the two-link arm: 0.010 against 0.167), left it, and the widening rounds then
        # slowed rho_1(t) until it no longer bounded e (band 3x the floor)
        k[0] = float(np.max(G[0] * rho1 * r / 2.0))
        rho_inf[0] = 2.0 * k[0] / (G[0] * r)
        # steps 2..n: constant funnels, |xi| ~ xi_inner at the inner errors' peak (15)
        for i in range(1, n):
            need = np.max(np.abs(z[i]), axis=1) / self.xi_inner
            k[i] = float(np.max(G[i] * need * r / 2.0))
            rho_inf[i] = 2.0 * k[i] / (G[i] * r)
        # rho_1(t), eq. (19): above |e| / xi_outer of the small-signal run, rho_1(0) > |e(0)|
        env = np.abs(e) / self.xi_outer
        r0 = np.maximum.reduce([np.abs(e[:, 0]) / 0.5, 1.05 * rho_inf[0],
                                1.25 * np.max(env, axis=1)])
        rate = 10.0
        for j in range(m):
            over = (env[j] > rho_inf[0, j]) & (t > 0)
            if np.any(over):
                ratio = (r0[j] - rho_inf[0, j]) / (env[j, over] - rho_inf[0, j])
                rate = min(rate, float(np.min(np.log(np.maximum(ratio, 1.0 + 1e-9))
                                              / t[over])))
        # ... and at 1.02 rho_{1,inf} by the band window (Remark 2's t*), if that is sooner
        settle = float(np.max(np.log((r0 - rho_inf[0]) / (0.02 * rho_inf[0])))) / max(t_band, 1.0)
        rate = float(np.clip(max(rate, settle), 0.02, 10.0))
        rho0 = rho_inf * (1.0 + 1e-3)
        rho0[0] = r0
        return self._record(k, rho_inf, rho0, (rate,) + (1.0,) * (n - 1), x0, yd0)

    def _record(self, k, rho_inf, rho0, rates, x0, yd0) -> Design:
        """The Design, c_{i,j} = kappa beta rho_{i,j,inf} / sum(ubar), gamma at its
        fraction of the (c1) bound; inner rho_i(0) widened (k_i with them, so G_i stays)
        until ``|xi_i(0)|`` <= 0.5."""
        ut = float(np.sum(self.ubar))
        gamma = self.enhancement * self.mu * ut / (self.kappa * self.uhat)   # (c1) margin
        k, rho_inf, rho0 = k.copy(), rho_inf.copy(), rho0.copy()
        from ..blocks.law import ppc_signals
        for _ in range(self.n):
            rho = [lambda tt, v=v: v for v in rho0]
            sig = ppc_signals(0.0, x0.reshape(self.n, self.m), yd0, 0.0, k,
                              np.zeros((self.n, self.m)), rho, LOG)
            bad = np.flatnonzero(np.max(np.abs(sig.xi), axis=1) > 0.5)
            if bad.size == 0:
                break
            i = int(bad[0])
            f = float(np.max(np.abs(sig.xi[i]))) / 0.5
            if i == 0:
                rho0[0] *= f
            else:
                k[i] *= f
                rho_inf[i] *= f
                rho0[i] *= f
        c = self.kappa * self.beta * rho_inf / ut
        return Design(tuple(float(v) for v in k), tuple(tuple(map(float, row)) for row in c),
                      tuple(tuple(map(float, row)) for row in rho_inf),
                      tuple(tuple(map(float, row)) for row in rho0), tuple(map(float, rates)),
                      self.beta, self.mu, float(gamma), self.uhat, self.m)

    def adjusted(self, d: Design, resp, xi_max, t_peak, held: bool) -> Design | None:
        """The next candidate after a run of `d`, or None when `d` is as designed: an exit
        at step i widens that funnel (an outer exit in the transient slows rho_1(t)), and
        so does a run that ends without an exit but with a ``|xi_i|`` at or above
        :data:`XI_HOLD` (a ride along the boundary, at the time of its peak); a held run
        whose inner peaks exceed twice xi_inner widens those funnels. k_i moves with
        rho_i, so the small-signal gains stay."""
        n = self.n
        k = np.array(d.k)
        rho_inf = np.array(d.rho_inf, dtype=float)
        rho0 = np.array(d.rho0, dtype=float)
        rates = list(d.rates())
        changed = False
        ex = resp.funnel_exit
        if not held and ex is None and resp.success:            # a ride: its worst step
            i = int(np.argmax(np.max(xi_max, axis=1)))
            hit = (i, float(t_peak[i]))
        else:
            hit = None if ex is None else (ex.step - 1, float(ex.time))
        if not held and hit is not None:
            i = hit[0]
            if i == 0:
                if hit[1] < 3.0 / rates[0]:
                    rates[0] *= 0.5
                    rho0[0] *= 1.3
                else:
                    k[0] *= 1.25
                    rho_inf[0] *= 1.25
                    rho0[0] = np.maximum(rho0[0], 1.05 * rho_inf[0])
            else:
                k[i] *= 2.0
                rho_inf[i] *= 2.0
                rho0[i] *= 2.0
            changed = True
        elif not held:
            return None
        else:
            for i in range(1, n):
                peak = float(np.max(xi_max[i]))
                if peak > 2.0 * self.xi_inner:
                    f = peak / self.xi_inner
                    k[i] *= f
                    rho_inf[i] *= f
                    rho0[i] *= f
                    changed = True
        if not changed:
            return None
        c = self.kappa * self.beta * rho_inf / float(np.sum(self.ubar))
        return d.replace(k=tuple(map(float, k)), c=tuple(tuple(map(float, r)) for r in c),
                         rho_inf=tuple(tuple(map(float, r)) for r in rho_inf),
                         rho0=tuple(tuple(map(float, r)) for r in rho0),
                         rate=tuple(map(float, rates)))


__all__ = [
    "DesignWarning", "gains_from_K", "ideal_input", "K_from_gains", "log_boost", "ppc_design",
    "PPCDesignResult", "small_signal_gains", "small_signal_run",
]
