"""The compiled loop's integrator as numba compiles it: once for every loop.

:func:`._radau.radau_advance` takes the loop's compiled ``core`` as its first
argument. Compiled with a numba first-class function there, it would be
compiled once, but a call from Python would pay about 60 us to convert the
``core`` dispatcher each time (a run with sensor noise restarts the
integrator at each of 2,000 samples). So :func:`advance_at` takes the core by
its address instead, an int, and makes the first-class function from it
(:func:`core_at`): one compile per machine (numba's disk cache), about 1 us a
call, and an exception raised in ``core`` (a user function's bad value) still
reaches the caller, since the call goes through numba's own calling convention
(the ``jit_addr`` of numba's function model). What of numba is not public is read
through :mod:`._numba_api`.

Imported only when a loop is compiled: it imports numba.
"""

from __future__ import annotations

import inspect

from numba import types
from numba.extending import intrinsic

from . import _numba_api, _radau

#: A loop core as numba's first-class function type.
CORE = types.FunctionType(_radau.core_signature(types))


@intrinsic
def core_at(typingctx, address):
    """The loop core whose numba-convention entry point is at `address` (an int64), as a
    first-class function (numba's function model: no cfunc wrapper, no Python object)."""
    def codegen(context, builder, signature, args):
        return _numba_api.function_at(context, builder, CORE, args[0])
    return CORE(types.int64), codegen


def advance_at(address, S, K, y, y_old, f, J, Q, P, G, X, YG, MG, t_bound, top, rtol, atol,
               max_step, steps_left, watched):
    """:func:`._radau.radau_advance` for the core at `address` (:func:`address_of`)."""
    return _radau.radau_advance(core_at(address), S, K, y, y_old, f, J, Q, P, G, X, YG, MG,
                                t_bound, top, rtol, atol, max_step, steps_left, watched)


def signature():
    """:func:`advance_at`'s one signature."""
    vec, mat, f8 = types.float64[::1], types.float64[:, ::1], types.float64
    return types.int64(types.int64, vec, types.int64[::1], vec, vec, vec, mat, mat, vec, vec,
                       mat, mat, vec, f8, f8, f8, f8, f8, types.int64, types.boolean)


def source() -> str:
    """The text of :func:`advance_at`, compiled from the disk cache's file for it."""
    return inspect.getsource(advance_at)


def names() -> dict:
    """The names :func:`advance_at`'s text reads."""
    return {"_radau": _radau, "core_at": core_at}


def address_of(core) -> int:
    """The address :func:`advance_at` takes `core` (a dispatcher compiled for
    :func:`._radau.core_signature` only) by; valid while `core` lives."""
    return _numba_api.jit_address(core, _radau.core_signature(types))


__all__ = ["address_of", "advance_at", "core_at", "CORE", "names", "signature", "source"]
