"""An optional compiled closed loop: numba compiles the blocks' own functions.

The equations stay where they are: :func:`~bmppc_control.blocks.law.recursion`,
:func:`~bmppc_control.blocks.mappings.guarded`,
:func:`~bmppc_control.blocks.performance.exponential_rho`,
:func:`~bmppc_control.blocks.saturation.saturate`,
:func:`~bmppc_control.blocks.modification.sigma_rate` and
:func:`~bmppc_control.blocks.plants.strict_feedback_step` are plain numpy functions
that the blocks call, and this module registers the very same functions with
numba (``register_jitable``). What it writes itself is only the wiring of
one closed loop: which slice of the signal vector feeds which block, in the
order of :class:`~bmppc_control.simulation.model.LoopModel`. The user's plant
functions f_i, g_i and reference yd are compiled with ``numba.njit`` as
they are; a loop that cannot be compiled (a block of another kind, a plant
function numba cannot type) is reported by :class:`NotCompilable` and
:func:`~bmppc_control.simulate` keeps the numpy path. Loop inputs (yd given
as ``inputs=``, python-control's way) reach the compiled loop as a table in
its parameter vector, interpolated by the function the numpy path calls
(:func:`~bmppc_control.simulation.options.interpolated_inputs`).

Compiled loops are cached per process by their structure and by the code
(and closure values) of the user's functions, so the many loops of a sweep
compile once; parameter values, a plant's ``params`` included (read by name
through :mod:`._params`), are passed at run time.

Install with ``pip install "bmppc_control[compiled]"`` (numba).

The parts, one concern each:

- :mod:`._kernels`: the registry of compiled forms (:func:`~._kernels.compiled_form`,
  dispatched by block class) and numba's registration of what they call;
- :mod:`._forms`: each block kind's compiled form, in one place: its kernels, the
  writer of its lines, and what they call;
- :mod:`._user`: the user's functions, described stably and compiled as they are;
- :mod:`._params`: a plant's parameters as its compiled functions read them;
- :mod:`._codegen`: the generated wiring of one loop;
- :mod:`._cache`: numba's disk cache for it (keys derived from what is registered,
  a private directory, verified files);
- :mod:`._loop`: :func:`compile_loop` and :class:`CompiledLoop`;
- :mod:`._radau`: the Radau IIA integrator, which takes a loop's compiled core as an
  argument;
- :mod:`._integrator`: that integrator as numba compiles it, once for every loop (the
  core by its address);
- :mod:`._stepper`: :class:`~._stepper.CompiledRadauStepper`, that integrator as the
  driver advances it (chosen by :func:`~bmppc_control.simulation.steppers.select`);
- :mod:`._problem`: :class:`~._problem.CompiledProblem`, a compiled loop as the driver
  integrates it (:func:`~bmppc_control.simulate` makes it);
- :mod:`._sampled`: a sampled-data loop's compiled form (the plant under the held
  command, the controller's step, the RK4 loop over the periods), its stepper and
  problem (``simulate_sampled(..., compiled=...)``);
- :mod:`._background`: a loop's build in a forked child while its first runs take
  numpy (``simulate``'s default; ``BMPPC_BACKGROUND_BUILD=0`` turns it off).
"""

from . import _forms  # noqa: F401 - registers every block kind's compiled form, first
from ._background import release
from ._cache import cache_dir
from ._kernels import NOT_BUILT, USER_FAULT, NotCompilable, available
from ._loop import CompiledLoop, compile_loop, find_loop

__all__ = [
    "available", "cache_dir", "compile_loop", "CompiledLoop", "find_loop", "NOT_BUILT",
    "NotCompilable", "release", "USER_FAULT",
]
