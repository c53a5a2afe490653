"""A plant's parameters are block parameters: declared with ``params=``, read by f_i and g_i
that take ``(t, xbar, params)``, overridden per run, and read at run time by the compiled
loop (one compiled loop for every value)."""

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


def params_plant():
    """x1' = x2, x2' = -(k1 x1 + k3 x1^3 + 0.3 x2) / mass + u / mass, the numbers as params."""
    def f2(t, x, params):
        k = params["spring"]
        return np.array([-(k[0] * x[0] + k[1] * x[0] ** 3 + 0.3 * x[1]) / params["mass"]])

    def g2(t, x, params):
        return np.eye(1) / params["mass"]

    return bm.strict_feedback_plant([lambda t, x: np.zeros(1), f2],
                                    [lambda t, x: np.eye(1), g2], m=1, params=NOMINAL)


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
    over = {"mass": 3.0, "spring": [1.5, 0.25]}
    for compiled in (False, True):
        got = bm.simulate(loop, T, X0, rtol=1e-9, atol=1e-11, compiled=compiled, params=over)
        assert close(got.x, want, 1e-5), compiled
        assert got.params["mass"] == 3.0 and got.params["spring"].tolist() == [1.5, 0.25]


def _build(mass):
    return loop_of(params_plant()), X0, {"mass": mass}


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
    a = _loop.compile_loop(loop, {"mass": 1.0})
    b = _loop.compile_loop(loop, {**loop.params, "mass": 4.0})
    assert a.core is b.core and not np.array_equal(a.P, b.P)
    assert 1.0 in a.P and 4.0 in b.P


def test_input_output_response_takes_a_plant_parameter():
    loop = loop_of(params_plant())
    resp = ct.input_output_response(loop, T, 0.0, [*X0, 0.0], params={"mass": 3.0},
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
    assert plant.dynamics(0.0, [1.0, 2.0], [1.0], params={"mass": 0.5}).tolist() == [2.0, 0.0]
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
    ({"mass": float("inf")}, ValueError, "plant parameter 'mass' must be finite"),
    ({"spring": [1.0, 2.0, 3.0]}, ValueError, r"declared with, \(2,\), got \(3,\)"),
    ({"mas": 1.0}, KeyError, r"unknown parameter key\(s\) \['mas'\]"),
])
def test_bad_overrides_of_plant_parameters_are_refused_before_the_run(compiled, override, exc,
                                                                       text):
    with pytest.raises(exc, match=text):
        bm.simulate(loop_of(params_plant()), T, X0, params=override, compiled=compiled)


def test_a_plant_parameter_named_as_another_blocks_is_refused_where_the_loop_is_wired():
    plant = bm.strict_feedback_plant([lambda t, x, p: np.zeros(1)], [lambda t, x: np.eye(1)],
                                     m=1, params={"sat.ubar": 1.0})
    law = bm.ppc_law([1.0], [[0.5]], 2.0, [bm.ExponentialPerformance(2.0, 0.05, 1.0)])
    with pytest.raises(ValueError, match=r"'sat.ubar' belongs to both 'plant' and 'sat'.*"
                                         r"Rename it"):
        bm.closed_loop(plant, law, bm.saturation(2.0, m=1), bm.sigma_generator(
            1, 5.0, 2.0, 0.05, 10.0), reference=_yd)


def test_the_paper_plant_coefficients_are_parameters():
    sc = bm.paper_example()
    t = np.linspace(0.0, 2.0, 101)
    drawn = {"plant.gain": 0.9, "plant.stiffness": 2.2}
    want = bm.simulate(bm.closed_loop(bm.paper_plant(gain=0.9, stiffness=2.2), sc.law,
                                      sc.saturation, sc.sigma, reference=sc.reference),
                       t, sc.X0, compiled=False)
    got = bm.simulate(sc.closed_loop, t, sc.X0, params=drawn, compiled=False)
    np.testing.assert_array_equal(got.x, want.x)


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
