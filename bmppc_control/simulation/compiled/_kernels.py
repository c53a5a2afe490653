"""The block kernels compiled code calls, and numba's registration of them.

The blocks' own functions (:data:`KERNELS`) are registered with numba as
they are; the block kernels wire one block's functions to the run-time
parameter vector P and are compiled once per machine (numba's disk cache).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import threading

import numpy as np

from ...blocks.baselines import refmod_rate, refmod_states
from ...blocks.faults import (
    effective_input,
    hold_index,
    measured,
    step_value,
)
from ...blocks.law import funnel_margin, recursion, split_law_input, step_margins
from ...blocks.linear import pid_command, pid_inputs, pid_rate
from ...blocks.mappings import LOG, TAN, guarded, log_value, tan_value
from ...blocks.modification import (
    enhancement_term,
    input_norm,
    saturation_deficiency,
    sigma_rate,
)
from ...blocks.performance import exponential_rho
from ...blocks.plants import disturbed_step, strict_feedback_step
from ...blocks.saturation import saturate
from ..options import interpolated_inputs
from . import _params, _radau

#: Prefix of the error the generated wiring raises for a bad value of a user function.
USER_FAULT = "bmppc-user-function:"


class NotCompilable(Exception):
    """The loop has no compiled form; ``str(exc)`` says why."""


def available() -> bool:
    """True when numba is installed (found without importing it: an import costs 0.5 s)."""
    return importlib.util.find_spec("numba") is not None


#: :attr:`SolverStats.note <bmppc_control.simulation.SolverStats>` of a run whose loop
#: has a compiled form that is not built yet.
NOT_BUILT = ("the compiled form is not built yet; this run used numpy. "
             "simulate(..., compiled=True) builds it (15-35 s) and later runs, in this "
             "process or a new one, take it")

#: The blocks' own functions that compiled code calls (registered with numba as they are).
_KERNELS = (guarded, log_value, tan_value, exponential_rho, recursion, split_law_input,
            step_margins, funnel_margin, saturate, input_norm, saturation_deficiency,
            enhancement_term, sigma_rate, strict_feedback_step, step_value, effective_input,
            hold_index, measured, refmod_rate, refmod_states, pid_command, pid_inputs, pid_rate,
            interpolated_inputs, disturbed_step)

# Block kernels: the wiring of one block's functions to the run-time parameter
# vector P (its slice starts at o). They are compiled once per machine (numba's
# disk cache); the generated per-loop code only calls them.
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


def _refmod(z, u, P, o, n, m):
    return refmod_rate(np.ascontiguousarray(z).reshape(n, m), u[:m], u[m:2 * m],
                       P[o]).reshape(n * m)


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


def _inputs(t, P, o, ni):
    # P[o]: where the table starts in P, P[o + 1]: its times; then one row per input
    start, rows = int(P[o]), int(P[o + 1])
    return interpolated_inputs(t, P[start:start + rows],
                               P[start + rows:start + rows * (1 + ni)].reshape(ni, rows))


def _schedule(t, P, o, k):
    # a step change in P (Builder.steps): P[o] its instant, then the k values before it
    # and the k after it
    return step_value(t, P[o], P[o + 1:o + 1 + k], P[o + 1 + k:o + 1 + 2 * k])


def _sat_step(t, u, P, o, m):
    return saturate(u, _schedule(t, P, o, m))


def _sigma(s, u, P, o, m, norm):
    return sigma_rate(s, u[:m], u[m:], P[o], P[o + 1], P[o + 2], P[o + 3], norm)


def _sat(u, P, o, m):
    return saturate(u, P[o:o + m])


def _matvec(M, v):
    return M @ v


def _effect(t, u, P, o, m):
    return effective_input(_schedule(t, P, o, m), u)


def _noise(t, u, P, o, nm):
    # P[o]: dt, then std; then where the table of samples starts in P and its rows
    start, rows = int(P[o + 1 + nm]), int(P[o + 2 + nm])
    k = min(hold_index(t, P[o]), rows - 1)
    return measured(u, P[o + 1:o + 1 + nm], P[start + k * nm:start + (k + 1) * nm])


BLOCK_KERNELS = {}
_registered = False
#: Compiling is serialized (threads of a Dask cluster may build the same loop at once).
LOCK = threading.RLock()


def numba_module():
    with LOCK:
        return _numba_locked()


def _numba_locked():
    global _registered
    try:
        import numba
        from numba.extending import register_jitable
    except ImportError:
        raise NotCompilable(
            'numba is not installed (pip install "bmppc_control[compiled]")') from None
    if not _registered:
        for fn in _KERNELS + (_law_parts, _map_log, _map_tan, _pid_parts, _schedule):
            register_jitable(fn)
        for fn in (_law_log, _law_tan, _sigma, _sat, _matvec, _effect, _noise, _standard_input,
                   _refmod_input, _refmod, _pid_out, _pid, _sat_step, _inputs, _schedule):
            BLOCK_KERNELS[fn.__name__] = jit_cached(numba, fn)
        # the integrator's loop-independent helpers: compiled once, cached by numba
        for name, fn in _radau.helpers().items():
            register_jitable(fn)          # for the helpers that call each other
            BLOCK_KERNELS[name] = jit_cached(numba, fn)
        BLOCK_KERNELS.update(_radau.constants())
        # a plant's params as its functions read them (params["mass"], at run time)
        _params.register(numba)
        BLOCK_KERNELS[_params.CONSTRUCTOR] = _params.constructor()
        _registered = True
    return numba

def is_typing_error(numba, exc: Exception) -> bool:
    """numba's own compile errors (a function it cannot type), as opposed to a cache fault."""
    return isinstance(exc, numba.core.errors.NumbaError)


def jit_cached(numba, fn):
    """``numba.njit(cache=True)(fn)``, or without numba's cache where it finds no writable
    place for it (an installed package with no writable home directory)."""
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        return numba.njit(fn)
