"""A run never changes the system it was given: ``simulate`` (numpy and compiled, with a
``params=`` override), ``sweep`` and ``simulate_sampled`` leave the loop, each of its
blocks, their ``params`` and the parameters python-control holds for them as they were."""

import copy

import numpy as np
import pytest
from test_plant_params import X0 as USER_X0
from test_plant_params import loop_of, params_plant

import bmppc_control as bm
from bmppc_control.blocks.sampled import sampled_loop

T = np.linspace(0.0, 0.5, 51)


def _objects(sys):
    """`sys` and its blocks, at every level of nesting."""
    out = [sys]
    for sub in getattr(sys, "syslist", ()):
        out += _objects(sub)
    return out


def _value(v):
    """A copy of `v` to compare contents with later (arrays and dicts by value)."""
    if isinstance(v, np.ndarray):
        return v.copy()
    if isinstance(v, dict):
        return {k: _value(x) for k, x in v.items()}
    return copy.copy(v) if isinstance(v, list) else v


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and \
            a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(x is y or _same(x, y) for x, y in zip(a, b, strict=True))
    return a is b or bool(a == b)


def snapshot(sys) -> list:
    """Per object: its attributes (shallow, by identity), the contents of its dict, list
    and array attributes, its params and python-control's current parameters."""
    out = []
    for obj in _objects(sys):
        attrs = dict(vars(obj))
        contents = {k: _value(v) for k, v in attrs.items()
                    if isinstance(v, (np.ndarray, dict, list))}
        out.append((obj, attrs, contents))
    return out


def assert_unchanged(before: list) -> None:
    for obj, attrs, contents in before:
        now = vars(obj)
        assert now.keys() == attrs.keys(), (obj.name, set(now) ^ set(attrs))
        for k, v in attrs.items():
            assert now[k] is v, (obj.name, k)          # no attribute rebound
        for k, v in contents.items():
            assert _same(now[k], v), (obj.name, k)     # no dict, list or array written
        # the params a block holds, and python-control's current parameters, by value
        assert _same(obj.params, contents.get("params", obj.params)), obj.name
        if "_current_params" in attrs:
            assert _same(now["_current_params"], contents["_current_params"]), obj.name


@pytest.mark.parametrize("compiled", [False, True])
def test_simulate_leaves_the_paper_loop_as_it_was(compiled):
    sc = bm.paper_example()
    loop = sc.closed_loop
    before = snapshot(loop)
    resp = bm.simulate(loop, T, sc.X0, params={"sigma.beta": 12.0, "ppc.k": [1.2, 1.2],
                                                  "plant.damping": 1.1},
                       compiled=compiled)
    assert resp.success and resp.params["sigma.beta"] == 12.0
    assert (resp.solver_stats.path == "compiled") == compiled
    assert_unchanged(before)


def _user_loop_case(mass):
    return _USER_LOOP, USER_X0, {"plant.mass": mass}


_USER_LOOP = loop_of(params_plant())


@pytest.mark.parametrize("compiled", [False, True])
def test_simulate_and_sweep_leave_a_user_plants_loop_as_it_was(compiled):
    before = snapshot(_USER_LOOP)
    resp = bm.simulate(_USER_LOOP, T, USER_X0, params={"plant.mass": 3.0},
                       compiled=compiled)
    assert resp.success and resp.params["plant.mass"] == 3.0
    assert_unchanged(before)
    res = bm.sweep(_user_loop_case, [1.5, 2.5], T, n_jobs=1, progress=False,
                   compiled=compiled)
    assert len(res.rows) == 2
    assert_unchanged(before)


def test_simulate_sampled_leaves_its_loop_as_it_was():
    sc = bm.paper_example()
    loop = sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=1e-3)
    before = snapshot(loop.plant) + snapshot(loop.controller)
    resp = bm.simulate_sampled(loop, np.linspace(0.0, 0.05, 6), sc.X0[:4],
                               params={"sigma.beta": 12.0, "plant.damping": 1.1})
    assert resp.success
    assert_unchanged(before)
