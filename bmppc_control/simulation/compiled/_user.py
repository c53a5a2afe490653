"""The user's functions: described stably across processes, compiled as they are.

:func:`stable` describes a value, or a function with everything its code
reads, in a form that is the same in every process (sorted, independent of
the hash seed); the disk cache keys a loop by it. :func:`jitted` compiles a
user function once per description in a process. :func:`lifted` turns the
numbers a function's closure holds into a run-time argument, so that plants
that differ only in those numbers (a Monte Carlo over plant coefficients)
share one compiled loop.
"""

from __future__ import annotations

import ast
import dis
import functools
import hashlib
import linecache
import os
import sys
import textwrap
import types
from dataclasses import dataclass

import numpy as np

from ._kernels import NotCompilable, numba_module

# --- the user's functions -------------------------------------------------------------

_USER: dict = {}


@dataclass(frozen=True)
class UserFunction:
    """A user function as the compiled loop calls it.

    Attributes
    ----------
    key : str
        Its stable description (part of the loop's cache key).
    fn : function
        What is compiled: the user's function, or its :func:`lifted` form.
    closure : numpy.ndarray or None
        The lifted closure values, passed as the last argument (in the loop's
        run-time parameter vector); None when `fn` is the user's function.
    """

    key: str
    fn: types.FunctionType
    closure: np.ndarray | None = None


def described(fn, what: str) -> UserFunction:
    """`fn` described stably, lifted when its closure holds floats; compiled only when
    the loop is built."""
    lift = lifted(fn)
    if lift is not None:
        out, values = lift
        key = stable(out)
        if key is not None:
            return UserFunction(f"lifted({len(values)},{key})", out, values)
    key = stable(fn)
    if key is None:
        raise NotCompilable(f"{what} is not a plain function of numbers and arrays (its "
                            "closure, or a global it reads, holds other objects)")
    return UserFunction(key, fn)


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


# --- closure numbers as run-time values -----------------------------------------------

#: The name of the argument a lifted function reads its closure floats from.
CLOSURE_ARG = "closure__"


def lifted(fn) -> tuple[types.FunctionType, np.ndarray] | None:
    """`fn` reading the floats of its closure from a last argument, and those floats.

    numba compiles the values a closure holds into the code, so every plant
    drawn with new coefficients (``paper_plant(stiffness=2.1)``) would compile
    again. The lifted form is the user's own source, recompiled with one more
    parameter, :data:`CLOSURE_ARG`, and the float free names bound from it at
    its top; the other free names (ints, arrays) stay constants. None when
    `fn` has no float in its closure, takes other than plain positional
    arguments, is decorated, or its source cannot be found as the code that
    runs (it is checked instruction by instruction): it is then compiled as
    it is, with its closure values as constants.
    """
    if not isinstance(fn, types.FunctionType) or not fn.__closure__:
        return None
    code = fn.__code__
    try:
        free = dict(zip(code.co_freevars, (c.cell_contents for c in fn.__closure__),
                        strict=True))
    except ValueError:        # an empty cell
        return None
    floats = sorted(name for name, v in free.items() if type(v) in (float, np.float64))
    if not floats or fn.__defaults__ or fn.__kwdefaults__ or code.co_kwonlyargcount \
            or code.co_flags & (0x04 | 0x08):    # CO_VARARGS | CO_VARKEYWORDS
        return None
    source = _lifted_source(fn, tuple(floats))
    if source is None:
        return None
    scope = dict(fn.__globals__)
    scope.update({v: free[v] for v in free if v not in floats})
    exec(source, scope)  # noqa: S102 - the user's own function, recompiled
    name = _def_name(code)
    out = scope.pop(name)
    if name in fn.__globals__:       # the definition replaced a global of that name
        scope[name] = fn.__globals__[name]
    return out, np.array([float(free[v]) for v in floats])


#: (code, lifted names) -> the compiled definition of the lifted form, or None
_LIFTED: dict = {}


def _def_name(code: types.CodeType) -> str:
    """The name the lifted form is defined under (a lambda's is not an identifier)."""
    return code.co_name if code.co_name.isidentifier() else "lifted"


def _lifted_source(fn: types.FunctionType, floats: tuple) -> types.CodeType | None:
    """The compiled ``def`` of `fn`'s lifted form (once per code object and names)."""
    code = fn.__code__
    key = (code, floats)
    if key not in _LIFTED:
        _LIFTED[key] = None
        node = _source_node(fn)
        args = [] if node is None else [a.arg for a in node.args.posonlyargs + node.args.args]
        if node is not None and CLOSURE_ARG not in args + list(code.co_freevars):
            body = ([ast.unparse(st) for st in node.body] if isinstance(node, ast.FunctionDef)
                    else [f"return {ast.unparse(node.body)}"])
            lines = [f"def {_def_name(code)}({', '.join(args + [CLOSURE_ARG])}):"]
            lines += [f"    {v} = {CLOSURE_ARG}[{k}]" for k, v in enumerate(floats)]
            lines += ["    " + line for st in body for line in st.splitlines()]
            try:
                _LIFTED[key] = compile("\n".join(lines) + "\n", f"<lifted {code.co_name}>",
                                       "exec")
            except SyntaxError:
                pass
    return _LIFTED[key]


def _source_node(fn: types.FunctionType) -> ast.FunctionDef | ast.Lambda | None:
    """The node of `fn`'s source whose compiled code is `fn`'s code, or None."""
    code = fn.__code__
    lines = linecache.getlines(code.co_filename, fn.__globals__)
    if not lines:
        return None
    tree = _parsed(code.co_filename, "".join(lines))
    if tree is None:
        return None
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.Lambda)) \
                and node.lineno == code.co_firstlineno \
                and not getattr(node, "decorator_list", None) \
                and _same_code(node, code, _imported(tree)):
            return node
    return None


@functools.lru_cache(maxsize=32)
def _imported(tree: ast.Module) -> tuple:
    """The names the module's own scope binds by ``import`` (not ``*``, not ``__future__``).

    From 3.13 on, the compiler calls an attribute of such a name (``np.sin(t)``) as
    ``LOAD_ATTR`` + ``PUSH_NULL`` rather than as a method load, so the check
    compiles the function below the same imports."""
    out, todo = [], list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Import):
            out += [a.asname or a.name.partition(".")[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module != "__future__":
            out += [a.asname or a.name for a in node.names if a.name != "*"]
        elif not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef,
                                   ast.Lambda, ast.expr)):
            todo += ast.iter_child_nodes(node)
    return tuple(sorted(set(out)))


@functools.lru_cache(maxsize=32)
def _parsed(filename: str, text: str) -> ast.Module | None:
    try:
        return ast.parse(text, filename)
    except SyntaxError:
        return None


def _same_code(node: ast.FunctionDef | ast.Lambda, code: types.CodeType,
               imported: tuple = ()) -> bool:
    """Whether `node`, compiled with `code`'s free names as enclosing locals (and below
    its module's `imported` names), gives `code`'s instructions (jump targets and line
    markers aside) and names."""
    inner = ast.unparse(node) if isinstance(node, ast.FunctionDef) else \
        f"f__ = {ast.unparse(node)}"
    free = "".join(f"    {v} = None\n" for v in code.co_freevars)
    try:
        outer = compile("".join(f"import {v}\n" for v in imported)
                        + f"def outer__():\n{free}{textwrap.indent(inner, '    ')}\n",
                        "<check>", "exec")
    except SyntaxError:
        return False
    found = [c for c in _codes(outer) if c.co_name == code.co_name]
    return any(_instructions(c) == _instructions(code) and c.co_names == code.co_names
               and c.co_varnames == code.co_varnames and c.co_freevars == code.co_freevars
               for c in found)


def _codes(code: types.CodeType):
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            yield c
            yield from _codes(c)


def _instructions(code: types.CodeType) -> list:
    # a call split over lines compiles its attribute as LOAD_ATTR, not LOAD_METHOD (3.11)
    jumps = set(dis.hasjrel + dis.hasjabs)
    return [(i.opname.replace("LOAD_METHOD", "LOAD_ATTR"),
             None if i.opcode in jumps else
             i.argval.co_name if isinstance(i.argval, types.CodeType) else i.argval)
            for i in dis.get_instructions(code) if i.opname not in ("NOP", "CACHE")]
