"""The one place the package reads numba's private and internal names.

The compiled loop needs, from numba, things numba does not publish:

- ``numba.experimental.function_type._get_jit_address``: the address of a
  dispatcher's entry point in numba's own calling convention, which
  :mod:`._integrator` takes a loop's core by (:func:`jit_address`);
- the members ``c_addr``, ``py_addr`` and ``jit_addr`` of numba's data model of a
  first-class function (``numba.experimental.function_type.FunctionModel``),
  which :func:`function_at` fills to make the function from that address in
  compiled code (numba 0.61 is the first release whose model has ``jit_addr``);
- ``numba.core.compiler_lock.global_compiler_lock`` and the ``threading.RLock`` it
  wraps, ``_lock``, which a fork holds (:mod:`._background`; the wrapper's own
  ``acquire`` cannot try without waiting): :func:`compiler_lock`;
- a dispatcher's ``stats.cache_misses``: whether loading a function from numba's
  disk cache compiled it instead (:func:`cache_missed`, for a note only);
- the code generation of a struct value and of a reference count, for the
  intrinsics of :mod:`._params` and :mod:`._integrator`: a
  ``cgutils.create_struct_proxy`` proxy's ``_getvalue`` and the context's
  ``enable_nrt`` and ``nrt.incref`` (:func:`struct_value`, :func:`incref`).

Every use goes through the functions here, so that a numba release that changes
one breaks this module only. :func:`unusable` says, before anything compiles,
what the installed numba lacks of what the compiled loop needs; the package then
has no compiled form (:class:`~._kernels.NotCompilable` saying so, the numpy path
with that note, as without numba) rather than an AttributeError from inside a
compile. The releases the package is tested with are :data:`SUPPORTED`
(pyproject.toml declares the same range for numba in its ``compiled``, ``test``
and ``docs`` extras); :func:`check` names a release outside it, too.

Importing this module does not import numba; the functions that need it import it.
"""

from __future__ import annotations

import functools
import importlib.metadata
import sys

from .._control_api import version_tuple

#: The numba releases this module is written for (pyproject.toml's range): 0.61 is the
#: first with ``jit_addr`` in its first-class function model; 0.68 the newest tested.
SUPPORTED = ((0, 61, 0), (0, 69, 0))       # >= first, < second

#: The private and internal names read, by the numba object that holds them.
USED = {
    "numba.experimental.function_type": ("_get_jit_address",),
    "numba.experimental.function_type.FunctionModel": ("c_addr", "py_addr", "jit_addr"),
    "numba.core.compiler_lock": ("global_compiler_lock",),
    "numba.core.compiler_lock.global_compiler_lock": ("_lock",),
    "numba.core.dispatcher.Dispatcher": ("stats",),
    "numba.core.dispatcher.Dispatcher.stats": ("cache_misses",),
    "numba.core.cgutils.create_struct_proxy(...)": ("_getvalue",),
    "numba.core.base.BaseContext": ("enable_nrt", "nrt"),
}

#: The members of numba's first-class function model that :func:`function_at` sets.
FUNCTION_MEMBERS = USED["numba.experimental.function_type.FunctionModel"]


def _lacking() -> list[tuple[str, bool]]:
    """``(name, needed)`` for every name of :data:`USED` the installed numba lacks;
    `needed` is False for those that only feed a note. Imports numba."""
    from numba.core import base, cgutils, compiler_lock, dispatcher, types
    from numba.core.datamodel import default_manager
    from numba.experimental import function_type

    out = []
    if not callable(getattr(function_type, "_get_jit_address", None)):
        out.append(("numba.experimental.function_type._get_jit_address", True))
    fntype = types.FunctionType(types.int64(types.int64))
    model = default_manager.lookup(fntype)
    for member in FUNCTION_MEMBERS:
        try:
            model.get_field_position(member)
        except (AttributeError, KeyError):
            out.append((f"the member {member} of numba's first-class function model", True))
    if _lock_of(compiler_lock) is None:
        out.append(("numba.core.compiler_lock.global_compiler_lock._lock", True))
    if not callable(getattr(cgutils.create_struct_proxy(fntype), "_getvalue", None)):
        out.append(("the _getvalue of numba.core.cgutils.create_struct_proxy's proxies", True))
    context = getattr(base, "BaseContext", None)
    if not (hasattr(context, "enable_nrt") and hasattr(context, "nrt")):
        out.append(("numba.core.base.BaseContext.enable_nrt and .nrt", True))
    if not isinstance(getattr(dispatcher.Dispatcher, "stats", None), property):
        out.append(("numba.core.dispatcher.Dispatcher.stats", False))
    return out


def _version() -> str:
    """The installed numba's version, from its metadata (numba is not imported for it)."""
    return importlib.metadata.version("numba")


def _range() -> str:
    lo, hi = (".".join(map(str, v[:2])) for v in SUPPORTED)
    return f">={lo},<{hi}"


def check() -> list[str]:
    """What is wrong with the installed numba for this module.

    Returns
    -------
    list of str
        ``[]`` when nothing; else a release outside :data:`SUPPORTED`, and every name
        of :data:`USED` it lacks. Imports numba.
    """
    problems = []
    v = version_tuple(_version())
    lo, hi = SUPPORTED
    if not lo <= v < hi:
        problems.append(f"numba {_version()} is outside the tested range {_range()}")
    problems += [f"numba {_version()} has no {name}" for name, _ in _lacking()]
    return problems


@functools.cache
def unusable() -> str:
    """Why the installed numba cannot compile the package's loops ("" when it can).

    Returns
    -------
    str
        The names the compiled loop needs that this numba lacks, and the releases to
        install instead; "" when it has them all (a release outside
        :data:`SUPPORTED` that has them is used). Imports numba; decided once per
        process.
    """
    needed = [name for name, need in _lacking() if need]
    if not needed:
        return ""
    return (f"numba {_version()} lacks {', '.join(needed)}, which the compiled loop uses "
            f"(tested with numba{_range()}: pip install \"numba{_range()}\")")


def jit_address(dispatcher, signature) -> int:
    """The address of a compiled function's entry point in numba's calling convention.

    Parameters
    ----------
    dispatcher : numba dispatcher
        Compiled for `signature`.
    signature : numba signature
        The one signature whose entry point is wanted.

    Returns
    -------
    int
        What :func:`function_at` makes the first-class function from; valid while
        `dispatcher` lives.
    """
    from numba.experimental.function_type import _get_jit_address

    return _get_jit_address(dispatcher, signature)


def function_at(context, builder, fntype, address):
    """In an intrinsic's code generation: the first-class function at an address.

    Parameters
    ----------
    context, builder
        The intrinsic's target context and LLVM IR builder.
    fntype : numba.types.FunctionType
        The function's type.
    address : llvmlite value
        An integer, the entry point in numba's calling convention
        (:func:`jit_address`).

    Returns
    -------
    llvmlite value
        The function of type `fntype`, with no cfunc wrapper and no Python object
        (numba calls it at `address`, and an exception it raises reaches the caller).
    """
    from numba.core import types

    voidptr = context.get_value_type(types.voidptr)
    c_addr, py_addr, jit_addr = FUNCTION_MEMBERS
    return struct_value(context, builder, fntype, **{
        c_addr: voidptr(None), py_addr: voidptr(None),
        jit_addr: builder.inttoptr(address, voidptr)})


def struct_value(context, builder, typ, **members):
    """In an intrinsic's code generation: a value of a struct type.

    Parameters
    ----------
    context, builder
        The intrinsic's target context and LLVM IR builder.
    typ : numba type
        A type whose data model is a ``models.StructModel``.
    **members : llvmlite value
        Each member's value, by name (those not given are zero).

    Returns
    -------
    llvmlite value
        The struct.
    """
    from numba.core import cgutils

    proxy = cgutils.create_struct_proxy(typ)(context, builder)
    for name, value in members.items():
        setattr(proxy, name, value)
    return proxy._getvalue()


def incref(context, builder, typ, value) -> None:
    """In an intrinsic's code generation: a new reference to `value` (of numba type
    `typ`, an array say), which the value the intrinsic returns holds; nothing when
    numba's reference counting is off."""
    if context.enable_nrt:
        context.nrt.incref(builder, typ, value)


def compiler_lock():
    """numba's compiler lock, the ``threading.RLock`` numba compiles under.

    Returns
    -------
    threading.RLock or None
        None when numba is not imported (it is not imported for it) or this numba
        keeps no such lock where this module reads it.
    """
    return _lock_of(sys.modules.get("numba.core.compiler_lock"))


def _lock_of(module):
    """The lock `module` (numba's ``compiler_lock``, or None) compiles under, or None."""
    lock = getattr(getattr(module, "global_compiler_lock", None), "_lock", None)
    ok = callable(getattr(lock, "acquire", None)) and callable(getattr(lock, "release", None))
    return lock if ok else None


def cache_missed(dispatcher) -> bool:
    """Whether `dispatcher` compiled where it was to load from numba's disk cache (False
    too when this numba keeps no such record)."""
    return bool(getattr(getattr(dispatcher, "stats", None), "cache_misses", None))


__all__ = ["cache_missed", "check", "compiler_lock", "FUNCTION_MEMBERS", "function_at",
           "incref", "jit_address", "struct_value", "SUPPORTED", "unusable", "USED"]
