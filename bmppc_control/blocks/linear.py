"""Linear baselines with the core's signal names: two-degree-of-freedom LQR, LQI and PID.

A linear controller that is to follow y_d needs more than y_d itself: the
states that must be non-zero along the reference (x_2 = y_d' on a chain of
integrators) are errors to a law that sees only y_d. A practitioner gives
such a controller the reference's derivatives, computed from y_d alone by a
filter; :func:`reference_derivatives` is that filter, and the controllers
here read its outputs ``yd_d{k}[j]``, the k-th filtered derivative of
``yd[j]``. BM-PPC gets y_d only; the comparison says so.

- :func:`reference_derivatives`: y_d -> filtered derivatives, s^k / (tau s + 1)^k.
- :func:`reference_feedforward`: the state x_r and input u_r along the
  reference on a linearization, as linear maps of (y_d, y_d', ..., y_d^(n)).
- :func:`lqr_controller`: u = u_r - K (x - x_r) (or the one-degree-of-freedom
  u = -K x + N y_d), a python-control static gain (:class:`LQRController`).
- :func:`lqi_controller`: LQR with integral action on e = x_1 - y_d and
  back-calculation anti-windup, a python-control state-space block
  (:class:`LQIController`).
- :func:`pid_controller`: decentralized PID, the derivative on the error or
  on the measurement, with back-calculation or conditional integration.
"""

from __future__ import annotations

import control as ct
import numpy as np
from control import NonlinearIOSystem, StateSpace
from numpy.typing import ArrayLike

from .._signals import param_key, vector
from .._validation import channel_form, check_int, finite_array, positive_scalar

#: Anti-windup schemes of :func:`pid_controller`, with their kernel codes.
ANTI_WINDUP = {"back-calculation": 0, "conditional": 1, "none": 2}
#: Where :func:`pid_controller` takes its derivative.
DERIVATIVE = ("error", "measurement")


# ----------------------------------------------------------------------------
# reference derivatives: what the linear controllers get beside y_d
# ----------------------------------------------------------------------------

def derivative_names(order: int, m: int) -> list[str]:
    """``yd_d1[0] .. yd_d{order}[m-1]``: the filtered derivatives of y_d, order-major."""
    return [s for k in range(1, order + 1) for s in vector(f"yd_d{k}", m)]


def reference_derivatives(m: int, order: int = 1, tau: float = 0.01, *,
                          name: str = "yd_filter") -> StateSpace:
    """A filter giving the first `order` derivatives of y_d from y_d alone.

    Per channel, a chain of `order` first-order differentiators
    D(s) = s / (tau s + 1): ``yd_d1 = D yd``, ``yd_d{k+1} = D yd_d{k}``, so
    ``yd_d{k}`` is y_d^(k) filtered by 1 / (tau s + 1)^k (a lag of about
    k tau). At rest for a constant y_d0 (the state
    :func:`filter_rest_state` gives) it outputs zeros; started at zero it
    differentiates the step from 0 to y_d(0), a 1 / tau kick.

    Parameters
    ----------
    m : int
        Channels.
    order : int, optional
        Highest derivative (default 1).
    tau : float, optional
        Filter time constant (s), > 0 (default 10 ms).
    name : str, optional
        Block name (default ``"yd_filter"``).

    Returns
    -------
    control.StateSpace
        Inputs ``yd[j]``; states ``w{k}[j]``; outputs ``yd_d{k}[j]``.
        :func:`filter_rest_state` gives its state at rest on a constant y_d0.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control.blocks.linear import reference_derivatives
    >>> f = reference_derivatives(1, order=2, tau=0.01)
    >>> f.output_labels, f.state_labels
    (['yd_d1[0]', 'yd_d2[0]'], ['w1[0]', 'w2[0]'])
    >>> import control as ct
    >>> w = np.logspace(-1, 1, 3)     # the first output is s / (0.01 s + 1)
    >>> h = ct.ss2tf(f[0, 0])(1j * w)
    >>> np.allclose(h, 1j * w / (0.01j * w + 1))
    True
    """
    m, order = check_int(m, "m"), check_int(order, "order")
    tau = positive_scalar(tau, "tau")
    # per channel: w_k' = (in_k - w_k) / tau, out_k = (in_k - w_k) / tau, in_1 = yd,
    # in_{k+1} = out_k; written for all channels at once, order-major
    n = order * m
    A, B = np.zeros((n, n)), np.zeros((n, m))
    C, D = np.zeros((n, n)), np.zeros((n, m))
    # out_k = (1/tau)^k yd - sum_{l <= k} (1/tau)^(k - l + 1) w_l: the chain unrolled
    for k in range(order):
        rows = slice(k * m, (k + 1) * m)
        D[rows] = np.eye(m) / tau ** (k + 1)
        for ell in range(k + 1):
            C[rows, ell * m:(ell + 1) * m] = -np.eye(m) / tau ** (k - ell + 1)
    # w_k' = out_k (the differentiator's state moves at its output's value)
    A[:], B[:] = C, D
    return ct.ss(A, B, C, D, inputs=vector("yd", m), outputs=derivative_names(order, m),
                 states=[s for k in range(1, order + 1) for s in vector(f"w{k}", m)],
                 name=name)


def filter_rest_state(filt: StateSpace, yd0: ArrayLike) -> np.ndarray:
    """The state of a :func:`reference_derivatives` filter at rest on the constant y_d0:
    w_1 = y_d0 (its derivative outputs are then zero), the higher w_k = 0."""
    yd0 = finite_array(yd0, "yd0").reshape(-1)
    x = np.zeros(filt.nstates)
    x[:yd0.size] = yd0
    if np.max(np.abs(filt.C @ x + filt.D @ yd0), initial=0.0) > 1e-9 * (1 + np.max(np.abs(yd0))):
        raise ValueError(f"block {filt.name!r} is not a reference_derivatives filter")
    return x


def loop_initial_state(loop: NonlinearIOSystem, yd0: ArrayLike,
                       plant_X0: ArrayLike | None = None) -> np.ndarray:
    """An interconnection's initial state with every :func:`reference_derivatives` filter
    at rest on y_d(0) = `yd0` (:func:`filter_rest_state`), the plant (the first states,
    as :func:`~bmppc_control.closed_loop` orders them) at `plant_X0` when given, the rest
    at zero.

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> from bmppc_control.blocks.linear import loop_initial_state
    >>> sc = paper_example("pid")
    >>> loop_initial_state(sc.closed_loop, [0.0, 1.0], [-1, 1.6, 0, 0]).tolist()
    [-1.0, 1.6, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    """
    yd0 = finite_array(yd0, "yd0").reshape(-1)
    x0 = np.zeros(loop.nstates)
    if plant_X0 is not None:
        plant_X0 = finite_array(plant_X0, "plant_X0").reshape(-1)
        x0[:plant_X0.size] = plant_X0
    names = vector("yd", yd0.size)
    for sub, at in zip(getattr(loop, "syslist", ()), getattr(loop, "state_offset", ()),
                       strict=True):
        if isinstance(sub, StateSpace) and sub.nstates and list(sub.input_labels) == names \
                and all(s.startswith("yd_d") for s in sub.output_labels):
            x0[at:at + sub.nstates] = filter_rest_state(sub, yd0)
    return x0


# ----------------------------------------------------------------------------
# the reference's state and input on a linearization (the feedforward)
# ----------------------------------------------------------------------------

def reference_feedforward(A: ArrayLike, B: ArrayLike, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Maps from (y_d, y_d', ..., y_d^(n)) to the state x_r and input u_r that follow it.

    On a linearization with the strict-feedback structure of eq. (1),
    x_i' = sum_{l <= i+1} A_{i,l} x_l (+ B_n u at i = n), with x_1 = y, the
    exact-tracking state and input are found step by step:
    x_{1,r} = y_d, x_{i+1,r} = A_{i,i+1}^{-1} (x_{i,r}' - sum_{l <= i} A_{i,l} x_{l,r}),
    u_r = B_n^{-1} (x_{n,r}' - sum_{l <= n} A_{n,l} x_{l,r}), every term a
    linear map of the derivatives D = [y_d; y_d'; ...; y_d^(n)].

    Parameters
    ----------
    A : array_like, shape (n m, n m)
    B : array_like, shape (n m, m)
    m : int
        Channels (x_1 is the first m states).

    Returns
    -------
    Mx : ndarray, shape (n m, (n + 1) m)
        x_r = Mx D.
    Mu : ndarray, shape (m, (n + 1) m)
        u_r = Mu D.

    Raises
    ------
    ValueError
        If the linearization is not a strict-feedback chain (A_{i,l} != 0 for
        l > i + 1, B outside step n) or a coupling A_{i,i+1} or B_n is singular.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control.blocks.linear import reference_feedforward
    >>> A = np.array([[0.0, 1.0], [-2.0, -1.0]]); B = np.array([[0.0], [1.0]])
    >>> Mx, Mu = reference_feedforward(A, B, 1)   # x'' + x' + 2x = u
    >>> Mx.tolist(), Mu.tolist()                  # x_r = (yd, yd'), u_r = 2 yd + yd' + yd''
    ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [[2.0, 1.0, 1.0]])
    """
    A, B = finite_array(A, "A"), finite_array(B, "B")
    m = check_int(m, "m")
    nx = A.shape[0]
    if A.shape != (nx, nx) or nx % m or B.shape != (nx, m):
        raise ValueError(f"A must be square with a multiple of m = {m} rows and B (rows, m); "
                         f"got A {A.shape}, B {B.shape}")
    n = nx // m
    blk = [slice(i * m, (i + 1) * m) for i in range(n)]
    scale = max(1.0, float(np.max(np.abs(A))), float(np.max(np.abs(B))))
    for i in range(n):
        if np.any(np.abs(A[blk[i], (i + 2) * m:]) > 1e-9 * scale):
            raise ValueError(f"the linearization is not a strict-feedback chain: step {i + 1} "
                             f"reads states beyond step {i + 2}")
        if i < n - 1 and np.any(np.abs(B[blk[i]]) > 1e-9 * scale):
            raise ValueError(f"the input enters step {i + 1}; a strict-feedback plant takes "
                             f"it at step n = {n} only")

    def shift(P):                   # d/dt of P D: the coefficient of y_d^(k) moves to k + 1
        out = np.zeros_like(P)
        out[:, m:] = P[:, :-m]
        return out

    def solve(M, rhs, what):
        if np.linalg.cond(M) > 1e12:
            raise ValueError(f"{what} is singular on the linearization; the reference "
                             "feedforward needs it invertible")
        return np.linalg.solve(M, rhs)

    P = [np.hstack([np.eye(m), np.zeros((m, n * m))])]
    for i in range(n):
        rest = shift(P[i]) - sum(A[blk[i], blk[ell]] @ P[ell] for ell in range(i + 1))
        if i < n - 1:
            P.append(solve(A[blk[i], blk[i + 1]], rest, f"A_{{{i + 1},{i + 2}}}"))
        else:
            Mu = solve(B[blk[i]], rest, f"B_{n} (the input gain)")
    return np.vstack(P), Mu


def _linearization(plant, xeq, ueq, t):
    """(A, B, m, n) of `plant` at (xeq, ueq, t), with checked arguments."""
    if not isinstance(plant, NonlinearIOSystem):
        raise TypeError("plant must be a control.NonlinearIOSystem")
    nx, nu = plant.nstates, plant.ninputs
    m = int(getattr(plant, "m", nu))
    if nx % m:
        raise ValueError(f"plant {plant.name!r} has {nx} states, not a multiple of its "
                         f"{m} channels")
    xeq = np.zeros(nx) if xeq is None else finite_array(xeq, "xeq").reshape(-1)
    ueq = np.zeros(nu) if ueq is None else finite_array(ueq, "ueq").reshape(-1)
    if xeq.shape != (nx,) or ueq.shape != (nu,):
        raise ValueError(f"xeq must have {nx} values and ueq {nu}; got {xeq.size} and "
                         f"{ueq.size}")
    lin = ct.linearize(plant, xeq, ueq, t=t)
    return np.asarray(lin.A), np.asarray(lin.B)[:, :m], m, nx // m


def _weights(Q, R, nq, m):
    Q, R = finite_array(Q, "Q"), finite_array(R, "R")
    if Q.shape != (nq, nq):
        raise ValueError(f"Q must have shape ({nq}, {nq}) (one row per weighted state), "
                         f"got {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R must have shape ({m}, {m}) (one row per input), got {R.shape}")
    if np.any(np.linalg.eigvalsh((Q + Q.T) / 2) < -1e-12):
        raise ValueError("Q must be positive semidefinite")
    if np.any(np.linalg.eigvalsh((R + R.T) / 2) <= 0):
        raise ValueError("R must be positive definite")
    return Q, R


def _feedforward_mode(feedforward: str) -> str:
    if feedforward not in ("reference", "dc"):
        raise ValueError(f"feedforward must be 'reference' (u_r and x_r from the filtered "
                         f"derivatives yd_d{{k}}) or 'dc' (u = -K x + N yd), got "
                         f"{feedforward!r}")
    return feedforward


# ----------------------------------------------------------------------------
# LQR and LQI
# ----------------------------------------------------------------------------

def _design_gain(value: ArrayLike) -> np.ndarray:
    """A gain of a design as a read-only float array: changing it would not change the
    matrices of the system it was built into."""
    out = np.array(value, dtype=float)
    out.setflags(write=False)
    return out


class LQRController(StateSpace):
    """LQR state feedback, a python-control static gain; created by :func:`lqr_controller`.

    A `control.StateSpace` in every respect (``control.interconnect``, the
    simulators and their compiled path take it as one), which also declares the
    gains it was built from: u = -K x + N r, so ``D = [-K, N]``.

    Parameters
    ----------
    *args
        The matrices (A, B, C, D), as `control.StateSpace` takes them.
    K : array_like, shape (m, nx)
        The state gain.
    N : array_like, shape (m, nr)
        The gain on the reference inputs r (y_d and its derivatives, or y_d).
    **kwargs
        Keywords of `control.StateSpace` (``inputs``, ``outputs``, ``name``, ...).

    Attributes
    ----------
    K : ndarray, shape (m, nx)
        The state gain (read-only).
    N : ndarray, shape (m, nr)
        The reference gain (read-only).
    """

    K: np.ndarray
    N: np.ndarray

    def __init__(self, *args: ArrayLike, K: ArrayLike, N: ArrayLike, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.K, self.N = _design_gain(K), _design_gain(N)


class LQIController(StateSpace):
    """LQR with integral action and back-calculation anti-windup, a python-control
    state-space block; created by :func:`lqi_controller`.

    A `control.StateSpace` in every respect, which also declares its design:
    u = u_r - K (x - x_r) - K_i z (or -K x + N y_d - K_i z), the integral states
    z relaxing toward the applied input at rate 1 / tt.

    Parameters
    ----------
    *args
        The matrices (A, B, C, D), as `control.StateSpace` takes them.
    K : array_like, shape (m, nx)
        The state gain.
    Ki : array_like, shape (m, m)
        The gain on the integral states.
    N : array_like, shape (m, nr)
        The gain on the reference inputs.
    tt : float
        The tracking time constant of the anti-windup (s).
    **kwargs
        Keywords of `control.StateSpace`.

    Attributes
    ----------
    K, Ki, N : ndarray
        The gains (read-only).
    tt : float
        The tracking time constant (s).
    """

    K: np.ndarray
    Ki: np.ndarray
    N: np.ndarray
    tt: float

    def __init__(self, *args: ArrayLike, K: ArrayLike, Ki: ArrayLike, N: ArrayLike, tt: float,
                 **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.K, self.Ki, self.N = _design_gain(K), _design_gain(Ki), _design_gain(N)
        self.tt = float(tt)


def lqr_controller(plant: NonlinearIOSystem, Q: ArrayLike, R: ArrayLike, *,
                   feedforward: str = "reference", xeq: ArrayLike | None = None,
                   ueq: ArrayLike | None = None, t: float = 0.0,
                   name: str = "lqr") -> LQRController:
    """LQR state feedback on the plant's linearization, with reference feedforward.

    With (A, B) from `control.linearize` at (xeq, ueq, t) and K from
    `control.lqr` with weights Q, R:

    - ``feedforward="reference"`` (default, two degrees of freedom):
      u = u_r - K (x - x_r), where x_r = Mx D and u_r = Mu D are the state
      and input that follow y_d on the linearization
      (:func:`reference_feedforward`) and D = (y_d, yd_d1, ..., yd_dn) holds
      y_d and its filtered derivatives (:func:`reference_derivatives` of
      order n gives them);
    - ``feedforward="dc"``: u = -K x + N y_d with N = -(C (A - B K)^{-1} B)^{-1}
      (unit DC gain from y_d to y = x_1; no derivative of y_d used).

    The law is written in the plant's own coordinates (exact for a
    linearization at an equilibrium at the origin). The saturation stays in
    the loop.

    Parameters
    ----------
    plant : NonlinearIOSystem
        Inputs ``usat[j]``, states ``x{i}[j]`` with x_1 first.
    Q : array_like, shape (nx, nx)
        State weight (positive semidefinite).
    R : array_like, shape (m, m)
        Input weight (positive definite).
    feedforward : {"reference", "dc"}, optional
    xeq, ueq : array_like, optional
        Linearization point (default the origin).
    t : float, optional
        Linearization time (default 0).
    name : str, optional
        Block name (default ``"lqr"``).

    Returns
    -------
    LQRController
        A static gain (a `control.StateSpace`) with inputs ``x{i}[j]``,
        ``yd[j]`` (and ``yd_d{k}[j]``, k = 1..n, with reference feedforward)
        and outputs ``u[j]``; attributes ``K`` (the state gain) and ``N``
        (the gain on the reference inputs).

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import paper_plant
    >>> from bmppc_control.blocks.linear import lqr_controller
    >>> ctrl = lqr_controller(paper_plant(), np.eye(4), np.eye(2))
    >>> ctrl.nstates, ctrl.input_labels[4:], ctrl.output_labels
    (0, ['yd[0]', 'yd[1]', 'yd_d1[0]', 'yd_d1[1]', 'yd_d2[0]', 'yd_d2[1]'], ['u[0]', 'u[1]'])
    >>> ctrl.K.shape, bool(np.array_equal(ctrl.D, np.hstack([-ctrl.K, ctrl.N])))
    ((2, 4), True)
    >>> lqr_controller(paper_plant(), np.eye(4), np.eye(2), feedforward="dc").input_labels[4:]
    ['yd[0]', 'yd[1]']
    """
    feedforward = _feedforward_mode(feedforward)
    A, B, m, n = _linearization(plant, xeq, ueq, t)
    Q, R = _weights(Q, R, A.shape[0], m)
    K, _, _ = ct.lqr(A, B, Q, R)
    if feedforward == "dc":
        C = np.zeros((m, A.shape[0]))
        C[:, :m] = np.eye(m)
        N = -np.linalg.inv(C @ np.linalg.solve(A - B @ K, B))
        refs = vector("yd", m)
    else:
        Mx, Mu = reference_feedforward(A, B, m)
        N = Mu + K @ Mx
        refs = vector("yd", m) + derivative_names(n, m)
    return LQRController([], [], [], np.hstack([-K, N]), K=K, N=N,
                         inputs=list(plant.state_labels) + refs, outputs=vector("u", m),
                         name=name)


def lqi_controller(plant: NonlinearIOSystem, Q: ArrayLike, R: ArrayLike, Qi: ArrayLike, *,
                   tt: float | None = None, feedforward: str = "reference",
                   xeq: ArrayLike | None = None, ueq: ArrayLike | None = None, t: float = 0.0,
                   name: str = "lqi") -> LQIController:
    """LQR with integral action (LQI) and back-calculation anti-windup.

    On the linearization (A, B), augmented with z' = x_1 - y_d, `control.lqr`
    with weights diag(Q, Qi) and R gives [K, K_i], and
    u = u_r - K (x - x_r) - K_i z (``feedforward="dc"``: u = -K x + N y_d - K_i z,
    N as in :func:`lqr_controller`). Anti-windup by back-calculation:
    z' = (x_1 - y_d) + K_i^{-1} (u - usat) / tt, so a saturated command
    relaxes toward the applied one at rate 1 / tt instead of winding up.
    The block is linear, a python-control state-space system.

    Parameters
    ----------
    plant : NonlinearIOSystem
        Inputs ``usat[j]``, states ``x{i}[j]`` with x_1 first.
    Q : array_like, shape (nx, nx)
    R : array_like, shape (m, m)
    Qi : array_like, shape (m, m)
        Weight of the integral states (positive semidefinite).
    tt : float, optional
        Tracking time constant (s), > 0 (default: the reciprocal of the magnitude
        of the slowest closed-loop pole of the linearization, the loop's own time
        scale).
    feedforward : {"reference", "dc"}, optional
        As for :func:`lqr_controller`.
    xeq, ueq, t : optional
        Linearization point and time.
    name : str, optional
        Block name (default ``"lqi"``).

    Returns
    -------
    LQIController
        A `control.StateSpace` with inputs ``x{i}[j]``, ``yd[j]``
        (``yd_d{k}[j]``), ``usat[j]``; states ``z[j]``; outputs ``u[j]``;
        attributes ``K``, ``Ki``, ``N``, ``tt``.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import paper_plant
    >>> from bmppc_control.blocks.linear import lqi_controller
    >>> c = lqi_controller(paper_plant(), np.eye(4), np.eye(2), np.eye(2), tt=0.1)
    >>> c.state_labels, c.input_labels[-2:]
    (['z[0]', 'z[1]'], ['usat[0]', 'usat[1]'])
    >>> c.Ki.shape, c.tt
    ((2, 2), 0.1)
    """
    feedforward = _feedforward_mode(feedforward)
    A, B, m, n = _linearization(plant, xeq, ueq, t)
    nx = A.shape[0]
    Q, R = _weights(Q, R, nx, m)
    Qi = finite_array(Qi, "Qi")
    if Qi.shape != (m, m) or np.any(np.linalg.eigvalsh((Qi + Qi.T) / 2) < -1e-12):
        raise ValueError(f"Qi must be a positive semidefinite ({m}, {m}) matrix, got shape "
                         f"{Qi.shape}")
    C1 = np.hstack([np.eye(m), np.zeros((m, nx - m))])
    Aa = np.block([[A, np.zeros((nx, m))], [C1, np.zeros((m, m))]])
    Ba = np.vstack([B, np.zeros((m, m))])
    Ka, _, poles = ct.lqr(Aa, Ba, np.block([[Q, np.zeros((nx, m))], [np.zeros((m, nx)), Qi]]), R)
    K, Ki = Ka[:, :nx], Ka[:, nx:]
    if np.linalg.cond(Ki) > 1e12:
        raise ValueError("the integral gain K_i is singular (raise Qi): back-calculation "
                         "needs it invertible")
    if tt is None:
        tt = 1.0 / float(np.min(np.abs(np.real(poles))))
    tt = positive_scalar(tt, "tt")
    if feedforward == "dc":
        N = -np.linalg.inv(C1 @ np.linalg.solve(A - B @ K, B))
        refs = vector("yd", m)
        Ey = np.hstack([-np.eye(m)])                  # e = x1 - yd from the yd inputs
    else:
        Mx, Mu = reference_feedforward(A, B, m)
        N = Mu + K @ Mx
        refs = vector("yd", m) + derivative_names(n, m)
        Ey = np.hstack([-np.eye(m), np.zeros((m, n * m))])
    # u = Dx x + N r - Ki z;  z' = C1 x + Ey r + Ki^{-1} (u - usat) / tt
    Kinv = np.linalg.inv(Ki)
    Du = np.hstack([-K, N, np.zeros((m, m))])           # u's dependence on [x, r, usat]
    Bz = np.hstack([C1, Ey, np.zeros((m, m))]) + Kinv @ (Du - np.hstack(
        [np.zeros((m, nx + N.shape[1])), np.eye(m)])) / tt
    Az = -np.eye(m) / tt                               # Ki^{-1} (-Ki z) / tt
    return LQIController(Az, Bz, -Ki, Du, K=K, Ki=Ki, N=N, tt=tt,
                         inputs=list(plant.state_labels) + refs + vector("usat", m),
                         states=vector("z", m), outputs=vector("u", m), name=name)


# ----------------------------------------------------------------------------
# PID
# ----------------------------------------------------------------------------

class PIDController(NonlinearIOSystem):
    """Decentralized PID with anti-windup; created by :func:`pid_controller`.

    Parameters
    ----------
    kp, ki, kd, tt : ndarray, shape (m,)
        Checked gains and tracking time constants.
    m : int
        Channels.
    derivative : {"error", "measurement"}
        Where the derivative is taken.
    anti_windup : {"back-calculation", "conditional", "none"}
    name : str
        Block name; the gains are ``params["<name>.kp"]`` etc.
    """

    def __init__(self, kp: np.ndarray, ki: np.ndarray, kd: np.ndarray, tt: np.ndarray, m: int,
                 name: str, derivative: str = "measurement",
                 anti_windup: str = "back-calculation") -> None:
        self.m, self.use_d = m, bool(np.any(kd > 0))
        self.derivative, self.anti_windup = derivative, anti_windup
        #: reads the filtered yd' (derivative on the error)
        self.use_ref_d = self.use_d and derivative == "error"
        self.aw = ANTI_WINDUP[anti_windup]
        self.keys = {k: param_key(name, k) for k in ("kp", "ki", "kd", "tt")}
        x2 = vector("x2", m) if self.use_d else []
        rd = vector("yd_d1", m) if self.use_ref_d else []
        self._off = 2 * m if self.use_d else m      # where yd starts in the inputs
        #: u depends at once on x1, x2, yd (and yd_d1); usat enters z' only.
        self.feedthrough = frozenset(vector("x1", m) + x2 + vector("yd", m) + rd)
        super().__init__(self._rate, self._output,
                         inputs=vector("x1", m) + x2 + vector("yd", m) + rd + vector("usat", m),
                         states=vector("z", m), outputs=vector("u", m),
                         params={self.keys["kp"]: kp, self.keys["ki"]: ki,
                                 self.keys["kd"]: kd, self.keys["tt"]: tt}, name=name)

    def _gain(self, p, name: str) -> np.ndarray:
        """Gain `name` of `p` as its (m,) vector (unchecked: python-control's callbacks),
        by the rule :func:`_pid_gain` checks it with."""
        return channel_form(p[self.keys[name]], self.keys[name], self.m)

    def _parts(self, u):
        """(x1, x2, yd, yd', usat) of the input vector (zeros for what the block does not read)."""
        return pid_inputs(np.asarray(u, dtype=float), self.m, int(self.use_d),
                          int(self.use_ref_d))

    def _signal(self, u, z, p):
        """(e, v): the error yd - x1 and the unsaturated command kp e + z + kd (yd' - x2)."""
        x1, x2, yd, ydd, _ = self._parts(u)
        return pid_command(x1, x2, yd, ydd, z, self._gain(p, "kp"), self._gain(p, "kd"))

    def _rate(self, t, z, u, params):
        e, v = self._signal(u, z, params)
        return pid_rate(e, v, self._parts(u)[4], self._gain(params, "ki"),
                        self._gain(params, "tt"), self.aw)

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


def pid_inputs(u: np.ndarray, m: int, d: int, rd: int) -> tuple:
    """(x1, x2, yd, yd', usat) from the PID's inputs ``[x1, (x2), yd, (yd_d1), usat]``
    (x2 when `d`, yd_d1 when `rd`; zeros for the absent ones). Written for numpy and
    numba alike."""
    x2, ydd = np.zeros(m), np.zeros(m)
    off = m
    if d:
        x2[:] = u[m:2 * m]
        off = 2 * m
    yd = u[off:off + m]
    off += m
    if rd:
        ydd[:] = u[off:off + m]
        off += m
    return u[:m], x2, yd, ydd, u[off:off + m]


def pid_command(x1: np.ndarray, x2: np.ndarray, yd: np.ndarray, ydd: np.ndarray,
                z: np.ndarray, kp, kd) -> tuple[np.ndarray, np.ndarray]:
    """(e, v) of :func:`pid_controller`: e = yd - x1 and v = kp e + z + kd (yd' - x2), with
    x2 the measured x1' (zero without a derivative term) and yd' the filtered derivative
    (zero for the derivative on the measurement). Written for numpy and numba alike."""
    e = yd - x1
    return e, kp * e + z + kd * (ydd - x2)


def pid_rate(e: np.ndarray, v: np.ndarray, usat: np.ndarray, ki, tt, aw: int) -> np.ndarray:
    """z' of :func:`pid_controller`, by anti-windup scheme `aw` (:data:`ANTI_WINDUP`):
    0, back-calculation (Astrom & Hagglund): z' = ki e + (usat - v) / tt;
    1, conditional integration: z' = ki e, but 0 on a channel whose command is
    saturated and whose error drives it further in (ki e (v - usat) > 0);
    2, none: z' = ki e. Written for numpy and numba alike."""
    if aw == 0:
        return ki * e + (usat - v) / tt
    dz = ki * e
    if aw == 1:
        for j in range(dz.size):
            if v[j] != usat[j] and dz[j] * (v[j] - usat[j]) > 0:
                dz[j] = 0.0
    return dz


def _pid_gain(v, label: str, m: int, allow_zero: bool = False) -> np.ndarray:
    arr = np.array(channel_form(finite_array(v, label), label, m), dtype=float)
    if np.any(arr < 0) or (not allow_zero and np.any(arr == 0)):
        raise ValueError(f"{label} must be {'>= 0' if allow_zero else '> 0'}, "
                         f"got {arr.tolist()}")
    return arr


def pid_controller(kp: ArrayLike, ki: ArrayLike, kd: ArrayLike, m: int, *,
                   tt: ArrayLike | None = None, derivative: str = "measurement",
                   anti_windup: str = "back-calculation", name: str = "pid") -> PIDController:
    """Decentralized PID per channel with anti-windup.

    With e_j = yd_j - x_{1,j}: u_j = kp e_j + z_j + kd (yd'_j - x_{2,j}), where
    x_2 = x_1' is the measured derivative and yd' the filtered derivative
    ``yd_d1[j]`` of :func:`reference_derivatives` (``derivative="error"``:
    kd e'), or yd' = 0 (``derivative="measurement"``: u = kp e + z - kd x_2,
    no derivative of yd needed). The integral z_j' = ki e_j is protected by
    back-calculation, z' = ki e + (usat - u) / tt (Astrom & Hagglund), by
    conditional integration, or not at all (``anti_windup``).

    Parameters
    ----------
    kp, ki, kd : float or array_like, shape (m,)
        Gains (kp, ki > 0, kd >= 0). With kd = 0 the block does not read x2.
    m : int
        Channels.
    tt : float or array_like, optional
        Tracking time constant > 0 (default sqrt(Ti Td) with Ti = kp/ki,
        Td = kd/kp, or Ti when kd = 0); used by back-calculation.
    derivative : {"measurement", "error"}, optional
        Derivative on the measurement (default) or on the error.
    anti_windup : {"back-calculation", "conditional", "none"}, optional
    name : str, optional
        Block name (default ``"pid"``); gains are ``params["<name>.kp"]`` etc.

    Returns
    -------
    PIDController
        Inputs ``x1[j]``, (``x2[j]``), ``yd[j]``, (``yd_d1[j]``), ``usat[j]``;
        states ``z[j]``; outputs ``u[j]``.

    Examples
    --------
    >>> from bmppc_control.blocks.linear import pid_controller
    >>> pid = pid_controller(25.0, 27.0, 8.0, m=1)
    >>> pid.input_labels, pid.state_labels
    (['x1[0]', 'x2[0]', 'yd[0]', 'usat[0]'], ['z[0]'])
    >>> pid.output(0.0, [0.5], [0.0, 1.0, 1.0, 0.0]).tolist()   # 25*1 + 0.5 - 8*1
    [17.5]
    >>> pid_controller(25.0, 27.0, 8.0, m=1, derivative="error").input_labels
    ['x1[0]', 'x2[0]', 'yd[0]', 'yd_d1[0]', 'usat[0]']
    """
    m = check_int(m, "m")
    if derivative not in DERIVATIVE:
        raise ValueError(f"derivative must be one of {list(DERIVATIVE)}, got {derivative!r}")
    if anti_windup not in ANTI_WINDUP:
        raise ValueError(f"anti_windup must be one of {list(ANTI_WINDUP)}, got {anti_windup!r}")
    kp, ki = _pid_gain(kp, "kp", m), _pid_gain(ki, "ki", m)
    kd = _pid_gain(kd, "kd", m, allow_zero=True)
    ti = kp / ki
    tt = np.where(kd > 0, np.sqrt(ti * kd / kp), ti) if tt is None else _pid_gain(tt, "tt", m)
    return PIDController(kp, ki, kd, tt, m, name, derivative, anti_windup)


__all__ = [
    "ANTI_WINDUP", "DERIVATIVE", "derivative_names", "filter_rest_state", "loop_initial_state",
    "LQIController", "lqi_controller", "LQRController", "lqr_controller", "pid_command",
    "pid_controller", "pid_inputs", "pid_rate", "PIDController", "reference_derivatives",
    "reference_feedforward",
]
