"""Ready scenarios: the numerical example of Section V."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem
from numpy.typing import ArrayLike

from .._display import text_html
from ..analysis.specification import Specification
from ..blocks.law import ppc_law
from ..blocks.linear import loop_initial_state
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
    closed_loop : InterconnectedSystem or SampledLoop
        The four blocks, the reference and the error junction, interconnected
        (a :class:`~bmppc_control.SampledLoop` for a sampled controller; run
        either with :meth:`simulate`).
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

    def simulate(self, T: ArrayLike, **options):
        """Run the scenario's loop from its X0: :func:`~bmppc_control.simulate`, or
        :func:`~bmppc_control.simulate_sampled` for a sampled loop (an MPC baseline; its
        plant by ``method="Radau"`` between the samples unless `options` say otherwise).

        Parameters
        ----------
        T : array_like or float
            Output times, or a final time.
        **options
            Options of the simulate function that runs the loop.

        Returns
        -------
        SimulationResponse
        """
        from ..blocks.sampled import SampledLoop
        from ..simulation import simulate, simulate_sampled

        if isinstance(self.closed_loop, SampledLoop):
            # the plant between samples by an adaptive stiff solver: one RK4 step per
            # 50 ms sample (simulate_sampled's default) is not accurate, and not stable
            # once a fast block (an actuator lag) joins the plant
            return simulate_sampled(self.closed_loop, T, self.X0,
                                    **{"method": "Radau", **options})
        return simulate(self.closed_loop, T, self.X0, **options)

    def __str__(self) -> str:
        loop = self.closed_loop
        blocks = ", ".join(f"{role} {b.name!r} ({type(b).__name__})" for role, b in (
            ("plant", self.plant), ("saturation", self.saturation), ("sigma", self.sigma),
            ("law", self.law)) if b is not None)
        if isinstance(loop, NonlinearIOSystem):
            what = (f"  closed loop {loop.name!r}: {loop.nstates} states {loop.state_labels}, "
                    f"{loop.ninputs} inputs, outputs {loop.output_labels}")
        else:
            what = f"  {loop!r}"
        return "\n".join([
            f"Scenario {self.controller!r}: {blocks}", what,
            f"  X0 = {np.asarray(self.X0).tolist()}, yd(0) = "
            f"{np.asarray(self.reference(0.0)).tolist()}",
        ])

    def __repr__(self) -> str:
        name = getattr(self.closed_loop, "name", type(self.closed_loop).__name__)
        return f"<Scenario {self.controller!r}: loop {name!r}>"

    def _repr_html_(self) -> str:
        return text_html(str(self))


#: The 2 x 2 identity the Section V plant's g_1 is and its g_2 scales (read only: one
#: array for every call, not a new one at each right-hand side)
_EYE2 = np.eye(2)
_EYE2.setflags(write=False)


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

    The coefficients are the plant's ``params``, declared by their bare names
    (f_2 and g_2 read ``params["stiffness"]``, ..., ``params["gain"]``) and
    keyed with the block's name, ``"<name>.stiffness"``, ``"<name>.coupling"``,
    ... (``"plant.gain"`` by default), so a run may override them
    (``simulate(loop, T, X0, params={"plant.gain": 0.9})``, or per case in
    :func:`~bmppc_control.sweep`) and every value shares one compiled loop.

    Parameters
    ----------
    name : str, optional
        Block name.
    stiffness, coupling, cubic, damping, gain : float, optional
        The coefficients above (the parameters' values).
    **plant_options
        ``input``, ``output``, ``disturbance`` of :func:`strict_feedback_plant`.

    Returns
    -------
    StrictFeedbackPlant

    Examples
    --------
    >>> from bmppc_control import paper_plant
    >>> plant = paper_plant(gain=0.9)
    >>> plant.params["plant.gain"], plant.values()["gain"]   # the key, what g_2 reads
    (0.9, 0.9)
    """
    values = {"stiffness": stiffness, "coupling": coupling, "cubic": cubic,
              "damping": damping, "gain": gain}

    # the plant's own parameters, by the bare names declared below, whatever its name
    def f2(t, x, params):
        a, b = params["stiffness"], params["coupling"]
        c, d = params["cubic"], params["damping"]
        x11, x12, x21, x22 = x[0], x[1], x[2], x[3]
        return np.array([-d * x21 - (a * x11 - b * x12 + c * x11**3 + np.sin(t)),
                         -d * x22 - (a * x12 - b * x11 + c * x12**3 + np.cos(t))])

    def g1(t, x):
        return _EYE2

    def g2(t, x, params):
        return params["gain"] * _EYE2

    return strict_feedback_plant(f=[lambda t, x: np.zeros(2), f2], g=[g1, g2], m=2, name=name,
                                 params=values, **plant_options)


#: Controllers :func:`paper_example` can put in the loop.
CONTROLLERS = ("bmppc", "standard_ppc", "refmod_ppc", "lqr", "lqi", "pid", "mpc")

#: The Section V task every controller is scored against (docs/baselines.md):
#: |e_j| < rho_1(t) = 2 e^{-t} + 0.01 for 20 s, and |e_j| < 0.01 from t* = 9.21 s.
PAPER_SPEC = Specification(ExponentialPerformance(2.01, 0.01, 1.0), band=0.01, T=20.0)

#: Time constant of the filter that gives the linear baselines y_d's derivatives (s).
DERIVATIVE_TAU = 0.01

#: Each controller's tuning parameters and the ranges the protocol searches
#: (:func:`~bmppc_control.design.tune_baseline`, log-spaced, the same budget for all).
#: LQR and LQI: Bryson's rule, the largest acceptable |x1|, |x2| (and integral |z|),
#: with |u| <= 5; PID: the triple closed-loop pole -omega on x'' + x' + 2x = u and the
#: back-calculation time tt as a multiple of sqrt(Ti Td); BM-PPC: the gain k of every
#: step (above 1.84, x(0) is outside the step-2 funnel: |alpha_1(0)| = 1.092 k > 2.01)
#: and gamma as a fraction of its (c1) bound.
TUNING_SPACE = {
    "bmppc": {"k": (0.5, 1.8), "gamma_fraction": (0.1, 0.98)},
    "lqr": {"x1_max": (1e-4, 0.1), "x2_max": (3e-3, 30.0)},
    "lqi": {"x1_max": (1e-3, 0.1), "z_max": (1e-4, 1e-1)},
    "pid": {"omega": (3.0, 60.0), "tt_scale": (0.03, 3.0)},
    "mpc": {"x1_max": (1e-4, 0.1), "x2_max": (3e-3, 30.0)},
}

#: The MPC baseline's sample period and horizon (s, steps): a 0.5 s horizon at 20 Hz,
#: where a longer horizon or a shorter period stopped paying for its solve time
#: (the study: benchmarks/mpc_section_v.py).
MPC_DT, MPC_HORIZON = 0.05, 10

#: The parameters the protocol keeps (measured by ``tests/test_tuning_protocol.py``,
#: which runs the search again and fails if these are not its result or if a
#: controller stops meeting :data:`PAPER_SPEC`).
TUNED = {
    "bmppc": {"k": 1.8, "gamma_fraction": 0.98},
    "lqr": {"x1_max": 0.004641588833612777, "x2_max": 0.023227910480434745},
    "lqi": {"x1_max": 0.01291549665086715, "z_max": 0.001},
    "pid": {"omega": 30.834255984066207, "tt_scale": 0.08347678206623246},
    "mpc": {"x1_max": 0.00046415888336127773, "x2_max": 30.0},
}

#: BM-PPC's Section V design in the protocol's parameters: k = 1 and gamma = 0.02,
#: 0.976 of its (c1) bound gamma uhat / mu < beta rho_inf / c = 0.1.
PAPER_DESIGN = {"k": 1.0, "gamma_fraction": 0.02 * 20.0 / 4.1 / 0.1}


def paper_example(controller: str = "bmppc", X0: ArrayLike | None = None, *,
                  tuning: dict | None = None) -> Scenario:
    """The numerical example of Section V with one of the comparison's controllers.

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
    - ``"lqr"``: two-degree-of-freedom LQR on the linearization at the
      origin, u = u_r - K (x - x_r), Bryson's rule
      Q = diag(1/x1_max^2 I, 1/x2_max^2 I), R = I/5^2, with x_r, u_r from
      y_d and its derivatives filtered by s^k / (0.01 s + 1)^k.
    - ``"lqi"``: the same with integral action on e and back-calculation,
      Qi = I / z_max^2.
    - ``"mpc"``: constrained linear MPC (:func:`~bmppc_control.blocks.mpc.mpc_controller`,
      python-control's optimal-control problem) at dt = 0.05 s over 10 steps,
      ``|u|`` <= 5, Bryson's weights as for the LQR, y_d extrapolated from its
      sample and a filtered difference; a sampled loop.
    - ``"pid"``: decentralized PID per channel, derivative on the error
      (kd (yd_d1 - x2), yd_d1 filtered as above), back-calculation; gains
      place a triple pole at -omega on the per-channel linearization
      x'' + x' + 2 x = u (kp = 3w^2 - 2, ki = w^3, kd = 3w - 1,
      tt = tt_scale sqrt(Ti Td)).

    The baselines' parameters are those the tuning protocol keeps
    (:data:`TUNED`, searched over :data:`TUNING_SPACE` against
    :data:`PAPER_SPEC`); BM-PPC's are the paper's (:data:`PAPER_DESIGN`;
    ``tuning=TUNED["bmppc"]`` gives the protocol's).

    Parameters
    ----------
    controller : {"bmppc", "standard_ppc", "refmod_ppc", "lqr", "lqi", "pid", "mpc"}, optional
    X0 : array_like, optional
        Plant initial state (default x1(0) = [-1, 1.6], x2(0) = 0). A
        derivative filter starts at rest on y_d(0), so the scenario's
        ``X0`` then holds every state of the loop.
    tuning : dict, optional
        Overrides of the controller's parameters (the names of
        :data:`TUNING_SPACE`).

    Returns
    -------
    Scenario
        ``sigma`` holds the modification block (the sigma-generator for
        BM-PPC, the filter chain for ``refmod_ppc``) or None; ``blocks`` the
        derivative filter of a linear baseline.

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> sc = paper_example()
    >>> sc.closed_loop.output_labels[:4]
    ['x1[0]', 'x1[1]', 'x2[0]', 'x2[1]']
    >>> paper_example("refmod_ppc").closed_loop.nstates   # 4 plant + 2m filter states
    8
    >>> lqr = paper_example("lqr")                         # 4 plant + 2 x 2 filter states
    >>> lqr.closed_loop.nstates, lqr.X0.tolist()[4:]      # the filter at rest on yd(0)
    (8, [0.0, 1.0, 0.0, 0.0])
    """
    from ..blocks.baselines import reference_modification, refmod_ppc_law, standard_ppc_law
    from ..blocks.linear import (
        lqi_controller,
        lqr_controller,
        pid_controller,
        reference_derivatives,
    )

    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; available: {list(CONTROLLERS)}")
    p = dict(PAPER_DESIGN if controller == "bmppc" else TUNED.get(controller, {}))
    if tuning:
        unknown = set(tuning) - set(p)
        if unknown:
            raise ValueError(f"tuning of {controller!r} takes {sorted(p)}, got "
                             f"{sorted(unknown)}")
        p.update(tuning)
    x0 = PAPER_X0.copy() if X0 is None else np.asarray(X0, dtype=float).reshape(-1)
    if x0.shape != (4,):
        raise ValueError(f"X0 must hold the 4 plant states [x11, x12, x21, x22], got {x0.shape}")
    mu = 4.1
    rho = ExponentialPerformance(rho0=2.01, rho_inf=0.01, rate=1.0)
    plant = paper_plant()
    sat = saturation(5.0, m=2)
    mod, blocks = None, ()
    if controller == "bmppc":
        c = [0.8, 1.0]
        bound = min(10.0 * 0.01 / ci for ci in c)          # (c1): gamma uhat / mu < it
        mod = sigma_generator(2, beta=10.0, mu=mu, gamma=p["gamma_fraction"] * bound * mu / 20.0,
                              uhat=20.0)
        law = ppc_law(k=p["k"], c=c, mu=mu, rho=[rho, rho], m=2)
    elif controller == "standard_ppc":
        law = standard_ppc_law(1.0, [rho, rho], m=2)
    elif controller == "refmod_ppc":
        mod = reference_modification(2, 2, beta=10.0)
        law = refmod_ppc_law(1.0, [rho, rho], m=2)
    elif controller in ("lqr", "lqi"):
        Q = np.diag([1 / p["x1_max"] ** 2] * 2 + [1 / p.get("x2_max", 1.0) ** 2] * 2)
        R = np.eye(2) / 5.0**2
        law = (lqr_controller(plant, Q, R) if controller == "lqr" else
               lqi_controller(plant, Q, R, np.eye(2) / p["z_max"] ** 2))
        blocks = (reference_derivatives(2, order=2, tau=DERIVATIVE_TAU),)
    elif controller == "mpc":
        from ..blocks.mpc import mpc_loop

        Q = np.diag([1 / p["x1_max"] ** 2] * 2 + [1 / p["x2_max"] ** 2] * 2)
        loop = mpc_loop(plant, paper_reference, ubar=5.0, dt=MPC_DT, horizon=MPC_HORIZON, Q=Q,
                        R=np.eye(2) / 5.0**2, tau=DERIVATIVE_TAU, sat=sat)
        return Scenario(plant, sat, None, loop.controller.mpc, paper_reference, loop, x0,
                        controller)
    else:
        w = p["omega"]
        kp, ki, kd = 3 * w**2 - 2, w**3, 3 * w - 1
        law = pid_controller(kp, ki, kd, m=2, tt=p["tt_scale"] * np.sqrt(kd / ki),
                             derivative="error")
        blocks = (reference_derivatives(2, order=1, tau=DERIVATIVE_TAU),)
    loop = closed_loop(plant, law, sat, mod, reference=paper_reference, blocks=blocks)
    if blocks:
        x0 = loop_initial_state(loop, paper_reference(0.0), x0)
    return Scenario(plant, sat, mod, law, paper_reference, loop, x0, controller, blocks)


def comparison_scenarios(names: Sequence[str] | None = None) -> dict[str, Scenario]:
    """The comparison on Section V: every controller as the tuning protocol leaves it.

    ``"bmppc"`` is the paper's design and ``"bmppc (protocol)"`` BM-PPC tuned by
    the same protocol as the baselines; ``"standard_ppc"`` and
    ``"refmod_ppc"`` keep the paper's settings (they are the paper's own
    comparison); ``"lqr"``, ``"lqi"``, ``"pid"`` and ``"mpc"`` are tuned
    (:data:`TUNED`).

    Parameters
    ----------
    names : sequence of str, optional
        Which of them (default all, in that order).

    Returns
    -------
    dict
        Name -> :class:`Scenario` (run each with :meth:`Scenario.simulate`).

    Examples
    --------
    >>> from bmppc_control.paper.example import comparison_scenarios
    >>> list(comparison_scenarios(["bmppc", "bmppc (protocol)"]))
    ['bmppc', 'bmppc (protocol)']
    """
    build = {name: (lambda name=name: paper_example(name)) for name in CONTROLLERS}
    build["bmppc (protocol)"] = lambda: paper_example("bmppc", tuning=TUNED["bmppc"])
    order = ["bmppc", "bmppc (protocol)"] + [c for c in CONTROLLERS if c != "bmppc"]
    names = order if names is None else list(names)
    unknown = [n for n in names if n not in build]
    if unknown:
        raise ValueError(f"unknown controllers {unknown}; available: {order}")
    return {n: build[n]() for n in names}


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
    "comparison_scenarios", "CONTROLLERS", "DERIVATIVE_TAU", "MPC_DT",
    "MPC_HORIZON", "PAPER_DESIGN", "paper_example", "paper_fault_checks", "paper_plant",
    "paper_reference", "PAPER_SPEC", "PAPER_X0", "Scenario", "TUNED", "TUNING_SPACE",
]
