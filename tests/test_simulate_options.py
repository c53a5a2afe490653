"""simulate takes python-control's argument conventions and refuses what it does not honour."""

import numpy as np
import pytest

from bmppc_control import SampledReferenceWarning, closed_loop, paper_example, simulate

T = np.linspace(0.0, 0.5, 51)


@pytest.fixture(scope="module")
def input_loop():
    """The Section V loop with yd as loop inputs instead of a reference block."""
    sc = paper_example()
    return sc, closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma)


def test_U_is_honoured_like_inputs(input_loop):
    sc, loop = input_loop
    yd = np.array([np.sin(T), np.cos(T)])
    x0 = np.append(sc.X0, 0.0)
    with pytest.warns(SampledReferenceWarning, match="interpolated linearly"):
        by_u = simulate(loop, T, x0, U=yd)
    with pytest.warns(SampledReferenceWarning):
        by_inputs = simulate(loop, T, x0, inputs=yd)
    np.testing.assert_array_equal(by_u.x, by_inputs.x)
    # independent of the package: the same run with the reference block
    exact = simulate(sc.closed_loop, T, sc.X0)
    assert np.max(np.abs(by_u.x - exact.x)) < 1e-3
    # and not the constant yd = yd(0) run that ignoring U's variation would give
    held = simulate(loop, T, x0, U=[0.0, 1.0])
    assert np.max(np.abs(by_u.x - held.x)) > 0.1
    with pytest.raises(TypeError, match="U= and inputs= both"):
        simulate(loop, T, x0, U=yd, inputs=yd)


def test_method_aliases_are_honoured():
    sc = paper_example()
    for kwargs, want in ((dict(solve_ivp_method="RK45"), "RK45"), (dict(method="BDF"), "BDF"),
                         (dict(solve_ivp_kwargs={"method": "LSODA", "rtol": 1e-7}), "LSODA"),
                         ({}, "Radau")):
        resp = simulate(sc.closed_loop, [0.0, 0.1], sc.X0, **kwargs)
        assert resp.solver_stats.method == want, kwargs
    loose = simulate(sc.closed_loop, [0.0, 0.5], sc.X0, solve_ivp_kwargs={"rtol": 1e-3})
    tight = simulate(sc.closed_loop, [0.0, 0.5], sc.X0, rtol=1e-9, atol=1e-11)
    assert loose.solver_stats.nsteps < tight.solver_stats.nsteps
    capped = simulate(sc.closed_loop, [0.0, 0.5], sc.X0, max_step=1e-3)
    assert capped.solver_stats.nsteps >= 500


@pytest.mark.parametrize(("kwargs", "text"), [
    (dict(solve_ivp_metod="RK45"), "'solve_ivp_metod', which it does not honour"),
    (dict(t_eval=[0.0, 0.1]), "'t_eval', which it does not honour"),
    (dict(events=[]), "'events', which it does not honour"),
    (dict(solve_ivp_kwargs={"dense_output": True}), "solve_ivp_kwargs['dense_output']"),
    (dict(solve_ivp_kwargs=[("rtol", 1e-6)]), "solve_ivp_kwargs must be a dict"),
    (dict(method="RK45", solve_ivp_method="BDF"), "both set 'method'; give it once"),
    (dict(rtol=1e-6, solve_ivp_kwargs={"rtol": 1e-8}), "both set 'rtol'; give it once"),
])
def test_keywords_it_does_not_honour_are_refused(kwargs, text):
    sc = paper_example()
    with pytest.raises(TypeError) as info:
        simulate(sc.closed_loop, [0.0, 0.1], sc.X0, **kwargs)
    assert text in str(info.value)


def test_bad_step_options():
    sc = paper_example()
    for bad in (dict(max_step=0.0), dict(first_step=float("nan"))):
        with pytest.raises(ValueError, match="finite number of seconds"):
            simulate(sc.closed_loop, [0.0, 0.1], sc.X0, **bad)


def test_return_x_and_squeeze_as_python_control_defines_them():
    sc = paper_example()
    resp = simulate(sc.closed_loop, [0.0, 0.1, 0.2], sc.X0, return_x=True)
    t, y, x = resp
    assert t.shape == (3,) and y.shape == (11, 3) and x.shape == (5, 3)
    t, y = simulate(sc.closed_loop, [0.0, 0.1, 0.2], sc.X0, return_states=False)
    assert y.shape == (11, 3)
    assert simulate(sc.closed_loop, [0.0, 0.1], sc.X0, squeeze=False).squeeze is False


def test_a_constant_input_does_not_warn(input_loop, recwarn):
    sc, loop = input_loop
    simulate(loop, T, np.append(sc.X0, 0.0), inputs=[0.0, 1.0])
    assert not [w for w in recwarn if issubclass(w.category, SampledReferenceWarning)]


def test_constant_inputs_are_read_as_held_what_interpolation_gives():
    """A loop with no inputs, or constant ones, reads one held column instead of
    interpolating at every right-hand side: the values np.interp gives, read only."""
    from bmppc_control.simulation.options import input_function

    t = np.linspace(0.0, 1.0, 5)
    for U in (np.zeros((0, 5)), np.array([[2.0] * 5, [-1.5] * 5])):
        held = input_function(t, U)
        for tt in (-1.0, 0.0, 0.37, 1.0, 3.0):
            want = np.array([np.interp(tt, t, row) for row in U])
            np.testing.assert_array_equal(held(tt), want)
        assert not held(0.5).flags.writeable
    varying = np.array([np.sin(t), [1.0] * 5])
    fn = input_function(t, varying)
    np.testing.assert_array_equal(fn(0.37), [np.interp(0.37, t, np.sin(t)), 1.0])
