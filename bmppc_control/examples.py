"""Ready scenarios: the numerical example of Section V."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem
from numpy.typing import ArrayLike

from .closed_loop import closed_loop
from .law import ppc_law
from .modification import sigma_generator
from .performance import ExponentialPerformance
from .plants import strict_feedback_plant
from .saturation import saturation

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
    """

    plant: NonlinearIOSystem
    saturation: NonlinearIOSystem
    sigma: NonlinearIOSystem | None
    law: NonlinearIOSystem
    reference: Callable[[float], np.ndarray]
    closed_loop: InterconnectedSystem
    X0: np.ndarray
    controller: str


def paper_reference(t: float) -> np.ndarray:
    """y_d(t) = [sin t, cos t] (Section V)."""
    return np.array([np.sin(t), np.cos(t)])


def paper_plant(name: str = "plant") -> NonlinearIOSystem:
    """The plant of Section V (n = 2, m = 2).

    x1' = x2,  x2' = -x2 - [2 x11 - x12 + x11^3 + sin t; 2 x12 - x11 + x12^3 + cos t] + sat(u).
    """
    def f2(t, x):
        x11, x12, x21, x22 = x
        return np.array([-x21 - (2 * x11 - x12 + x11**3 + np.sin(t)),
                         -x22 - (2 * x12 - x11 + x12**3 + np.cos(t))])

    eye = np.eye(2)
    return strict_feedback_plant(
        f=[lambda t, x: np.zeros(2), f2], g=[lambda t, x: eye, lambda t, x: eye], m=2, name=name)


def paper_example(controller: str = "bmppc", X0: ArrayLike | None = None) -> Scenario:
    """The numerical example of Section V with its settings.

    ubar = 5, yd = [sin t, cos t], k_i = 1, beta = 10, c_{1,j} = 0.8,
    c_{2,j} = 1, gamma = 0.02, uhat = 20, mu = 4.1 and
    rho_{i,j}(t) = 2 e^{-t} + 0.01 for both steps (the paper gives rho for
    the comparison method and states that all settings are equal).

    Parameters
    ----------
    controller : {"bmppc"}, optional
        The controller in the loop (other controllers are added by the
        baselines module).
    X0 : array_like, optional
        Plant initial state (default x1(0) = [-1, 1.6], x2(0) = 0).

    Returns
    -------
    Scenario

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> sc = paper_example()
    >>> sc.closed_loop.output_labels[:4]
    ['x1[0]', 'x1[1]', 'x2[0]', 'x2[1]']
    """
    if controller != "bmppc":
        raise ValueError(f"unknown controller {controller!r}; available: ['bmppc']")
    x0 = PAPER_X0.copy() if X0 is None else np.asarray(X0, dtype=float).reshape(-1)
    if x0.shape != (4,):
        raise ValueError(f"X0 must hold the 4 plant states [x11, x12, x21, x22], got {x0.shape}")
    mu = 4.1
    rho = ExponentialPerformance(rho0=2.01, rho_inf=0.01, rate=1.0)
    plant = paper_plant()
    sat = saturation(5.0, m=2)
    sigma = sigma_generator(2, beta=10.0, mu=mu, gamma=0.02, uhat=20.0)
    law = ppc_law(k=1.0, c=[0.8, 1.0], mu=mu, rho=[rho, rho], m=2)
    loop = closed_loop(plant, law, sat, sigma, reference=paper_reference)
    return Scenario(plant, sat, sigma, law, paper_reference, loop, x0, controller)
