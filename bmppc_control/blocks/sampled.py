"""Sampled-data blocks: blocks made discrete with zero-order hold, and sampled loops.

python-control cannot interconnect systems with different time bases, so a
sampled loop is two systems wired by signal name (:class:`SampledLoop`): the
continuous plant and a discrete-time controller (``dt > 0``), usually
:func:`sampled_controller`, the law, saturation, sigma-generator and
reference each made discrete by :func:`sampled`. :func:`simulate_sampled`
alternates one controller update at t_k = k dt with an integration of the
plant over [t_k, t_k + dt) under the held command, and watches every funnel
continuously in between.
"""

from __future__ import annotations

import copy
import types
from collections.abc import Callable, Sequence

import control as ct
import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem, StateSpace

from .._signals import vector
from .._validation import real_scalar
from .conditions import check_conditions
from .law import FunnelLaw, PPCLaw
from .modification import SigmaGenerator
from .reference import ReferenceSignal, check_reference, reference_signal
from .wiring import distinct_params, require_signals, subsystems


def check_dt(dt) -> float:
    """A sample period as a float > 0, else a TypeError or ValueError saying what to pass."""
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)):
        raise TypeError(f"dt must be a sample period in seconds (a float > 0), got {dt!r}")
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite sample period > 0 s, got {dt!r}")
    return dt


def sampled(block: NonlinearIOSystem, dt: float) -> NonlinearIOSystem:
    """The discrete-time version of one block at sample period `dt`.

    - A static block (law, saturation, reference, LQR gain, ...) keeps its
      function, signals, parameters and class (so a sampled
      :class:`~bmppc_control.blocks.law.PPCLaw` is still watched); it is evaluated
      at the sample instants.
    - A :class:`~bmppc_control.blocks.modification.SigmaGenerator` is discretized
      exactly under zero-order hold of its inputs: since (8) is linear in
      sigma, sigma_{k+1} = sigma_k + (1 - e^{-beta dt}) / beta * sigma'(t_k).
    - A linear `control.StateSpace` block uses `control.sample_system` (zoh).
    - Any other dynamic block is discretized by forward Euler,
      x_{k+1} = x_k + dt f(t_k, x_k, u_k).

    Parameters
    ----------
    block : NonlinearIOSystem
        A continuous-time block.
    dt : float
        Sample period (s), > 0.

    Returns
    -------
    NonlinearIOSystem
        A discrete-time block (``block.dt == dt``) with the same signal names.

    Examples
    --------
    >>> from bmppc_control import sigma_generator
    >>> from bmppc_control import sampled
    >>> gen = sampled(sigma_generator(2, beta=10, mu=4.1, gamma=0.02, uhat=20), 0.01)
    >>> gen.dt, gen.state_labels
    (0.01, ['sigma'])
    """
    dt = check_dt(dt)
    if not isinstance(block, NonlinearIOSystem | StateSpace):
        raise TypeError(f"block must be a control.NonlinearIOSystem or StateSpace, "
                        f"got {type(block).__name__}")
    if isinstance(block, InterconnectedSystem):
        raise TypeError(f"{block.name!r} is an interconnection: sample its blocks one by one "
                        "(or use sampled_controller)")
    if block.isdtime(strict=True):
        raise ValueError(f"block {block.name!r} is already discrete-time (dt = {block.dt})")
    if isinstance(block, StateSpace):
        return ct.sample_system(block, dt, method="zoh", name=block.name)
    out = copy.copy(block)
    out.params = dict(block.params)
    out.dt = dt
    # the copy's callbacks are its own (a block method bound to `block` is bound to `out`
    # again), so that a diagram binds its parameters once as it binds the original's
    for attr in ("updfcn", "outfcn"):
        fn = getattr(block, attr)
        if getattr(fn, "__self__", None) is block:
            setattr(out, attr, types.MethodType(fn.__func__, out))
    if block.nstates == 0:
        return out
    rate = out.updfcn
    if isinstance(block, SigmaGenerator):
        beta_key = block.keys["beta"]

        def updfcn(t, x, u, params):
            # exact zoh: x + (1 - e^{-beta dt}) / beta * rate
            return x + zoh_factor(real_scalar(params[beta_key], beta_key), dt) * \
                rate(t, x, u, params)
        updfcn.discretization = ("zoh", beta_key)
    else:
        def updfcn(t, x, u, params):
            return x + dt * np.asarray(rate(t, x, u, params), dtype=float)      # forward Euler
        updfcn.discretization = ("euler", None)
    out.updfcn = updfcn
    return out


def zoh_factor(beta: float, dt: float) -> float:
    """``(1 - e^{-beta dt}) / beta``: the factor of a sigma-generator's rate in its exact
    zero-order-hold step ``sigma_{k+1} = sigma_k + factor * sigma'(t_k)`` (:func:`sampled`)."""
    return -np.expm1(-beta * dt) / beta


def update_factor(block: NonlinearIOSystem, params: dict | None = None) -> float | None:
    """The factor c of a block's discrete step ``x_{k+1} = x_k + c f(t_k, x_k, u_k)`` when
    :func:`sampled` made the step from the block's rate f: :func:`zoh_factor` for a
    sigma-generator (beta under `params`, the run's parameters, over the block's own), the
    period dt for forward Euler; None for any other discrete block (one whose update
    :func:`sampled` did not write).

    Parameters
    ----------
    block : NonlinearIOSystem
        A block of a sampled controller.
    params : dict, optional
        The run's parameters.

    Returns
    -------
    float or None
    """
    kind = getattr(block.updfcn, "discretization", None)
    if kind is None or block.nstates == 0:
        return None
    if kind[0] == "euler":
        return float(block.dt)
    values = {**block.params, **(params or {})}
    return float(zoh_factor(real_scalar(values[kind[1]], kind[1]), float(block.dt)))


def sampled_controller(
    law: NonlinearIOSystem, sat: NonlinearIOSystem, sigma: NonlinearIOSystem | None = None,
    reference: Callable[[float], np.ndarray] | None = None, *, dt: float,
    blocks: Sequence[NonlinearIOSystem] = (), name: str = "controller",
) -> InterconnectedSystem:
    """The BM-PPC controller (law, saturation, sigma-generator, reference) at period `dt`.

    Each block is made discrete with :func:`sampled` and the four are
    interconnected by signal name. The saturation is evaluated at the
    sample instants, so the plant receives the held ``usat``.

    Parameters
    ----------
    law, sat : NonlinearIOSystem
        Continuous-time law (inputs ``x{i}[j]``, ``yd[j]``, ``sigma``;
        outputs ``u[j]``) and saturation (``u[j]`` -> ``usat[j]``).
    sigma : NonlinearIOSystem, optional
        The sigma-generator (or another modification block); None for none.
    reference : callable
        ``yd(t) -> (m,)``.
    dt : float
        Sample period (s).
    blocks : sequence of NonlinearIOSystem, optional
        Further controller blocks wired in by signal name and sampled with
        the rest (a baseline's reference-derivative filter, for example).
    name : str, optional
        Name of the interconnection.

    Returns
    -------
    control.InterconnectedSystem
        Discrete-time, inputs: the blocks' inputs that no block outputs
        (``x{i}[j]``); outputs ``usat[j]``, ``u[j]`` and the modification
        block's outputs.

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> from bmppc_control import sampled_controller
    >>> sc = paper_example()
    >>> ctrl = sampled_controller(sc.law, sc.saturation, sc.sigma, sc.reference, dt=0.001)
    >>> ctrl.dt, ctrl.input_labels, ctrl.output_labels[:2]
    (0.001, ['x1[0]', 'x1[1]', 'x2[0]', 'x2[1]'], ['usat[0]', 'usat[1]'])
    """
    dt = check_dt(dt)
    if reference is None:
        raise TypeError("reference must be a callable yd(t) -> (m,) (the sampled controller "
                        "reads its reference itself)")
    check_reference(reference)
    require_signals(law, "law", outputs=vector("u", law.noutputs))
    m = law.noutputs
    require_signals(sat, "sat", inputs=vector("u", m), outputs=vector("usat", m))
    extra = list(blocks)
    blocks = [law, sat, reference_signal(reference, m)]
    if sigma is not None:
        require_signals(sigma, "sigma", inputs=vector("u", m) + vector("usat", m))
        blocks.append(sigma)
        if isinstance(law, PPCLaw) and isinstance(sigma, SigmaGenerator):
            check_conditions(law, sigma)
    blocks = [sampled(b, dt) for b in blocks + extra]
    produced = {s for b in blocks for s in b.output_labels}
    inplist = list(dict.fromkeys(s for b in blocks for s in b.input_labels
                                 if s not in produced))
    outlist = vector("usat", m) + vector("u", m) + ([] if sigma is None
                                                     else list(sigma.output_labels))
    return ct.interconnect(blocks, inplist=inplist, outlist=outlist, inputs=inplist,
                           outputs=outlist, name=name, dt=dt)


class SampledLoop:
    """A continuous plant and a discrete-time controller, wired by signal name.

    The controller reads the plant outputs it names (sampled at t_k) and the
    plant reads the controller outputs it names (held over [t_k, t_k + dt)).

    Parameters
    ----------
    plant : NonlinearIOSystem
        Continuous-time plant without direct feedthrough.
    controller : NonlinearIOSystem
        Discrete-time controller (``dt > 0``), e.g. :func:`sampled_controller`.

    Attributes
    ----------
    plant, controller : NonlinearIOSystem
    dt : float
        The controller's sample period.
    laws : list of FunnelLaw
        The funnel laws inside the controller, watched by :func:`simulate_sampled`.
    reference : callable or None
        ``yd(t)`` of the controller's reference block, if it has one.
    reference_channels : int
        Its number of channels m (0 without a reference block).
    """

    def __init__(self, plant: NonlinearIOSystem, controller: NonlinearIOSystem) -> None:
        require_signals(plant, "plant")
        require_signals(controller, "controller")
        if not plant.isctime(strict=True):
            raise ValueError(f"plant {plant.name!r} must be continuous-time (dt = 0), "
                             f"got dt = {plant.dt}")
        if not controller.isdtime(strict=True) or controller.dt is True:
            raise ValueError(f"controller {controller.name!r} must be discrete-time with a "
                             f"numeric sample period; got dt = {controller.dt}. Build it "
                             "with sampled_controller or sampled(block, dt)")
        self.dt = check_dt(controller.dt)
        missing = [s for s in controller.input_labels if s not in plant.output_labels]
        if missing:
            raise ValueError(f"controller reads {missing}, which the plant does not output "
                             f"(plant outputs {plant.output_labels})")
        missing = [s for s in plant.input_labels if s not in controller.output_labels]
        if missing:
            raise ValueError(f"plant reads {missing}, which the controller does not output "
                             f"(controller outputs {controller.output_labels})")
        distinct_params([plant, controller])
        self.plant, self.controller = plant, controller
        subs = subsystems(controller)
        self.laws = [s for s in subs if isinstance(s, FunnelLaw)]
        refs = [s for s in subs if isinstance(s, ReferenceSignal)]
        self.reference = refs[0].yd if refs else None
        self.reference_channels = refs[0].m if refs else 0

    def __repr__(self) -> str:
        return (f"SampledLoop(plant={self.plant.name!r}, controller={self.controller.name!r}, "
                f"dt={self.dt:g})")


def sampled_loop(
    plant: NonlinearIOSystem, law: NonlinearIOSystem, sat: NonlinearIOSystem,
    sigma: NonlinearIOSystem | None, reference: Callable[[float], np.ndarray], *, dt: float,
    blocks: Sequence[NonlinearIOSystem] = (),
) -> SampledLoop:
    """The sampled-data counterpart of :func:`~bmppc_control.closed_loop`.

    Parameters
    ----------
    plant : NonlinearIOSystem
        Continuous plant, inputs ``usat[j]``, outputs ``x{i}[j]``.
    law, sat, sigma, reference
        As for :func:`sampled_controller`.
    dt : float
        Sample period (s).
    blocks : sequence of NonlinearIOSystem, optional
        Further controller blocks, as for :func:`sampled_controller`.

    Returns
    -------
    SampledLoop

    Examples
    --------
    >>> import numpy as np
    >>> from bmppc_control import paper_example
    >>> from bmppc_control import sampled_loop, simulate_sampled
    >>> sc = paper_example()
    >>> loop = sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=2e-4)
    >>> resp = simulate_sampled(loop, np.linspace(0, 0.5, 6), sc.X0)
    >>> resp.success, resp.funnel_exit is None
    (True, True)
    >>> slow = sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=1e-3)
    >>> ex = simulate_sampled(slow, np.linspace(0, 0.5, 6), sc.X0, on_exit="quiet").funnel_exit
    >>> ex.step, round(ex.time, 2)
    (2, 0.33)
    """
    return SampledLoop(plant, sampled_controller(law, sat, sigma, reference, dt=dt,
                                                 blocks=blocks))


__all__ = [
    "check_dt", "sampled", "sampled_controller", "sampled_loop", "SampledLoop", "update_factor",
    "zoh_factor",
]
