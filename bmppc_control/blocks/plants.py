"""Strict-feedback MIMO plants of eq. (1) as python-control blocks."""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from control import NonlinearIOSystem

from .._errors import checked_call
from .._signals import param_key, state_names, vector
from .._validation import check_int, not_a_system
from ._bound import Bound, BoundBlock

#: ``f_i(t, xbar) -> (m,)`` with ``xbar = tilde x_i`` of length m*i, or
#: ``f_i(t, xbar, params)`` reading the plant's parameters.
DriftFunction = (Callable[[float, np.ndarray], np.ndarray]
                 | Callable[[float, np.ndarray, dict], np.ndarray])
#: ``g_i(t, xbar) -> (m, m)``, or ``g_i(t, xbar, params)``.
GainFunction = (Callable[[float, np.ndarray], np.ndarray]
                | Callable[[float, np.ndarray, dict], np.ndarray])


class StrictFeedbackPlant(BoundBlock, NonlinearIOSystem):
    """Plant of eq. (1); created by :func:`strict_feedback_plant`.

    Parameters
    ----------
    n, m : int
        Steps and channels.
    f, g : list of callables
        The paper's f_i and g_i (checked), kept as given in :attr:`f`, :attr:`g`.
    reads : tuple of bool
        Per function, f's then g's: whether it takes ``(t, xbar, params)``
        (else ``(t, xbar)``), as :func:`takes_params` found at construction.
    params : dict
        The plant's parameters under the bare names the user declared
        (checked, canonical: floats and float arrays). The block's ``params``
        hold them keyed ``"<name>.<parameter>"`` (:attr:`keys`), as every
        block's; :meth:`values` gives them back under the bare names.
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
                 output: str, name: str, params: dict | None = None,
                 reads: tuple | None = None) -> None:
        inputs = vector(input, m) + (state_names(n, m, "d") if disturbance else [])
        declared = dict(params or {})
        #: Bare parameter name -> its key in ``params``, ``"<name>.<parameter>"``
        #: (param_key), fixed here as every block's keys are.
        self.keys = {k: param_key(name, k) for k in declared}
        super().__init__(self._rate, None, inputs=inputs, states=state_names(n, m),
                         outputs=state_names(n, m, output), name=name,
                         params={self.keys[k]: v for k, v in declared.items()})
        self.n, self.m, self.f, self.g, self.disturbance = n, m, f, g, bool(disturbance)
        self.reads = tuple(reads) if reads is not None else (False,) * (2 * n)

    def values(self, params: Mapping | None = None) -> dict:
        """The plant's own parameters under `params` (the run's merged dict, or overrides
        keyed as the block's ``params``, ``"<name>.<parameter>"``), under the bare names
        they were declared with: the dict its f_i and g_i that take ``params`` are given,
        in canonical form. Other keys of `params` (other blocks') are ignored."""
        p = self.params if params is None else params
        return {k: _value(p.get(key, self.params[key]), key) for k, key in self.keys.items()}

    def checked_params(self, params: dict | None = None) -> dict:
        """This block's ``params`` under `params` (keyed ``"<name>.<parameter>"``), checked
        as :func:`strict_feedback_plant` checks them (floats or float arrays of the declared
        shapes, finite). Other keys of `params` are ignored: an override key that names no
        block's parameter is refused where the loop's dict is merged
        (:func:`~bmppc_control.blocks.conditions.merge_params`)."""
        p = self.params if params is None else {**self.params, **params}
        out = {key: _value(p[key], key) for key in self.params}
        for key, v in out.items():
            if np.shape(v) != np.shape(self.params[key]):
                raise ValueError(f"plant {self.name!r} parameter {key!r} must have the shape "
                                 f"it was declared with, {np.shape(self.params[key])}, got "
                                 f"{np.shape(v)}")
        return out

    def functions(self, params: Mapping | None = None) -> tuple[list, list]:
        """f_i and g_i as functions of ``(t, xbar)`` under `params` (those that take
        ``params`` are given :meth:`values`): what eq. (1) calls."""
        vals = self.values(params) if any(self.reads) else {}
        funs = [_with_params(fun, vals) if reads else fun
                for fun, reads in zip(self.f + self.g, self.reads, strict=True)]
        return funs[:self.n], funs[self.n:]

    def bind(self, params: dict) -> Bound:
        """:meth:`~bmppc_control.blocks._bound.BoundBlock.bind`: eq. (1), with the f_i and
        g_i that take ``params`` given the plant's under `params` (the names its errors
        give are made here, once)."""
        block = f"plant {self.name!r}"
        labels = [(f"f[{i}]", f"g[{i}]") for i in range(self.n)]
        f, g = self.functions(params)
        return Bound(lambda t, x, u: self._step(t, x, u, block, labels, f, g), None)

    def _step(self, t, x, u, block, labels, f, g):
        n, m = self.n, self.m
        dx = np.empty(n * m)
        for i in range(n):  # eq. (1), step i + 1
            xbar = x[: m * (i + 1)]
            drive = x[m * (i + 1): m * (i + 2)] if i < n - 1 else u[:m]
            fi = checked_call(f[i], block, labels[i][0], t, xbar, (m,))
            gi = checked_call(g[i], block, labels[i][1], t, xbar, (m, m))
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


def _with_params(fun, params: dict):
    """``fun(t, xbar, params)`` as a function of ``(t, xbar)``."""
    def call(t, xbar):
        return fun(t, xbar, params)
    return call


def _value(v, key: str):
    """A plant parameter in canonical form: a float, or a float array (read-only copy)."""
    if type(v) is float and math.isfinite(v):
        return v
    try:
        kind = np.asarray(v).dtype.kind
    except ValueError:          # a ragged list
        kind = "O"
    if kind not in "iuf":
        raise TypeError(f"plant parameter {key!r} must be a real number or an array of "
                        f"them, got {type(v).__name__} {v!r}")
    arr = np.array(v, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"plant parameter {key!r} must be finite, got {v!r}")
    if arr.ndim == 0:
        return float(arr)
    arr.setflags(write=False)
    return arr


def _declared(params, name: str) -> dict:
    """The parameters `params` declares, bare name to canonical value (checked).

    A name is the bare one the f_i and g_i read; the block adds its own name to make
    the key (param_key). A name with a ``"."`` is refused, with what to write instead:
    a key the user prefixed already (``"plant.a"``, often a block's ``params`` passed on
    to build a plant again) would otherwise be keyed ``"plant.plant.a"`` and read under a
    name no function expects.
    """
    if params is not None and not isinstance(params, Mapping):
        raise TypeError(f"params must be a dict of the plant's parameters, name to value, "
                        f"got {type(params).__name__}")
    values = {}
    for key, v in (params or {}).items():
        if not isinstance(key, str) or not key:
            raise TypeError(f"plant parameter names must be non-empty strings, got {key!r}")
        if "." in key:
            prefix, _, bare = key.rpartition(".")
            what = (f"carries the block's name {name!r}" if prefix == name else
                    "is not a bare name")
            raise ValueError(
                f"plant parameter {key!r} {what}: declare it by its bare name, "
                f"strict_feedback_plant(..., name={name!r}, params={{{bare!r}: ...}}); "
                f"the block keys it {param_key(name, bare)!r} (the key of overrides, "
                f"simulate(..., params={{{param_key(name, bare)!r}: ...}})) and f_i, g_i "
                f"read params[{bare!r}]. To build a plant again from another, pass "
                "params=plant.values()")
        values[key] = _value(v, key)
    return values


def _binds(sig: inspect.Signature, n_args: int) -> bool:
    try:
        sig.bind(*range(n_args))
    except TypeError:
        return False
    return True


def takes_params(fun, label: str) -> bool:
    """Whether `fun` takes ``(t, xbar, params)`` (True) or ``(t, xbar)`` (False), from
    its signature; TypeError when it takes neither."""
    try:
        sig = inspect.signature(getattr(fun, "py_func", fun))
    except (TypeError, ValueError):      # no signature to read (a builtin): as it was
        return False
    # (t, xbar) when two arguments bind, unless the third is named params: a third with
    # a default (``def g(t, x, c=c)``, a constant bound at definition) is not params
    if "params" in sig.parameters and _binds(sig, 3):
        return True
    for n_args, reads in ((2, False), (3, True)):
        if _binds(sig, n_args):
            return reads
    raise TypeError(f"{label} takes {sig}; it must accept (t, xbar), or (t, xbar, params) to "
                    "read the plant's params")


def _probe(fun, i: int, kind: str, m: int, shape: tuple, params: dict | None) -> None:
    xbar = np.zeros(m * i)
    call, args = ("(t, xbar)", "") if params is None else ("(t, xbar, params)", ", params")
    try:
        val = np.asarray(fun(0.0, xbar) if params is None else fun(0.0, xbar, params),
                         dtype=float)
    except Exception as exc:  # noqa: BLE001 - reported with the fix below
        hint = (f"; params holds {sorted(params)} (declare each name it reads in "
                "strict_feedback_plant(..., params={...}))" if params is not None else "")
        raise TypeError(
            f"{kind}[{i - 1}]{call} raised {type(exc).__name__}: {exc} when called as "
            f"{kind}[{i - 1}](0.0, zeros({m * i}){args}); it must accept {call} with "
            f"xbar = [x_1; ...; x_{i}] of length m*{i}{hint}"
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
    params: Mapping[str, float | np.ndarray] | None = None,
) -> StrictFeedbackPlant:
    """Create the high-order MIMO strict-feedback plant of eq. (1).

    x_i' = f_i(tilde x_i, t) + g_i(tilde x_i, t) x_{i+1} for i < n and
    x_n' = f_n(tilde x_n, t) + g_n(tilde x_n, t) usat, with y = x_1.

    Parameters
    ----------
    f : sequence of n callables
        ``f[i-1](t, xbar)`` is the paper's f_i and returns shape (m,), where
        ``xbar = [x_1; ...; x_i]`` has length m*i. A function that takes a
        third argument, ``f[i-1](t, xbar, params)``, is given the plant's
        parameters (`params`, under the run's overrides) as a dict.
    g : sequence of n callables
        ``g[i-1](t, xbar)`` (or ``g[i-1](t, xbar, params)``) is g_i and returns
        shape (m, m). Full, coupled, state- and time-dependent matrices are
        allowed.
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
    params : dict, optional
        The plant's parameters, bare name to value (a real number or an array
        of them; a name is a non-empty string without ``"."``), read by the
        f_i and g_i that take ``params``. Like every block's, the block's
        ``params`` key them with its name, ``"<name>.<parameter>"``
        (``params={"mass": 2.0}`` on the block ``"plant"`` is
        ``plant.params == {"plant.mass": 2.0}``), so a run overrides them under
        those keys through ``simulate(..., params={"plant.mass": 3.0})``,
        :func:`~bmppc_control.sweep` and ``control.input_output_response``.
        A function is given the plant's own parameters only, under the bare
        names (``params["mass"]``), whatever the block's name. The compiled
        loop reads them at run time, so a new value never compiles again. A
        key already carrying the block's name (``"plant.mass"``) is refused:
        declare the bare name.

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

    A coefficient as a parameter, declared by its bare name, keyed with the
    block's name and overridden per run under that key:

    >>> plant = strict_feedback_plant(
    ...     f=[lambda t, x: np.zeros(1), lambda t, x, p: -p["damping"] * x[1:2]],
    ...     g=[lambda t, x: np.eye(1), lambda t, x: np.eye(1)], m=1,
    ...     params={"damping": 1.0})
    >>> plant.params
    {'plant.damping': 1.0}
    >>> plant.values({"plant.damping": 0.5})             # what f_2 is given
    {'damping': 0.5}
    >>> plant.dynamics(0.0, [1.0, 2.0], [3.0], params={"plant.damping": 0.5}).tolist()
    [2.0, 2.0]
    """
    m = check_int(m, "m")
    f, g = list(f), list(g)
    if len(f) == 0 or len(f) != len(g):
        raise ValueError(
            f"f and g must be lists of the same length n >= 1 (one per step), "
            f"got len(f)={len(f)}, len(g)={len(g)}"
        )
    n = len(f)
    if not isinstance(name, str) or not name:
        raise TypeError(f"name must be the block's name, a non-empty string such as 'plant' "
                        f"(its parameter keys are '<name>.<parameter>'), got {name!r}")
    values = _declared(params, name)
    reads = []
    for kind, funs in (("f", f), ("g", g)):
        for i, fun in enumerate(funs, start=1):
            not_a_system(fun, f"{kind}[{i - 1}] (t, xbar) -> array")
            if not callable(fun):
                raise TypeError(f"{kind}[{i - 1}] must be a callable (t, xbar) -> array")
            reads.append(takes_params(fun, f"{kind}[{i - 1}]"))
            _probe(fun, i, kind, m, (m,) if kind == "f" else (m, m),
                   dict(values) if reads[-1] else None)

    for label, val in (("input", input), ("output", output)):
        if not isinstance(val, str) or not val.isidentifier():
            raise ValueError(f"{label} must be a signal name such as 'usat' or 'x', got {val!r}")

    return StrictFeedbackPlant(n, m, f, g, bool(disturbance), input, output, name, values,
                               tuple(reads))


__all__ = [
    "DriftFunction", "GainFunction", "strict_feedback_plant", "strict_feedback_step",
    "StrictFeedbackPlant", "takes_params",
]
