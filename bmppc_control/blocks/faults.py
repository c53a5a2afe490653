"""Fault, disturbance and noise scenarios as blocks with named signals.

Each factory returns a `control.NonlinearIOSystem` (or a level function for
:func:`~bmppc_control.saturation`) that drops into :func:`~bmppc_control.closed_loop`
through its ``blocks=`` argument, or into `control.interconnect` directly:

- a time-varying saturation level: ``saturation(step_change(5.0, 5.0, 3.0), m=2)``;
- an actuator losing effectiveness, ``ua = lambda(t) usat``, between the
  saturation and a plant built with ``input="ua"`` (the sigma-generator
  still measures ``usat``, the command that left the saturation);
- bounded disturbances ``d{i}[j]`` added to the x_i equations of a plant
  built with ``disturbance=True``;
- seeded, reproducible sensor noise, ``x{i}[j] = xp{i}[j] + noise``, between
  a plant built with ``output="xp"`` and the law;
- a first-order actuator lag ``tau ua' = usat - ua`` (a linear `control.ss`
  block) between the saturation and a plant built with ``input="ua"``.

Plant parameter uncertainty is the plant factory's business: see
:func:`~bmppc_control.paper.example.paper_plant`'s parameters.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import control as ct
import numpy as np
from control import NonlinearIOSystem, StateSpace
from numpy.typing import ArrayLike

from .._signals import state_names, vector
from .._validation import check_int, finite_array, not_a_system

Schedule = Callable[[float], np.ndarray]


def step_value(t: float, t_step: float, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """The value of a step change at t: `before` for t < t_step, else `after`."""
    return before if t < t_step else after


def effective_input(factor: np.ndarray, usat: np.ndarray) -> np.ndarray:
    """ua = lambda(t) usat, elementwise: the command an actuator of effectiveness
    lambda delivers."""
    return factor * usat


def hold_index(t: float, dt: float) -> int:
    """The index k of the sample held at time t, on [k dt, (k+1) dt) (k >= 0)."""
    return int(np.floor(max(t, 0.0) / dt))


def measured(true: np.ndarray, std: np.ndarray, w: np.ndarray) -> np.ndarray:
    """x = xp + std w: the measurement of `true` with the standard normal sample `w`."""
    return true + std * w


class StepChange:
    """``v(t)``: `before` for t < `t_step`, else `after`; created by :func:`step_change`.

    Attributes
    ----------
    t_step : float
    before, after : ndarray
    """

    def __init__(self, t_step: float, before: np.ndarray, after: np.ndarray) -> None:
        self.t_step, self.before, self.after = t_step, before, after

    def __call__(self, t: float) -> np.ndarray:
        return step_value(t, self.t_step, self.before, self.after)

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """Where simulate restarts its solver: `t_step`, when it lies in (t0, t1)."""
        return np.array([self.t_step]) if t0 < self.t_step < t1 else np.zeros(0)

    def __repr__(self) -> str:
        return (f"step_change({self.t_step!r}, {self.before.tolist()!r}, "
                f"{self.after.tolist()!r})")


def step_change(t_step: float, before: ArrayLike, after: ArrayLike) -> StepChange:
    """A value that jumps from `before` to `after` at `t_step`: ``v(t)``.

    Parameters
    ----------
    t_step : float
        Jump instant (s).
    before, after : float or array_like
        Values before and from `t_step` on (same shape).

    Returns
    -------
    StepChange
        ``v(t) -> ndarray``, e.g. a saturation level for
        :func:`~bmppc_control.saturation` or a factor for
        :func:`actuator_effectiveness`.

    Examples
    --------
    >>> from bmppc_control.blocks.faults import step_change
    >>> level = step_change(5.0, 5.0, 3.0)
    >>> float(level(4.9)), float(level(5.0))
    (5.0, 3.0)
    """
    t_step = float(finite_array(t_step, "t_step"))
    b, a = finite_array(before, "before"), finite_array(after, "after")
    if b.shape != a.shape:
        raise ValueError(f"before and after must have the same shape, got {b.shape} and {a.shape}")
    return StepChange(t_step, b, a)


class CheckedSchedule:
    """A constant or a callable ``v(t)``, checked at every call: finite, of one shape
    (and above `low`). Checked at t = 0 when built.

    Attributes
    ----------
    steps : tuple or None
        ``(t_step, before, after)`` for a constant or a :class:`StepChange`
        (what a compiled loop evaluates), else None.
    """

    def __init__(self, value, name: str, shape: tuple, low: float | None = None) -> None:
        not_a_system(value, name, expected="a value or a function of t")
        self._fun = value if callable(value) else _Constant(finite_array(value, name))
        self.name, self.shape, self.low = name, shape, low
        try:
            self(0.0)
        except ValueError as exc:
            if "broadcast" in str(exc):
                raise ValueError(f"{name} must give a scalar or shape {shape}, got "
                                 f"{np.shape(self._fun(0.0))}") from None
            raise
        if isinstance(value, StepChange):
            self.steps = (value.t_step, self(-np.inf), self(np.inf))
        elif not callable(value):
            self.steps = (np.inf, self(0.0), self(0.0))
        else:
            self.steps = None

    def __call__(self, t: float) -> np.ndarray:
        v = np.broadcast_to(np.asarray(self._fun(t), dtype=float), self.shape)
        if not np.all(np.isfinite(v)) or (self.low is not None and np.any(v <= self.low)):
            bound = "" if self.low is None else f" and > {self.low}"
            raise ValueError(f"{self.name}(t) must be finite{bound}; at t = {t} it is "
                             f"{v.tolist()}")
        return v

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """The jumps the schedule declares in (t0, t1) (its ``breakpoints``, if any)."""
        bp = getattr(self._fun, "breakpoints", None)
        return np.zeros(0) if not callable(bp) else np.asarray(bp(t0, t1), dtype=float)


class _Constant:
    def __init__(self, value: np.ndarray) -> None:
        self.value = value

    def __call__(self, t: float) -> np.ndarray:
        return self.value


class ActuatorEffectiveness(NonlinearIOSystem):
    """Static block ``ua = lambda(t) usat``; created by :func:`actuator_effectiveness`.

    Attributes
    ----------
    m : int
        Channels.
    factor : callable
        ``lambda(t)``, checked (finite, > 0, shape (m,)).
    steps : tuple or None
        ``(t_step, before, after)`` when lambda is a constant or a
        :func:`step_change` (a compiled loop evaluates it then), else None.
    """

    #: ua depends on usat at once.
    feedthrough = True

    def __init__(self, factor: CheckedSchedule, m: int, inputs: str, outputs: str,
                 name: str) -> None:
        super().__init__(None, self._output, inputs=vector(inputs, m),
                         outputs=vector(outputs, m), name=name)
        self.m, self.factor, self.steps = m, factor, factor.steps

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """Where the factor jumps in (t0, t1)."""
        return self.factor.breakpoints(t0, t1)

    def _output(self, t, x, u, params):
        return effective_input(self.factor(t), u)


def actuator_effectiveness(
    factor: float | ArrayLike | Schedule, m: int, *, inputs: str = "usat", outputs: str = "ua",
    name: str = "actuator",
) -> NonlinearIOSystem:
    """Create an actuator with time-varying effectiveness: ``ua[j] = lambda_j(t) usat[j]``.

    Parameters
    ----------
    factor : float, array_like or callable
        lambda_j > 0: a constant (scalar or length m) or ``factor(t)``, e.g.
        ``step_change(5.0, 1.0, 0.6)`` for a 40% loss at t = 5 s.
    m : int
        Number of channels.
    inputs, outputs : str, optional
        Names of the input and output vectors (defaults ``"usat"``, ``"ua"``);
        build the plant with ``strict_feedback_plant(..., input="ua")``.
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static block, inputs ``usat[j]``, outputs ``ua[j]``.

    Examples
    --------
    >>> from bmppc_control.blocks.faults import actuator_effectiveness, step_change
    >>> act = actuator_effectiveness(step_change(5.0, 1.0, 0.6), 2)
    >>> act.output(6.0, [], [5.0, -2.0]).tolist()
    [3.0, -1.2]
    """
    m = check_int(m, "m")
    return ActuatorEffectiveness(CheckedSchedule(factor, "factor", (m,), low=0.0), m, inputs,
                                 outputs, name)


def actuator_lag(tau: float | ArrayLike, m: int, *, inputs: str = "usat", outputs: str = "ua",
                 name: str = "lag") -> StateSpace:
    """Create a first-order actuator lag: ``ua[j]' = (usat[j] - ua[j]) / tau_j``.

    A linear `control.StateSpace` block (A = -diag(1/tau), B = diag(1/tau),
    C = I, D = 0), so the compiled path takes it as it is. Put it between
    the saturation and a plant built with ``input="ua"``; the
    sigma-generator keeps measuring ``usat``, the command that left the
    saturation. It starts at rest (ua(0) = 0) unless its states are given.

    Parameters
    ----------
    tau : float or array_like, shape (m,)
        Time constants (s), > 0: one for all channels or one per channel.
    m : int
        Number of channels.
    inputs, outputs : str, optional
        Names of the input and output vectors (defaults ``"usat"``, ``"ua"``).
    name : str, optional
        Block name (its states are ``<name>.ua[j]`` in an interconnect).

    Returns
    -------
    control.StateSpace
        Inputs ``usat[j]``, outputs and states ``ua[j]``; attribute ``tau``
        (shape (m,)) holds the time constants.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control.blocks.faults import actuator_lag
    >>> lag = actuator_lag(0.02, 2)
    >>> lag.input_labels, lag.output_labels, lag.tau.tolist()
    (['usat[0]', 'usat[1]'], ['ua[0]', 'ua[1]'], [0.02, 0.02])
    >>> np.diag(lag.A).tolist()
    [-50.0, -50.0]
    """
    m = check_int(m, "m")
    if callable(tau):
        raise TypeError("tau must be a constant time constant (s), not a function of t: the "
                        "lag is a linear time-invariant block")
    t = np.broadcast_to(finite_array(tau, "tau"), (m,)).astype(float) \
        if np.size(tau) in (1, m) else None
    if t is None:
        raise ValueError(f"tau must be a scalar or hold one time constant per channel "
                         f"({m}), got shape {np.shape(tau)}")
    if np.any(t <= 0):
        raise ValueError(f"tau must be > 0 (s); for no lag leave the block out, got "
                         f"{t.tolist()}")
    rate = np.diag(1.0 / t)
    sys = ct.ss(-rate, rate, np.eye(m), np.zeros((m, m)), inputs=vector(inputs, m),
                outputs=vector(outputs, m), states=vector(outputs, m), name=name)
    sys.tau = t.copy()
    return sys


class Disturbance(NonlinearIOSystem):
    """Static source ``d{i}[j] = d(t)[i-1, j]``; created by :func:`disturbance`."""

    #: no inputs: nothing feeds through
    feedthrough = False

    def __init__(self, d: CheckedSchedule, n: int, m: int, name: str) -> None:
        super().__init__(None, self._output, inputs=0, outputs=state_names(n, m, "d"),
                         name=name)
        self.n, self.m, self.d = n, m, d

    def _output(self, t, x, u, params):
        return self.d(t).reshape(-1)

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """Where d jumps in (t0, t1)."""
        return self.d.breakpoints(t0, t1)


def disturbance(d: ArrayLike | Schedule, n: int, m: int, *, name: str = "disturbance"
                ) -> Disturbance:
    """Create a source of bounded disturbances ``d{i}[j] = d(t)[i-1, j]``.

    Parameters
    ----------
    d : array_like or callable
        A constant or ``d(t)`` of shape (n, m) (or broadcastable to it): the
        term added to the x_i equations of a plant built with
        ``disturbance=True``. Bounded, as the paper's f_i are.
    n, m : int
        Steps and channels of the plant.
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static block with no inputs and outputs ``d{i}[j]``.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control.blocks.faults import disturbance
    >>> dist = disturbance(lambda t: [[0.0, 0.0], [np.sin(t), 1.0]], 2, 2)
    >>> dist.output_labels
    ['d1[0]', 'd1[1]', 'd2[0]', 'd2[1]']
    >>> dist.output(0.0, [], []).tolist()
    [0.0, 0.0, 0.0, 1.0]
    """
    n, m = check_int(n, "n"), check_int(m, "m")
    return Disturbance(CheckedSchedule(d, "d", (n, m)), n, m, name)


#: Held noise draws its samples under this lock, so that runs at once in several threads
#: extend a block's table in the order one run alone would (one lock for all blocks: a
#: lock of the block's own would stop it being deep-copied, as ``sys.copy()`` does).
_DRAW = threading.Lock()


class _HeldNoise:
    """Gaussian samples held over periods of length dt, generated in order from a seed.

    The table of samples drawn so far is a memo of a function of the seed: it is
    only extended (under :data:`_DRAW`, by a new array, never in place), so that
    sample k is the same whichever runs, in whichever threads, drew it.
    """

    def __init__(self, std: np.ndarray, dt: float, seed: int) -> None:
        self.std, self.dt = std, dt
        self._rng = np.random.default_rng(seed)
        self._table = np.zeros((0, std.size))

    def index(self, t: float) -> int:
        """The sample k held at time t."""
        return hold_index(t, self.dt)

    def jump(self, k: int) -> float:
        """The first instant (to the last bit) at which sample k is held."""
        t = k * self.dt
        while self.index(t) < k:
            t = np.nextafter(t, np.inf)
        while self.index(np.nextafter(t, -np.inf)) >= k:
            t = np.nextafter(t, -np.inf)
        return float(t)

    def table(self, t: float) -> np.ndarray:
        """The samples w_0 .. w_k (rows) held up to time t (at least)."""
        k = self.index(t)
        table = self._table
        if k >= table.shape[0]:
            with _DRAW:   # extend in order: the same seed gives the same noise
                while k >= self._table.shape[0]:
                    self._table = np.vstack([self._table,
                                             self._rng.standard_normal((256, self.std.size))])
                table = self._table
        return table

    def measure(self, t: float, true: np.ndarray) -> np.ndarray:
        """The measurement of `true` at time t."""
        return measured(true, self.std, self.table(t)[self.index(t)])


class SensorNoise(NonlinearIOSystem):
    """Static block ``x = xp + std w_k``; created by :func:`sensor_noise`.

    Attributes
    ----------
    noise : object
        The held samples: ``noise.std``, ``noise.dt``, ``noise.table(t)``
        (the samples held up to t, rows), ``noise.index(t)``.
    """

    #: x depends on xp at once.
    feedthrough = True

    def __init__(self, noise: _HeldNoise, n: int, m: int, inputs: str, outputs: str,
                 name: str) -> None:
        super().__init__(None, self._output, inputs=state_names(n, m, inputs),
                         outputs=state_names(n, m, outputs), name=name)
        self.noise = noise

    def _output(self, t, x, u, params):
        return self.noise.measure(t, u)

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """The instants in (t0, t1) where the held sample changes (simulate restarts there)."""
        noise = self.noise
        if not np.any(noise.std):
            return np.zeros(0)
        tk = np.array([noise.jump(k) for k in range(noise.index(t0) + 1, noise.index(t1) + 1)])
        return tk[(tk > t0) & (tk < t1)] if tk.size else tk


def sensor_noise(std: float | ArrayLike, n: int, m: int, *, dt: float, seed: int,
                 inputs: str = "xp", outputs: str = "x", name: str = "noise"
                 ) -> NonlinearIOSystem:
    """Create seeded measurement noise: ``x{i}[j] = xp{i}[j] + std_{i,j} w_k`` on [k dt, (k+1) dt).

    The noise is a zero-order hold of independent standard normal samples
    w_k, so the closed loop stays an ODE a solver can integrate; the same
    `seed` gives the same noise in every run and process.

    Parameters
    ----------
    std : float or array_like, shape (n, m)
        Standard deviations (>= 0).
    n, m : int
        Steps and channels.
    dt : float
        Hold period (s), e.g. the sensor's sample period.
    seed : int
        Seed of the noise sequence.
    inputs, outputs : str, optional
        Prefixes of the true and measured states (defaults ``"xp"``, ``"x"``);
        build the plant with ``strict_feedback_plant(..., output="xp")``.
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static block, inputs ``xp{i}[j]``, outputs ``x{i}[j]``.

    Examples
    --------
    >>> from bmppc_control.blocks.faults import sensor_noise
    >>> a = sensor_noise(0.01, 1, 2, dt=0.01, seed=3)
    >>> b = sensor_noise(0.01, 1, 2, dt=0.01, seed=3)
    >>> bool((a.output(0.5, [], [1.0, 2.0]) == b.output(0.5, [], [1.0, 2.0])).all())
    True
    """
    n, m = check_int(n, "n"), check_int(m, "m")
    s = np.broadcast_to(finite_array(std, "std"), (n, m)).reshape(-1).copy()
    if np.any(s < 0):
        raise ValueError(f"std must be >= 0, got {s.tolist()}")
    if not (np.isscalar(dt) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a hold period > 0 (s), got {dt!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int (the noise is reproducible), got {seed!r}")
    return SensorNoise(_HeldNoise(s, float(dt), int(seed)), n, m, inputs, outputs, name)


__all__ = [
    "actuator_effectiveness", "ActuatorEffectiveness", "actuator_lag", "CheckedSchedule",
    "disturbance", "Disturbance", "effective_input", "hold_index", "measured", "Schedule",
    "sensor_noise", "SensorNoise", "step_change", "StepChange", "step_value",
]
