"""A plant's parameters are block parameters: declared with ``params=`` by bare names, keyed
``"<block>.<name>"`` as every block's, read by f_i and g_i that take ``(t, xbar, params)``
under the bare names, overridden per run under the keys, and read at run time by the
compiled loop (one compiled loop for every value)."""

import math

import control as ct
import numpy as np
import pytest
from independent import GenericLoop

import bmppc_control as bm
from bmppc_control.simulation.compiled import _loop

T = np.linspace(0.0, 3.0, 151)
X0 = [0.8, 0.0]
#: The oscillator's parameters: a mass and a (linear, cubic) spring.
NOMINAL = {"mass": 2.0, "spring": np.array([1.0, 0.5])}


def _law_blocks():
    rho = [bm.ExponentialPerformance(2.0, 0.05, 1.0), bm.ExponentialPerformance(4.0, 0.2, 1.0)]
    return (bm.ppc_law([1.0, 1.0], [[0.5], [0.5]], 2.0, rho), bm.saturation(2.0, m=1),
            bm.sigma_generator(1, 5.0, 2.0, 0.05, 10.0))


def _yd(t):
    return np.array([0.5 * np.sin(t)])


def params_plant(values=None, name="plant"):
    """x1' = x2, x2' = -(k1 x1 + k3 x1^3 + 0.3 x2) / mass + u / mass, the numbers as params
    (`values` over :data:`NOMINAL`), declared by their bare names on the block `name`."""
    def f2(t, x, params):
        k = params["spring"]
        return np.array([-(k[0] * x[0] + k[1] * x[0] ** 3 + 0.3 * x[1]) / params["mass"]])

    def g2(t, x, params):
        return np.eye(1) / params["mass"]

    return bm.strict_feedback_plant([lambda t, x: np.zeros(1), f2],
                                    [lambda t, x: np.eye(1), g2], m=1, name=name,
                                    params={**NOMINAL, **(values or {})})


def closure_plant(mass, k1, k3):
    """The same plant with its numbers in the functions' closures (the (t, x) form)."""
    def f2(t, x):
        return np.array([-(k1 * x[0] + k3 * x[0] ** 3 + 0.3 * x[1]) / mass])

    def g2(t, x):
        return np.eye(1) / mass

    return bm.strict_feedback_plant([lambda t, x: np.zeros(1), f2],
                                    [lambda t, x: np.eye(1), g2], m=1)


def oracle(mass, k1, k3):
    """The loop written out by hand (tests/independent.py), for these numbers."""
    def f2(t, x):
        return [-(k1 * x[0] + k3 * x[0] ** 3 + 0.3 * x[1]) / mass]

    ref = GenericLoop(2, 1, [lambda t, x: [0.0], f2], [lambda t, x: [[1.0]],
                                                         lambda t, x: [[1.0 / mass]]],
                      lambda t: (0.5 * math.sin(t),), [[2.0], [4.0]], [[0.05], [0.2]], 1.0,
                      [1.0, 1.0], [[0.5], [0.5]], 2.0, 5.0, 0.05, 10.0, 2.0)
    want = ref.solve([*X0, 0.0], T)
    assert want.status == 0
    return want.y


def loop_of(plant):
    law, sat, gen = _law_blocks()
    return bm.closed_loop(plant, law, sat, gen, reference=_yd)


def close(got, want, tol):
    return np.max(np.abs(got - want) / (1.0 + np.abs(want))) < tol


@pytest.mark.parametrize("compiled", [False, True])
def test_a_plant_with_params_runs_as_its_closure_form_and_the_oracle(compiled):
    loop, twin = loop_of(params_plant()), loop_of(closure_plant(2.0, 1.0, 0.5))
    got = bm.simulate(loop, T, X0, rtol=1e-9, atol=1e-11, compiled=compiled)
    same = bm.simulate(twin, T, X0, rtol=1e-9, atol=1e-11, compiled=compiled)
    assert (got.solver_stats.path == "compiled") == compiled
    # one set of equations: the two forms give the same run, to round-off
    np.testing.assert_allclose(got.x, same.x, rtol=1e-9, atol=1e-12)
    assert close(got.x, oracle(2.0, 1.0, 0.5), 1e-5)


def test_an_override_reaches_both_paths():
    loop = loop_of(params_plant())
    want = oracle(3.0, 1.5, 0.25)
    over = {"plant.mass": 3.0, "plant.spring": [1.5, 0.25]}
    for compiled in (False, True):
        got = bm.simulate(loop, T, X0, rtol=1e-9, atol=1e-11, compiled=compiled, params=over)
        assert close(got.x, want, 1e-5), compiled
        assert got.params["plant.mass"] == 3.0
        assert got.params["plant.spring"].tolist() == [1.5, 0.25]


def _plant_a(a):
    """The oscillator with its linear spring as the parameter ``a`` (issue 36's plant)."""
    def f2(t, x, params):
        return np.array([-(params["a"] * x[0] + 0.5 * x[0] ** 3 + 0.3 * x[1]) / 2.0])

    return bm.strict_feedback_plant([lambda t, x: np.zeros(1), f2],
                                    [lambda t, x: np.eye(1), lambda t, x: np.eye(1) / 2.0],
                                    m=1, params={"a": a})


@pytest.mark.parametrize("compiled", [False, True])
def test_an_override_keyed_with_the_block_name_runs_as_the_plant_built_with_the_value(
        compiled):
    # declared by the bare name, keyed "<block>.<name>" as every block's parameter
    plant = _plant_a(1.0)
    assert plant.params == {"plant.a": 1.0} and plant.keys == {"a": "plant.a"}
    assert plant.values() == {"a": 1.0} and plant.values({"plant.a": 1.2}) == {"a": 1.2}
    opts = {"rtol": 1e-9, "atol": 1e-11, "compiled": compiled}
    got = bm.simulate(loop_of(plant), T, X0, params={"plant.a": 1.2}, **opts)
    built = bm.simulate(loop_of(_plant_a(1.2)), T, X0, **opts)
    assert (got.solver_stats.path == "compiled") == compiled
    assert got.params["plant.a"] == 1.2
    np.testing.assert_allclose(got.x, built.x, rtol=1e-9, atol=1e-12)
    assert close(got.x, oracle(2.0, 1.2, 0.5), 1e-5)


@pytest.mark.parametrize("compiled", [False, True])
def test_the_functions_read_the_bare_names_whatever_the_block_name(compiled):
    loop = loop_of(params_plant(name="arm"))
    assert {"arm.mass", "arm.spring"} <= set(loop.params)
    assert not {"mass", "spring", "plant.mass"} & set(loop.params)
    got = bm.simulate(loop, T, X0, rtol=1e-9, atol=1e-11, compiled=compiled,
                      params={"arm.mass": 3.0, "arm.spring": [1.5, 0.25]})
    assert (got.solver_stats.path == "compiled") == compiled
    assert close(got.x, oracle(3.0, 1.5, 0.25), 1e-5)


def test_the_compiled_record_is_laid_out_under_the_bare_names():
    from bmppc_control.simulation.compiled._params import layout

    plant = params_plant(name="arm")
    text, packed = layout(plant.checked_params({"arm.mass": 3.0}))
    assert text == "mass:0:;spring:1:2" and packed.tolist() == [3.0, 1.0, 0.5]


@pytest.mark.parametrize(("name", "key", "text"), [
    ("plant", "plant.a", r"plant parameter 'plant.a' carries the block's name 'plant': declare "
                         r"it by its bare name, strict_feedback_plant\(\.\.\., name='plant', "
                         r"params=\{'a': \.\.\.\}\); the block keys it 'plant.a' \(the key of "
                         r"overrides, simulate\(\.\.\., params=\{'plant.a': \.\.\.\}\)\) and "
                         r"f_i, g_i read params\['a'\]"),
    ("arm", "plant.a", r"'plant.a' is not a bare name: .*name='arm', params=\{'a': .*"
                       r"keys it 'arm.a'"),
    ("plant", "sat.ubar", r"'sat.ubar' is not a bare name: .*params=\{'ubar': "),
])
def test_a_prefixed_name_at_construction_is_refused_with_the_bare_name_to_write(name, key,
                                                                                text):
    with pytest.raises(ValueError, match=text):
        bm.strict_feedback_plant([lambda t, x, p: np.zeros(1)], [lambda t, x: np.eye(1)], m=1,
                                 name=name, params={key: 1.0})


def test_a_plant_built_again_from_another_takes_its_values():
    plant = params_plant({"mass": 3.0}, name="arm")
    # its params are its keys: refused, with the call that builds it again
    with pytest.raises(ValueError, match=r"pass params=plant\.values\(\)"):
        bm.strict_feedback_plant(plant.f, plant.g, 1, name="arm", params=plant.params)
    again = bm.strict_feedback_plant(plant.f, plant.g, 1, name="arm", params=plant.values())
    assert list(again.params) == ["arm.mass", "arm.spring"]
    assert again.params["arm.mass"] == 3.0 and again.values()["mass"] == 3.0


@pytest.mark.parametrize("name", [None, "", 3])
def test_the_plant_needs_a_name_to_key_its_parameters(name):
    with pytest.raises(TypeError, match=r"name must be the block's name, a non-empty string"):
        bm.strict_feedback_plant([lambda t, x: np.zeros(1)], [lambda t, x: np.eye(1)], m=1,
                                 name=name)


def _build(mass):
    return loop_of(params_plant()), X0, {"plant.mass": mass}


def test_a_sweep_over_a_plant_parameter_builds_one_compiled_loop(monkeypatch):
    masses = [1.5, 2.0, 2.5]
    builds = []
    generate = _loop._generate
    monkeypatch.setattr(_loop, "_CACHE", {})      # this process's loops, from none
    monkeypatch.setattr(_loop, "_generate", lambda *a: builds.append(1) or generate(*a))
    res = bm.sweep(_build, masses, T, n_jobs=1, progress=False, compiled=True, rtol=1e-9,
                   atol=1e-11)
    # one structure: one build (a compile, or a load from the disk cache) for three values
    assert len(builds) == 1 and len(_loop._CACHE) == 1
    for mass, run in zip(masses, res.runs, strict=True):
        assert run.solver_stats.path == "compiled"
        assert close(run.x, oracle(mass, 1.0, 0.5), 1e-5), mass
    assert res.column("case") == masses


def test_compiled_loops_of_two_values_share_their_code():
    loop = loop_of(params_plant())
    a = _loop.compile_loop(loop, {"plant.mass": 1.0})
    b = _loop.compile_loop(loop, {**loop.params, "plant.mass": 4.0})
    assert a.core is b.core and not np.array_equal(a.P, b.P)
    assert 1.0 in a.P and 4.0 in b.P


def test_input_output_response_takes_a_plant_parameter():
    loop = loop_of(params_plant())
    resp = ct.input_output_response(loop, T, 0.0, [*X0, 0.0], params={"plant.mass": 3.0},
                                    solve_ivp_method="Radau",
                                    solve_ivp_kwargs={"rtol": 1e-9, "atol": 1e-11})
    assert close(resp.states, oracle(3.0, 1.0, 0.5), 1e-5)


def test_mixed_forms_and_functions_without_params():
    # f_2 reads params, g_2 does not: each function is called in its own form
    plant = bm.strict_feedback_plant(
        [lambda t, x: np.zeros(1), lambda t, x, p: np.array([-p["mass"] * x[1]])],
        [lambda t, x: np.eye(1), lambda t, x: np.eye(1)], m=1, params={"mass": 2.0})
    assert plant.reads == (False, True, False, False)
    assert plant.dynamics(0.0, [1.0, 2.0], [1.0]).tolist() == [2.0, -3.0]
    assert plant.dynamics(0.0, [1.0, 2.0], [1.0],
                          params={"plant.mass": 0.5}).tolist() == [2.0, 0.0]
    # a function may take params with none declared (it is given an empty dict)
    empty = bm.strict_feedback_plant([lambda t, x, p: np.array([float(len(p))])],
                                     [lambda t, x: np.eye(1)], m=1)
    assert empty.dynamics(0.0, [0.0], [1.0]).tolist() == [1.0]


@pytest.mark.parametrize(("fun", "text"), [
    (lambda t: np.zeros(1), r"takes \(t\); it must accept \(t, xbar\), or \(t, xbar, params\)"),
    (lambda t, x, p, q: np.zeros(1), r"takes \(t, x, p, q\)"),
    (lambda t, x, p: p["mas"] * np.zeros(1), r"KeyError: 'mas'.*params holds \['mass'\]"),
])
def test_bad_plant_functions_are_refused_at_construction(fun, text):
    with pytest.raises(TypeError, match=text):
        bm.strict_feedback_plant([fun], [lambda t, x: np.eye(1)], m=1, params={"mass": 1.0})


@pytest.mark.parametrize(("params", "exc", "text"), [
    ({"mass": "heavy"}, TypeError, "plant parameter 'mass' must be a real number"),
    ({"mass": 1j}, TypeError, "plant parameter 'mass' must be a real number"),
    ({"mass": True}, TypeError, "plant parameter 'mass' must be a real number"),
    ({"mass": [1.0, [2.0]]}, TypeError, "plant parameter 'mass' must be a real number"),
    ({"mass": float("nan")}, ValueError, "plant parameter 'mass' must be finite"),
    ({1: 2.0}, TypeError, "names must be non-empty strings"),
    ([("mass", 1.0)], TypeError, "params must be a dict"),
])
def test_bad_plant_parameters_are_refused(params, exc, text):
    with pytest.raises(exc, match=text):
        bm.strict_feedback_plant([lambda t, x: np.zeros(1)], [lambda t, x: np.eye(1)], m=1,
                                 params=params)


@pytest.mark.parametrize("compiled", [None, False])
@pytest.mark.parametrize(("override", "exc", "text"), [
    ({"plant.mass": float("inf")}, ValueError, "plant parameter 'plant.mass' must be finite"),
    ({"plant.spring": [1.0, 2.0, 3.0]}, ValueError, r"declared with, \(2,\), got \(3,\)"),
    # a key that names no parameter of the plant: the package's rule for every block's
    # unknown keys (merge_params), a KeyError listing the loop's keys
    ({"plant.mas": 1.0}, KeyError, r"unknown parameter key\(s\) \['plant.mas'\]; this "
                                   r"loop's keys are \[.*'plant.mass'"),
    # the bare name is the functions' name, not the loop's key
    ({"mass": 3.0}, KeyError, r"unknown parameter key\(s\) \['mass'\].*'plant.mass'"),
])
def test_bad_overrides_of_plant_parameters_are_refused_before_the_run(compiled, override, exc,
                                                                       text):
    with pytest.raises(exc, match=text):
        bm.simulate(loop_of(params_plant()), T, X0, params=override, compiled=compiled)


def test_a_plant_parameter_keyed_as_another_blocks_is_refused_where_the_loop_is_wired():
    # a plant named as the saturation block, with its parameter: the same key, 'sat.ubar'
    plant = bm.strict_feedback_plant([lambda t, x, p: np.zeros(1)], [lambda t, x: np.eye(1)],
                                     m=1, name="sat", params={"ubar": 1.0})
    assert plant.params == {"sat.ubar": 1.0}
    law = bm.ppc_law([1.0], [[0.5]], 2.0, [bm.ExponentialPerformance(2.0, 0.05, 1.0)])
    with pytest.raises(ValueError, match=r"'sat.ubar' belongs to both 'sat' and 'sat'"):
        bm.closed_loop(plant, law, bm.saturation(2.0, m=1), bm.sigma_generator(
            1, 5.0, 2.0, 0.05, 10.0), reference=_yd)


@pytest.mark.parametrize("compiled", [False, True])
def test_the_paper_plant_coefficients_are_parameters(compiled):
    sc = bm.paper_example()
    t = np.linspace(0.0, 2.0, 101)
    drawn = {"plant.gain": 0.9, "plant.stiffness": 2.2}
    want = bm.simulate(bm.closed_loop(bm.paper_plant(gain=0.9, stiffness=2.2), sc.law,
                                      sc.saturation, sc.sigma, reference=sc.reference),
                       t, sc.X0, compiled=compiled)
    got = bm.simulate(sc.closed_loop, t, sc.X0, params=drawn, compiled=compiled)
    assert (got.solver_stats.path == "compiled") == compiled
    np.testing.assert_allclose(got.x, want.x, rtol=1e-12, atol=1e-14)


def test_the_paper_plant_declares_bare_names_keyed_with_its_name():
    names = ["stiffness", "coupling", "cubic", "damping", "gain"]
    plant = bm.paper_plant("p", gain=0.9)
    assert list(plant.params) == [f"p.{c}" for c in names]
    assert list(plant.values()) == names and plant.values()["gain"] == 0.9
    # f_2 and g_2 read the bare names: an override under the key is the plant built so
    x, u = [0.3, -0.2, 0.1, 0.4], [1.0, -1.0]
    over = plant.dynamics(0.5, x, u, params={"p.gain": 0.7, "p.damping": 1.5})
    built = bm.paper_plant("p", gain=0.7, damping=1.5).dynamics(0.5, x, u)
    np.testing.assert_array_equal(over, built)


def test_a_third_argument_with_a_default_is_a_constant_not_params():
    """``def g(t, x, c=c)`` binds a constant at definition (a common idiom, and the
    compile cache's own test uses it): it is called as (t, x), its default kept. A third
    argument without a default, or one named params, is the plant's params."""
    from bmppc_control.blocks.plants import takes_params

    def const(t, x, c=0.3):
        return c * np.eye(1)

    def named(t, x, params=None):
        return params["a"] * np.eye(1)

    def required(t, x, p):
        return p["a"] * np.eye(1)

    assert not takes_params(const, "g[0]")
    assert takes_params(named, "g[0]") and takes_params(required, "g[0]")
    plant = bm.strict_feedback_plant([lambda t, x: -x[:1]], [const], 1)
    assert plant.reads == (False, False)
    xdot = plant.bind(plant.params).update(0.0, np.array([0.2]), np.array([1.0]))
    assert xdot == pytest.approx(-0.2 + 0.3)
    with pytest.raises(TypeError, match=r"must accept \(t, xbar\)"):
        takes_params(lambda t: t, "f[0]")
