"""The one place the package calls python-control's private API.

python-control evaluates a system through methods it does not publish:
``_update_params`` (bind a run's parameters), ``_current_params`` (the bound ones),
``_rhs`` and ``_out`` (the state derivative and the output at (t, x, u)) and, for an
``InterconnectedSystem``, ``_compute_static_io`` (every block's inputs and outputs).
The numpy paths need them for systems that are not this package's blocks (any
python-control block or a diagram with an algebraic loop). Every call goes through
the functions here, so that a release of python-control that changes them breaks
one module, which :func:`check` names, and not many; the versions the package is
tested with are :data:`SUPPORTED` (pyproject.toml declares the same range).
"""

from __future__ import annotations

import re
from collections.abc import Callable

import control
import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem

#: The python-control releases this module is written for (pyproject.toml's range).
SUPPORTED = ((0, 10, 2), (0, 11, 0))       # >= first, < second

#: The private methods used, by the class that must have them.
USED = {NonlinearIOSystem: ("_update_params", "_rhs", "_out"),
        InterconnectedSystem: ("_compute_static_io",)}


def version_tuple(text: str) -> tuple[int, int, int]:
    """``"0.10.2"`` -> ``(0, 10, 2)`` (a suffix such as ``.post1`` or ``rc1`` ignored)."""
    found = re.match(r"(\d+)\.(\d+)(?:\.(\d+))?", text)
    if found is None:
        raise ValueError(f"not a version: {text!r}")
    return tuple(int(g or 0) for g in found.groups())


def check() -> list[str]:
    """What is wrong with the installed python-control for this module ([] when
    nothing): a version outside :data:`SUPPORTED`, or a private method missing."""
    problems = []
    v = version_tuple(control.__version__)
    lo, hi = SUPPORTED
    if not lo <= v < hi:
        problems.append(f"python-control {control.__version__} is outside the tested range "
                        f">= {'.'.join(map(str, lo))}, < {'.'.join(map(str, hi))}")
    for cls, names in USED.items():
        for name in names:
            if not hasattr(cls, name):
                problems.append(f"control.{cls.__name__} has no {name}")
    return problems


def bind_params(sys: NonlinearIOSystem, params: dict | None) -> None:
    """Bind `params` into `sys` (python-control's ``_update_params``). Only for the
    package's private copies (:func:`~bmppc_control.simulation.diagram.run_copy`)."""
    sys._update_params(params)


def current_params(sys: NonlinearIOSystem) -> dict:
    """The parameters `sys` is bound to (after :func:`bind_params`)."""
    return sys._current_params


def rhs(sys: NonlinearIOSystem) -> Callable[[float, np.ndarray, np.ndarray], np.ndarray]:
    """``(t, x, u) -> dx/dt`` of `sys` under its bound parameters."""
    return sys._rhs


def output(sys: NonlinearIOSystem) -> Callable[[float, np.ndarray, np.ndarray], np.ndarray]:
    """``(t, x, u) -> y`` of `sys` under its bound parameters."""
    return sys._out


def block_inputs(sys: InterconnectedSystem, t: float, x: np.ndarray, u: np.ndarray
                 ) -> np.ndarray:
    """Every block's inputs of a diagram at (t, x, u), stacked (python-control's
    ``_compute_static_io``, its repeated passes)."""
    return sys._compute_static_io(t, x, u)[0]


__all__ = ["SUPPORTED", "USED", "block_inputs", "bind_params", "check", "current_params",
           "output", "rhs", "version_tuple"]
