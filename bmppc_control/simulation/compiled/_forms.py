"""Each block kind's compiled form, registered in one place.

A section per kind: the block kernels its generated lines call (the wiring of
the block's own functions, ``blocks/``, to the run-time parameter vector P,
its slice starting at ``o``), and the writer of its lines, registered with
:func:`~._kernels.compiled_form` together with what it needs: the block's own
functions (``uses``, registered with numba as they are) and its kernels. A
new block kind touches its own module in ``blocks/`` and a section here only.

The equations stay in the blocks' modules; nothing here is an equation of the
paper but the layout of a block's values in P.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from control import StateSpace

from ...blocks.baselines import (
    PIDController,
    ReferenceModification,
    RefModPPCLaw,
    StandardPPCLaw,
    refmod_rate,
    refmod_states,
)
from ...blocks.faults import (
    ActuatorEffectiveness,
    Disturbance,
    SensorNoise,
    StepChange,
    effective_input,
    hold_index,
    measured,
    step_value,
)
from ...blocks.law import PPCLaw, funnel_margin, recursion, split_law_input, step_margins
from ...blocks.linear import pid_command, pid_inputs, pid_rate
from ...blocks.mappings import LOG, TAN, guarded, log_value, tan_value
from ...blocks.modification import (
    SigmaGenerator,
    enhancement_term,
    input_norm,
    saturation_deficiency,
    sigma_rate,
)
from ...blocks.performance import ExponentialPerformance, exponential_rho
from ...blocks.plants import StrictFeedbackPlant, disturbed_step, strict_feedback_step
from ...blocks.reference import ReferenceSignal
from ...blocks.saturation import Saturation, saturate
from ..options import interpolated_inputs
from ._codegen import Builder, Site, const, span
from ._kernels import NotCompilable, compiled_form
from ._params import CONSTRUCTOR, layout
from ._user import described


def _schedule(t, P, o, k):
    # a step change in P (Builder.steps): P[o] its instant, then the k values before it
    # and the k after it
    return step_value(t, P[o], P[o + 1:o + 1 + k], P[o + 1 + k:o + 1 + 2 * k])


# --- the loop's inputs (not a block: ue, the run's table interpolated) ------------------

@dataclass(frozen=True)
class LoopInputs:
    """The loop inputs as the compiled loop reads them: the times `t` (N,) and the values
    `U` (ninputs, N) that the run interpolates linearly."""

    t: np.ndarray
    U: np.ndarray
    name: str = "inputs"


def _inputs(t, P, o, ni):
    # P[o]: where the table starts in P, P[o + 1]: its times; then one row per input
    start, rows = int(P[o]), int(P[o + 1])
    return interpolated_inputs(t, P[start:start + rows],
                               P[start + rows:start + rows * (1 + ni)].reshape(ni, rows))


@compiled_form(LoopInputs, label="loop", uses=(interpolated_inputs,), kernels=(_inputs,))
def _loop_inputs(b: Builder, sub: LoopInputs, at: Site) -> None:
    # the table goes in P's tail (times, then each input's row), after every block's values
    t, U = np.asarray(sub.t, dtype=float).reshape(-1), np.asarray(sub.U, dtype=float)
    o = b.size
    b.param([0.0, t.size])
    b.tails.append((o, np.concatenate([t, U.reshape(-1)])))
    b.out.append(f"ue = _inputs(t, P, {b.offset(o)}, {b.offset(U.shape[0])})")


# --- plant (1) ---------------------------------------------------------------------------

@compiled_form(StrictFeedbackPlant, label="plant", uses=(strict_feedback_step, disturbed_step))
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
    b.out.append(f"y[{span(at.ys)}] = z[{span(at.xs)}]")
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


# --- sigma generator (8) -----------------------------------------------------------------

def _sigma(s, u, P, o, m, norm):
    return sigma_rate(s, u[:m], u[m:], P[o], P[o + 1], P[o + 2], P[o + 3], norm)


@compiled_form(SigmaGenerator, label="sigma",
               uses=(input_norm, saturation_deficiency, enhancement_term, sigma_rate),
               kernels=(_sigma,))
def _sigma_generator(b: Builder, sub: SigmaGenerator, at: Site) -> None:
    v = sub.values(at.params)
    o = b.size
    b.param([v["beta"], v["mu"], v["gamma"], v["uhat"]])
    b.keys.append(("sigma", sub.m, sub.norm))
    b.out.append(f"y[{span(at.ys)}] = z[{span(at.xs)}]")
    b.names["NORM_" + sub.norm] = sub.norm
    b.rhs.append(f"dz[{at.xs.start}] = _sigma(z[{at.xs.start}], {at.u}, P, {b.offset(o)}, "
                 f"{b.offset(sub.m)}, NORM_{sub.norm})")


# --- saturation (2) ----------------------------------------------------------------------

def _sat(u, P, o, m):
    return saturate(u, P[o:o + m])


def _sat_step(t, u, P, o, m):
    return saturate(u, _schedule(t, P, o, m))


@compiled_form(Saturation, label="saturation", uses=(saturate, step_value, _schedule),
               kernels=(_sat, _sat_step))
def _saturation(b: Builder, sub: Saturation, at: Site) -> None:
    level = {**sub.params, **(at.params or {})}[sub.level_key]
    if isinstance(level, StepChange):
        try:            # both levels checked as the numpy path checks them
            before, after = sub.level(-np.inf, at.params), sub.level(np.inf, at.params)
        except ValueError as exc:   # the numpy path reports it when the run gets there
            raise NotCompilable(str(exc)) from None
        o = b.steps(level.t_step, before, after)
        b.keys.append(("sat-step", sub.m))
        b.out.append(f"y[{span(at.ys)}] = _sat_step(t, {at.u}, P, {b.offset(o)}, "
                     f"{b.offset(sub.m)})")
        return
    if callable(level):
        raise NotCompilable(f"saturation {sub.name!r} has a time-varying level other than "
                            "a step_change")
    b.keys.append(("sat", sub.m))
    o = b.size
    b.param(sub.level(0.0, at.params))
    b.out.append(f"y[{span(at.ys)}] = _sat({at.u}, P, {b.offset(o)}, {b.offset(sub.m)})")


# --- funnel laws (12)-(18): BM-PPC's, and the baselines' on the same kernel --------------

_LOG_SC = LOG.guard
_TAN_SC = TAN.guard


def _map_log(s):
    return guarded(s, log_value, _LOG_SC)


def _map_tan(s):
    return guarded(s, tan_value, _TAN_SC)


def _law_parts(t, u, P, o, n, m):
    nm = n * m
    x, yd, sigma = split_law_input(u, n, m)
    base = exponential_rho(t, P[o:o + nm].reshape(n, m), P[o + nm:o + 2 * nm].reshape(n, m),
                           P[o + 2 * nm:o + 3 * nm].reshape(n, m))
    k = P[o + 3 * nm:o + 3 * nm + n]
    eta = P[o + 3 * nm + n:o + 4 * nm + n].reshape(n, m)
    return np.ascontiguousarray(x), yd.copy(), base, sigma, k, eta


def _law_log(t, u, P, o, n, m):
    x, yd, base, sigma, k, eta = _law_parts(t, u, P, o, n, m)
    xi, alpha, funnel = recursion(x, yd, base, sigma, k, eta, _map_log)
    return alpha[n - 1].copy(), funnel_margin(xi, funnel)


def _law_tan(t, u, P, o, n, m):
    x, yd, base, sigma, k, eta = _law_parts(t, u, P, o, n, m)
    xi, alpha, funnel = recursion(x, yd, base, sigma, k, eta, _map_tan)
    return alpha[n - 1].copy(), funnel_margin(xi, funnel)


def _standard_input(u, n, m):
    """A sigma-free law's input ``[x, yd]`` laid out as BM-PPC's, with sigma = 0 (its
    eta are zeros in P): the standard PPC law is (12)-(18) with sigma = 0."""
    out = np.zeros(n * m + m + 1)
    out[:n * m + m] = u[:n * m + m]
    return out


def _refmod_input(u, n, m):
    """The reference-modified law's input as BM-PPC's: x - sigma_i, yd, and sigma = 0."""
    x, yd, _ = refmod_states(u, n, m)
    out = np.zeros(n * m + m + 1)
    out[:n * m] = x.reshape(n * m)
    out[n * m:n * m + m] = yd
    return out


@compiled_form(PPCLaw, StandardPPCLaw, label="law",
               uses=(guarded, log_value, tan_value, exponential_rho, recursion,
                     split_law_input, step_margins, funnel_margin, refmod_states, _law_parts,
                     _map_log, _map_tan),
               kernels=(_law_log, _law_tan, _standard_input, _refmod_input))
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
    # the baselines run the same kernel on their input laid out as BM-PPC's (the
    # reference-modified law is a standard law's subclass: one form for the three)
    kind = ("refmod" if isinstance(sub, RefModPPCLaw) else
            "standard" if isinstance(sub, StandardPPCLaw) else "bmppc")
    arg = at.u if kind == "bmppc" else f"_{kind}_input({at.u}, {b.offset(n)}, {b.offset(m)})"
    b.keys.append(("ppc", kind, n, m, sub.mapping.name))
    b.out += [f"al{k}, mg{k} = _law_{sub.mapping.name}(t, {arg}, P, {b.offset(o)}, "
              f"{b.offset(n)}, {b.offset(m)})",
              f"y[{span(at.ys)}] = al{k}"]
    b.margin.append(f"mg = min(mg, mg{k})")


# --- reference modification (the refmod baseline's filter) -------------------------------

def _refmod(z, u, P, o, n, m):
    return refmod_rate(np.ascontiguousarray(z).reshape(n, m), u[:m], u[m:2 * m],
                       P[o]).reshape(n * m)


@compiled_form(ReferenceModification, label="refmod", uses=(refmod_rate,), kernels=(_refmod,))
def _reference_modification(b: Builder, sub: ReferenceModification, at: Site) -> None:
    o = b.size
    b.param([sub.checked_params(at.params)[sub.beta_key]])
    b.keys.append(("refmod", sub.n, sub.m))
    b.out.append(f"y[{span(at.ys)}] = z[{span(at.xs)}]")
    b.rhs.append(f"dz[{span(at.xs)}] = _refmod(z[{span(at.xs)}], {at.u}, P, {b.offset(o)}, "
                 f"{b.offset(sub.n)}, {b.offset(sub.m)})")


# --- PID (the PID baseline) --------------------------------------------------------------

def _pid_parts(z, u, P, o, m, d, rd):
    # P[o:]: kp, ki, kd, tt (m each); inputs x1, (x2 when d), yd, (yd_d1 when rd), usat
    x1, x2, yd, ydd, usat = pid_inputs(u, m, d, rd)
    e, v = pid_command(x1, x2, yd, ydd, z, P[o:o + m], P[o + 2 * m:o + 3 * m])
    return e, v, usat


def _pid_out(z, u, P, o, m, d, rd, aw):
    return _pid_parts(z, u, P, o, m, d, rd)[1]


def _pid(z, u, P, o, m, d, rd, aw):
    e, v, usat = _pid_parts(z, u, P, o, m, d, rd)
    return pid_rate(e, v, usat, P[o + m:o + 2 * m], P[o + 3 * m:o + 4 * m], aw)


@compiled_form(PIDController, label="pid", uses=(pid_command, pid_inputs, pid_rate, _pid_parts),
               kernels=(_pid_out, _pid))
def _pid_controller(b: Builder, sub: PIDController, at: Site) -> None:
    v, names = sub.checked_params(at.params), sub.keys
    o = b.size
    for gain in ("kp", "ki", "kd", "tt"):
        b.param(v[names[gain]])
    b.keys.append(("pid", sub.m, sub.use_d, sub.use_ref_d, sub.aw))
    args = (f"z[{span(at.xs)}], {at.u}, P, {b.offset(o)}, {b.offset(sub.m)}, "
            f"{b.offset(int(sub.use_d))}, {b.offset(int(sub.use_ref_d))}, {b.offset(sub.aw)}")
    b.out.append(f"y[{span(at.ys)}] = _pid_out({args})")
    b.rhs.append(f"dz[{span(at.xs)}] = _pid({args})")


# --- faults: actuator effectiveness, disturbance, sensor noise ---------------------------

def _effect(t, u, P, o, m):
    return effective_input(_schedule(t, P, o, m), u)


@compiled_form(ActuatorEffectiveness, label="actuator",
               uses=(effective_input, step_value, _schedule), kernels=(_effect,))
def _effectiveness(b: Builder, sub: ActuatorEffectiveness, at: Site) -> None:
    if sub.steps is None:
        raise NotCompilable(f"actuator {sub.name!r}: only a constant or a step_change "
                            "factor is compiled")
    o = b.steps(*sub.steps)
    b.keys.append(("effectiveness", sub.m))
    b.out.append(f"y[{span(at.ys)}] = _effect(t, {at.u}, P, {b.offset(o)}, {b.offset(sub.m)})")


@compiled_form(Disturbance, label="disturbance", uses=(step_value,), kernels=(_schedule,))
def _disturbance(b: Builder, sub: Disturbance, at: Site) -> None:
    if sub.d.steps is None:
        raise NotCompilable(f"disturbance {sub.name!r}: only a constant or a step_change "
                            "d is compiled")
    nm = sub.n * sub.m
    o = b.steps(*sub.d.steps)
    b.keys.append(("disturbance", nm))
    b.out.append(f"y[{span(at.ys)}] = _schedule(t, P, {b.offset(o)}, {b.offset(nm)})")


def _noise(t, u, P, o, nm):
    # P[o]: dt, then std; then where the table of samples starts in P and its rows
    start, rows = int(P[o + 1 + nm]), int(P[o + 2 + nm])
    k = min(hold_index(t, P[o]), rows - 1)
    return measured(u, P[o + 1:o + 1 + nm], P[start + k * nm:start + (k + 1) * nm])


@compiled_form(SensorNoise, label="noise", uses=(hold_index, measured), kernels=(_noise,))
def _sensor_noise(b: Builder, sub: SensorNoise, at: Site) -> None:
    noise, nm = sub.noise, sub.ninputs
    o = b.size
    b.param([noise.dt])
    b.param(noise.std)
    table = noise.table(at.horizon)
    b.param([0.0, table.shape[0]])
    b.tails.append((o + 1 + nm, table))
    b.keys.append(("noise", nm))
    b.out.append(f"y[{span(at.ys)}] = _noise(t, {at.u}, P, {b.offset(o)}, {b.offset(nm)})")


# --- reference y_d -----------------------------------------------------------------------

@compiled_form(ReferenceSignal, label="reference")
def _reference(b: Builder, sub: ReferenceSignal, at: Site) -> None:
    yd = described(sub.yd, f"reference {sub.name!r}")
    b.keys.append(("reference", sub.m, yd.key))
    b.out += b.checked(f"r{at.k}", b.call("R", yd, "t"), sub.m, False,
                       (f"reference {sub.name!r}", "yd", sub.yd, None, (sub.m,)))
    b.out.append(f"y[{span(at.ys)}] = r{at.k}")


# --- LTI blocks (python-control's StateSpace: LQR, LQI, filters, actuator lags) --------

def _matvec(P, o, rows, cols, v):
    # the matrix at P[o:], rows x cols, row-major, times v
    return P[o:o + rows * cols].reshape(rows, cols) @ v


@compiled_form(StateSpace, label="lti", kernels=(_matvec,))
def _lti(b: Builder, sub: StateSpace, at: Site) -> None:
    if not sub.isctime():
        raise NotCompilable(f"block {sub.name!r} is a discrete-time LTI system")
    # the matrices are run-time values in P, so that a block of the same shape with other
    # numbers (another lag time constant, other LQR weights) runs on the same compiled loop
    A, B, C, D = (const(M) for M in (sub.A, sub.B, sub.C, sub.D))
    feeds = bool(sub.ninputs and np.any(D))
    b.keys.append(("ss", A.shape, B.shape, C.shape, D.shape, feeds))

    def times(M, v):
        o = b.size
        b.param(M)
        return (f"_matvec(P, {b.offset(o)}, {b.offset(M.shape[0])}, {b.offset(M.shape[1])}, "
                f"{v})")

    terms = []
    if sub.nstates:
        terms.append(times(C, f"z[{span(at.xs)}]"))
        rhs = [times(A, f"z[{span(at.xs)}]")]
        if sub.ninputs:
            rhs.append(times(B, at.u))
        b.rhs.append(f"dz[{span(at.xs)}] = " + " + ".join(rhs))
    if feeds:
        terms.append(times(D, at.u))
    b.out.append(f"y[{span(at.ys)}] = " + (" + ".join(terms) if terms else "0.0"))


__all__ = [
    "LoopInputs",
]
