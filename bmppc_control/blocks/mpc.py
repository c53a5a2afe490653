"""A constrained MPC baseline through python-control's optimal-control module.

:func:`mpc_controller` builds a discrete-time model predictive controller
with the hard input constraint ``|u_j|`` <= ubar_j, on the problem that
`control.optimal` solves (:class:`control.optimal.OptimalControlProblem`,
the problem :func:`control.optimal.create_mpc_iosystem` wraps):

- model: the plant's linearization (`control.linearize` at (xeq, ueq, t))
  discretized under zero-order hold (`control.sample_system`), augmented
  with the reference as exogenous states r_{k+1} = r_k + dt v_k,
  v_{k+1} = v_k: y_d is extrapolated linearly over the horizon from its
  current sample and a filtered derivative of it. No preview of the future
  reference is used; the controller gets y_d and what a causal filter of
  y_d gives, as BM-PPC gets y_d;
- cost: sum_{k<N} e_k' Q e_k + (u_k - ueq)' R (u_k - ueq) + e_N' P e_N
  with e = x - [r; v; 0; ...] (`control.optimal.quadratic_cost` on the
  augmented state) and P the discrete LQR Riccati solution by default;
- constraint: ``|u_k|`` <= ubar at every step of the horizon, as bounds on the
  decision variables (the inputs of the shooting problem) or as
  `control.optimal.input_range_constraint`.

:func:`reference_derivative` is the discrete filter of y_d samples that
gives v, and :func:`mpc_loop` wires plant, saturation, reference, filter
and MPC into a :class:`~bmppc_control.blocks.sampled.SampledLoop` for
:func:`~bmppc_control.simulate_sampled`.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import threading
import time
from collections.abc import Callable

import control as ct
import control.optimal as opt
import numpy as np
from control import NonlinearIOSystem
from numpy.typing import ArrayLike

from .._signals import param_key, vector
from .._validation import check_int, finite_array, positive_scalar, real_scalar
from .reference import check_reference, reference_signal
from .sampled import SampledLoop, check_dt, sampled
from .saturation import saturation
from .wiring import require_signals

#: Ways :func:`mpc_controller` imposes |u| <= ubar.
CONSTRAINT_FORMS = ("bounds", "trajectory")


class ReferenceDerivative(NonlinearIOSystem):
    """Discrete filtered derivative of y_d samples; created by :func:`reference_derivative`."""

    m: int
    tau_key: str
    #: yd_d1[j] depends on the current sample yd[j].
    feedthrough = True

    def checked_params(self, params: dict | None = None) -> dict:
        """This block's ``params`` under `params`, checked as at construction."""
        p = self.params if params is None else {**self.params, **params}
        return {self.tau_key: positive_scalar(p[self.tau_key], self.tau_key, allow_zero=True)}


def reference_derivative(m: int, dt: float, tau: float = 0.0, *, name: str = "yd_filter"
                         ) -> ReferenceDerivative:
    """Create the discrete filtered derivative of the reference samples y_d[k].

    v_k = a v_{k-1} + (1 - a) (y_d[k] - y_d[k-1]) / dt with a = tau / (tau + dt):
    the backward-Euler discretization of s / (tau s + 1) (tau = 0: the plain
    backward difference). At the first sample (state ``started`` = 0) there
    is no previous sample and v = 0. Only past and present samples of y_d
    are used.

    Parameters
    ----------
    m : int
        Channels.
    dt : float
        Sample period (s), > 0.
    tau : float, optional
        Filter time constant (s), >= 0 (default 0).
    name : str, optional
        Block name; ``params["<name>.tau"]``.

    Returns
    -------
    ReferenceDerivative
        Discrete-time block, inputs ``yd[j]``, outputs ``yd_d1[j]``, states
        ``<name>.prev[j]``, ``<name>.v[j]``, ``<name>.started``.

    Examples
    --------
    >>> from bmppc_control.blocks.mpc import reference_derivative
    >>> f = reference_derivative(1, 0.1)
    >>> x = f.dynamics(0.0, [0.0, 0.0, 0.0], [1.0])      # first sample: v = 0
    >>> f.output(0.1, x, [1.5]).tolist()                # (1.5 - 1.0) / 0.1
    [5.0]
    """
    m, dt = check_int(m, "m"), check_dt(dt)
    key = param_key(name, "tau")
    tau = positive_scalar(tau, "tau", allow_zero=True)

    def rate(t, x, u, params):
        tau_ = real_scalar(params[key], key)
        if x[2 * m] == 0:
            return np.concatenate([u[:m], np.zeros(m), [1.0]])
        a = tau_ / (tau_ + dt)
        v = a * x[m:2 * m] + (1 - a) * (u[:m] - x[:m]) / dt
        return np.concatenate([u[:m], v, [1.0]])

    def out(t, x, u, params):
        return rate(t, x, u, params)[m:2 * m]

    states = vector(f"{name}.prev", m) + vector(f"{name}.v", m) + [f"{name}.started"]
    sys = ReferenceDerivative(rate, out, inputs=vector("yd", m), outputs=vector("yd_d1", m),
                              states=states, params={key: tau}, name=name, dt=dt)
    sys.m, sys.tau_key = m, key
    return sys


#: Held by each solve (:func:`_solve_alone`).
_SOLVE_LOCK = threading.Lock()
_BLAS = None


@contextlib.contextmanager
def _solve_alone():
    """The context of every solve: one solve at a time in the process, with BLAS on one
    thread.

    The shooting problem's linear algebra is small: a multithreaded BLAS spinning
    between SLSQP's steps made each solve about 10x slower on a 2-core machine (45 s
    against 4.7 s for 5 s of Section V). OpenBLAS's thread count holds for the whole
    process, and threadpoolctl lets one Python thread at a time set it: solves that
    overlapped would run on a thread count set and restored by each other's limits, so
    a run's plans would depend on what ran beside it. Taking turns costs little, as
    python-control's shooting problem (a Python simulation of the model per cost
    evaluation) holds the GIL for most of a solve.
    """
    global _BLAS
    with _SOLVE_LOCK:
        if _BLAS is None:
            from threadpoolctl import ThreadpoolController

            _BLAS = ThreadpoolController()
        with _BLAS.limit(limits=1, user_api="blas"):
            yield


def _no_solves() -> dict[str, int | float]:
    """The statistics before any solve."""
    return {"solves": 0, "failures": 0, "solve_time": 0.0}


class _Solving:
    """What one thread's solves of an :class:`MPCController` change, kept apart from the
    block so that threads running the same block share none of it: its own
    :class:`~control.optimal.OptimalControlProblem` (a solve writes its initial state and
    its last simulation into the problem), the last plan by the sample it was solved at,
    and the statistics of its solves."""

    __slots__ = ("ocp", "last", "stats")

    def __init__(self) -> None:
        self.ocp: opt.OptimalControlProblem | None = None    # built at the first solve
        self.last: tuple | None = None
        self.stats = _no_solves()


class MPCController(NonlinearIOSystem):
    """The receding-horizon controller of :func:`mpc_controller`, which builds it.

    One :meth:`control.optimal.OptimalControlProblem.compute_trajectory` per
    sample: the output (first move) and the next state (the optimal input
    plan, the state python-control's own MPC block keeps) come from the same
    solve, warm-started by the previous plan shifted by one step.

    The block holds its configuration only. What a solve changes (the problem
    being solved, the last plan, the statistics) is kept per thread, so one
    block can run in several threads at once, each run as it runs alone; the
    statistics a thread reads (:attr:`stats`) count that thread's solves.
    The solves themselves, of every MPC block in the process, take turns: each
    runs with BLAS on one thread, a setting OpenBLAS holds for the whole
    process (the rest of each run goes on meanwhile).

    Parameters
    ----------
    problem : callable
        ``problem() -> control.optimal.OptimalControlProblem``: builds the
        finite-horizon problem; each call returns an independent one (each
        thread solves its own).
    model : control.StateSpace
        Discrete augmented model, states [x, r, v].
    Ad, Bd : ndarray
        The plant's discretized linearization.
    P, Q, R : ndarray
        Terminal, error and input weights.
    ueq : ndarray, shape (m,)
        The input the cost is centred on.
    ubar : ndarray, shape (m,)
        Input bounds.
    horizon : int
        N >= 1 moves.
    constraint : {"bounds", "trajectory"}
        How the problem imposes ``|u|`` <= ubar.
    inputs : list of str
        Input names: the plant's states, ``yd[j]``, ``yd_d1[j]``.
    name : str
        Block name.

    Attributes
    ----------
    ocp : control.optimal.OptimalControlProblem
        The finite-horizon problem, on the augmented model ``model`` (one
        built by `problem`; the solves run on their thread's own).
    model : control.StateSpace
        Discrete augmented model, states [x, r, v].
    Ad, Bd : ndarray
        The plant's discretized linearization.
    P : ndarray
        Terminal weight on the error e_N.
    Q, R, ueq, ubar : ndarray
        As given to :func:`mpc_controller` (checked, symmetrized).
    horizon : int
        N: the number of moves optimized (N + 1 time points, the last move
        only enters the terminal point and is not used).
    constraint : str
        ``"bounds"`` or ``"trajectory"``.
    m, nx : int
        Inputs and plant states.
    x0 : ndarray
        The zero input plan, the block's initial state.
    stats : dict
        The calling thread's solve statistics (:attr:`stats`,
        :meth:`reset_stats`).
    """

    def __init__(self, problem: Callable[[], opt.OptimalControlProblem], *,
                 model: ct.StateSpace, Ad: np.ndarray, Bd: np.ndarray, P: np.ndarray,
                 Q: np.ndarray, R: np.ndarray, ueq: np.ndarray, ubar: np.ndarray, horizon: int,
                 constraint: str, inputs: list[str], name: str) -> None:
        m = ubar.size
        states = [f"{name}.plan{k}[{j}]" for j in range(m) for k in range(horizon + 1)]
        super().__init__(self._next_plan, self._first_move, inputs=inputs,
                         outputs=vector("u", m), states=states, params={}, name=name,
                         dt=model.dt)
        self._problem = problem
        self.ocp, self.model, self.Ad, self.Bd, self.P = problem(), model, Ad, Bd, P
        self.Q, self.R, self.ueq, self.ubar, self.horizon = Q, R, ueq, ubar, horizon
        self.m, self.nx, self.constraint = m, Ad.shape[0], constraint
        self.x0 = np.zeros(len(states))
        self._threads = threading.local()

    def __copy__(self) -> MPCController:
        # a shallow copy evaluates this block's callbacks, so it shares its threads' state
        out = type(self).__new__(type(self))
        out.__dict__.update(self.__dict__)
        return out

    def __getstate__(self) -> dict:
        # a deep copy (or an unpickled block) solves on its own: it starts with no
        # threads' state, which is not configuration
        state = self.__dict__.copy()
        del state["_threads"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._threads = threading.local()

    def _solving(self) -> _Solving:
        """The calling thread's solving state (made at its first use)."""
        solving = getattr(self._threads, "solving", None)
        if solving is None:
            solving = self._threads.solving = _Solving()
        return solving

    @property
    def stats(self) -> dict[str, int | float]:
        """The solve statistics of the calling thread, since its first solve or its last
        :meth:`reset_stats`.

        A new dict: ``solves`` (solves made), ``failures`` (solves the solver
        did not report successful), ``solve_time`` (seconds in the solver,
        total). Each thread counts its own solves; read them in the thread that
        ran the simulation (a sample whose plan the thread already has, as when
        the output and the update of one sample are evaluated, is no solve).

        Examples
        --------
        >>> import numpy as np
        >>> from bmppc_control import paper_plant
        >>> from bmppc_control.blocks.mpc import mpc_controller
        >>> ctrl = mpc_controller(paper_plant(), 5.0, dt=0.1, horizon=5,
        ...                       Q=np.diag([100.0, 100.0, 1.0, 1.0]), R=0.01 * np.eye(2))
        >>> z = [-1.0, 1.6, 0, 0, 0, 1, 1, 0]
        >>> u, plan = ctrl.output(0.0, ctrl.x0, z), ctrl.dynamics(0.0, ctrl.x0, z)
        >>> ctrl.stats["solves"], ctrl.stats["failures"]
        (1, 0)
        >>> ctrl.reset_stats()
        >>> ctrl.stats["solves"]
        0
        """
        return dict(self._solving().stats)

    def reset_stats(self) -> None:
        """Set the calling thread's :attr:`stats` to zero (other threads' are not changed)."""
        self._solving().stats = _no_solves()

    def plan(self, t: float, xplan: ArrayLike, u: ArrayLike) -> np.ndarray:
        """The optimal input plan (m, N + 1) at the sample (t, plan state, inputs).

        Parameters
        ----------
        t : float
            Sample instant.
        xplan : array_like, shape (m (N + 1),)
            The block's state: the previous plan, which warm-starts the solve
            shifted by one step.
        u : array_like
            The block's inputs: plant state, ``yd[j]``, ``yd_d1[j]``.

        Returns
        -------
        ndarray, shape (m, N + 1)
            Clipped to ``|u|`` <= ubar. The calling thread's plan of the same
            (t, xplan, u), when it is the last it solved, is not solved again.

        Raises
        ------
        ValueError
            For a non-finite input.
        """
        xplan = np.asarray(xplan, dtype=float).reshape(-1)
        u = np.asarray(u, dtype=float).reshape(-1)
        solving = self._solving()
        key = (float(t), xplan.tobytes(), u.tobytes())
        if solving.last is not None and solving.last[0] == key:
            return solving.last[1]
        m, nx = self.m, self.nx
        z0 = np.concatenate([u[:nx], u[nx:nx + m], u[nx + m:nx + 2 * m]])
        if not np.all(np.isfinite(z0)):
            raise ValueError(f"{self.name}: non-finite input at t = {t}: {u.tolist()}")
        guess = xplan.reshape(m, -1)
        guess = np.clip(np.hstack([guess[:, 1:], guess[:, -1:]]), -self.ubar[:, None],
                        self.ubar[:, None])
        if solving.ocp is None:
            solving.ocp = self._problem()
        stats = solving.stats
        start = time.perf_counter()
        with _solve_alone():
            res = solving.ocp.compute_trajectory(z0, initial_guess=guess, print_summary=False)
        stats["solve_time"] += time.perf_counter() - start
        stats["solves"] += 1
        inputs = np.asarray(res.inputs, dtype=float).reshape(m, -1)
        if not res.success or not np.all(np.isfinite(inputs)):
            stats["failures"] += 1
            if not np.all(np.isfinite(inputs)):
                inputs = guess
        # the solver meets the bounds to its tolerance; the command meets them exactly
        inputs = np.clip(inputs, -self.ubar[:, None], self.ubar[:, None])
        solving.last = (key, inputs)
        return inputs

    def _next_plan(self, t, x, u, params):
        """The block's update: the plan of this sample is the next state."""
        return self.plan(t, x, u).reshape(-1)

    def _first_move(self, t, x, u, params):
        """The block's output: the first move of this sample's plan."""
        return self.plan(t, x, u)[:, 0]


def _cost_gradient(Phi: np.ndarray, Gam: np.ndarray, Qbar: np.ndarray, Rbar: np.ndarray,
                   offset: np.ndarray) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``(U, z0) -> dJ/dU``, the exact gradient of the shooting cost of `control.optimal`
    for the linear model: with Z = Phi z0 + Gam U (U input-major as python-control orders
    its coefficients), J = Z' Qbar Z + U' Rbar U - 2 offset' U (+ a constant) and
    dJ/dU = 2 Gam' Qbar Z + 2 Rbar U - 2 offset."""
    GQ = Gam.T @ Qbar
    offset2 = 2.0 * offset

    def grad(U, z0):
        return 2.0 * (GQ @ (Phi @ z0 + Gam @ U) + Rbar @ U) - offset2

    return grad


def _shooting_problem(model: ct.StateSpace, timepts: np.ndarray, Qa: np.ndarray,
                      Pa: np.ndarray, R: np.ndarray, ueq: np.ndarray, ubar: np.ndarray,
                      constraint: str, grad: Callable | None, minimize_options: dict
                      ) -> opt.OptimalControlProblem:
    """A new :class:`~control.optimal.OptimalControlProblem` of :func:`mpc_controller`, on
    its own copy of `model`: a solve writes its initial state and last simulation into the
    problem, and python-control's simulation writes the current parameters into the model,
    so the problems of two threads share neither. `grad` is :func:`_cost_gradient`'s
    function (None: the solver's finite differences)."""
    model = copy.copy(model)
    m, N = ubar.size, timepts.size - 1
    kwargs: dict = {"minimize_method": "SLSQP", "minimize_options": dict(minimize_options)}
    mk: dict = {}
    cons = None
    if constraint == "bounds":
        mk["bounds"] = [(-ubar[j], ubar[j]) for j in range(m) for _ in range(N + 1)]
    else:
        cons = [opt.input_range_constraint(model, -ubar, ubar)]
    if grad is not None:
        # z0 is the problem's current initial state (``ocp.x``, set by compute_trajectory)
        mk["jac"] = lambda U: grad(U, np.asarray(ocp.x, dtype=float))
    if mk:
        kwargs["minimize_kwargs"] = mk
    ocp = opt.OptimalControlProblem(
        model, timepts, opt.quadratic_cost(model, Qa, R, u0=ueq), trajectory_constraints=cons,
        terminal_cost=opt.quadratic_cost(model, Pa, R, u0=ueq), **kwargs)
    return ocp


def prediction_matrices(A: np.ndarray, B: np.ndarray, N: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gam) with [z_0; ...; z_N] = Phi z_0 + Gam U for z_{k+1} = A z_k + B u_k.

    U stacks the N + 1 inputs input-major, U = [u_0(0..N), u_1(0..N), ...], as
    `control.optimal` orders its shooting coefficients; u_N enters no state.
    """
    nz, m = B.shape
    Phi = np.zeros(((N + 1) * nz, nz))
    Gam = np.zeros(((N + 1) * nz, m * (N + 1)))
    Ak = np.eye(nz)
    for k in range(N + 1):
        Phi[k * nz:(k + 1) * nz] = Ak
        Ak = A @ Ak
    for k in range(1, N + 1):
        for i in range(k):
            blk = np.linalg.matrix_power(A, k - 1 - i) @ B
            for j in range(m):
                Gam[k * nz:(k + 1) * nz, j * (N + 1) + i] = blk[:, j]
    return Phi, Gam


def mpc_controller(
    plant: NonlinearIOSystem, ubar: ArrayLike, *, dt: float, horizon: int, Q: ArrayLike,
    R: ArrayLike, P: ArrayLike | None = None, xeq: ArrayLike | None = None,
    ueq: ArrayLike | None = None, t: float = 0.0, constraint: str = "bounds",
    gradient: bool = True, minimize_options: dict | None = None, name: str = "mpc",
) -> MPCController:
    """Constrained linear MPC on the plant's discretized linearization, tracking y_d.

    The model is ``control.linearize(plant, xeq, ueq, t)`` sampled by
    ``control.sample_system(..., dt, "zoh")``: (Ad, Bd). The plant's
    nonlinearity and any drift it has at (xeq, ueq) (for the Section V plant,
    the cubic terms and the -[sin t, cos t] term) are not in the model; the
    feedback has to absorb them. The model is augmented with the reference
    as exogenous states, z = [x, r, v]:

        x_{k+1} = Ad x_k + Bd u_k,  r_{k+1} = r_k + dt v_k,  v_{k+1} = v_k,

    with r_0 = y_d(t_k) and v_0 = yd_d1[k] (a filtered derivative of the y_d
    samples, :func:`reference_derivative`): the reference is extrapolated
    linearly, with no preview. At each sample the controller solves, with
    `control.optimal` (an :class:`~control.optimal.OptimalControlProblem`,
    shooting over the N + 1 inputs of the time points 0, dt, ..., N dt,
    scipy's SLSQP),

        min sum_{k=0}^{N-1} [e_k' Q e_k + (u_k - ueq)' R (u_k - ueq)] + e_N' P e_N
        s.t. ``|u_{k,j}|`` <= ubar_j,  e_k = x_k - [r_k; v_k; 0; ...]

    and applies u_0. Both quadratic terms are
    `control.optimal.quadratic_cost` on z. This is the problem
    `control.optimal.create_mpc_iosystem` builds; the block here solves it
    once per sample (python-control's block solves it in its output and again
    in its update), with the same state (the input plan) and warm start.

    Parameters
    ----------
    plant : NonlinearIOSystem
        Continuous plant, inputs ``usat[j]``, states ``x1[j], x2[j], ...``
        (step-major, m = ``plant.ninputs`` channels).
    ubar : float or array_like, shape (m,)
        Input bound(s) > 0 the controller imposes on its own command.
    dt : float
        Sample period (s).
    horizon : int
        N >= 1 moves.
    Q : array_like, shape (nx, nx)
        Weight on the error e = x - x_ref (positive semidefinite).
    R : array_like, shape (m, m)
        Weight on u - ueq (positive definite).
    P : array_like, shape (nx, nx), optional
        Terminal weight (default: the discrete LQR Riccati solution of
        (Ad, Bd, Q, R), ``control.dlqr``).
    xeq, ueq : array_like, optional
        Linearization point (default the origin); ueq is also the input the
        cost is centred on.
    t : float, optional
        Linearization time.
    constraint : {"bounds", "trajectory"}, optional
        ``"bounds"`` (default): ``|u|`` <= ubar as bounds on the decision
        variables (passed to `scipy.optimize.minimize` through the problem's
        ``minimize_kwargs``; for shooting without a basis the variables are
        the inputs). ``"trajectory"``: `control.optimal.input_range_constraint`
        at every time point (the same set, evaluated by simulating the model;
        slower).
    gradient : bool, optional
        Give the solver the exact gradient of the problem's cost (it is
        quadratic in the inputs; see :func:`prediction_matrices`) instead of
        finite differences (default True). The cost and constraints the
        solver sees are python-control's either way.
    minimize_options : dict, optional
        ``options`` of `scipy.optimize.minimize` (default ``{"ftol": 1e-9,
        "maxiter": 200}``).
    name : str, optional
        Block name (default ``"mpc"``).

    Returns
    -------
    MPCController
        Discrete-time (``dt > 0``) block with inputs ``plant.state_labels``,
        ``yd[j]``, ``yd_d1[j]``, states ``<name>.plan{k}[j]`` (the input plan,
        k = 0..N), outputs ``u[j]``.

    Raises
    ------
    TypeError, ValueError
        For a bad plant, shapes, weights or option; each message names the
        argument.

    Notes
    -----
    Cost: one SLSQP solve over m (N + 1) variables per sample, each cost
    evaluation a python-control simulation of the model over the horizon.
    On Section V (dt = 0.05 s, N = 10) a solve took about 40 ms with one BLAS
    thread (``OPENBLAS_NUM_THREADS=1``); with a multithreaded BLAS on a
    loaded 2-core machine, 5-10x more (its threads spin between the
    solver's small operations). The solver's bounds are met to its
    tolerance and the command is clipped to them exactly.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import paper_plant
    >>> from bmppc_control.blocks.mpc import mpc_controller
    >>> ctrl = mpc_controller(paper_plant(), 5.0, dt=0.1, horizon=5,
    ...                       Q=np.diag([100.0, 100.0, 1.0, 1.0]), R=0.01 * np.eye(2))
    >>> ctrl.dt, ctrl.input_labels[4:], ctrl.output_labels
    (0.1, ['yd[0]', 'yd[1]', 'yd_d1[0]', 'yd_d1[1]'], ['u[0]', 'u[1]'])
    >>> u = ctrl.output(0.0, ctrl.x0, [-1.0, 1.6, 0, 0, 0, 1, 1, 0])
    >>> bool(np.all(np.abs(u) <= 5.0))
    True
    """
    if not isinstance(plant, NonlinearIOSystem):
        raise TypeError(f"plant must be a control.NonlinearIOSystem, got {type(plant).__name__}")
    if not plant.isctime(strict=True):
        raise ValueError(f"plant {plant.name!r} must be continuous-time (dt = 0); the MPC "
                         "samples its linearization itself")
    dt, N = check_dt(dt), check_int(horizon, "horizon")
    nx, m = plant.nstates, plant.ninputs
    if m == 0 or nx % m:
        raise ValueError(f"plant must have n*m states for its m inputs (step-major x{{i}}[j]); "
                         f"got {nx} states and {m} inputs")
    ub = finite_array(ubar, "ubar")
    ub = np.broadcast_to(ub, (m,)).astype(float) if ub.ndim == 0 or ub.shape == (1,) else ub
    if ub.shape != (m,):
        raise ValueError(f"ubar must be a scalar or have shape ({m},), got {ub.shape}")
    if np.any(ub <= 0):
        raise ValueError(f"ubar must be > 0, got {ub.tolist()}")
    xeq = np.zeros(nx) if xeq is None else finite_array(xeq, "xeq").reshape(-1)
    ueq = np.zeros(m) if ueq is None else finite_array(ueq, "ueq").reshape(-1)
    if xeq.shape != (nx,) or ueq.shape != (m,):
        raise ValueError(f"xeq must have shape ({nx},) and ueq shape ({m},), got "
                         f"{xeq.shape} and {ueq.shape}")
    Q, R = finite_array(Q, "Q"), finite_array(R, "R")
    if Q.shape != (nx, nx):
        raise ValueError(f"Q must have shape ({nx}, {nx}) (one row per plant state), got {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R must have shape ({m}, {m}) (one row per input), got {R.shape}")
    Q, R = (Q + Q.T) / 2, (R + R.T) / 2
    if np.any(np.linalg.eigvalsh(Q) < -1e-12 * max(1.0, np.abs(Q).max())):
        raise ValueError("Q must be positive semidefinite")
    if np.any(np.linalg.eigvalsh(R) <= 0):
        raise ValueError("R must be positive definite")
    if constraint not in CONSTRAINT_FORMS:
        raise ValueError(f"constraint must be one of {list(CONSTRAINT_FORMS)}, got {constraint!r}")
    real_scalar(t, "t")

    lin = ct.linearize(plant, xeq, ueq, t=float(t))
    disc = ct.sample_system(ct.ss(lin.A, lin.B, np.eye(nx), 0), dt, method="zoh")
    Ad, Bd = np.asarray(disc.A), np.asarray(disc.B)
    if P is None:
        _, P, _ = ct.dlqr(Ad, Bd, Q, R)
        P = np.asarray(P)
    else:
        P = finite_array(P, "P")
        if P.shape != (nx, nx):
            raise ValueError(f"P must have shape ({nx}, {nx}), got {P.shape}")
        P = (P + P.T) / 2
        if np.any(np.linalg.eigvalsh(P) < -1e-12 * max(1.0, np.abs(P).max())):
            raise ValueError("P must be positive semidefinite")

    nz = nx + 2 * m
    A = np.zeros((nz, nz))
    A[:nx, :nx] = Ad
    A[nx:nx + m, nx:nx + m] = np.eye(m)
    A[nx:nx + m, nx + m:] = dt * np.eye(m)
    A[nx + m:, nx + m:] = np.eye(m)
    B = np.zeros((nz, m))
    B[:nx] = Bd
    E = np.zeros((nx, 2 * m))                  # x_ref = E [r; v]
    E[:m, :m] = np.eye(m)
    if nx >= 2 * m:
        E[m:2 * m, m:] = np.eye(m)
    C = np.hstack([np.eye(nx), -E])            # e = C z
    Qa, Pa = C.T @ Q @ C, C.T @ P @ C
    zlabels = list(plant.state_labels) + vector("r", m) + vector("v", m)
    model = ct.ss(A, B, np.eye(nz), 0, dt=dt, states=zlabels, outputs=zlabels,
                  inputs=vector("u", m), name=f"{name}_model")
    timepts = dt * np.arange(N + 1)
    grad = None
    if gradient:
        Phi, Gam = prediction_matrices(A, B, N)
        Qbar = np.zeros(((N + 1) * nz,) * 2)
        for k in range(N):
            Qbar[k * nz:(k + 1) * nz, k * nz:(k + 1) * nz] = Qa
        Qbar[N * nz:, N * nz:] = Pa
        Rbar = np.kron(R, np.eye(N + 1))
        # (u - ueq)' R (u - ueq) summed over the time points: its linear term in U
        grad = _cost_gradient(Phi, Gam, Qbar, Rbar, Rbar @ np.repeat(ueq, N + 1))
    options = {"ftol": 1e-9, "maxiter": 200} if minimize_options is None \
        else dict(minimize_options)
    problem = functools.partial(_shooting_problem, model, timepts, Qa, Pa, R, ueq, ub,
                                constraint, grad, options)
    inputs = list(plant.state_labels) + vector("yd", m) + vector("yd_d1", m)
    return MPCController(problem, model=model, Ad=Ad, Bd=Bd, P=P, Q=Q, R=R, ueq=ueq, ubar=ub,
                         horizon=N, constraint=constraint, inputs=inputs, name=name)


def mpc_loop(
    plant: NonlinearIOSystem, reference: Callable[[float], np.ndarray], *,
    ubar: ArrayLike, dt: float, horizon: int, Q: ArrayLike, R: ArrayLike, tau: float = 0.0,
    sat: NonlinearIOSystem | None = None, name: str = "controller", **mpc_options,
) -> SampledLoop:
    """The sampled loop of an MPC baseline: reference, derivative filter, MPC and saturation.

    The discrete controller (period `dt`) is the interconnection, by signal
    name, of :func:`~bmppc_control.blocks.reference.reference_signal` made
    discrete by :func:`~bmppc_control.blocks.sampled.sampled`,
    :func:`reference_derivative` (``yd[j]`` -> ``yd_d1[j]``),
    :func:`mpc_controller` and the saturation (by default
    ``saturation(ubar, m=m)``, sampled); the plant receives the held
    ``usat[j]``. Simulate it with :func:`~bmppc_control.simulate_sampled`;
    the response carries ``e[j] = x1[j] - yd[j]``, ``u[j]`` and ``usat[j]``,
    as :func:`~bmppc_control.compare` reads them.

    Parameters
    ----------
    plant : NonlinearIOSystem
        Continuous plant, inputs ``usat[j]``, outputs its states ``x{i}[j]``.
    reference : callable
        ``yd(t) -> (m,)``.
    ubar, dt, horizon, Q, R
        As for :func:`mpc_controller`; `ubar` also sets the default saturation.
    tau : float, optional
        Time constant of the derivative filter (default 0: backward difference).
    sat : NonlinearIOSystem, optional
        Continuous saturation block (``u[j]`` -> ``usat[j]``) to use instead.
    name : str, optional
        Name of the controller interconnection.
    **mpc_options
        Further keywords of :func:`mpc_controller` (``P``, ``xeq``, ``ueq``,
        ``constraint``, ``gradient``, ``minimize_options``, ``name``).

    Returns
    -------
    SampledLoop
        ``loop.controller.mpc`` is the :class:`MPCController`; its
        :attr:`~MPCController.stats`, read in the thread that ran the
        simulations, count their solves.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import paper_plant, simulate_sampled
    >>> from bmppc_control.paper.example import paper_reference, PAPER_X0
    >>> from bmppc_control.blocks.mpc import mpc_loop
    >>> loop = mpc_loop(paper_plant(), paper_reference, ubar=5.0, dt=0.1, horizon=5,
    ...                 Q=np.diag([100.0, 100.0, 1.0, 1.0]), R=0.01 * np.eye(2))
    >>> resp = simulate_sampled(loop, np.linspace(0, 0.3, 4), PAPER_X0)
    >>> resp.success, bool(np.all(np.abs(resp.outputs[6:8]) <= 5.0))
    (True, True)
    """
    require_signals(plant, "plant")
    m = plant.ninputs
    dt = check_dt(dt)
    check_reference(reference)
    ctrl = mpc_controller(plant, ubar, dt=dt, horizon=horizon, Q=Q, R=R, **mpc_options)
    if sat is None:
        sat = saturation(np.broadcast_to(np.asarray(ubar, dtype=float), (m,)).copy(), m=m)
    require_signals(sat, "sat", inputs=vector("u", m), outputs=vector("usat", m))
    blocks = [sampled(reference_signal(reference, m), dt),
              reference_derivative(m, dt, tau, name=f"{ctrl.name}_yd_filter"), ctrl,
              sampled(sat, dt)]
    inplist = list(plant.state_labels)
    outlist = vector("usat", m) + vector("u", m) + vector("yd_d1", m)
    con = ct.interconnect(blocks, inplist=inplist, outlist=outlist, inputs=inplist,
                          outputs=outlist, name=name, dt=dt)
    con.mpc = ctrl
    return SampledLoop(plant, con)


__all__ = [
    "CONSTRAINT_FORMS", "mpc_controller", "mpc_loop", "MPCController", "prediction_matrices",
    "reference_derivative", "ReferenceDerivative",
]
