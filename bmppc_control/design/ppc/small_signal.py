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

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from math import comb

import control as ct
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import differential_evolution, minimize
from scipy.signal import lfilter

from ..._validation import finite_array
from ...blocks.mappings import LOG
from ...blocks.plants import StrictFeedbackPlant
from ...blocks.saturation import Saturation, saturate
from ..tune import Design
from .verify import XI_HOLD, held_with_room, peaks, run


def log_boost(xi: float) -> float:
    """The describing-function gain of the log map T of (13) at amplitude ``|xi|``, over
    its small-signal slope 2: (1 / (2 pi xi)) int_0^{2 pi} T(xi sin th) sin th dth.

    It says how much the law's gain on a sinusoid of that amplitude exceeds its
    small-signal value 2 k / (rho + eta sigma).

    Examples
    --------
    >>> from bmppc_control.design.ppc import log_boost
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


# --- the step: a design in the small-signal regime --------------------------------------

@dataclass(frozen=True)
class SmallSignal:
    """The small-signal family's design (step 2 of :func:`~bmppc_control.ppc_design`).

    Attributes
    ----------
    design : Design
        The BM-PPC parameters, the funnels adjusted by runs of the actual law.
    floor : ndarray, shape (m,)
        The small-signal floor: the late band max ``|e_j|`` of the small-signal law on
        the plant's model (the band of the law in its small-signal regime, with wide
        inner funnels; the barrier regime, with narrow funnels, goes below it).
    linear_floor : ndarray, shape (m,)
        The same prediction on the linearization alone.
    K : ndarray, shape (n, m)
        The small-signal state feedback the law realizes, K_i = G_i ... G_n.
    notes : tuple of str
        What was adjusted or could not be met, in words.
    """

    design: Design
    floor: np.ndarray
    linear_floor: np.ndarray
    K: np.ndarray
    notes: tuple


def _flat(v) -> list[float]:
    return [float(x) for x in np.ravel(v)]


def fmt(v) -> str:
    """Numbers for a message: 4 significant digits, one or a list."""
    return ", ".join(f"{x:.4g}" for x in _flat(v))


def small_signal_design(task, xd: np.ndarray, ud: np.ndarray, ubar: np.ndarray,
                        request: np.ndarray | None, *, decay_margin: float,
                        bandwidth: tuple, xi_inner: float, xi_outer: float,
                        enhancement: float, beta: float, mu: float, kappa: float,
                        operating_point, seed: int, say: Callable) -> SmallSignal:
    """Design in the small-signal regime (the module's steps 2-4) for `task`
    (:class:`~.task.Task`), from the ideal trajectory (`xd`, `ud`) on the grid of 10 ms
    over T: gains, the small-signal law on the model, funnels around its errors, then
    the actual law run and its funnels adjusted. `request` (m,) is rho_{1,inf} where it
    is above the floor (else floor / `xi_outer`)."""
    plant, sat, reference, x0 = task.plant, task.sat, task.reference, task.X0
    T, window, horizon = task.T, task.window, task.horizon
    n, m = plant.n, plant.m
    notes: list[str] = []
    t = np.arange(0.0, T + 1e-9, 0.01)
    lin = _linear_model(plant, xd, ud, t, window, x0, operating_point)
    uhat = 2.0 * float(np.sum(ubar))
    late = (t >= window[0]) & (t <= window[1])
    unorm = np.sum(np.abs(ud[:, late]), axis=0)

    def r_of(norm):          # (rho + eta sigma) / rho at the steady sigma of (8), c from kappa
        return 1.0 - enhancement * (1.0 - np.minimum(norm, uhat) / uhat)

    r_ss = float(r_of(np.mean(unorm)))
    s_var = r_ss / float(r_of(np.min(unorm)))
    boost = np.array([log_boost(xi_outer)] + [log_boost(xi_inner)] * (n - 1)) * s_var
    # the gains, then the small-signal law on the model (the floor, the inner errors).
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
                                          bandwidth, seed)
        xs, us, zh = small_signal_run(plant, K, sat, reference, x0, th)
        if np.all(np.max(np.abs(us[:, last]), axis=1) < ubar):
            break
        say("ppc_design: the small-signal loop is still saturated in its steady state")
    else:
        notes.append("the small-signal loop stays saturated in its steady state even with "
                     "its transient input within 3 ubar: its floor is that of a saturated loop")
    if rob.violation(lin, K) > 0:
        notes.append("no small-signal gains with step bandwidths in "
                     f"[{bandwidth[0]:g}, {bandwidth[1]:g}] rad/s meet the decay margin and "
                     "keep the linear loop's input below ubar; the best found is used (a "
                     "looser bandwidth range or a smaller decay_margin may do better)")
    eh = xs[0] - np.array([np.asarray(reference(tk), float) for tk in th]).T
    floor = np.max(np.abs(eh[:, last]), axis=1)
    z, e = zh[..., : t.size], eh[:, : t.size]
    say(f"ppc_design: small-signal floor {fmt(floor)} (linearization {fmt(lin_floor)})")
    rho1 = floor / xi_outer if request is None else \
        np.where(request < floor, floor / xi_outer, request)

    # the funnels, then the actual law simulated and its funnels adjusted
    shape = _Shape(n, m, K, ubar, uhat, r_ss, beta, mu, kappa, enhancement, xi_inner, xi_outer)
    design = shape.design(rho1, z, e, t, x0, task.yd0, window[0])
    if request is not None:             # k_1 is shared: a channel may get more than it asked
        got = np.asarray(design.rho_inf[0], dtype=float)
        for j in np.flatnonzero(got > 1.01 * rho1):
            notes.append(f"channel {j}: rho1_inf is {got[j]:.4g}, above the {rho1[j]:.4g} "
                         "asked for: k_1 is one number for all channels (13) and another "
                         "channel's funnel sets it")
    for rnd in range(6):
        resp = run(task, design)
        xi_max, t_peak = peaks(resp, design)
        ok = held_with_room(resp, xi_max)
        verdict = ("holds" if ok else resp.funnel_exit or
                   (resp.message if not resp.success else f"rides its boundary (max |xi| "
                    f"{np.max(xi_max):.6g} >= {XI_HOLD:g})"))
        say(f"ppc_design: small-signal round {rnd + 1}: {verdict}; "
            f"max |xi_i| {fmt(np.max(xi_max, axis=1))}")
        new = shape.adjusted(design, resp, xi_max, t_peak, ok)
        if new is None:
            break
        design = new
    t_star = float(np.max(design.rho()[0].t_star()))               # Remark 2's t*
    if t_star > window[0]:
        notes.append(f"rho_1 settles (within 2 % of rho_1_inf, Remark 2) only at t* = "
                     f"{t_star:.3g} s, after the band window starts at {window[0]:g} s: the "
                     "band there is still the funnel's transient, not the floor (a longer "
                     "T lets it settle)")
    return SmallSignal(design, floor, lin_floor, K, tuple(notes))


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
        from ...blocks.law import ppc_signals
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
    "fmt", "gains_from_K", "K_from_gains", "log_boost", "SmallSignal", "small_signal_design",
    "small_signal_gains", "small_signal_run",
]
