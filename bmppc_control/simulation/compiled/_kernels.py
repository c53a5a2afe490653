"""The registry of compiled forms, and numba's registration of what they call.

Each block kind's compiled form is registered once, in :mod:`._forms`, with
:func:`compiled_form`: the function that writes the block's lines of the
generated wiring, and the functions those lines need, declared beside it:

- ``uses``: the blocks' own functions (the equations, in ``blocks/``) and the
  helpers the kernels call, registered with numba as they are
  (``register_jitable``); those the generated lines call by name are bound in
  the generated module too;
- ``kernels``: the block kernels, which wire one block's functions to the
  run-time parameter vector P; the generated lines call them by name, and they
  are compiled once per machine (numba's disk cache).

:func:`emit` dispatches on the block's class (``functools.singledispatch``:
the most specific registered class wins, so a subclass of a registered kind
gets its parent's form unless it registers one of its own); :func:`forms` is
what is registered, read by :func:`numba_module` and by the cache key
(:func:`._cache.key_files`).
"""

from __future__ import annotations

import functools
import importlib.util
import inspect
import threading
from collections.abc import Callable
from dataclasses import dataclass

from . import _numba_api, _params, _radau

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
             "simulate(..., compiled=True) builds it (5-35 s) and later runs, in this "
             "process or a new one, take it")


@dataclass(frozen=True)
class Form:
    """One block kind's compiled form (see :func:`compiled_form`).

    Attributes
    ----------
    write : callable
        ``write(b, block, at)``: appends the block's lines to the builder `b`
        (:class:`._codegen.Builder`) for the block at the site `at`
        (:class:`._codegen.Site`); raises NotCompilable when this block has none.
    label : str
        The kind's word in the comment that heads the block's lines
        (``# plant: loop.syslist[0]``).
    uses : tuple of callable
        Functions registered with numba as they are (``register_jitable``).
    kernels : tuple of callable
        Block kernels, compiled once (numba's disk cache) and called by name.
    """

    write: Callable
    label: str
    uses: tuple = ()
    kernels: tuple = ()

    def __call__(self, block, b, at) -> None:
        marks = b.mark()
        if at.gather is not None:
            b.out.append(f"{at.u} = {at.gather}")
        self.write(b, block, at)
        # the block by its place in the loop, not its name: names do not change the
        # compiled code, so they must not change its disk-cache entry either
        b.head(marks, f"# {self.label}: loop.syslist[{at.k}]", at.k)


@functools.singledispatch
def emit(block, b, at) -> None:
    """Write the lines of `block` at the site `at` into the builder `b`, by the compiled
    form registered for its class (:func:`compiled_form`), or raise NotCompilable saying
    why not."""
    raise NotCompilable(f"block {block.name!r} ({type(block).__name__}) has no compiled form")


def forms() -> list[Form]:
    """The registered compiled forms, each once, in the order they were registered."""
    seen: list[Form] = []
    for fn in emit.registry.values():
        if isinstance(fn, Form) and fn not in seen:
            seen.append(fn)
    return seen


def registered_functions() -> list[Callable]:
    """Every function a registered form names: its writer, its uses and its kernels."""
    out: list[Callable] = []
    for form in forms():
        for fn in (form.write, *form.uses, *form.kernels):
            if fn not in out:
                out.append(fn)
    return out


def compiled_form(*kinds: type, label: str, uses: tuple = (), kernels: tuple = ()):
    """Register the decorated ``write(b, block, at)`` as the compiled form of the block
    classes `kinds` (and their subclasses without a form of their own), with the
    functions it needs: `uses` (registered with numba as they are) and `kernels`
    (block kernels, called by name from the generated lines; one name, one function).

    Returns the decorator; it returns ``write`` unchanged.
    """
    def register(write: Callable) -> Callable:
        form = Form(write, label, tuple(uses), tuple(kernels))
        named = {fn.__name__: fn for other in forms() for fn in other.kernels}
        for fn in form.kernels:
            if named.get(fn.__name__, fn) is not fn:
                raise ValueError(f"the kernel name {fn.__name__!r} is taken by another form")
        for kind in kinds:
            emit.register(kind, form)
        return write
    return register


#: The compiled kernels by name (bound in each generated module), filled by numba_module.
BLOCK_KERNELS: dict = {}
_base_registered = False
#: The functions registered with numba so far (a form registered later is added then).
_JITABLE: set = set()
#: Compiling is serialized (threads of a Dask cluster may build the same loop at once).
LOCK = threading.RLock()


def numba_module():
    """numba, with every registered form's functions registered (NotCompilable without
    numba, or when it lacks a name :mod:`._numba_api` reads)."""
    with LOCK:
        return _numba_locked()


def _numba_locked():
    try:
        import numba
        from numba.extending import register_jitable
    except ImportError:
        raise NotCompilable(
            'numba is not installed (pip install "bmppc_control[compiled]")') from None
    lacking = _numba_api.unusable()
    if lacking:
        raise NotCompilable(lacking)
    global _base_registered
    if not _base_registered:
        # the integrator's steps, for radau_advance to call (integrator())
        for fn in _radau.helpers().values():
            register_jitable(fn)
        # a plant's params as its functions read them (params["mass"], at run time)
        _params.register(numba)
        BLOCK_KERNELS[_params.CONSTRUCTOR] = _params.constructor()
        _base_registered = True
    for form in forms():              # every function the kernels call
        for fn in form.uses:
            if fn not in _JITABLE:
                register_jitable(fn)
                _JITABLE.add(fn)
    return numba


def compile_kernels(numba, module_of: Callable) -> None:
    """Compile the registered block kernels not compiled yet into :data:`BLOCK_KERNELS`
    (numba's disk cache; each compiles at its first call).

    They are compiled from the module ``module_of(text, names)`` makes of their text
    (``_loop._keyed_module``: a file named by the cache key, so that a change to an
    equation in ``blocks/`` they call compiles them again), or, where it makes none
    (None), from their own module.
    """
    with LOCK:
        new = [fn for form in forms() for fn in form.kernels
               if fn.__name__ not in BLOCK_KERNELS]
        if not new:
            return
        names: dict = {}
        for fn in new:      # what their text reads: their modules' names, not themselves
            names.update(fn.__globals__)
        for fn in new:
            names.pop(fn.__name__, None)
        text = "\n\n".join(inspect.getsource(fn) for fn in new)
        module = module_of(text, names)
        for fn in new:
            own = fn if module is None else vars(module)[fn.__name__]
            if fn in _JITABLE and own is not fn:    # a kernel that other kernels call
                numba.extending.register_jitable(own)
            BLOCK_KERNELS[fn.__name__] = jit_cached(numba, own)


def bound_names() -> dict:
    """The names the generated module binds: the forms' uses, then the compiled kernels
    (after :func:`compile_kernels`)."""
    names = {fn.__name__: fn for form in forms() for fn in form.uses}
    names.update(BLOCK_KERNELS)
    return names


def is_typing_error(numba, exc: Exception) -> bool:
    """numba's own compile errors (a function it cannot type), as opposed to a cache fault."""
    return isinstance(exc, numba.core.errors.NumbaError)


def jit_cached(numba, fn, signature=None):
    """``numba.njit(cache=True)(fn)`` (compiled for `signature` at once when one is given),
    or without numba's cache where it finds no writable place for it (an installed package
    with no writable home directory)."""
    args = () if signature is None else (signature,)
    try:
        return numba.njit(*args, cache=True)(fn)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        return numba.njit(*args)(fn)


__all__ = [
    "available", "BLOCK_KERNELS", "bound_names", "compile_kernels", "compiled_form", "emit",
    "Form", "forms", "is_typing_error", "jit_cached", "LOCK", "NOT_BUILT", "NotCompilable",
    "numba_module", "registered_functions", "USER_FAULT",
]
