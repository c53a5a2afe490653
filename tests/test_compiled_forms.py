"""The compiled forms' registry: one form per block kind, found by class (not by the order
of a table), the generated lines headed by their block, and a cache key derived from what
is registered. Nothing here compiles."""

import inspect
import pkgutil
import sys
from importlib import import_module
from pathlib import Path

import control
import numpy as np
import pytest

import bmppc_control as bm
import bmppc_control.blocks as blocks_pkg
from bmppc_control.blocks.baselines import RefModPPCLaw, StandardPPCLaw
from bmppc_control.blocks.law import PPCLaw
from bmppc_control.simulation.compiled import _cache, _kernels
from bmppc_control.simulation.compiled._codegen import Builder, Site


def _block_classes():
    found = set()
    for info in pkgutil.iter_modules(blocks_pkg.__path__):
        mod = import_module(f"bmppc_control.blocks.{info.name}")
        found |= {c for c in vars(mod).values()
                  if inspect.isclass(c) and issubclass(c, control.InputOutputSystem)}
    return found | {control.StateSpace}


def test_no_block_class_of_the_package_is_two_registered_kinds():
    # a class under two registered kinds would depend on which is more specific; none is
    kinds = [k for k in _kernels.emit.registry if k is not object]
    for cls in _block_classes():
        assert len([k for k in kinds if issubclass(cls, k)]) <= 1, cls


def test_the_laws_share_one_form_and_a_block_without_one_is_refused():
    law_form = _kernels.emit.dispatch(PPCLaw)
    assert _kernels.emit.dispatch(StandardPPCLaw) is law_form
    assert _kernels.emit.dispatch(RefModPPCLaw) is law_form   # a StandardPPCLaw subclass
    other = control.nlsys(lambda t, x, u, params: -x, None, states=1, inputs=0, outputs=1,
                          name="other")
    with pytest.raises(_kernels.NotCompilable, match="'other' .NonlinearIOSystem. has no "
                                                     "compiled form"):
        _kernels.emit(other, Builder(), Site(0, slice(0, 1), slice(0, 1), "u0", None, 1.0))


def test_a_blocks_lines_are_headed_by_its_kind_and_place_in_the_loop():
    sc = bm.paper_example()
    sigma = next(s for s in sc.closed_loop.syslist if s.name == "sigma")
    b = Builder()
    _kernels.emit(sigma, b, Site(3, slice(4, 5), slice(6, 7), "u3", None, 1.0, "y[I1]"))
    assert b.out == ["# sigma: loop.syslist[3]", "u3 = y[I1]", "y[6:7] = z[4:5]"]
    assert b.rhs[0] == "# sigma: loop.syslist[3]" and b.rhs[1].startswith("dz[4] = _sigma(")
    assert b.margin == [] and b.heads == {3: "# sigma: loop.syslist[3]"}


def test_the_cache_key_reads_every_registered_function_and_the_compiled_package():
    files = set(_cache.key_files())
    registered = _kernels.registered_functions()
    assert len(registered) > 30
    for fn in registered:
        assert Path(inspect.getsourcefile(fn)).resolve() in files, fn
        assert Path(sys.modules[fn.__module__].__file__).resolve() in files, fn
    package = Path(_cache.__file__).parent
    assert {p.resolve() for p in package.glob("*.py")} <= files
    # the blocks' equations among them (recursion, (12)-(18); sigma_rate, (8))
    assert Path(import_module("bmppc_control.blocks.law").__file__).resolve() in files
    assert Path(import_module("bmppc_control.blocks.modification").__file__).resolve() in files


def test_the_cache_key_follows_the_text_of_its_files(tmp_path, monkeypatch):
    kernel = tmp_path / "kernel.py"
    kernel.write_text("def k(x):\n    return x\n")
    monkeypatch.setattr(_cache, "key_files", lambda: [kernel])
    before = _cache.cache_key("src", {"C0": np.eye(2)}, "0.0")
    kernel.write_text("def k(x):\n    return 2 * x\n")
    assert _cache.cache_key("src", {"C0": np.eye(2)}, "0.0") != before
