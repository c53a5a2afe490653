"""Every bad input gets a clear ValueError/TypeError from our code, saying what to change."""

import numpy as np
import pytest

from bmppc_control import (
    ExponentialPerformance,
    closed_loop,
    feasible_rho0,
    get_mapping,
    paper_example,
    paper_plant,
    paper_reference,
    ppc_law,
    saturation,
    sigma_generator,
    simulate,
    strict_feedback_plant,
)

RHO = ExponentialPerformance(2.01, 0.01, 1.0)
NAN = float("nan")


@pytest.mark.parametrize(("kwargs", "exc", "match"), [
    (dict(ubar=-1.0, m=2), ValueError, "ubar must be > 0"),
    (dict(ubar=0.0, m=2), ValueError, "ubar must be > 0"),
    (dict(ubar=NAN, m=2), ValueError, "finite"),
    (dict(ubar=[5.0, np.inf]), ValueError, "finite"),
    (dict(ubar=[1.0, 2.0], m=3), ValueError, r"shape \(3,\)"),
    (dict(ubar=5.0), ValueError, "pass m="),
    (dict(ubar="5"), TypeError, "number"),
    (dict(ubar=lambda t: np.array([1.0, -1.0])), ValueError, "levels > 0"),
    (dict(ubar=lambda t: np.ones(3), m=2), ValueError, "must return 2"),
    (dict(ubar=5.0, m=0), ValueError, "m must be >= 1"),
    (dict(ubar=5.0, m=2.5), TypeError, "m must be an integer"),
])
def test_saturation_bad_input(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        saturation(**kwargs)


def test_time_varying_saturation_level_checked_at_run_time():
    sat = saturation(lambda t: np.array([5.0, 5.0 - t]), m=2)
    assert sat.output(1.0, [], [9.0, 9.0]).tolist() == [5.0, 4.0]
    with pytest.raises(ValueError, match="at t=6"):
        sat.output(6.0, [], [9.0, 9.0])


@pytest.mark.parametrize(("kwargs", "exc", "match"), [
    (dict(beta=0.0), ValueError, "beta must be > 0"),
    (dict(beta=-1.0), ValueError, "beta must be > 0"),
    (dict(mu=0.0), ValueError, "mu must be > 0"),
    (dict(gamma=-0.1), ValueError, "gamma must be >= 0"),
    (dict(uhat=-1.0), ValueError, "uhat must be >= 0"),
    (dict(beta=NAN), ValueError, "beta must be finite"),
    (dict(mu=np.inf), ValueError, "mu must be finite"),
    (dict(gamma="a"), TypeError, "gamma must be a real scalar"),
    (dict(norm="linf"), ValueError, "norm must be one of"),
    (dict(m=0), ValueError, "m must be >= 1"),
    (dict(m="2"), TypeError, "m must be an integer"),
])
def test_sigma_generator_bad_input(kwargs, exc, match):
    args = dict(m=2, beta=10.0, mu=4.1, gamma=0.02, uhat=20.0) | kwargs
    with pytest.raises(exc, match=match):
        sigma_generator(**args)


@pytest.mark.parametrize(("kwargs", "exc", "match"), [
    (dict(k=0.0), ValueError, "k must be > 0"),
    (dict(k=[1.0, 1.0, 1.0]), ValueError, r"k must be a scalar or shape \(2,\)"),
    (dict(k=NAN), ValueError, "k must be finite"),
    (dict(c=-0.8), ValueError, "c must be > 0"),
    (dict(c=np.ones((2, 3))), ValueError, "inconsistent channel counts"),
    (dict(c=np.ones((3, 2))), ValueError, r"c must be a scalar, shape \(2,\)"),
    (dict(c=[0.8, NAN]), ValueError, "c must be finite"),
    (dict(mu=0.0), ValueError, "mu must be > 0"),
    (dict(rho=[]), ValueError, "at least one performance function"),
    (dict(rho=RHO), TypeError, "rho must be a list"),
    (dict(rho=[RHO, 2.0]), TypeError, r"rho\[1\] must be callable"),
    (dict(rho=[RHO, lambda t: np.ones(2)]), TypeError, "rho_inf"),
    (dict(rho=[RHO, ExponentialPerformance([2.0, 2.0, 2.0], 0.01, 1.0)]), ValueError,
     "inconsistent channel counts"),
    (dict(mapping="sigmoid"), ValueError, "unknown mapping 'sigmoid'"),
    (dict(mapping=3), TypeError, "mapping must be a str or Mapping"),
    (dict(m=None), ValueError, "pass m="),
])
def test_ppc_law_bad_input(kwargs, exc, match):
    args = dict(k=1.0, c=[0.8, 1.0], mu=4.1, rho=[RHO, RHO], m=2) | kwargs
    with pytest.raises(exc, match=match):
        ppc_law(**args)


@pytest.mark.parametrize(("args", "exc", "match"), [
    ((0.01, 0.01, 1.0), ValueError, "rho0 must exceed rho_inf"),
    ((2.0, 0.0, 1.0), ValueError, "rho_inf must be > 0"),
    ((2.0, 0.01, 0.0), ValueError, "rate must be > 0"),
    ((2.0, 0.01, NAN), ValueError, "rate must be finite"),
    (([2.0, 2.0], [0.1, 0.1, 0.1], 1.0), ValueError, "one length m"),
    (("a", 0.01, 1.0), TypeError, "rho0 must be a number"),
])
def test_performance_bad_input(args, exc, match):
    with pytest.raises(exc, match=match):
        ExponentialPerformance(*args)


def _zero(t, x):
    return np.zeros(2)


def _eye(t, x):
    return np.eye(2)


@pytest.mark.parametrize(("f", "g", "exc", "match"), [
    ([_zero], [_eye, _eye], ValueError, "same length"),
    ([], [], ValueError, "same length n >= 1"),
    ([_zero, 3.0], [_eye, _eye], TypeError, r"f\[1\] must be a callable"),
    ([lambda t, x: np.zeros(3), _zero], [_eye, _eye], ValueError,
     r"f\[0\]\(t, xbar\) must return shape \(2,\)"),
    ([_zero, _zero], [_eye, lambda t, x: np.eye(3)], ValueError, r"shape \(2, 2\)"),
    ([lambda x: x, _zero], [_eye, _eye], TypeError, r"must accept \(t, xbar\)"),
    ([_zero, lambda t, x: np.full(2, np.nan)], [_eye, _eye], ValueError, "NaN or inf"),
])
def test_plant_bad_input(f, g, exc, match):
    with pytest.raises(exc, match=match):
        strict_feedback_plant(f, g, m=2)


def test_closed_loop_dimension_mismatches():
    sc = paper_example()
    with pytest.raises(ValueError, match="sat has 3 channels but the plant has 2"):
        closed_loop(sc.plant, sc.law, saturation(5.0, m=3), sc.sigma)
    renamed = saturation(5.0, m=2)
    renamed.update_names(inputs=["v[0]", "v[1]"])
    with pytest.raises(ValueError, match=r"sat 'sat' lacks the inputs \['u\[0\]'"):
        closed_loop(sc.plant, sc.law, renamed, sc.sigma)
    with pytest.raises(ValueError, match="'sigma' has 3 channels"):
        closed_loop(sc.plant, sc.law, sc.saturation,
                    sigma_generator(3, beta=10.0, mu=4.1, gamma=0.02, uhat=20.0))
    law3 = ppc_law(1.0, 0.8, 4.1, [RHO, RHO, RHO], m=2)
    with pytest.raises(ValueError, match="x3"):
        closed_loop(sc.plant, law3, sc.saturation, sc.sigma)
    with pytest.raises(TypeError, match="plant must be a python-control system"):
        closed_loop("plant", sc.law, sc.saturation, sc.sigma)
    with pytest.raises(ValueError, match=r"law reads \['sigma'\]: pass its modification block"):
        closed_loop(sc.plant, sc.law, sc.saturation, None)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma, reference=lambda t: 0.0)
    with pytest.raises(TypeError, match="reference must be a callable"):
        closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma, reference=[0.0, 1.0])


def test_closed_loop_mu_mismatch_and_condition_c1():
    sc = paper_example()
    with pytest.raises(ValueError, match="law mu=4.1 differs from sigma generator mu=4.0"):
        closed_loop(sc.plant, sc.law, sc.saturation,
                    sigma_generator(2, beta=10.0, mu=4.0, gamma=0.02, uhat=20.0))
    # c_2 gamma uhat = 1 * 0.02 * 21 = 0.42 >= mu beta rho_inf = 0.41
    with pytest.raises(ValueError, match=r"condition \(c1\).*\(i=2, j=0\).*must be < 0\.41"):
        closed_loop(sc.plant, sc.law, sc.saturation,
                    sigma_generator(2, beta=10.0, mu=4.1, gamma=0.02, uhat=21.0))


def test_simulate_bad_input():
    sc = paper_example()
    loop, x0 = sc.closed_loop, sc.X0
    cases = [
        (dict(T=[0.0, 2.0, 1.0]), ValueError, "strictly increasing"),
        (dict(T=[0.0, NAN]), ValueError, "finite"),
        (dict(T=[1.0]), ValueError, "at least 2 time points"),
        (dict(T=-1.0), ValueError, "final time"),
        (dict(X0=[0.0, 0.0, 0.0]), ValueError, r"X0 has 3 values.*needs 5.*or 4"),
        (dict(X0=[NAN, 0, 0, 0]), ValueError, "X0 must be finite"),
        (dict(X0=[-1.0, 3.1, 0.0, 0.0]), ValueError,
         r"outside the funnels.*step i=1, channel j=1.*feasible_rho0"),
        (dict(X0=[-1.0, 1.6, 5.0, 0.0]), ValueError, r"step i=2, channel j=0"),
        (dict(on_exit="ignore"), ValueError, "on_exit must be"),
        (dict(method="Euler"), ValueError, "unknown method 'Euler'"),
        (dict(method=3), TypeError, "method must be"),
        (dict(rtol=0.0), ValueError, "rtol must be"),
        (dict(params={"sigma.uhat": 21.0}), ValueError, r"condition \(c1\)"),
        (dict(params={"sigma.gamma": -1.0}), ValueError, "gamma must be >= 0"),
        (dict(params={"ppc.k": [1.0, NAN]}), ValueError, "k must be finite"),
        (dict(params=[1]), TypeError, "params must be a dict"),
        (dict(inputs=[1.0, 2.0]), ValueError, "has no inputs"),
    ]
    for kwargs, exc, match in cases:
        args = dict(T=[0.0, 1.0], X0=x0) | kwargs
        with pytest.raises(exc, match=match):
            simulate(loop, args.pop("T"), args.pop("X0"), **args)
    with pytest.raises(TypeError, match="sys must be a control.NonlinearIOSystem"):
        simulate("loop", [0.0, 1.0], x0)
    loop_in = closed_loop(paper_plant(), sc.law, sc.saturation, sc.sigma)
    with pytest.raises(ValueError, match=r"shape \(2,\) or \(2, 3\)"):
        simulate(loop_in, [0.0, 0.5, 1.0], x0, inputs=np.zeros((2, 5)))
    with pytest.raises(ValueError, match="inputs must be finite"):
        simulate(loop_in, [0.0, 1.0], x0, inputs=[NAN, 0.0])
    assert paper_reference(0.0).tolist() == [0.0, 1.0]


def test_feasible_rho0_bad_input():
    with pytest.raises(ValueError, match="xi0 must be in"):
        feasible_rho0([0.0, 0.0], [0.0], 1.0, 0.01, xi0=1.0)
    with pytest.raises(ValueError, match="n\\*m values"):
        feasible_rho0([0.0, 0.0, 0.0], [0.0, 0.0], 1.0, 0.01)
    with pytest.raises(ValueError, match="finite"):
        feasible_rho0([NAN, 0.0], [0.0], 1.0, 0.01)


def test_get_mapping_names():
    assert get_mapping("log").name == "log" and get_mapping("tan").name == "tan"
