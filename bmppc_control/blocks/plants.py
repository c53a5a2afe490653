"""Strict-feedback MIMO plants of eq. (1) as python-control blocks."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from control import NonlinearIOSystem

from .._errors import checked_call
from .._signals import state_names, vector
from .._validation import check_int
from ._bound import Bound, BoundBlock

#: ``f_i(t, xbar) -> (m,)`` with ``xbar = tilde x_i`` of length m*i.
DriftFunction = Callable[[float, np.ndarray], np.ndarray]
#: ``g_i(t, xbar) -> (m, m)``.
GainFunction = Callable[[float, np.ndarray], np.ndarray]


class StrictFeedbackPlant(BoundBlock, NonlinearIOSystem):
    """Plant of eq. (1); created by :func:`strict_feedback_plant`.

    Parameters
    ----------
    n, m : int
        Steps and channels.
    f, g : list of callables
        The paper's f_i and g_i (checked), kept as given in :attr:`f`, :attr:`g`.
    disturbance : bool
        Whether the plant has disturbance inputs ``d{i}[j]``.
    input, output : str
        Names of the input vector and the prefix of the outputs.
    name : str
        Block name.
    """

    #: Outputs are the states: no direct feedthrough (see bmppc_control.simulation.diagram).
    feedthrough = False

    def __init__(self, n: int, m: int, f: list, g: list, disturbance: bool, input: str,
                 output: str, name: str) -> None:
        inputs = vector(input, m) + (state_names(n, m, "d") if disturbance else [])
        super().__init__(self._rate, None, inputs=inputs, states=state_names(n, m),
                         outputs=state_names(n, m, output), name=name)
        self.n, self.m, self.f, self.g, self.disturbance = n, m, f, g, bool(disturbance)

    def bind(self, params: dict) -> Bound:
        """:meth:`~bmppc_control.blocks._bound.BoundBlock.bind`: eq. (1), whose f_i and g_i
        carry their own constants (the names its errors give are made here, once)."""
        block = f"plant {self.name!r}"
        labels = [(f"f[{i}]", f"g[{i}]") for i in range(self.n)]
        return Bound(lambda t, x, u: self._step(t, x, u, block, labels), None)

    def _step(self, t, x, u, block, labels):
        n, m = self.n, self.m
        dx = np.empty(n * m)
        for i in range(n):  # eq. (1), step i + 1
            xbar = x[: m * (i + 1)]
            drive = x[m * (i + 1): m * (i + 2)] if i < n - 1 else u[:m]
            fi = checked_call(self.f[i], block, labels[i][0], t, xbar, (m,))
            gi = checked_call(self.g[i], block, labels[i][1], t, xbar, (m, m))
            dx[m * i: m * (i + 1)] = strict_feedback_step(fi, gi, drive) if not \
                self.disturbance else disturbed_step(fi, gi, drive, u[m * (i + 1): m * (i + 2)])
        return dx


def strict_feedback_step(f_i, g_i, drive):
    """x_i' = f_i + g_i drive, with f_i, g_i at (tilde x_i, t): one step of eq. (1)."""
    return f_i + g_i @ drive


def disturbed_step(f_i, g_i, drive, d_i):
    """x_i' = f_i + g_i drive + d_i: one step of eq. (1) with a bounded disturbance d_i
    (a plant built with ``disturbance=True``)."""
    return strict_feedback_step(f_i, g_i, drive) + d_i


def _probe(fun, i: int, kind: str, m: int, shape: tuple) -> None:
    xbar = np.zeros(m * i)
    try:
        val = np.asarray(fun(0.0, xbar), dtype=float)
    except Exception as exc:  # noqa: BLE001 - reported with the fix below
        raise TypeError(
            f"{kind}[{i - 1}](t, xbar) raised {type(exc).__name__}: {exc} when called as "
            f"{kind}[{i - 1}](0.0, zeros({m * i})); it must accept (t, xbar) with "
            f"xbar = [x_1; ...; x_{i}] of length m*{i}"
        ) from exc
    if val.shape == shape and not np.all(np.isfinite(val)):
        raise ValueError(f"{kind}[{i - 1}](0.0, zeros({m * i})) returned NaN or inf: {val!r}")
    if val.shape != shape:
        raise ValueError(
            f"{kind}[{i - 1}](t, xbar) must return shape {shape} (the paper's {kind}_{i}), "
            f"got {val.shape}"
        )


def strict_feedback_plant(
    f: Sequence[DriftFunction], g: Sequence[GainFunction], m: int, name: str = "plant",
    *, input: str = "usat", output: str = "x", disturbance: bool = False,
) -> StrictFeedbackPlant:
    """Create the high-order MIMO strict-feedback plant of eq. (1).

    x_i' = f_i(tilde x_i, t) + g_i(tilde x_i, t) x_{i+1} for i < n and
    x_n' = f_n(tilde x_n, t) + g_n(tilde x_n, t) usat, with y = x_1.

    Parameters
    ----------
    f : sequence of n callables
        ``f[i-1](t, xbar)`` is the paper's f_i and returns shape (m,), where
        ``xbar = [x_1; ...; x_i]`` has length m*i.
    g : sequence of n callables
        ``g[i-1](t, xbar)`` is g_i and returns shape (m, m). Full, coupled,
        state- and time-dependent matrices are allowed.
    m : int
        Channels per step (inputs, outputs, and states per step).
    name : str, optional
        Block name (default ``"plant"``).
    input : str, optional
        Name of the input vector (default ``"usat"``; e.g. ``"ua"`` behind an
        :func:`~bmppc_control.blocks.faults.actuator_effectiveness` block).
    output : str, optional
        Prefix of the output names (default ``"x"``: outputs ``x{i}[j]``;
        e.g. ``"xp"`` in front of a :func:`~bmppc_control.blocks.faults.sensor_noise`
        block). The states are always ``x{i}[j]``.
    disturbance : bool, optional
        If True, the plant has further inputs ``d{i}[j]`` added to the x_i
        equations (x_i' = f_i + g_i x_{i+1} + d_i), fed e.g. by
        :func:`~bmppc_control.blocks.faults.disturbance`.

    Returns
    -------
    StrictFeedbackPlant
        A `control.NonlinearIOSystem` with inputs ``usat[j]`` (then ``d{i}[j]``)
        and states and outputs ``x{i}[j]`` (i = 1..n, j = 0..m-1), in the
        order of tilde x_n.

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import strict_feedback_plant
    >>> plant = strict_feedback_plant(
    ...     f=[lambda t, x: np.zeros(1), lambda t, x: -x[1:2]],
    ...     g=[lambda t, x: np.eye(1), lambda t, x: np.eye(1)], m=1)
    >>> plant.state_labels
    ['x1[0]', 'x2[0]']
    >>> plant.dynamics(0.0, [1.0, 2.0], [3.0]).tolist()   # [x2, -x2 + usat]
    [2.0, 1.0]
    """
    m = check_int(m, "m")
    f, g = list(f), list(g)
    if len(f) == 0 or len(f) != len(g):
        raise ValueError(
            f"f and g must be lists of the same length n >= 1 (one per step), "
            f"got len(f)={len(f)}, len(g)={len(g)}"
        )
    n = len(f)
    for kind, funs in (("f", f), ("g", g)):
        for i, fun in enumerate(funs, start=1):
            if not callable(fun):
                raise TypeError(f"{kind}[{i - 1}] must be a callable (t, xbar) -> array")
            _probe(fun, i, kind, m, (m,) if kind == "f" else (m, m))

    for label, val in (("input", input), ("output", output)):
        if not isinstance(val, str) or not val.isidentifier():
            raise ValueError(f"{label} must be a signal name such as 'usat' or 'x', got {val!r}")

    return StrictFeedbackPlant(n, m, f, g, bool(disturbance), input, output, name)


__all__ = [
    "DriftFunction", "GainFunction", "strict_feedback_plant", "strict_feedback_step",
    "StrictFeedbackPlant",
]
