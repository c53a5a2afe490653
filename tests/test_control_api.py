"""The adapter over python-control's private API: the installed release is in the range
the package declares, and every private method the adapter calls is there."""

import importlib.metadata
import re

import control as ct
import numpy as np
import pytest

from bmppc_control.simulation import _control_api as api


def declared_range() -> tuple:
    """pyproject's ``control>=A,<B``, read from the installed package's metadata."""
    req = [r for r in importlib.metadata.requires("bmppc_control") if r.startswith("control")]
    lo = re.search(r">=\s*([\d.]+)", req[0]).group(1)
    hi = re.search(r"<\s*([\d.]+)", req[0]).group(1)
    return api.version_tuple(lo), api.version_tuple(hi)


def test_the_declared_range_is_the_adapters_and_holds_the_installed_release():
    assert declared_range() == api.SUPPORTED
    assert api.check() == []


def test_a_release_outside_the_range_or_without_a_method_is_named(monkeypatch):
    monkeypatch.setattr(ct, "__version__", "0.11.0")
    assert any("outside the tested range" in p for p in api.check())
    monkeypatch.setattr(ct, "__version__", "0.10.2")
    monkeypatch.delattr(ct.InterconnectedSystem, "_compute_static_io")
    assert api.check() == ["control.InterconnectedSystem has no _compute_static_io"]


def test_version_tuple_reads_releases_and_refuses_other_text():
    assert api.version_tuple("0.10.2") == (0, 10, 2)
    assert api.version_tuple("0.11.0rc1") == (0, 11, 0)
    assert api.version_tuple("1.0") == (1, 0, 0)
    with pytest.raises(ValueError, match="not a version"):
        api.version_tuple("dev")


def test_the_adapters_functions_are_the_systems_own_under_bound_params():
    """On a python-control block (not the package's), bind_params / rhs / output give
    the callbacks' values under the bound parameters, computed here by hand."""
    sys = ct.nlsys(lambda t, x, u, p: -p["a"] * x + u, lambda t, x, u, p: 2.0 * x,
                   states=1, inputs=1, outputs=1, params={"a": 1.0})
    from bmppc_control.simulation.diagram import run_copy

    copy = run_copy(sys, {"a": 3.0})
    x, u = np.array([0.5]), np.array([0.25])
    assert api.rhs(copy)(0.0, x, u) == pytest.approx(-3.0 * 0.5 + 0.25)
    assert api.output(copy)(0.0, x, u) == pytest.approx(1.0)
    assert api.current_params(copy)["a"] == 3.0 and sys.params["a"] == 1.0
    loop = ct.interconnect([sys], inplist=["u[0]"], outlist=["y[0]"])
    assert np.allclose(api.block_inputs(loop, 0.0, x, u), u)
