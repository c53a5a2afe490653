"""Adapters that drop python-control controllers into a loop in place of the funnel law.

:func:`~bmppc_control.closed_loop` wires the law by signal name: it reads
``x{i}[j]`` and ``yd[j]`` and writes ``u[j]``. Controllers built the usual
python-control way read other signals: a PID designed on the tracking error
reads r - y, and the controller of `control.create_statefbk_iosystem` reads
``xd[i]``, ``ud[i]`` and the design model's outputs, all with default names.
Each adapter here renames a copy of the controller and wraps it in a small
`control.interconnect`, so that it has the law's signals and nothing else;
the user's block is left as it was.
"""

from __future__ import annotations

import control as ct
import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem

from .._signals import vector
from .wiring import as_iosystem


def _renamed(controller: NonlinearIOSystem, inputs: list[str], outputs: list[str]):
    copy = controller.copy(name=controller.name)
    copy.update_names(inputs=inputs, outputs=outputs)
    return copy


def error_feedback(controller, m: int | None = None, *,
                   name: str = "error_feedback") -> InterconnectedSystem:
    """A law u = C(yd - x1) from a controller C that reads the tracking error r - y.

    Parameters
    ----------
    controller : python-control system
        m inputs (the errors yd[j] - x1[j], in channel order) and m outputs
        (the commands), whatever its signals are named; a transfer function is
        converted to state space.
    m : int, optional
        Number of channels (default: the controller's number of inputs).
    name : str, optional
        Name of the adapted law.

    Returns
    -------
    control.InterconnectedSystem
        Inputs ``x1[j]``, ``yd[j]``; outputs ``u[j]``; the controller's states.

    Examples
    --------
    >>> import control as ct
    >>> from bmppc_control.blocks.adapters import error_feedback
    >>> pi = ct.tf2ss(ct.tf([[[2.0, 1.0]]], [[[1.0, 0.0]]]))   # 2 + 1/s, default names
    >>> law = error_feedback(pi)
    >>> law.input_labels, law.output_labels, law.nstates
    (['x1[0]', 'yd[0]'], ['u[0]'], 1)
    """
    controller = as_iosystem(controller, "controller")
    m = controller.ninputs if m is None else m
    if controller.ninputs != m or controller.noutputs != m:
        raise ValueError(f"the controller must have m = {m} inputs (the errors yd[j] - x1[j]) "
                         f"and m outputs, got {controller.ninputs} and {controller.noutputs}")
    err = vector("r_minus_y", m)
    junction = ct.summing_junction(inputs=["yd", "-x1"], output="r_minus_y", dimension=m,
                                   name=f"{name}_error")
    inner = _renamed(controller, err, vector("u", m))
    inputs = vector("x1", m) + vector("yd", m)
    return ct.interconnect([junction, inner], inplist=inputs, outlist=vector("u", m),
                           inputs=inputs, outputs=vector("u", m), name=name)


def state_feedback(controller, states: list[str], *,
                   name: str = "state_feedback") -> InterconnectedSystem:
    """A law from the controller of `control.create_statefbk_iosystem`.

    That controller reads the desired state ``xd[i]``, the feedforward input
    ``ud[i]`` and the design model's outputs (its states, for full-state
    feedback). The adapter feeds it the plant's states by name, xd with
    ``yd[j]`` in the entries of ``x1[j]`` and 0 elsewhere (no derivative of
    y_d, as for the PPC laws), and ud = 0.

    Parameters
    ----------
    controller : python-control system
        The first return value of `control.create_statefbk_iosystem`.
    states : list of str
        The loop signals of the design model's states, in its order, e.g.
        ``plant.output_labels`` for a model from ``control.linearize(plant, ...)``.
    name : str, optional
        Name of the adapted law.

    Returns
    -------
    control.InterconnectedSystem
        Inputs ``states`` and ``yd[j]``; outputs ``u[j]``.

    Examples
    --------
    >>> import control as ct, numpy as np
    >>> from bmppc_control import paper_plant
    >>> from bmppc_control.blocks.adapters import state_feedback
    >>> plant = paper_plant()
    >>> lin = ct.linearize(plant, np.zeros(4), np.zeros(2))
    >>> K, _, _ = ct.lqr(lin, np.eye(4), np.eye(2))
    >>> ctrl, _ = ct.create_statefbk_iosystem(lin, K)
    >>> law = state_feedback(ctrl, plant.output_labels)
    >>> law.input_labels[-2:], law.output_labels
    (['yd[0]', 'yd[1]'], ['u[0]', 'u[1]'])
    """
    controller = as_iosystem(controller, "controller")
    states = list(states)
    labels = list(controller.input_labels)
    xd = [s for s in labels if s.startswith("xd[")]
    ud = [s for s in labels if s.startswith("ud[")]
    measured = [s for s in labels if s not in xd and s not in ud]
    if len(xd) != len(states) or len(measured) != len(states):
        raise ValueError(
            f"expected a create_statefbk_iosystem controller with {len(states)} inputs xd[i] "
            f"and {len(states)} measured states (one per entry of states); its inputs are "
            f"{labels}")
    m = controller.noutputs
    channels = {f"x1[{j}]": j for j in range(m)}

    def setpoint(t, x, u, params):
        out = np.zeros(len(xd) + len(ud))
        for k, s in enumerate(states):
            if s in channels:
                out[k] = u[channels[s]]
        return out

    ref = ct.nlsys(None, setpoint, inputs=vector("yd", m), outputs=xd + ud,
                   name=f"{name}_setpoint")
    inner = _renamed(controller, xd + ud + states, vector("u", m))
    inputs = states + vector("yd", m)
    return ct.interconnect([ref, inner], inplist=inputs, outlist=vector("u", m),
                           inputs=inputs, outputs=vector("u", m), name=name)


__all__ = ["error_feedback", "state_feedback"]
