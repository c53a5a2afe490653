"""The generated wiring of one closed loop: which slice of the signal vector feeds
which block, in the order of :class:`~bmppc_control.simulation.diagram.OrderedDiagram`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from control import StateSpace

from ...blocks.baselines import (
    PIDController,
    ReferenceModification,
    RefModPPCLaw,
    StandardPPCLaw,
)
from ...blocks.faults import (
    ActuatorEffectiveness,
    Disturbance,
    SensorNoise,
    StepChange,
)
from ...blocks.law import PPCLaw
from ...blocks.mappings import LOG, TAN
from ...blocks.modification import (
    SigmaGenerator,
)
from ...blocks.performance import ExponentialPerformance
from ...blocks.plants import StrictFeedbackPlant
from ...blocks.reference import ReferenceSignal
from ...blocks.saturation import Saturation
from . import _radau
from ._kernels import USER_FAULT, NotCompilable
from ._params import CONSTRUCTOR, layout
from ._user import UserFunction, described

# --- code generation ------------------------------------------------------------------

def const(M) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(M, dtype=float))


@dataclass
class Builder:
    """Collects the generated lines, the constants they name and the parameter layout."""

    out: list = field(default_factory=list)
    rhs: list = field(default_factory=list)
    margin: list = field(default_factory=list)
    names: dict = field(default_factory=dict)
    keys: list = field(default_factory=list)
    chunks: list = field(default_factory=list)
    ints: list = field(default_factory=list)
    #: (block, function label, python function, state slice or None, shape) per checked call
    calls: list = field(default_factory=list)
    size: int = 0
    #: (index in P, array): arrays appended after every block's values, their start
    #: written at that index (a noise table, whose length depends on the horizon)
    tails: list = field(default_factory=list)

    def vector(self) -> np.ndarray:
        """The run-time parameter vector P: the blocks' values, then the tails."""
        P = np.concatenate(self.chunks + [np.zeros(0)])
        for where, arr in self.tails:
            P[where] = P.size
            P = np.concatenate([P, arr.reshape(-1)])
        return P

    def checked(self, target: str, call: str, nrows: int, square: bool, origin) -> list[str]:
        """Lines that evaluate a user function into `target` and raise the code of
        ``origin`` (see :data:`USER_FAULT`) when it is of the wrong shape or not finite."""
        self.calls.append(origin)
        bad = f"{target}.shape[0] != {nrows}"
        if square:
            bad += f" or {target}.shape[1] != {nrows}"
        return [f"{target} = {call}",
                f"if {bad} or not np.all(np.isfinite({target})): "
                f"raise ValueError('{USER_FAULT}{len(self.calls) - 1}')"]

    def name(self, prefix: str, value) -> str:
        label = f"{prefix}{len(self.names)}"
        self.names[label] = value
        return label

    def call(self, prefix: str, user: UserFunction, args: str) -> str:
        """A call of a user function: its lifted closure values (if any) are passed as
        a slice of the run-time parameter vector, so they are not compiled in."""
        extra = "" if user.closure is None else f", {self.param(user.closure)}"
        return f"{self.name(prefix, user.fn)}({args}{extra})"

    def offset(self, value: int) -> str:
        """An int passed as a run-time value (literals would make numba specialize)."""
        self.ints.append(int(value))
        return f"O[{len(self.ints) - 1}]"

    def steps(self, t_step: float, before, after) -> int:
        """Append a step change (its instant, the values before it, those after it) to P;
        return where it starts (the kernels read it with ``_schedule``)."""
        o = self.size
        self.param([t_step])
        self.param(before)
        self.param(after)
        return o

    def param(self, values) -> str:
        """Append `values` to the run-time parameter vector; return its slice."""
        arr = np.asarray(values, dtype=float).reshape(-1)
        start = self.size
        self.chunks.append(arr)
        self.size += arr.size
        return f"P[{start}:{self.size}]"


def _sl(s: slice) -> str:
    return f"{s.start}:{s.stop}"


@dataclass(frozen=True)
class Site:
    """Where one block sits in the loop: its index k (names u{k}, al{k}, ...), its state
    and output slices, the expression of its input vector, the run's parameters and
    horizon."""

    k: int
    xs: slice
    ys: slice
    u: str
    params: dict | None
    horizon: float


def _plant(b: Builder, sub: StrictFeedbackPlant, at: Site) -> None:
    n, m, u, x0 = sub.n, sub.m, at.u, at.xs.start
    fs = [described(f, f"plant {sub.name!r} f[{i}]") for i, f in enumerate(sub.f)]
    gs = [described(g, f"plant {sub.name!r} g[{i}]") for i, g in enumerate(sub.g)]
    # the plant's params: its slice of P, read by name at run time (see ._params)
    values = sub.checked_params(at.params)
    try:
        text, packed = layout(values)
    except ValueError as exc:
        raise NotCompilable(str(exc)) from None
    pp = f"pp{at.k}"
    if any(sub.reads):
        b.out.append(f"{pp} = {CONSTRUCTOR}({b.param(packed)}, {text!r})")
    b.keys.append(("plant", n, m, sub.disturbance, tuple(f.key for f in fs),
                   tuple(g.key for g in gs), sub.reads, text))
    b.out.append(f"y[{_sl(at.ys)}] = z[{_sl(at.xs)}]")
    block = f"plant {sub.name!r}"
    bound_f, bound_g = sub.functions(values)      # what the numpy path calls
    for i in range(n):
        drive = (f"np.ascontiguousarray(z[{x0 + m * (i + 1)}:{x0 + m * (i + 2)}])"
                 if i < n - 1 else (f"np.ascontiguousarray({u}[:{m}])" if sub.disturbance
                                    else u))
        xbar = f"z[{x0}:{x0 + m * (i + 1)}]"
        cut = slice(x0, x0 + m * (i + 1))
        f, g = f"f{at.k}_{i}", f"g{at.k}_{i}"
        args_f = f"t, {xbar}" + (f", {pp}" if sub.reads[i] else "")
        args_g = f"t, {xbar}" + (f", {pp}" if sub.reads[n + i] else "")
        b.rhs += b.checked(f, b.call("F", fs[i], args_f), m, False,
                           (block, f"f[{i}]", bound_f[i], cut, (m,)))
        b.rhs += b.checked(g, b.call("G", gs[i], args_g), m, True,
                           (block, f"g[{i}]", bound_g[i], cut, (m, m)))
        step = (f"disturbed_step({f}, {g}, {drive}, {u}[{m * (i + 1)}:{m * (i + 2)}])"
                if sub.disturbance else f"strict_feedback_step({f}, {g}, {drive})")
        b.rhs.append(f"dz[{x0 + m * i}:{x0 + m * (i + 1)}] = {step}")


def _sigma_generator(b: Builder, sub: SigmaGenerator, at: Site) -> None:
    v = sub.values(at.params)
    o = b.size
    b.param([v["beta"], v["mu"], v["gamma"], v["uhat"]])
    b.keys.append(("sigma", sub.m, sub.norm))
    b.out.append(f"y[{_sl(at.ys)}] = z[{_sl(at.xs)}]")
    b.names["NORM_" + sub.norm] = sub.norm
    b.rhs.append(f"dz[{at.xs.start}] = _sigma(z[{at.xs.start}], {at.u}, P, {b.offset(o)}, "
                 f"{b.offset(sub.m)}, NORM_{sub.norm})")


def _saturation(b: Builder, sub: Saturation, at: Site) -> None:
    level = {**sub.params, **(at.params or {})}[sub.level_key]
    if isinstance(level, StepChange):
        try:            # both levels checked as the numpy path checks them
            before, after = sub.level(-np.inf, at.params), sub.level(np.inf, at.params)
        except ValueError as exc:   # the numpy path reports it when the run gets there
            raise NotCompilable(str(exc)) from None
        o = b.steps(level.t_step, before, after)
        b.keys.append(("sat-step", sub.m))
        b.out.append(f"y[{_sl(at.ys)}] = _sat_step(t, {at.u}, P, {b.offset(o)}, "
                     f"{b.offset(sub.m)})")
        return
    if callable(level):
        raise NotCompilable(f"saturation {sub.name!r} has a time-varying level other than "
                            "a step_change")
    b.keys.append(("sat", sub.m))
    o = b.size
    b.param(sub.level(0.0, at.params))
    b.out.append(f"y[{_sl(at.ys)}] = _sat({at.u}, P, {b.offset(o)}, {b.offset(sub.m)})")


def _law(b: Builder, sub: PPCLaw | StandardPPCLaw, at: Site) -> None:
    if sub.mapping not in (LOG, TAN):
        raise NotCompilable(f"law {sub.name!r} uses the mapping {sub.mapping.name!r}; "
                            "only the built-in 'log' and 'tan' are compiled")
    if not all(isinstance(r, ExponentialPerformance) for r in sub.rho):
        raise NotCompilable(f"law {sub.name!r} has performance functions other than "
                            "ExponentialPerformance")
    n, m, k = sub.n, sub.m, at.k
    gains, eta = sub.recursion_gains(at.params)    # eta = 0 for the sigma-free laws
    o = b.size
    for a in ("rho0", "rho_inf", "rate"):
        b.param(np.array([np.broadcast_to(getattr(r, a), (m,)) for r in sub.rho]))
    b.param(gains)
    b.param(eta)
    # the baselines run the same kernel on their input laid out as BM-PPC's
    kind = ("refmod" if isinstance(sub, RefModPPCLaw) else
            "standard" if isinstance(sub, StandardPPCLaw) else "bmppc")
    arg = at.u if kind == "bmppc" else f"_{kind}_input({at.u}, {b.offset(n)}, {b.offset(m)})"
    b.keys.append(("ppc", kind, n, m, sub.mapping.name))
    b.out += [f"al{k}, mg{k} = _law_{sub.mapping.name}(t, {arg}, P, {b.offset(o)}, "
              f"{b.offset(n)}, {b.offset(m)})",
              f"y[{_sl(at.ys)}] = al{k}"]
    b.margin.append(f"mg = min(mg, mg{k})")


def _refmod(b: Builder, sub: ReferenceModification, at: Site) -> None:
    o = b.size
    b.param([sub.checked_params(at.params)[sub.beta_key]])
    b.keys.append(("refmod", sub.n, sub.m))
    b.out.append(f"y[{_sl(at.ys)}] = z[{_sl(at.xs)}]")
    b.rhs.append(f"dz[{_sl(at.xs)}] = _refmod(z[{_sl(at.xs)}], {at.u}, P, {b.offset(o)}, "
                 f"{b.offset(sub.n)}, {b.offset(sub.m)})")


def _pid(b: Builder, sub: PIDController, at: Site) -> None:
    v, names = sub.checked_params(at.params), sub.keys
    o = b.size
    for gain in ("kp", "ki", "kd", "tt"):
        b.param(v[names[gain]])
    b.keys.append(("pid", sub.m, sub.use_d, sub.use_ref_d, sub.aw))
    args = (f"z[{_sl(at.xs)}], {at.u}, P, {b.offset(o)}, {b.offset(sub.m)}, "
            f"{b.offset(int(sub.use_d))}, {b.offset(int(sub.use_ref_d))}, {b.offset(sub.aw)}")
    b.out.append(f"y[{_sl(at.ys)}] = _pid_out({args})")
    b.rhs.append(f"dz[{_sl(at.xs)}] = _pid({args})")


def _effectiveness(b: Builder, sub: ActuatorEffectiveness, at: Site) -> None:
    if sub.steps is None:
        raise NotCompilable(f"actuator {sub.name!r}: only a constant or a step_change "
                            "factor is compiled")
    o = b.steps(*sub.steps)
    b.keys.append(("effectiveness", sub.m))
    b.out.append(f"y[{_sl(at.ys)}] = _effect(t, {at.u}, P, {b.offset(o)}, {b.offset(sub.m)})")


def _disturbance(b: Builder, sub: Disturbance, at: Site) -> None:
    if sub.d.steps is None:
        raise NotCompilable(f"disturbance {sub.name!r}: only a constant or a step_change "
                            "d is compiled")
    nm = sub.n * sub.m
    o = b.steps(*sub.d.steps)
    b.keys.append(("disturbance", nm))
    b.out.append(f"y[{_sl(at.ys)}] = _schedule(t, P, {b.offset(o)}, {b.offset(nm)})")


def _noise(b: Builder, sub: SensorNoise, at: Site) -> None:
    noise, nm = sub.noise, sub.ninputs
    o = b.size
    b.param([noise.dt])
    b.param(noise.std)
    table = noise.table(at.horizon)
    b.param([0.0, table.shape[0]])
    b.tails.append((o + 1 + nm, table))
    b.keys.append(("noise", nm))
    b.out.append(f"y[{_sl(at.ys)}] = _noise(t, {at.u}, P, {b.offset(o)}, {b.offset(nm)})")


def _reference(b: Builder, sub: ReferenceSignal, at: Site) -> None:
    yd = described(sub.yd, f"reference {sub.name!r}")
    b.keys.append(("reference", sub.m, yd.key))
    b.out += b.checked(f"r{at.k}", b.call("R", yd, "t"), sub.m, False,
                       (f"reference {sub.name!r}", "yd", sub.yd, None, (sub.m,)))
    b.out.append(f"y[{_sl(at.ys)}] = r{at.k}")


def _lti(b: Builder, sub: StateSpace, at: Site) -> None:
    if not sub.isctime():
        raise NotCompilable(f"block {sub.name!r} is a discrete-time LTI system")
    A, B, C, D = (const(M) for M in (sub.A, sub.B, sub.C, sub.D))
    b.keys.append(("ss",) + tuple((M.shape, M.tobytes()) for M in (A, B, C, D)))
    terms = []
    if sub.nstates:
        terms.append(f"_matvec({b.name('C', C)}, z[{_sl(at.xs)}])")
        rhs = [f"_matvec({b.name('A', A)}, z[{_sl(at.xs)}])"]
        if sub.ninputs:
            rhs.append(f"_matvec({b.name('B', B)}, {at.u})")
        b.rhs.append(f"dz[{_sl(at.xs)}] = " + " + ".join(rhs))
    if sub.ninputs and np.any(D):
        terms.append(f"_matvec({b.name('D', D)}, {at.u})")
    b.out.append(f"y[{_sl(at.ys)}] = " + (" + ".join(terms) if terms else "0.0"))


#: The block kinds with a compiled form and what writes each one's lines (the first
#: match wins: the reference-modified law is a standard law's subclass).
EMITTERS = (
    (StrictFeedbackPlant, _plant), (SigmaGenerator, _sigma_generator),
    (Saturation, _saturation), ((PPCLaw, StandardPPCLaw), _law),
    (ReferenceModification, _refmod), (PIDController, _pid),
    (ActuatorEffectiveness, _effectiveness), (Disturbance, _disturbance),
    (SensorNoise, _noise), (ReferenceSignal, _reference), (StateSpace, _lti),
)


def emit(b: Builder, sub, at: Site) -> None:
    """Write the lines of one block at `at`, or raise NotCompilable saying why not."""
    for kind, write in EMITTERS:
        if isinstance(sub, kind):
            write(b, sub, at)
            return
    raise NotCompilable(f"block {sub.name!r} ({type(sub).__name__}) has no compiled form")


def source(b: Builder, rhs_gather: list, nx: int, ny: int) -> str:
    body = "\n    ".join([f"y = np.empty({ny})"] + b.out + rhs_gather + [f"dz = np.empty({nx})"]
                           + b.rhs + ["mg = np.inf"] + b.margin)
    return (f"def core(t, z, P):\n    {body}\n    return dz, y, mg\n\n\n"
            + _radau.LOOP_SOURCE)
