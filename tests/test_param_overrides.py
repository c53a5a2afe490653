"""Per-run parameter overrides are checked as the constructors check them (merge_params)."""

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control import paper_example, simulate
from bmppc_control.blocks.conditions import merge_params

T = np.linspace(0.0, 1.0, 11)


@pytest.fixture(scope="module")
def base():
    sc = paper_example()
    return sc, simulate(sc.closed_loop, T, sc.X0, compiled=False)


@pytest.mark.parametrize("compiled", [None, False])
@pytest.mark.parametrize(("override", "exc", "text"), [
    ({"sat.ubar": float("nan")}, ValueError, "sat.ubar must be finite"),
    ({"sat.ubar": float("inf")}, ValueError, "sat.ubar must be finite"),
    ({"sat.ubar": -5.0}, ValueError, "sat.ubar must be > 0"),
    ({"sat.ubar": 0.0}, ValueError, "sat.ubar must be > 0"),
    ({"sat.ubar": [5.0, 5.0, 5.0]}, ValueError, "shape (2,)"),
    ({"sigma.beta": float("nan")}, ValueError, "beta must be finite"),
    ({"ppc.k": [1.0, -1.0]}, ValueError, "k must be > 0"),
    ({"ppc.c": [[0.8, 0.8, 0.8]]}, ValueError, "c must be a scalar"),
    ({"sigma.gama": 0.0}, KeyError, "unknown parameter key(s) ['sigma.gama']"),
    ({"ppc.K": 1.0}, KeyError, "'ppc.k'"),
])
def test_bad_overrides_are_refused_before_the_run(base, compiled, override, exc, text):
    sc, _ = base
    with pytest.raises(exc) as info:
        simulate(sc.closed_loop, T, sc.X0, params=override, compiled=compiled)
    assert text in str(info.value)


@pytest.mark.parametrize("compiled", [None, False])
@pytest.mark.parametrize("override", [
    {"sat.ubar": [5.0, 5.0]}, {"sat.ubar": 5},
    {"ppc.c": [[0.8, 0.8], [1.0, 1.0]]}, {"ppc.c": [0.8, 1.0]}, {"ppc.k": [1, 1]},
    {"sigma.gamma": 0.02},
])
def test_every_form_the_constructor_takes_gives_the_same_run(base, compiled, override):
    sc, ref = base
    resp = simulate(sc.closed_loop, T, sc.X0, params=override, compiled=compiled)
    # the same values as Section V's, written differently: the run of the defaults
    assert resp.success
    np.testing.assert_allclose(resp.x, ref.x, atol=1e-6)


def test_an_override_changes_the_saturation_on_both_paths():
    sc = paper_example()
    T20 = np.linspace(0.0, 2.0, 201)
    for compiled in (None, False):
        resp = simulate(sc.closed_loop, T20, sc.X0, params={"sat.ubar": [4.0, 6.0]},
                        compiled=compiled, on_exit="quiet")
        usat = resp.outputs[[resp.output_labels.index(f"usat[{j}]") for j in range(2)]]
        assert np.max(np.abs(usat[0])) <= 4.0 + 1e-12 < np.max(np.abs(usat[1])) <= 6.0 + 1e-12


def test_merge_params_puts_values_in_canonical_form():
    sc = paper_example()
    blocks = sc.closed_loop.syslist
    eff = merge_params(blocks, sc.closed_loop.params, {"ppc.c": [0.8, 1.0], "sat.ubar": 5})
    assert eff["ppc.c"].shape == (2, 2) and eff["sat.ubar"].tolist() == [5.0, 5.0]
    with pytest.raises(ValueError, match=r"condition \(c1\)"):
        merge_params(blocks, sc.closed_loop.params, {"sigma.uhat": 30.0})
    with pytest.raises(TypeError, match="params must be a dict"):
        merge_params(blocks, sc.closed_loop.params, [("ppc.k", 1.0)])


def test_baseline_overrides_are_checked_too():
    pid = bm.paper_example("pid")
    with pytest.raises(ValueError, match="kp must be > 0"):
        simulate(pid.closed_loop, T, pid.X0, params={"pid.kp": -1.0})
    with pytest.raises(ValueError, match="changes whether the PID has a derivative term"):
        simulate(pid.closed_loop, T, pid.X0, params={"pid.kd": 0.0})
    ref = bm.paper_example("refmod_ppc")
    with pytest.raises(ValueError, match="beta must be > 0"):
        simulate(ref.closed_loop, T, ref.X0, params={"refmod.beta": 0.0})
