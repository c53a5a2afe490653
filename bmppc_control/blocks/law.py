"""The static low-complexity PPC law, eqs. (12)-(18), as a python-control block.

:func:`ppc_signals` is the single implementation of the recursion; the block
output, the funnel-exit events of :mod:`bmppc_control.simulation` and the
reports of :mod:`bmppc_control.analysis` all call it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from control import NonlinearIOSystem
from numpy.typing import ArrayLike

from .._signals import param_key, state_names, vector
from .._validation import (
    check_int,
    finite_array,
    positive_scalar,
    real_scalar,
    step_channel_array,
    step_channel_form,
    step_form,
)
from ._bound import Bound, BoundBlock
from .mappings import Mapping, get_mapping
from .performance import PerformanceFunction, rho_grid

#: Floor on a modified funnel size; reached only by solver probes, since (c1)
#: keeps rho + eta sigma >= rho_inf + eta sigma_lower > 0 on true solutions (50).
FUNNEL_FLOOR = 1e-12


class PPCSignals(NamedTuple):
    """Internal signals of the law at one instant, each of shape (n, m).

    Attributes
    ----------
    xi : ndarray
        Normalized errors xi_{i,j}, eqs. (12) and (15).
    alpha : ndarray
        Virtual controls alpha_{i,j}, eqs. (14) and (18); ``alpha[-1]`` is u.
    funnel : ndarray
        Modified funnel sizes rho_{i,j}(t) + eta_{i,j} sigma(t) (half widths).
    center : ndarray or None
        Funnel centers of x_{i,j} - alpha_{i-1,j}: None means 0 (BM-PPC
        shifts the width, a reference modification shifts the center).
    """

    xi: np.ndarray
    alpha: np.ndarray
    funnel: np.ndarray
    center: np.ndarray | None = None


def ppc_signals(
    t: float, x: np.ndarray, yd: np.ndarray, sigma: float, k: np.ndarray,
    eta: np.ndarray, rho: Sequence[PerformanceFunction], mapping: Mapping,
) -> PPCSignals:
    """Evaluate the backstepping-like recursion (12)-(18) at time t.

    Parameters
    ----------
    t : float
        Time.
    x : ndarray, shape (n, m)
        Plant states x_{i,j}.
    yd : ndarray, shape (m,)
        Reference y_d(t) = alpha_0(t).
    sigma : float
        Modification signal (0 gives the standard PPC law).
    k : ndarray, shape (n,)
        Gains k_i > 0.
    eta : ndarray, shape (n, m)
        Funnel weights eta_{i,j} = c_{i,j} / mu.
    rho : sequence of n performance functions
        rho_i(t), broadcastable to (m,).
    mapping : Mapping
        Guarded barrier mapping T.

    Returns
    -------
    PPCSignals
    """
    xi, alpha, funnel = recursion(x, yd, [r(t) for r in rho], sigma, k, eta, mapping)
    return PPCSignals(xi, alpha, funnel)


def recursion(x, yd, base, sigma, k, eta, mapping):
    """The loop over steps i = 1..n of :func:`ppc_signals`, given ``base[i] = rho_i(t)``.

    Returns ``(xi, alpha, funnel)``; written for numpy and numba alike (see
    :mod:`bmppc_control.simulation.compiled`).
    """
    n, m = x.shape
    xi = np.empty((n, m))
    alpha = np.empty((n, m))
    funnel = np.empty((n, m))
    prev = yd
    for i in range(n):
        funnel[i] = base[i] + eta[i] * sigma                          # (PC), (19)
        xi[i] = (x[i] - prev) / np.maximum(funnel[i], FUNNEL_FLOOR)   # (12), (15)
        alpha[i] = -k[i] * mapping(xi[i])                             # (13)-(18)
        prev = alpha[i]
    return xi, alpha, funnel


def law_output(sig: PPCSignals) -> np.ndarray:
    """u = alpha_n, the output of a static law with the signals `sig` ((14), (18))."""
    return sig.alpha[-1]


def step_margins(xi, funnel):
    """1 - ``|xi_{i,j}|`` for each (i, j) that counts, +inf for the others.

    A step counts up to the first step of its channel that is out of its funnel
    (``|xi|`` >= 1, a non-positive funnel, or a NaN xi): alpha_i of such a step is
    undefined in (13)-(18), so the xi of the steps after it are values made by the
    mapping's guard, never a crossing of their own. A non-positive funnel counts
    at most -1 and a NaN xi as NaN. Works on (n, m) arrays, and on (n, m * N) ones
    (a grid's instants folded into the channels); written for numpy and numba alike.
    """
    out = np.full(xi.shape, np.inf)
    for j in range(xi.shape[1]):
        for i in range(xi.shape[0]):
            here = 1.0 - abs(xi[i, j])
            if funnel[i, j] <= 0:
                here = min(here, -1.0)
            out[i, j] = here
            if not here > 0:
                break
    return out


def funnel_margin(xi, funnel) -> float:
    """The funnel margin, the least of :func:`step_margins`: <= 0 (or NaN) exactly at an
    exit. Written for numpy and numba alike."""
    margins = step_margins(xi, funnel)
    val = np.inf
    for i in range(margins.shape[0]):
        for j in range(margins.shape[1]):
            if not margins[i, j] >= val:       # a NaN stays
                val = margins[i, j]
    return val


def first_out(xi, funnel) -> tuple[int, int]:
    """The (i, j), from 0, nearest its boundary among those :func:`step_margins` counts: a
    non-positive funnel first, then a NaN xi, then the smallest margin."""
    xi, funnel = np.asarray(xi, dtype=float), np.asarray(funnel, dtype=float)
    margins = step_margins(xi, funnel)
    counted = margins != np.inf
    key = np.where(np.isnan(margins), -1e300, margins)
    key = np.where(counted & (funnel <= 0), -np.inf, key)
    i, j = np.unravel_index(int(np.argmin(key)), key.shape)
    return int(i), int(j)


@dataclass(frozen=True)
class FunnelExit:
    """Where and when a trajectory left its funnel.

    Attributes
    ----------
    time : float
        Exit instant (s); for a response checked on its output grid, the
        first grid instant with a violation.
    step : int
        Step i (from 1, as in the paper).
    channel : int
        Channel j (from 0, as python-control's signal names).
    xi : float
        xi_{i,j} at the exit: ``|xi|`` >= 1, at most a few ulps in time past the
        crossing (beyond 1 on a grid, or at a jump of the loop).
    law : str
        Name of the law block whose funnel was left.
    """

    time: float
    step: int
    channel: int
    xi: float
    law: str

    def __str__(self) -> str:
        return (f"funnel exit of law {self.law!r} at t = {self.time:.6g} s: step i={self.step}, "
                f"channel j={self.channel} reached |xi| = {abs(self.xi):.6g}")


def exit_at(t: float, law: NonlinearIOSystem, sig: PPCSignals) -> FunnelExit:
    """The :class:`FunnelExit` of `law` at time t, at the (i, j) of :func:`first_out`:
    the step that crossed, never a later step of its channel, whose xi the guard made."""
    i, j = first_out(sig.xi, sig.funnel)
    return FunnelExit(float(t), i + 1, j, float(sig.xi[i, j]), law.name)


def stack_signals(signals: Sequence[PPCSignals]) -> PPCSignals:
    """The signals of N instants as one :class:`PPCSignals` of (n, m, N) arrays (a missing
    center is 0 where another instant has one)."""
    centers = [s.center for s in signals]
    center = None if all(c is None for c in centers) else np.stack(
        [np.zeros_like(s.funnel) if s.center is None else s.center for s in signals], axis=-1)
    return PPCSignals(np.stack([s.xi for s in signals], axis=-1),
                      np.stack([s.alpha for s in signals], axis=-1),
                      np.stack([s.funnel for s in signals], axis=-1), center)


def signals_at(sig: PPCSignals, kk: int) -> PPCSignals:
    """Instant `kk` of grid signals (from :meth:`FunnelLaw.prepare_grid`)."""
    return PPCSignals(sig.xi[..., kk], sig.alpha[..., kk], sig.funnel[..., kk],
                      None if sig.center is None else sig.center[..., kk])


def split_law_input(u_in, n: int, m: int):
    """``[x1[..], ..., xn[..], yd[..], sigma]`` -> x (n, m), yd (m,), sigma."""
    nm = n * m
    return u_in[:nm].reshape(n, m), u_in[nm: nm + m], u_in[nm + m]


class FunnelLaw(NonlinearIOSystem):
    """Base of the blocks whose funnels :func:`~bmppc_control.simulate` watches.

    A subclass defines :meth:`prepare` (or :meth:`signals`); the simulation
    stops at the first instant with ``|xi_{i,j}|`` = 1 or a non-positive
    funnel. The static PPC laws of this package derive from
    :class:`StaticPPCLaw`, which defines both through one evaluation.
    """

    n: int
    m: int
    rho: list

    def __str__(self) -> str:
        gains = self.gains() if hasattr(self, "gains") else {}
        lines = [super().__str__(),
                 f"Funnel law: n = {self.n} steps, m = {self.m} channels, mapping "
                 f"{getattr(getattr(self, 'mapping', None), 'name', '?')!r}"]
        for key, val in gains.items():
            text = np.array2string(np.asarray(val), precision=4).replace("\n", "")
            lines.append(f"  {key} = {text}")
        lines += [f"  rho_{i}: {r!r}" for i, r in enumerate(self.rho, start=1)]
        return "\n".join(lines)

    def rho_inf(self) -> np.ndarray:
        """rho_{i,j,inf} as an (n, m) array."""
        return np.array([np.broadcast_to(r.rho_inf, (self.m,)) for r in self.rho], dtype=float)

    def signals(self, t: float, u_in: np.ndarray, params: dict | None = None) -> PPCSignals:
        """Internal signals from the block's input vector `u_in`.

        Parameters
        ----------
        t : float
            Time.
        u_in : ndarray
            The block's input vector, ordered as ``self.input_labels``.
        params : dict, optional
            Parameter overrides.

        Returns
        -------
        PPCSignals
        """
        if type(self).prepare is FunnelLaw.prepare:
            raise NotImplementedError(f"{type(self).__name__} must define prepare or signals")
        return self.prepare(params)(t, u_in)

    def prepare(self, params: dict | None = None):
        """``(t, u_in) -> PPCSignals`` with `params` checked once (for repeated calls).

        Parameters
        ----------
        params : dict, optional
            Parameter overrides, fixed for the life of the returned callable.

        Returns
        -------
        callable
        """
        if type(self).signals is FunnelLaw.signals:
            raise NotImplementedError(f"{type(self).__name__} must define prepare or signals")
        return lambda t, u_in: self.signals(t, u_in, params)

    def prepare_grid(self, params: dict | None = None):
        """``(t, U) -> PPCSignals`` at every instant of a grid, with `params` checked once.

        The returned callable takes times `t` (N,) and the block's input
        vectors as the columns of `U` (ninputs, N), and gives signals of shape
        (n, m, N). This base calls :meth:`prepare`'s callable at each instant.

        Parameters
        ----------
        params : dict, optional
            Parameter overrides, fixed for the life of the returned callable.

        Returns
        -------
        callable
        """
        evaluate = self.prepare(params)
        return lambda t, U: stack_signals([evaluate(tk, U[:, kk]) for kk, tk in enumerate(t)])


class StaticPPCLaw(BoundBlock, FunnelLaw):
    """Template of the static PPC laws: u = alpha_n of the recursion (12)-(18).

    The one evaluation of these laws, :meth:`evaluate`, runs
    :func:`ppc_signals`; the block's output, :meth:`prepare` and
    :meth:`signals` all go through it. A subclass says only where the
    recursion's inputs come from: :meth:`recursion_gains` (k and eta) and
    :meth:`recursion_inputs` (x, yd, sigma and the funnel centers, from the
    block's input vector).

    Parameters
    ----------
    n, m : int
        Steps and channels.
    rho : list of performance functions
        rho_i(t), checked.
    mapping : Mapping
    keys : dict
        The names of the block's entries in ``params``.
    inputs : list of str
        Input signal names.
    params : dict
        The gains, under `keys`.
    name : str
        Block name.
    """

    mapping: Mapping
    keys: dict[str, str]

    def __init__(self, n: int, m: int, rho: list, mapping: Mapping, keys: dict[str, str],
                 inputs: list[str], params: dict, name: str) -> None:
        super().__init__(None, self._output, inputs=inputs, outputs=vector("u", m),
                         params=params, name=name)
        self.n, self.m, self.rho, self.mapping, self.keys = n, m, rho, mapping, keys

    def recursion_gains(self, params: dict | None = None, *,
                        checked: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(k (n,), eta (n, m))`` under `params`: checked, or (``checked=False``, the
        block's output at every call, where python-control passes its params) only put in
        their canonical shapes, by the same rule (:func:`~bmppc_control._validation.step_form`
        and its kin), so that every form means the same on both paths."""
        raise NotImplementedError

    def recursion_inputs(self, u_in: np.ndarray) -> tuple:
        """``(x (n, m), yd (m,), sigma, centers (n, m) or None)`` from the input vector."""
        raise NotImplementedError

    def evaluate(self, t: float, u_in: np.ndarray, k: np.ndarray, eta: np.ndarray
                 ) -> PPCSignals:
        """The law's signals at t, for gains k and eta."""
        x, yd, sigma, center = self.recursion_inputs(np.asarray(u_in, dtype=float))
        sig = ppc_signals(t, x, yd, sigma, k, eta, self.rho, self.mapping)
        return sig if center is None else sig._replace(center=center)

    def evaluate_grid(self, t: np.ndarray, U: np.ndarray, k: np.ndarray, eta: np.ndarray
                      ) -> PPCSignals:
        """:meth:`evaluate` at every column of `U` (the times `t`), as (n, m, N) arrays.

        The recursion (12)-(18) acts elementwise on the pairs (i, j), so the
        N instants are folded into the channel axis and :func:`recursion` runs
        once over all of them.
        """
        t = np.asarray(t, dtype=float).reshape(-1)
        n, m, N = self.n, self.m, t.size
        parts = [self.recursion_inputs(np.asarray(U[:, kk], dtype=float)) for kk in range(N)]
        x = np.stack([p[0] for p in parts], axis=1).reshape(n, N * m)   # (n, N, m) folded
        yd = np.stack([p[1] for p in parts]).reshape(N * m)
        sigma = np.repeat(np.array([p[2] for p in parts], dtype=float), m)
        base = [rho_grid(r, t, m).reshape(N * m) for r in self.rho]
        xi, alpha, funnel = recursion(x, yd, base, sigma, k, np.tile(eta, (1, N)), self.mapping)

        def unfold(a):
            return a.reshape(n, N, m).transpose(0, 2, 1)

        center = None if parts[0][3] is None else np.stack([p[3] for p in parts], axis=-1)
        return PPCSignals(unfold(xi), unfold(alpha), unfold(funnel), center)

    def prepare(self, params: dict | None = None):
        """:meth:`FunnelLaw.prepare`: the gains are checked once."""
        k, eta = self.recursion_gains(params)
        return lambda t, u_in: self.evaluate(t, u_in, k, eta)

    def prepare_grid(self, params: dict | None = None):
        """:meth:`FunnelLaw.prepare_grid`: the gains are checked once, and the grid is
        evaluated by :meth:`evaluate_grid`."""
        k, eta = self.recursion_gains(params)
        return lambda t, U: self.evaluate_grid(t, U, k, eta)

    def bind(self, params: dict) -> Bound:
        """:meth:`~bmppc_control.blocks._bound.BoundBlock.bind`: u = alpha_n, with the
        gains read once (not checked: the loop's parameters were checked when it was built
        or run)."""
        k, eta = self.recursion_gains(params, checked=False)

        def observed(t, x, u):
            sig = self.evaluate(t, u, k, eta)
            return law_output(sig), sig
        return Bound(None, lambda t, x, u: law_output(self.evaluate(t, u, k, eta)), observed)


class PPCLaw(StaticPPCLaw):
    """The law u = alpha_n of Section IV-B; created by :func:`ppc_law`."""

    def gains(self, params: dict | None = None) -> dict[str, np.ndarray]:
        """Checked gains ``k`` (n,), ``c`` (n, m), ``mu`` and ``eta`` (n, m)."""
        p = self.params if params is None else {**self.params, **params}
        keys = self.keys
        k = gain_vector(p[keys["k"]], self.n, keys["k"])
        c = step_channel_array(p[keys["c"]], keys["c"], self.n, self.m)
        mu = positive_scalar(p[keys["mu"]], keys["mu"])
        return {"k": k, "c": c, "mu": mu, "eta": c / mu}

    def checked_params(self, params: dict | None = None) -> dict:
        """This block's ``params`` entries under `params`, checked as :func:`ppc_law`
        checks them and in their canonical shapes (k (n,), c (n, m), mu float)."""
        g = self.gains(params)
        return {self.keys["k"]: g["k"], self.keys["c"]: g["c"], self.keys["mu"]: g["mu"]}

    def recursion_gains(self, params=None, *, checked=True):
        if checked:
            g = self.gains(params)
            return g["k"], g["eta"]
        keys = self.keys
        k = step_form(params[keys["k"]], keys["k"], self.n)
        c = step_channel_form(params[keys["c"]], keys["c"], self.n, self.m)
        return k, c / real_scalar(params[keys["mu"]], keys["mu"])

    def split(self, u_in: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Split the input vector into x (n, m), yd (m,), sigma."""
        x, yd, sigma = split_law_input(np.asarray(u_in, dtype=float), self.n, self.m)
        return x, yd, float(sigma)

    def recursion_inputs(self, u_in):
        return (*self.split(u_in), None)


def gain_vector(k, n: int, name: str = "k") -> np.ndarray:
    """The gains k_i as a checked (n,) array (a scalar applies to every step); `name` is
    what the errors call them."""
    arr = step_form(finite_array(k, name), name, n)
    if np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0, got {arr.tolist()}")
    return np.array(arr, dtype=float)


def channel_count(c, rho, m) -> int:
    """The number of channels m, from `m` or the per-channel values of `c` and `rho`."""
    found = {}
    c_arr = np.asarray(c, dtype=float) if not callable(c) else None
    if c_arr is not None and c_arr.ndim == 2:
        found["c"] = c_arr.shape[1]
    for i, r in enumerate(rho):
        for attr in ("rho_inf", "rho0"):
            val = np.asarray(getattr(r, attr, 0.0))
            if val.ndim == 1:
                found[f"rho[{i}].{attr}"] = val.shape[0]
    if m is not None:
        found["m"] = check_int(m, "m")
    sizes = set(found.values())
    if len(sizes) > 1:
        raise ValueError(f"inconsistent channel counts m: {found}; give all per-channel "
                         "values with the same length")
    if not sizes:
        raise ValueError("cannot infer the number of channels from scalar c and rho; pass m=...")
    return sizes.pop()


def checked_rho(rho, m: int) -> list:
    """`rho` as a list of performance functions, each checked positive for m channels."""
    if isinstance(rho, (str, bytes)) or not isinstance(rho, Sequence) or len(rho) == 0:
        raise TypeError("rho must be a list with one performance function per step "
                        "(e.g. [ExponentialPerformance(2.01, 0.01, 1.0)] * n)")
    out = list(rho)
    for i, r in enumerate(out):
        if not callable(r) or not hasattr(r, "rho_inf"):
            raise TypeError(
                f"rho[{i}] must be callable rho(t) with an attribute rho_inf, "
                f"e.g. ExponentialPerformance; got {type(r).__name__}"
            )
        for what, val in (("rho(0)", r(0.0)), ("rho_inf", r.rho_inf)):
            arr = finite_array(val, f"rho[{i}] {what}")
            try:
                arr = np.broadcast_to(arr, (m,))
            except ValueError:
                raise ValueError(f"rho[{i}] {what} must be a scalar or length {m}, "
                                 f"got shape {arr.shape}") from None
            if np.any(arr <= 0):
                raise ValueError(f"rho[{i}] {what} must be > 0, got {arr.tolist()}")
    return out


def ppc_law(
    k: ArrayLike, c: ArrayLike, mu: float, rho: Sequence[PerformanceFunction],
    mapping: str | Mapping = "log",
    *, m: int | None = None, name: str = "ppc",
) -> PPCLaw:
    """Create the static BM-PPC law of eqs. (12)-(18), u = alpha_n.

    For i = 1..n and every channel j,
    xi_{i,j} = (x_{i,j} - alpha_{i-1,j}) / (rho_{i,j}(t) + eta_{i,j} sigma),
    alpha_{i,j} = -k_i T(xi_{i,j}), with alpha_{0} = y_d and eta_{i,j} = c_{i,j}/mu.
    No model, approximator or derivative of y_d is used.

    Parameters
    ----------
    k : float or array_like, shape (n,)
        Gains k_i > 0 (a scalar applies to every step).
    c : float or array_like, shape (n,) or (n, m)
        Funnel weights c_{i,j} > 0 (eta_{i,j} = c_{i,j}/mu); subject to (c1), (c2).
    mu : float
        The sigma-generator's deficiency gain mu > 0 (must equal its ``mu``).
    rho : sequence of n performance functions
        rho_i(t) per step, e.g. :class:`~bmppc_control.ExponentialPerformance`;
        scalars or length-m values. The number of steps n is ``len(rho)``.
    mapping : {"log", "tan"} or Mapping, optional
        Barrier mapping T: "log" is ln((1+s)/(1-s)) (the paper's), "tan" is
        tan(pi s / 2).
    m : int, optional
        Number of channels; inferred from `c` or `rho` when they are arrays.
    name : str, optional
        Block name (default ``"ppc"``); gains are stored in ``params`` as
        ``"<name>.k"``, ``"<name>.c"``, ``"<name>.mu"``.

    Returns
    -------
    PPCLaw
        A static `control.NonlinearIOSystem` with inputs ``x{i}[j]``,
        ``yd[j]``, ``sigma`` and outputs ``u[j]``.

    Examples
    --------
    >>> from bmppc_control import ExponentialPerformance, ppc_law
    >>> rho = ExponentialPerformance(2.01, 0.01, 1.0)
    >>> law = ppc_law(k=1.0, c=[0.8, 1.0], mu=4.1, rho=[rho, rho], m=2)
    >>> law.input_labels
    ['x1[0]', 'x1[1]', 'x2[0]', 'x2[1]', 'yd[0]', 'yd[1]', 'sigma']
    >>> # Section V at t = 0: x1 = (-1, 1.6), x2 = 0, yd = (0, 1), sigma = 0
    >>> u = law.output(0.0, [], [-1.0, 1.6, 0.0, 0.0, 0.0, 1.0, 0.0])
    >>> [round(float(v), 4) for v in u]
    [1.2176, -0.633]
    """
    if not isinstance(rho, Sequence) or isinstance(rho, (str, bytes)):
        raise TypeError("rho must be a list with one performance function per step")
    n = len(rho)
    if n == 0:
        raise ValueError("rho must hold at least one performance function (n >= 1)")
    m = channel_count(c, rho, m)
    rho = checked_rho(rho, m)
    mapping = get_mapping(mapping)
    k = gain_vector(k, n)
    c = step_channel_array(c, "c", n, m)
    mu = positive_scalar(mu, "mu")
    keys = {"k": param_key(name, "k"), "c": param_key(name, "c"), "mu": param_key(name, "mu")}
    return PPCLaw(n, m, rho, mapping, keys, state_names(n, m) + vector("yd", m) + ["sigma"],
                  {keys["k"]: k, keys["c"]: c, keys["mu"]: mu}, name)


__all__ = [
    "channel_count", "checked_rho", "exit_at", "first_out", "FUNNEL_FLOOR", "funnel_margin",
    "FunnelExit", "step_margins",
    "FunnelLaw", "gain_vector", "ppc_law", "ppc_signals", "PPCLaw", "PPCSignals", "recursion",
    "signals_at", "split_law_input", "stack_signals", "StaticPPCLaw",
]
