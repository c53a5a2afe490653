"""What a design is for: the task (plant, initial state, reference, actuator, horizons)
and the requirements a verified design must meet, each a frozen record checked once."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from control import NonlinearIOSystem

from ..._validation import finite_array, positive_scalar
from ...analysis.specification import Specification
from ...blocks.faults import actuator_lag, sensor_noise
from ...blocks.plants import StrictFeedbackPlant, strict_feedback_plant
from ...blocks.reference import check_reference
from ...blocks.sampled import SampledLoop, sampled_loop
from ...blocks.saturation import Saturation
from ...blocks.wiring import closed_loop
from ..tune import Design

#: Hold period of the sensor noise a design is verified and measured under (s).
NOISE_DT = 1e-3
#: The seeds of that noise: a requirement holds for every one of them.
NOISE_SEEDS = (0, 1)


@dataclass(frozen=True)
class Task:
    """The tracking task of a design, checked.

    Attributes
    ----------
    plant : StrictFeedbackPlant
    X0 : ndarray, shape (n*m,)
    reference : callable
        ``yd(t) -> (m,)``.
    sat : Saturation
    T : float
        Design horizon (s).
    window : (float, float)
        Where the late band starts being measured (its start) and is predicted.
    horizon : float
        The verification's horizon (s), at least T (3 T by default).
    """

    plant: StrictFeedbackPlant
    X0: np.ndarray
    reference: Callable
    sat: Saturation
    T: float
    window: tuple
    horizon: float

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def m(self) -> int:
        return self.plant.m

    @property
    def yd0(self) -> np.ndarray:
        return np.asarray(self.reference(0.0), dtype=float)

    def grid(self, horizon: float | None = None) -> np.ndarray:
        """Output times every 10 ms up to `horizon` (default the verification's)."""
        h = self.horizon if horizon is None else float(horizon)
        return np.linspace(0.0, h, int(round(100 * h)) + 1)

    def plant_with(self, *, input: str = "usat", output: str = "x") -> StrictFeedbackPlant:
        """The same plant with other signal names (for a lag or a noise block)."""
        p = self.plant
        return strict_feedback_plant(p.f, p.g, p.m, name=p.name, input=input, output=output,
                                     disturbance=p.disturbance, params=p.values())

    def closed_loop(self, design: Design, *, blocks: Sequence[NonlinearIOSystem] = (),
                    plant=None, sat=None) -> NonlinearIOSystem:
        """The loop of `design` with this task's plant, saturation and reference (or the
        `plant` and `sat` given), and further `blocks`."""
        return closed_loop(self.plant if plant is None else plant, design.law(),
                           self.sat if sat is None else sat, design.sigma_generator(),
                           reference=self.reference, blocks=blocks)

    def loop(self, design: Design, *, noise_std: float = 0.0, seed: int = 0,
             lag: float = 0.0) -> NonlinearIOSystem:
        """The closed loop of `design` on this task: with seeded sensor noise of std
        `noise_std` on every measured state (held :data:`NOISE_DT`) and a first-order
        actuator lag of time constant `lag` (s) when they are not 0."""
        blocks: list = []
        plant = self.plant
        if noise_std or lag:
            plant = self.plant_with(input="ua" if lag else "usat",
                                    output="xp" if noise_std else "x")
        if noise_std:
            blocks.append(sensor_noise(float(noise_std), self.n, self.m, dt=NOISE_DT,
                                       seed=int(seed)))
        if lag:
            blocks.append(actuator_lag(float(lag), self.m, name="design_lag"))
        return self.closed_loop(design, blocks=blocks, plant=plant)

    def sampled(self, design: Design, period: float) -> SampledLoop:
        """The sampled-data loop of `design` at the sample period `period` (s)."""
        return sampled_loop(self.plant, design.law(), self.sat, design.sigma_generator(),
                            self.reference, dt=float(period))


def task_of(plant, X0, reference, sat, T, band_window, horizon) -> Task:
    """The :class:`Task`, its arguments checked (TypeError, ValueError saying what to
    change)."""
    if not isinstance(plant, StrictFeedbackPlant):
        raise TypeError("plant must come from strict_feedback_plant (ppc_design inverts and "
                        "linearizes its f_i and g_i at design time)")
    if not isinstance(sat, Saturation):
        raise TypeError("sat must come from saturation(...) (its level is the actuator's reach)")
    check_reference(reference)
    n, m = plant.n, plant.m
    x0 = finite_array(X0, "X0").reshape(-1)
    if x0.size != n * m:
        raise ValueError(f"X0 must hold the plant's n*m = {n * m} states, got {x0.size}")
    yd0 = np.asarray(reference(0.0), dtype=float)
    if yd0.shape != (m,) or not np.all(np.isfinite(yd0)):
        raise ValueError(f"reference(0) must return {m} finite values, got {yd0!r}")
    if sat.m != m:
        raise ValueError(f"sat has {sat.m} channels but the plant has m = {m}")
    T = positive_scalar(T, "T")
    if T < 1.0:
        raise ValueError(f"T must be >= 1 s (the design horizon), got {T}")
    window = (0.75 * T, T) if band_window is None else tuple(float(v) for v in band_window)
    if len(window) != 2 or not 0 <= window[0] < window[1] <= T:
        raise ValueError(f"band_window must satisfy 0 <= start < end <= T, got {band_window}")
    horizon = 3.0 * T if horizon is None else positive_scalar(horizon, "horizon")
    if horizon < T:
        raise ValueError(f"horizon must be >= T = {T} (a design is judged over longer than "
                         f"it was made for), got {horizon}")
    return Task(plant, x0, reference, sat, float(T), window, float(horizon))


@dataclass(frozen=True)
class Requirements:
    """What a design must meet to be returned as feasible.

    Attributes
    ----------
    rho1_inf : ndarray (m,) or None
        The requested band: max ``|e_j|`` from the band window's start to the
        verification's horizon at most this.
    spec : Specification or None
        A task the nominal run (and every perturbed run below) must meet.
    noise_std : float
        Sensor-noise std on every measured state (held :data:`NOISE_DT`, every seed of
        :data:`NOISE_SEEDS`) under which the design must hold (and meet the above).
    sample_period : float or None
        A sample period (s) at which the sampled-data loop must hold.
    actuator_lag : float
        A first-order actuator lag (s) under which the loop must hold.
    """

    rho1_inf: np.ndarray | None = None
    spec: Specification | None = None
    noise_std: float = 0.0
    sample_period: float | None = None
    actuator_lag: float = 0.0

    @property
    def robust(self) -> bool:
        """Whether a perturbation is asked for."""
        return bool(self.noise_std or self.sample_period or self.actuator_lag)

    def perturbations(self) -> Sequence[tuple[str, dict]]:
        """``(label, what to perturb)`` for each perturbation asked for."""
        out = []
        if self.noise_std:
            out += [(f"noise std {self.noise_std:g} (seed {s})",
                     {"noise_std": self.noise_std, "seed": s}) for s in NOISE_SEEDS]
        if self.sample_period:
            out.append((f"sampled at {1e3 * self.sample_period:g} ms",
                        {"period": self.sample_period}))
        if self.actuator_lag:
            out.append((f"actuator lag {1e3 * self.actuator_lag:g} ms",
                        {"lag": self.actuator_lag}))
        return out


def requirements_of(m: int, rho1_inf, spec, noise_std, sample_period,
                    actuator_lag) -> Requirements:
    """The :class:`Requirements`, checked."""
    req = None
    if rho1_inf is not None:
        req = np.broadcast_to(finite_array(rho1_inf, "rho1_inf"), (m,)).astype(float)
        if np.any(req <= 0):
            raise ValueError(f"rho1_inf must be > 0, got {req.tolist()}")
    if spec is not None and not isinstance(spec, Specification):
        raise TypeError(f"spec must be a Specification (e.g. PAPER_SPEC), got "
                        f"{type(spec).__name__}")
    noise = positive_scalar(noise_std, "noise_std", allow_zero=True)
    period = None if sample_period is None else positive_scalar(sample_period, "sample_period")
    lag = positive_scalar(actuator_lag, "actuator_lag", allow_zero=True)
    return Requirements(req, spec, float(noise), period, float(lag))


__all__ = ["NOISE_DT", "NOISE_SEEDS", "Requirements", "requirements_of", "Task", "task_of"]
