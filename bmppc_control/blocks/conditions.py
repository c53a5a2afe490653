"""Checks before a run: Theorem 1's conditions (c1), feasible rho_0, initial (PC)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from control import NonlinearIOSystem
from numpy.typing import ArrayLike

from .._validation import finite_array, step_channel_array
from .law import FunnelLaw, PPCLaw, ppc_signals, step_margins
from .mappings import Mapping, get_mapping
from .modification import SigmaGenerator


def check_conditions(law: PPCLaw, sigma: SigmaGenerator, params: dict | None = None) -> None:
    """Raise ValueError unless the law and generator satisfy Theorem 1's (c1).

    Checks that both blocks use the same mu (eta = c/mu in (12) and
    mu in (8)) and that c_{i,j} gamma uhat < mu beta rho_{i,j,inf}
    for every step i and channel j, eqs. (21)/(c1). Condition (c2)
    involves unknown constants and can only be checked by simulation.

    Parameters
    ----------
    law : PPCLaw
    sigma : SigmaGenerator
    params : dict, optional
        Parameter overrides (as passed to :func:`simulate`).
    """
    g = law.gains(params)
    s = sigma.values(params)
    if law.m != sigma.m:
        raise ValueError(f"law has m={law.m} channels but the sigma generator has m={sigma.m}")
    if not np.isclose(g["mu"], s["mu"], rtol=1e-12, atol=0):
        raise ValueError(
            f"law mu={g['mu']} differs from sigma generator mu={s['mu']}: both are the mu "
            "of (dsigma) and eta = c/mu; build them with the same mu"
        )
    lhs = g["c"] * s["gamma"] * s["uhat"]
    rhs = s["mu"] * s["beta"] * law.rho_inf()
    bad = np.argwhere(lhs >= rhs)
    if bad.size:
        pairs = ", ".join(f"(i={i + 1}, j={j})" for i, j in bad)
        limit = float(np.min(rhs / g["c"]))
        raise ValueError(
            "condition (c1) c_ij*gamma*uhat < mu*beta*rho_ij_inf fails at "
            f"{pairs}: gamma*uhat = {s['gamma'] * s['uhat']:g} must be < {limit:g} "
            "(lower gamma or uhat, or raise mu, beta or rho_inf)"
        )


def merge_params(systems: Sequence[NonlinearIOSystem], base: dict,
                 overrides: dict | None = None) -> dict:
    """The effective parameters of a run, checked as the blocks' constructors check them.

    `overrides` replace entries of `base` (the loop's merged ``params``); every
    block with a ``checked_params`` method then checks its own entries (shape,
    sign, finiteness) and puts them in canonical form, so that an override may
    take any value its constructor takes. A PPC law and its sigma-generator are
    checked against (c1) under the result (:func:`check_conditions`).

    Parameters
    ----------
    systems : sequence of NonlinearIOSystem
        The blocks of the loop.
    base : dict
        The loop's parameters (``sys.params``).
    overrides : dict, optional
        Per-run overrides, keyed as `base`.

    Returns
    -------
    dict

    Raises
    ------
    KeyError
        For an override key that no block has, listing the valid keys.
    TypeError, ValueError
        For a value the block's constructor would refuse, or a violated (c1).
    """
    if overrides is not None and not isinstance(overrides, dict):
        raise TypeError("params must be a dict of parameter overrides")
    unknown = sorted(set(overrides or {}) - set(base))
    if unknown:
        raise KeyError(f"unknown parameter key(s) {unknown}; this loop's keys are "
                       f"{sorted(base)}")
    eff = {**base, **(overrides or {})}
    for sub in systems:
        checked = getattr(sub, "checked_params", None)
        if callable(checked):
            eff.update(checked(eff))
    gens = [s for s in systems if isinstance(s, SigmaGenerator)]
    if len(gens) == 1:
        for law in systems:
            if isinstance(law, PPCLaw):
                check_conditions(law, gens[0], eff)
    return eff


def feasible_rho0(
    X0: ArrayLike, yd0: ArrayLike, k: ArrayLike, rho_inf: ArrayLike, *, xi0: float = 0.5,
    mapping: str | Mapping = "log",
) -> np.ndarray:
    """Smallest initial funnel sizes rho_{i,j}(0) with ``|xi_{i,j}(0)|`` <= xi0.

    Computes, step by step, d_{i,j} = x_{i,j}(0) - alpha_{i-1,j}(0) with
    sigma(0) = 0 (the feasibility requirement after (15)) and returns
    rho_{i,j}(0) = max(``|d_{i,j}|`` / xi0, 1.01 rho_{i,j,inf}).

    Parameters
    ----------
    X0 : array_like, shape (n*m,)
        Plant initial state ordered as tilde x_n.
    yd0 : array_like, shape (m,)
        y_d(0).
    k : float or array_like, shape (n,)
        Gains k_i of the law.
    rho_inf : float or array_like, shape (n,) or (n, m)
        Steady-state funnel sizes (the result exceeds them).
    xi0 : float, optional
        Largest initial ``|xi_{i,j}(0)|``, in (0, 1); default 0.5.
    mapping : {"log", "tan"} or Mapping, optional

    Returns
    -------
    ndarray, shape (n, m)

    Examples
    --------
    >>> from bmppc_control import feasible_rho0
    >>> feasible_rho0([-1.0, 1.6, 0.0, 0.0], [0.0, 1.0], k=1.0, rho_inf=0.01).round(3)
    array([[2.   , 1.2  ],
           [2.197, 2.197]])
    """
    yd0 = finite_array(yd0, "yd0").reshape(-1)
    m = yd0.shape[0]
    X0 = finite_array(X0, "X0").reshape(-1)
    if m == 0 or X0.size % m or X0.size == 0:
        raise ValueError(f"X0 must hold n*m values with m = len(yd0) = {m}, got {X0.size}")
    n = X0.size // m
    if not 0 < xi0 < 1:
        raise ValueError(f"xi0 must be in (0, 1), got {xi0}")
    k_arr = np.broadcast_to(finite_array(k, "k"), (n,))
    floor = 1.01 * step_channel_array(rho_inf, "rho_inf", n, m)
    T = get_mapping(mapping)
    rho0 = floor.copy()
    x = X0.reshape(n, m)
    eta = np.zeros((n, m))
    for i in range(n):  # steps > i do not affect d_i, so fix the steps in order
        rho = [lambda t, r=r: r for r in rho0]
        sig = ppc_signals(0.0, x, yd0, 0.0, k_arr, eta, rho, T)
        d = sig.xi[i] * sig.funnel[i]
        rho0[i] = np.maximum(np.abs(d) / xi0, floor[i])
    return rho0


def initial_violations(law: FunnelLaw, t0: float, u_in: np.ndarray,
                       params: dict | None = None) -> list[str]:
    """Where the initial state breaks the feasibility requirement after (15).

    Parameters
    ----------
    law : FunnelLaw
    t0 : float
        Initial time.
    u_in : ndarray
        The law's input vector at t0.
    params : dict, optional
        Parameter overrides.

    Returns
    -------
    list of str
        One description per (i, j) with ``|xi_{i,j}(t0)|`` >= 1 or a
        non-positive funnel, up to each channel's first such step (as
        :func:`~bmppc_control.blocks.law.step_margins` counts them); empty when
        the initial state is feasible.
    """
    sig = law.signals(t0, u_in, params)
    out = []
    # the exit's own rule (step_margins): a step after its channel's first one out is
    # not listed, since its xi is a value the mapping's guard made
    for i, j in np.argwhere(~(step_margins(sig.xi, sig.funnel) > 0)):
        out.append(f"step i={i + 1}, channel j={j}: |x - alpha| = "
                   f"{abs(sig.xi[i, j] * sig.funnel[i, j]):.6g} but the funnel is "
                   f"{sig.funnel[i, j]:.6g}")
    return out


__all__ = [
    "check_conditions", "feasible_rho0", "initial_violations", "merge_params",
]
