"""The bidirectional modification signal sigma, eqs. (8), (9), (10)."""

from __future__ import annotations

import numpy as np
from control import NonlinearIOSystem

from .._signals import param_key, vector
from .._validation import check_int, positive_scalar, real_scalar
from ._bound import Bound, BoundBlock

_NORMS = {"l1": 1, "l2": 2}


def input_norm(v: np.ndarray, norm: str = "l1") -> float:
    """||v||_1 (the paper's choice) or ||v||_2 (Remark 3)."""
    # a loop over the entries: on the few channels of a loop it costs a third of
    # ``np.abs(v).sum()`` on the numpy path, and numba compiles it alike
    total = 0.0
    if norm == "l1":
        for j in range(v.shape[0]):
            total += abs(v[j])
        return float(total)
    if norm == "l2":
        for j in range(v.shape[0]):
            total += v[j] * v[j]
        return float(np.sqrt(total))
    raise ValueError("norm must be 'l1' or 'l2'")


def saturation_deficiency(u: np.ndarray, usat: np.ndarray) -> np.ndarray:
    """Delta u = sat(u) - u, eq. (9)."""
    return np.asarray(usat) - np.asarray(u)


def enhancement_term(u: np.ndarray, uhat: float, norm: str = "l1") -> float:
    """Delta uhat = min(||u|| - uhat, 0), eq. (10); lies in [-uhat, 0] (11)."""
    return min(input_norm(u, norm) - uhat, 0.0)


def sigma_rate(
    sigma: float, u: np.ndarray, usat: np.ndarray,
    beta: float, mu: float, gamma: float, uhat: float, norm: str = "l1",
) -> float:
    """d sigma/dt = -beta sigma + mu ||Delta u|| + gamma Delta uhat, eq. (8)."""
    return (
        -beta * sigma
        + mu * input_norm(saturation_deficiency(u, usat), norm)
        + gamma * enhancement_term(u, uhat, norm)
    )


class SigmaGenerator(BoundBlock, NonlinearIOSystem):
    """First-order block generating sigma, eq. (8); created by :func:`sigma_generator`.

    Parameters
    ----------
    m : int
        Channels.
    norm : {"l1", "l2"}
    keys : dict
        The names of beta, mu, gamma and uhat in ``params``.
    params : dict
        Their values, under `keys`.
    name : str
        Block name.
    """

    #: The output is the state sigma: no direct feedthrough.
    feedthrough = False

    def __init__(self, m: int, norm: str, keys: dict[str, str], params: dict,
                 name: str) -> None:
        super().__init__(self._rate, self._output, inputs=vector("u", m) + vector("usat", m),
                         states=["sigma"], outputs=["sigma"], params=params, name=name)
        self.m, self.norm, self.keys = m, norm, keys

    def bind(self, params: dict) -> Bound:
        """:meth:`~bmppc_control.blocks._bound.BoundBlock.bind`: eq. (8), its output the
        state sigma."""
        m, norm = self.m, self.norm
        beta, mu, gamma, uhat = (real_scalar(params[key], key) for key in (
            self.keys[name] for name in ("beta", "mu", "gamma", "uhat")))

        def update(t, x, u):
            return np.array([sigma_rate(x[0], u[:m], u[m:], beta, mu, gamma, uhat, norm)])

        return Bound(update, None)

    def values(self, params: dict | None = None) -> dict[str, float]:
        """The parameters beta, mu, gamma, uhat under `params` (checked)."""
        p = self.params if params is None else {**self.params, **params}
        out = {k: p[key] for k, key in self.keys.items()}
        _check(out, self.keys)
        return out

    def checked_params(self, params: dict | None = None) -> dict:
        """This block's ``params`` under `params`, checked as :func:`sigma_generator`
        checks them (as floats)."""
        vals = self.values(params)
        return {key: float(vals[k]) for k, key in self.keys.items()}


def _check(vals: dict, names: dict | None = None) -> None:
    """Check beta, mu > 0 and gamma, uhat >= 0; `names` says what the errors call them."""
    names = names or {k: k for k in vals}
    positive_scalar(vals["beta"], names["beta"])
    positive_scalar(vals["mu"], names["mu"])
    positive_scalar(vals["gamma"], names["gamma"], allow_zero=True)
    positive_scalar(vals["uhat"], names["uhat"], allow_zero=True)


def sigma_generator(
    m: int, beta: float, mu: float, gamma: float, uhat: float,
    norm: str = "l1", name: str = "sigma",
) -> SigmaGenerator:
    """Create the modification-signal generator of eq. (8), sigma(0) = 0.

    sigma grows with the saturation deficiency mu ||sat(u) - u||_1
    (relaxing every funnel) and is pulled below zero by the enhancement
    term gamma Delta uhat of eq. (10) while ||u||_1 < uhat (faster
    recovery, then funnels tighter than nominal), Remark 2.

    Parameters
    ----------
    m : int
        Number of input channels.
    beta : float
        Decay rate beta > 0.
    mu : float
        Deficiency gain mu > 0; the law uses the same mu in eta = c / mu.
    gamma : float
        Enhancement gain gamma >= 0 (0 disables the enhancement, as in
        step 1 of Remark 8).
    uhat : float
        Enhancement threshold uhat >= 0 on ||u||_1.
    norm : {"l1", "l2"}, optional
        Norm of (8) and (10); the paper uses "l1", Remark 3 allows "l2".
    name : str, optional
        Block name (default ``"sigma"``); parameters are stored in ``params``
        as ``"<name>.beta"``, ``"<name>.mu"``, ``"<name>.gamma"``, ``"<name>.uhat"``.

    Returns
    -------
    SigmaGenerator
        A `control.NonlinearIOSystem` with inputs ``u[j]``, ``usat[j]``,
        one state and one output, both named ``sigma``.

    Examples
    --------
    >>> from bmppc_control import sigma_generator
    >>> gen = sigma_generator(2, beta=10, mu=4.1, gamma=0.02, uhat=20)
    >>> # u = (7, 0) saturated at 5: -10*0 + 4.1*2 + 0.02*(7 - 20)
    >>> round(float(gen.dynamics(0.0, [0.0], [7.0, 0.0, 5.0, 0.0])[0]), 6)
    7.94
    """
    m = check_int(m, "m")
    if norm not in _NORMS:
        raise ValueError(f"norm must be one of {sorted(_NORMS)}, got {norm!r}")
    vals = {"beta": beta, "mu": mu, "gamma": gamma, "uhat": uhat}
    _check(vals)
    keys = {k: param_key(name, k) for k in vals}
    return SigmaGenerator(m, norm, keys, {keys[k]: float(v) for k, v in vals.items()}, name)


__all__ = [
    "enhancement_term", "input_norm", "saturation_deficiency", "sigma_generator", "sigma_rate",
    "SigmaGenerator",
]
