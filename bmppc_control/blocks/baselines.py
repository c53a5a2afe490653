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
- :func:`lqr_controller`: LQR on the plant's linearization, a python-control
  static gain.
- :func:`pid_controller`: decentralized PID with back-calculation anti-windup.
"""

from __future__ import annotations

from collections.abc import Sequence

import control as ct
import numpy as np
from control import NonlinearIOSystem, StateSpace
from numpy.typing import ArrayLike

from .._signals import param_key, state_names, vector
from .._validation import (
    channel_form,
    check_int,
    finite_array,
    positive_scalar,
    real_scalar,
    step_form,
)
from .law import StaticPPCLaw, channel_count, checked_rho, gain_vector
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


def lqr_controller(plant: NonlinearIOSystem, Q: ArrayLike, R: ArrayLike, *,
                   xeq: ArrayLike | None = None, ueq: ArrayLike | None = None, t: float = 0.0,
                   name: str = "lqr") -> StateSpace:
    """LQR state feedback on the plant's linearization, tracking yd with a reference gain.

    With (A, B) from `control.linearize` at (xeq, ueq, t) and K from
    `control.lqr` with weights Q, R, the block is u = -K x + N yd, where
    N = -(C (A - B K)^{-1} B)^{-1} and C picks x_1 (unit DC gain from yd to
    y = x_1 on the linearization). No derivative of yd is used, as for the
    PPC laws. The saturation stays in the loop.

    Parameters
    ----------
    plant : NonlinearIOSystem
        Inputs ``usat[j]``, states and outputs ``x{i}[j]`` with x_1 first.
    Q : array_like, shape (nx, nx)
        State weight (positive semidefinite).
    R : array_like, shape (m, m)
        Input weight (positive definite).
    xeq, ueq : array_like, optional
        Linearization point (default the origin).
    t : float, optional
        Linearization time (default 0).
    name : str, optional
        Block name (default ``"lqr"``).

    Returns
    -------
    control.StateSpace
        A static gain with inputs ``x{i}[j]``, ``yd[j]`` and outputs
        ``u[j]``; attributes ``K`` and ``N`` hold the gains.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import paper_plant
    >>> from bmppc_control.blocks.baselines import lqr_controller
    >>> ctrl = lqr_controller(paper_plant(), np.eye(4), np.eye(2))
    >>> ctrl.nstates, ctrl.input_labels[-2:], ctrl.output_labels
    (0, ['yd[0]', 'yd[1]'], ['u[0]', 'u[1]'])
    """
    if not isinstance(plant, NonlinearIOSystem):
        raise TypeError("plant must be a control.NonlinearIOSystem")
    nx, m = plant.nstates, plant.ninputs
    xeq = np.zeros(nx) if xeq is None else finite_array(xeq, "xeq")
    ueq = np.zeros(m) if ueq is None else finite_array(ueq, "ueq")
    Q, R = finite_array(Q, "Q"), finite_array(R, "R")
    if Q.shape != (nx, nx):
        raise ValueError(f"Q must have shape ({nx}, {nx}) (one row per plant state), got {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R must have shape ({m}, {m}) (one row per input), got {R.shape}")
    if np.any(np.linalg.eigvalsh((Q + Q.T) / 2) < -1e-12):
        raise ValueError("Q must be positive semidefinite")
    if np.any(np.linalg.eigvalsh((R + R.T) / 2) <= 0):
        raise ValueError("R must be positive definite")
    lin = ct.linearize(plant, xeq, ueq, t=t)
    K, _, _ = ct.lqr(lin.A, lin.B, Q, R)
    C = np.zeros((m, nx))
    C[:, :m] = np.eye(m)
    N = -np.linalg.inv(C @ np.linalg.solve(lin.A - lin.B @ K, lin.B))
    D = np.hstack([-K, N])
    sys = ct.ss([], [], [], D, inputs=list(plant.state_labels) + vector("yd", m),
                outputs=vector("u", m), name=name)
    sys.K, sys.N = K, N
    return sys


class PIDController(NonlinearIOSystem):
    """Decentralized PID with back-calculation anti-windup; created by :func:`pid_controller`.

    Parameters
    ----------
    kp, ki, kd, tt : ndarray, shape (m,)
        Checked gains and tracking time constants.
    m : int
        Channels.
    name : str
        Block name; the gains are ``params["<name>.kp"]`` etc.
    """

    def __init__(self, kp: np.ndarray, ki: np.ndarray, kd: np.ndarray, tt: np.ndarray, m: int,
                 name: str) -> None:
        self.m, self.use_d = m, bool(np.any(kd > 0))
        self.keys = {k: param_key(name, k) for k in ("kp", "ki", "kd", "tt")}
        x2 = vector("x2", m) if self.use_d else []
        self._off = 2 * m if self.use_d else m      # where yd starts in the inputs
        #: u depends at once on x1, x2 and yd; usat enters z' only.
        self.feedthrough = frozenset(vector("x1", m) + x2 + vector("yd", m))
        super().__init__(self._rate, self._output,
                         inputs=vector("x1", m) + x2 + vector("yd", m) + vector("usat", m),
                         states=vector("z", m), outputs=vector("u", m),
                         params={self.keys["kp"]: kp, self.keys["ki"]: ki,
                                 self.keys["kd"]: kd, self.keys["tt"]: tt}, name=name)

    def _gain(self, p, name: str) -> np.ndarray:
        """Gain `name` of `p` as its (m,) vector (unchecked: python-control's callbacks),
        by the rule :func:`_pid_gain` checks it with."""
        return channel_form(p[self.keys[name]], self.keys[name], self.m)

    def _signal(self, u, z, p):
        """(e, v): the error yd - x1 and the unsaturated command kp e + z - kd x2."""
        m, off = self.m, self._off
        x2 = u[m:2 * m] if self.use_d else np.zeros(m)
        return pid_command(u[:m], x2, u[off:off + m], z, self._gain(p, "kp"),
                           self._gain(p, "kd"))

    def _rate(self, t, z, u, params):
        e, v = self._signal(u, z, params)
        return pid_rate(e, v, u[self._off + self.m:], self._gain(params, "ki"),
                        self._gain(params, "tt"))

    def _output(self, t, z, u, params):
        return self._signal(u, z, params)[1]

    def checked_params(self, params: dict | None = None) -> dict:
        """This block's ``params`` under `params`, checked as at construction (kd keeps
        its zero pattern: the derivative input x2 is part of the block's structure)."""
        p = self.params if params is None else {**self.params, **params}
        k = self.keys
        out = {k["kp"]: _pid_gain(p[k["kp"]], k["kp"], self.m),
               k["ki"]: _pid_gain(p[k["ki"]], k["ki"], self.m),
               k["kd"]: _pid_gain(p[k["kd"]], k["kd"], self.m, allow_zero=True),
               k["tt"]: _pid_gain(p[k["tt"]], k["tt"], self.m)}
        if bool(np.any(out[k["kd"]] > 0)) != self.use_d:
            raise ValueError(f"{k['kd']} = {out[k['kd']].tolist()} changes whether the PID "
                             "has a derivative term, which is fixed when the block is built "
                             "(its x2 inputs); build another pid_controller instead")
        return out


def pid_command(x1: np.ndarray, x2: np.ndarray, yd: np.ndarray, z: np.ndarray, kp, kd
                ) -> tuple[np.ndarray, np.ndarray]:
    """(e, v) of :func:`pid_controller`: e = yd - x1 and v = kp e + z - kd x2 (x2 = 0 with
    no derivative term). Written for numpy and numba alike."""
    e = yd - x1
    return e, kp * e + z - kd * x2


def pid_rate(e: np.ndarray, v: np.ndarray, usat: np.ndarray, ki, tt) -> np.ndarray:
    """z' = ki e + (usat - v) / tt: the integral with back-calculation anti-windup."""
    return ki * e + (usat - v) / tt


def _pid_gain(v, label: str, m: int, allow_zero: bool = False) -> np.ndarray:
    arr = np.array(channel_form(finite_array(v, label), label, m), dtype=float)
    if np.any(arr < 0) or (not allow_zero and np.any(arr == 0)):
        raise ValueError(f"{label} must be {'>= 0' if allow_zero else '> 0'}, "
                         f"got {arr.tolist()}")
    return arr


def pid_controller(kp: ArrayLike, ki: ArrayLike, kd: ArrayLike, m: int, *,
                   tt: ArrayLike | None = None, name: str = "pid") -> PIDController:
    """Decentralized PID per channel with back-calculation anti-windup.

    With e_j = yd_j - x_{1,j}: u_j = kp e_j + z_j - kd x_{2,j} (derivative on
    the measurement x_2 = x_1', so no derivative of yd) and
    z_j' = ki e_j + (usat_j - u_j) / tt (Astrom & Hagglund's back-calculation).

    Parameters
    ----------
    kp, ki, kd : float or array_like, shape (m,)
        Gains (kp, ki > 0, kd >= 0). With kd = 0 the block does not read x2.
    m : int
        Channels.
    tt : float or array_like, optional
        Tracking time constant > 0 (default sqrt(Ti Td) with Ti = kp/ki,
        Td = kd/kp, or Ti when kd = 0).
    name : str, optional
        Block name (default ``"pid"``); gains are ``params["<name>.kp"]`` etc.

    Returns
    -------
    PIDController
        Inputs ``x1[j]``, (``x2[j]``), ``yd[j]``, ``usat[j]``; states ``z[j]``;
        outputs ``u[j]``.

    Examples
    --------
    >>> from bmppc_control.blocks.baselines import pid_controller
    >>> pid = pid_controller(25.0, 27.0, 8.0, m=1)
    >>> pid.input_labels, pid.state_labels
    (['x1[0]', 'x2[0]', 'yd[0]', 'usat[0]'], ['z[0]'])
    >>> pid.output(0.0, [0.5], [0.0, 1.0, 1.0, 0.0]).tolist()   # 25*1 + 0.5 - 8*1
    [17.5]
    """
    m = check_int(m, "m")

    kp, ki = _pid_gain(kp, "kp", m), _pid_gain(ki, "ki", m)
    kd = _pid_gain(kd, "kd", m, allow_zero=True)
    ti = kp / ki
    tt = np.where(kd > 0, np.sqrt(ti * kd / kp), ti) if tt is None else _pid_gain(tt, "tt", m)
    return PIDController(kp, ki, kd, tt, m, name)


__all__ = [
    "lqr_controller", "modification_names", "pid_command", "pid_controller", "pid_rate",
    "PIDController", "reference_modification", "ReferenceModification", "refmod_ppc_law",
    "refmod_rate", "refmod_states", "RefModPPCLaw", "standard_ppc_law", "StandardPPCLaw",
]
