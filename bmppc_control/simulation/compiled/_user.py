"""The user's functions: described stably across processes, compiled as they are.

:func:`stable` describes a value, or a function with everything its code
reads, in a form that is the same in every process (sorted, independent of
the hash seed); the disk cache keys a loop by it. :func:`jitted` compiles a
user function once per description in a process.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
import types

import numpy as np

from ._kernels import NotCompilable, numba_module

# --- the user's functions -------------------------------------------------------------

_USER: dict = {}


def described(fn, what: str):
    """``(stable description, fn)``; `fn` is compiled only when the loop is built."""
    key = stable(fn)
    if key is None:
        raise NotCompilable(f"{what} is not a plain function of numbers and arrays (its "
                            "closure, or a global it reads, holds other objects)")
    return key, fn


def jitted(fn):
    """A user function compiled by numba, once per stable description in a process."""
    if type(fn).__name__ == "CPUDispatcher":
        return fn
    key = stable(fn)
    if key not in _USER:
        _USER[key] = numba_module().njit(_with_compiled_helpers(fn))
    return _USER[key]


def _with_compiled_helpers(fn: types.FunctionType) -> types.FunctionType:
    """`fn` reading the plain functions it calls from its module (``inertia(q)`` in a
    user's ``f2``) as their compiled forms: numba cannot call a Python function. The
    key (:func:`stable`) already covers those functions, recursively."""
    helpers = {name: fn.__globals__[name] for name in _names(fn.__code__)
               if isinstance(fn.__globals__.get(name), types.FunctionType)}
    if not helpers:
        return fn
    scope = dict(fn.__globals__)
    scope.update({name: jitted(helper) for name, helper in helpers.items()})
    out = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    out.__kwdefaults__ = fn.__kwdefaults__
    return out

_DATA = (bool, int, float, complex, str, bytes, type(None))


def stable(v, depth: int = 0) -> str | None:
    """A description of `v` that changes whenever compiled code reading it would, or None."""
    if depth > 6:
        return None
    if isinstance(v, _DATA):
        return f"{type(v).__name__}({v!r})"
    if isinstance(v, np.generic):
        return f"{v.dtype.str}({v!r})"
    if isinstance(v, np.ndarray):
        return f"array({v.dtype.str},{v.shape},{hashlib.sha256(v.tobytes()).hexdigest()})"
    if isinstance(v, types.ModuleType):
        return f"module({v.__name__})"
    if isinstance(v, tuple):
        return _joined("tuple", [stable(e, depth + 1) for e in v])
    if isinstance(v, types.CodeType):
        return _joined("code", [v.co_code.hex(), repr(v.co_names), repr(v.co_varnames),
                                repr(v.co_freevars)]
                       + [stable(c, depth + 1) for c in v.co_consts])
    if type(v).__name__ == "CPUDispatcher":
        return stable(v.py_func, depth + 1)
    if isinstance(v, types.FunctionType):
        return _function(v, depth)
    if isinstance(v, (np.ufunc, types.BuiltinFunctionType)):
        return f"builtin({getattr(v, '__module__', '')}.{v.__name__})"
    return None


def _joined(kind: str, parts: list) -> str | None:
    return None if any(p is None for p in parts) else f"{kind}(" + "|".join(parts) + ")"


def _function(fn: types.FunctionType, depth: int) -> str | None:
    """Code, defaults, keyword defaults, closure values and every global and module
    attribute the code names, in sorted order (independent of the hash seed)."""
    names = sorted(_names(fn.__code__))
    cells = [c.cell_contents for c in fn.__closure__ or ()]
    kwdefaults = tuple(sorted((fn.__kwdefaults__ or {}).items()))
    parts = [stable(fn.__code__, depth + 1), stable(fn.__defaults__, depth + 1),
             stable(kwdefaults, depth + 1)]
    parts += [stable(c, depth + 1) for c in cells]
    read = [(name, fn.__globals__[name]) for name in names if name in fn.__globals__]
    parts += [_named(name, stable(v, depth + 1)) for name, v in read]
    for mod in (v for v in [v for _, v in read] + cells if isinstance(v, types.ModuleType)):
        parts += _module_reads(mod, names, depth)
    return _joined("function", parts)


def _named(name: str, desc: str | None) -> str | None:
    return None if desc is None else f"{name}={desc}"


def _module_reads(mod: types.ModuleType, names: list, depth: int) -> list:
    """What a function may read as attributes of `mod` (``cfg.c``): the values of the
    data attributes its code names; functions and classes by name, a function of the
    same module by its code. Looked up in the module's dict (no lazy imports)."""
    out = []
    space = vars(mod)
    own = not _installed(mod)
    for name in names:
        if name not in space:
            continue
        v = space[name]
        if own and isinstance(v, types.FunctionType) and v.__module__ == mod.__name__ \
                and depth < 3:
            desc = stable(v, depth + 2)
        elif isinstance(v, (types.ModuleType, type)) or callable(v):
            desc = f"{type(v).__name__}({getattr(v, '__qualname__', name)})"
        else:
            desc = stable(v, depth + 1)
            if desc is None and not own:       # np.r_ and the like: the version covers it
                desc = f"object({type(v).__qualname__})"
        out.append(_named(f"{mod.__name__}.{name}", desc))
    return out


def _installed(mod: types.ModuleType) -> bool:
    """A built-in module or one under the interpreter's prefixes (stdlib, site-packages):
    its functions are described by name, since the versions in the key cover them."""
    path = getattr(mod, "__file__", None)
    if path is None:
        return True
    path = os.path.realpath(path)
    return any(path.startswith(root + os.sep) for root in _prefixes())


@functools.cache
def _prefixes() -> frozenset:
    return frozenset(os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix))


def _names(code: types.CodeType) -> set:
    out = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            out |= _names(c)
    return out
