"""Baseline controllers with the core's signal names, for drop-in comparison.

Each law reads ``x{i}[j]`` and ``yd[j]`` and writes ``u[j]``, so it replaces
:func:`~bmppc_control.ppc_law` in :func:`~bmppc_control.closed_loop` or any
`control.interconnect` wiring:

- :func:`standard_ppc_law`: the PPC law of Bechlioulis and Rovithakis
  (Automatica, 2014), the standard PPC the paper builds on, i.e. (12)-(18)
  with sigma = 0.
- :func:`reference_modification` and :func:`refmod_ppc_law`: a
  reconstruction of the second-order reference modification the paper
  compares against in Section V. The exact equations of that method were
  not available; this is the natural reading of the paper's description
  (Section V, eq. (74)) and claims no more.
- the linear baselines of :mod:`bmppc_control.blocks.linear`, re-exported
  here: :func:`lqr_controller` and :func:`lqi_controller` with reference
  feedforward, :func:`pid_controller` with anti-windup, and
  :func:`reference_derivatives`, the filter that gives them y_d's derivatives.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from control import NonlinearIOSystem
from numpy.typing import ArrayLike

from .._signals import param_key, state_names, vector
from .._validation import (
    check_int,
    positive_scalar,
    real_scalar,
    step_form,
)
from .law import StaticPPCLaw, channel_count, checked_rho, gain_vector
from .linear import (
    PIDController,
    lqi_controller,
    lqr_controller,
    pid_command,
    pid_controller,
    pid_rate,
    reference_derivatives,
)
from .mappings import Mapping, get_mapping
from .performance import PerformanceFunction


class StandardPPCLaw(StaticPPCLaw):
    """The law (12)-(18) with sigma = 0; created by :func:`standard_ppc_law`."""

    def gains(self, params: dict | None = None) -> dict[str, np.ndarray]:
        """Checked gains ``k`` (n,)."""
        p = self.params if params is None else {**self.params, **params}
        return {"k": gain_vector(p[self.keys["k"]], self.n, self.keys["k"])}

    def checked_params(self, params: dict | None = None) -> dict:
        """This block's ``params`` under `params`, checked as at construction."""
        return {self.keys["k"]: self.gains(params)["k"]}

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._eta = np.zeros((self.n, self.m))      # sigma = 0: the funnels do not move

    def recursion_gains(self, params=None, *, checked=True):
        k = self.gains(params)["k"] if checked else \
            step_form(params[self.keys["k"]], self.keys["k"], self.n)
        return k, self._eta

    def split(self, u_in: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The recursion's x (n, m), yd (m,) and funnel centers (None: unshifted)."""
        nm = self.n * self.m
        u_in = np.asarray(u_in, dtype=float)
        return u_in[:nm].reshape(self.n, self.m), u_in[nm:nm + self.m], None

    def recursion_inputs(self, u_in):
        x, yd, center = self.split(u_in)
        return x, yd, 0.0, center


def _sigma_free_law(cls, k, rho, mapping, m, name, extra_inputs):
    """Build a static PPC law with sigma = 0: the standard one or a reference-modified one."""
    if not isinstance(rho, Sequence) or isinstance(rho, (str, bytes)) or len(rho) == 0:
        raise TypeError("rho must be a non-empty list with one performance function per step")
    n = len(rho)
    m = channel_count(0.0, rho, m)
    rho = checked_rho(rho, m)
    key = param_key(name, "k")
    return cls(n, m, rho, get_mapping(mapping), {"k": key},
               state_names(n, m) + vector("yd", m) + extra_inputs(n, m), {key: gain_vector(k, n)},
               name)


def standard_ppc_law(
    k: ArrayLike, rho: Sequence[PerformanceFunction], mapping: str | Mapping = "log",
    *, m: int | None = None, name: str = "ppc",
) -> StandardPPCLaw:
    """Create the standard PPC law (Bechlioulis & Rovithakis 2014): sigma = 0, no generator.

    xi_{i,j} = (x_{i,j} - alpha_{i-1,j}) / rho_{i,j}(t), alpha_{i,j} = -k_i T(xi_{i,j}),
    alpha_0 = y_d, u = alpha_n. Under tight saturation it leaves its funnel
    (the paper's Section II motivation); :func:`~bmppc_control.simulate`
    reports that exit.

    Parameters
    ----------
    k : float or array_like, shape (n,)
        Gains k_i > 0.
    rho : sequence of n performance functions
    mapping : {"log", "tan"} or Mapping, optional
    m : int, optional
        Number of channels (inferred from per-channel `rho` values).
    name : str, optional
        Block name (default ``"ppc"``); the gains are ``params["<name>.k"]``.

    Returns
    -------
    StandardPPCLaw
        Static block with inputs ``x{i}[j]``, ``yd[j]`` and outputs ``u[j]``.

    Examples
    --------
    >>> from bmppc_control import ExponentialPerformance
    >>> from bmppc_control.blocks.baselines import standard_ppc_law
    >>> rho = ExponentialPerformance(2.01, 0.01, 1.0)
    >>> law = standard_ppc_law(1.0, [rho, rho], m=2)
    >>> law.input_labels
    ['x1[0]', 'x1[1]', 'x2[0]', 'x2[1]', 'yd[0]', 'yd[1]']
    """
    return _sigma_free_law(StandardPPCLaw, k, rho, mapping, m, name, lambda n, m: [])


def modification_names(n: int, m: int) -> list[str]:
    """``sigma1[0] .. sigman[m-1]``: the reference-modification signals."""
    return [s for i in range(1, n + 1) for s in vector(f"sigma{i}", m)]


class ReferenceModification(NonlinearIOSystem):
    """Per-channel chain of n first-order filters; see :func:`reference_modification`."""

    n: int
    m: int
    beta_key: str
    #: Outputs are the filter states: no direct feedthrough.
    feedthrough = False

    def checked_params(self, params: dict | None = None) -> dict:
        """This block's ``params`` under `params`, checked as at construction."""
        p = self.params if params is None else {**self.params, **params}
        return {self.beta_key: positive_scalar(p[self.beta_key], self.beta_key)}


def reference_modification(n: int, m: int, beta: float, name: str = "refmod"
                           ) -> ReferenceModification:
    """Create the reconstructed high-order reference modification of Section V's comparison.

    Per channel j, a chain driven by the saturation deficiency:
    sigma_{i,j}' = -beta sigma_{i,j} + sigma_{i+1,j} (i < n),
    sigma_{n,j}' = -beta sigma_{n,j} + (usat_j - u_j), all starting at 0.
    This is n*m controller states (2m on the paper example) against BM-PPC's
    single sigma. The exact equations of the compared method were not
    available: this is a reconstruction from the paper's description.

    Parameters
    ----------
    n : int
        Plant order (one filter state per step).
    m : int
        Channels.
    beta : float
        Filter rate beta > 0 (the paper's beta_{i,j} = 10).
    name : str, optional
        Block name (default ``"refmod"``); ``params["<name>.beta"]``.

    Returns
    -------
    ReferenceModification
        Inputs ``u[j]``, ``usat[j]``; states and outputs ``sigma{i}[j]``.

    Examples
    --------
    >>> from bmppc_control.blocks.baselines import reference_modification
    >>> mod = reference_modification(2, 1, beta=10.0)
    >>> mod.state_labels
    ['sigma1[0]', 'sigma2[0]']
    >>> mod.dynamics(0.0, [0.0, 1.0], [7.0, 5.0]).tolist()   # [sigma2, -10 sigma2 + (5 - 7)]
    [1.0, -12.0]
    """
    n, m = check_int(n, "n"), check_int(m, "m")
    key = param_key(name, "beta")
    beta = positive_scalar(beta, "beta")

    def updfcn(t, x, u, params):
        return refmod_rate(x.reshape(n, m), u[:m], u[m:],
                           real_scalar(params[key], key)).reshape(-1)

    names = modification_names(n, m)
    sys = ReferenceModification(updfcn, None, inputs=vector("u", m) + vector("usat", m),
                                states=names, outputs=names, params={key: beta}, name=name)
    sys.n, sys.m, sys.beta_key = n, m, key
    return sys


def refmod_rate(s: np.ndarray, u: np.ndarray, usat: np.ndarray, beta: float) -> np.ndarray:
    """The filter chain of :func:`reference_modification`, ``s`` (n, m) -> ds/dt (n, m):
    sigma_i' = -beta sigma_i + sigma_{i+1}, sigma_n' = -beta sigma_n + (usat - u).
    Written for numpy and numba alike (see :mod:`bmppc_control.simulation.compiled`)."""
    ds = -beta * s
    ds[:-1] += s[1:]
    ds[-1] += usat - u
    return ds


class RefModPPCLaw(StandardPPCLaw):
    """PPC with reference-modified funnels; created by :func:`refmod_ppc_law`."""

    def split(self, u_in: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x - sigma (n, m), yd (m,) and the centers sigma (n, m), from
        ``[x.., yd.., sigma1.., ..., sigman..]``: the funnels shift by sigma (eq. (74))."""
        return refmod_states(np.asarray(u_in, dtype=float), self.n, self.m)


def refmod_states(u_in: np.ndarray, n: int, m: int) -> tuple:
    """``[x.., yd.., sigma1.., ..., sigman..]`` -> (x - sigma (n, m), yd (m,), sigma (n, m)):
    the states the standard recursion sees when the funnels are centred on sigma (eq. (74)).
    Written for numpy and numba alike."""
    nm = n * m
    s = u_in[nm + m:].reshape(n, m)
    return u_in[:nm].reshape(n, m) - s, u_in[nm:nm + m], s


def refmod_ppc_law(
    k: ArrayLike, rho: Sequence[PerformanceFunction], mapping: str | Mapping = "log",
    *, m: int | None = None, name: str = "ppc",
) -> RefModPPCLaw:
    """Create the PPC law of the reconstructed reference-modification method.

    xi_{1,j} = (x_{1,j} - y_{d,j} - sigma_{1,j}) / rho_{1,j},
    xi_{i,j} = (x_{i,j} - alpha_{i-1,j} - sigma_{i,j}) / rho_{i,j},
    alpha_{i,j} = -k_i T(xi_{i,j}), u = alpha_n: the funnels keep their width
    and are shifted by the filter states of :func:`reference_modification`
    (the constraint of eq. (74)). Written as the standard recursion applied to
    x - sigma, so no second copy of the law exists. Applicable to diagonal
    gains and equal saturation levels; the exact equations of the compared
    method were not available, this is a reconstruction.

    Parameters
    ----------
    k : float or array_like, shape (n,)
        Gains k_i > 0 (the paper's k_{i,j} = 1).
    rho : sequence of n performance functions
    mapping : {"log", "tan"} or Mapping, optional
    m : int, optional
    name : str, optional
        Block name (default ``"ppc"``); the gains are ``params["<name>.k"]``.

    Returns
    -------
    RefModPPCLaw
        Static block with inputs ``x{i}[j]``, ``yd[j]``, ``sigma{i}[j]`` and outputs ``u[j]``.

    Examples
    --------
    >>> from bmppc_control import ExponentialPerformance
    >>> from bmppc_control.blocks.baselines import refmod_ppc_law
    >>> law = refmod_ppc_law(1.0, [ExponentialPerformance(2.01, 0.01, 1.0)] * 2, m=2)
    >>> law.input_labels[-4:]
    ['sigma1[0]', 'sigma1[1]', 'sigma2[0]', 'sigma2[1]']
    """
    return _sigma_free_law(RefModPPCLaw, k, rho, mapping, m, name, modification_names)


__all__ = [
    "lqi_controller", "lqr_controller", "modification_names", "pid_command", "pid_controller",
    "pid_rate", "PIDController", "reference_derivatives", "reference_modification",
    "ReferenceModification", "refmod_ppc_law",
    "refmod_rate", "refmod_states", "RefModPPCLaw", "standard_ppc_law", "StandardPPCLaw",
]
