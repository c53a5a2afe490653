"""Ready scenarios: the numerical example of Section V."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem
from numpy.typing import ArrayLike

from .._display import text_html
from ..blocks.law import ppc_law
from ..blocks.modification import sigma_generator
from ..blocks.performance import ExponentialPerformance
from ..blocks.plants import strict_feedback_plant
from ..blocks.saturation import saturation
from ..blocks.wiring import closed_loop

#: Section V's initial state: x1(0) = [-1, 1.6], x2(0) = 0.
PAPER_X0 = np.array([-1.0, 1.6, 0.0, 0.0])


@dataclass
class Scenario:
    """The blocks and initial state of one closed-loop experiment.

    Attributes
    ----------
    plant, saturation, sigma, law : NonlinearIOSystem
        The blocks (``sigma`` is None for laws without modification).
    reference : callable
        ``yd(t) -> (m,)``.
    closed_loop : InterconnectedSystem
        The four blocks, the reference and the error junction, interconnected.
    X0 : ndarray
        Plant initial state.
    controller : str
        Which controller the loop uses.
    blocks : tuple of NonlinearIOSystem
        Further controller blocks in the loop (a baseline's reference-derivative
        filter, for example); pass them on with ``closed_loop(..., blocks=...)``
        when the loop is built again around another plant.
    """

    plant: NonlinearIOSystem
    saturation: NonlinearIOSystem
    sigma: NonlinearIOSystem | None
    law: NonlinearIOSystem
    reference: Callable[[float], np.ndarray]
    closed_loop: InterconnectedSystem
    X0: np.ndarray
    controller: str
    blocks: tuple = ()

    def __str__(self) -> str:
        loop = self.closed_loop
        blocks = ", ".join(f"{role} {b.name!r} ({type(b).__name__})" for role, b in (
            ("plant", self.plant), ("saturation", self.saturation), ("sigma", self.sigma),
            ("law", self.law)) if b is not None)
        return "\n".join([
            f"Scenario {self.controller!r}: {blocks}",
            f"  closed loop {loop.name!r}: {loop.nstates} states {loop.state_labels}, "
            f"{loop.ninputs} inputs, outputs {loop.output_labels}",
            f"  X0 = {np.asarray(self.X0).tolist()}, yd(0) = "
            f"{np.asarray(self.reference(0.0)).tolist()}",
        ])

    def __repr__(self) -> str:
        return f"<Scenario {self.controller!r}: loop {self.closed_loop.name!r}>"

    def _repr_html_(self) -> str:
        return text_html(str(self))


def paper_reference(t: float) -> np.ndarray:
    """y_d(t) = [sin t, cos t] (Section V)."""
    return np.array([np.sin(t), np.cos(t)])


def paper_plant(
    name: str = "plant", *, stiffness: float = 2.0, coupling: float = 1.0, cubic: float = 1.0,
    damping: float = 1.0, gain: float = 1.0, **plant_options,
) -> NonlinearIOSystem:
    """The plant of Section V (n = 2, m = 2), with its coefficients as parameters.

    x1' = x2,  x2' = -d x2 - [a x11 - b x12 + c x11^3 + sin t; a x12 - b x11 + c x12^3 + cos t]
    + g sat(u), with the paper's a = 2 (`stiffness`), b = 1 (`coupling`),
    c = 1 (`cubic`), d = 1 (`damping`) and g = 1 (`gain`). Other values
    model plant uncertainty; the controller never reads them.

    Parameters
    ----------
    name : str, optional
        Block name.
    stiffness, coupling, cubic, damping, gain : float, optional
        The coefficients above.
    **plant_options
        ``input``, ``output``, ``disturbance`` of :func:`strict_feedback_plant`.

    Returns
    -------
    StrictFeedbackPlant
    """
    a, b, c, d, k = (float(v) for v in (stiffness, coupling, cubic, damping, gain))

    def f2(t, x):
        x11, x12, x21, x22 = x[0], x[1], x[2], x[3]
        return np.array([-d * x21 - (a * x11 - b * x12 + c * x11**3 + np.sin(t)),
                         -d * x22 - (a * x12 - b * x11 + c * x12**3 + np.cos(t))])

    def g1(t, x):
        return np.eye(2)

    def g2(t, x):
        return k * np.eye(2)

    return strict_feedback_plant(
        f=[lambda t, x: np.zeros(2), f2], g=[g1, g2], m=2, name=name, **plant_options)


#: Controllers :func:`paper_example` can put in the loop.
CONTROLLERS = ("bmppc", "standard_ppc", "refmod_ppc", "lqr", "pid")

#: LQR tuning (Bryson's rule): largest acceptable |x1|, |x2| and |u|.
LQR_BRYSON = {"x1_max": 0.05, "x2_max": 1.0, "u_max": 5.0}
#: PID tuning: triple closed-loop pole at -omega on x'' + x' + 2x = u.
PID_OMEGA = 3.0


def paper_example(controller: str = "bmppc", X0: ArrayLike | None = None) -> Scenario:
    """The numerical example of Section V with one of five controllers.

    The plant, saturation (ubar = 5), reference yd = [sin t, cos t] and
    initial state x1(0) = [-1, 1.6], x2(0) = 0 are those of Section V.

    - ``"bmppc"``: the paper's method, k_i = 1, beta = 10, c_{1,j} = 0.8,
      c_{2,j} = 1, gamma = 0.02, uhat = 20, mu = 4.1 and
      rho_{i,j}(t) = 2 e^{-t} + 0.01 for both steps (the paper gives rho for
      the comparison method and states that all settings are equal).
    - ``"standard_ppc"``: the same law with sigma = 0 and no generator.
    - ``"refmod_ppc"``: the reconstructed second-order reference
      modification (k_{i,j} = 1, beta_{i,j} = 10, the same rho); see
      :mod:`bmppc_control.blocks.baselines`.
    - ``"lqr"``: LQR on the linearization at the origin, tuned by Bryson's
      rule Q = diag(1/0.05^2 I, 1/1^2 I), R = I/5^2 (:data:`LQR_BRYSON`),
      with a unit-DC-gain reference gain.
    - ``"pid"``: decentralized PID per channel, derivative on x2 = x1',
      back-calculation anti-windup; gains place a triple pole at -3 on the
      per-channel linearization x'' + x' + 2 x = u (kp = 3w^2 - 2 = 25,
      ki = w^3 = 27, kd = 3w - 1 = 8, tt = sqrt(Ti Td)).

    Parameters
    ----------
    controller : {"bmppc", "standard_ppc", "refmod_ppc", "lqr", "pid"}, optional
    X0 : array_like, optional
        Plant initial state (default x1(0) = [-1, 1.6], x2(0) = 0).

    Returns
    -------
    Scenario
        ``sigma`` holds the modification block (the sigma-generator for
        BM-PPC, the filter chain for ``refmod_ppc``) or None.

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> sc = paper_example()
    >>> sc.closed_loop.output_labels[:4]
    ['x1[0]', 'x1[1]', 'x2[0]', 'x2[1]']
    >>> paper_example("refmod_ppc").closed_loop.nstates   # 4 plant + 2m filter states
    8
    """
    from ..blocks.baselines import (
        lqr_controller,
        pid_controller,
        reference_modification,
        refmod_ppc_law,
        standard_ppc_law,
    )

    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; available: {list(CONTROLLERS)}")
    x0 = PAPER_X0.copy() if X0 is None else np.asarray(X0, dtype=float).reshape(-1)
    if x0.shape != (4,):
        raise ValueError(f"X0 must hold the 4 plant states [x11, x12, x21, x22], got {x0.shape}")
    mu = 4.1
    rho = ExponentialPerformance(rho0=2.01, rho_inf=0.01, rate=1.0)
    plant = paper_plant()
    sat = saturation(5.0, m=2)
    mod = None
    if controller == "bmppc":
        mod = sigma_generator(2, beta=10.0, mu=mu, gamma=0.02, uhat=20.0)
        law = ppc_law(k=1.0, c=[0.8, 1.0], mu=mu, rho=[rho, rho], m=2)
    elif controller == "standard_ppc":
        law = standard_ppc_law(1.0, [rho, rho], m=2)
    elif controller == "refmod_ppc":
        mod = reference_modification(2, 2, beta=10.0)
        law = refmod_ppc_law(1.0, [rho, rho], m=2)
    elif controller == "lqr":
        b = LQR_BRYSON
        Q = np.diag([1 / b["x1_max"] ** 2] * 2 + [1 / b["x2_max"] ** 2] * 2)
        law = lqr_controller(plant, Q, np.eye(2) / b["u_max"] ** 2)
    else:
        w = PID_OMEGA
        law = pid_controller(3 * w**2 - 2, w**3, 3 * w - 1, m=2)
    loop = closed_loop(plant, law, sat, mod, reference=paper_reference)
    return Scenario(plant, sat, mod, law, paper_reference, loop, x0, controller)


def paper_fault_checks(t_fault: float = 5.0, level_after: float = 3.0,
                       effectiveness_after: float = 0.6) -> dict:
    """The fault study's two faults on the Section V plant, as :func:`~bmppc_control.tune` checks.

    - ``"ubar 5->3"``: the saturation level drops from 5 to `level_after` at `t_fault`;
    - ``"40% loss"``: the actuator effectiveness drops from 1 to `effectiveness_after`
      (the names follow the values).

    Parameters
    ----------
    t_fault : float, optional
        Fault instant (s).
    level_after, effectiveness_after : float, optional
        Values after the fault.

    Returns
    -------
    dict
        Name -> ``check(law, sat, sigma) -> closed loop``.

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> from bmppc_control.paper.example import paper_fault_checks
    >>> sc = paper_example()
    >>> loops = {name: chk(sc.law, sc.saturation, sc.sigma)
    ...          for name, chk in paper_fault_checks().items()}
    >>> sorted(loops), loops["40% loss"].nstates
    (['40% loss', 'ubar 5->3'], 5)
    """
    from ..blocks.faults import actuator_effectiveness, step_change

    def level_drop(law, sat, sigma):
        dropped = saturation(step_change(t_fault, 5.0, level_after), m=2)
        return closed_loop(paper_plant(), law, dropped, sigma, reference=paper_reference)

    def effectiveness_loss(law, sat, sigma):
        fault = actuator_effectiveness(step_change(t_fault, 1.0, effectiveness_after), 2)
        return closed_loop(paper_plant(input="ua"), law, sat, sigma, reference=paper_reference,
                           blocks=[fault])

    return {f"ubar 5->{level_after:g}": level_drop,
            f"{100 * (1 - effectiveness_after):.0f}% loss": effectiveness_loss}


__all__ = [
    "CONTROLLERS", "LQR_BRYSON", "paper_example", "paper_fault_checks", "paper_plant",
    "paper_reference", "PAPER_X0", "PID_OMEGA", "Scenario",
]
