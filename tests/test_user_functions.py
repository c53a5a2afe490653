"""User functions checked at run time: shape, finiteness and exceptions, with block, time and state.

The partial response attached to the error is checked against a clean run of
the same loop on the same solver steps (the right-hand sides agree up to the
failure, so the states must too).
"""

import warnings

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control import UserFunctionError, paper_example, paper_reference, simulate

T = np.linspace(0.0, 1.0, 11)


def loop_with(fault: int, when: float = 0.5):
    """Section V with an f_2 that goes bad for t > when: 1 shape (1,), 2 shape (3,),
    3 NaN, 4 raises, 0 never."""
    def f2(t, x):
        base = -x[2:4] - np.array([2 * x[0] - x[1] + x[0]**3 + np.sin(t),
                                   2 * x[1] - x[0] + x[1]**3 + np.cos(t)])
        if t > when:
            if fault == 1:
                return base[:1]
            if fault == 2:
                return np.array([base[0], base[1], 0.0])
            if fault == 3:
                return base * np.nan
            if fault == 4:
                raise ZeroDivisionError("boom")
        return base

    sc = paper_example()
    plant = bm.strict_feedback_plant([lambda t, x: np.zeros(2), f2],
                                     [lambda t, x: np.eye(2), lambda t, x: np.eye(2)], m=2)
    return bm.closed_loop(plant, sc.law, sc.saturation, sc.sigma, reference=paper_reference), sc


@pytest.mark.parametrize(("fault", "compiled", "text"), [
    (1, True, "returned shape (1,), not (2,)"),
    (1, False, "returned shape (1,), not (2,)"),
    (2, False, "returned shape (3,), not (2,)"),
    (3, False, "returned NaN or inf"),
    (4, False, "raised ZeroDivisionError: boom"),
])
def test_a_late_fault_names_block_function_time_and_state(fault, compiled, text):
    loop, sc = loop_with(fault)
    with pytest.raises(UserFunctionError) as info:
        simulate(loop, T, sc.X0, compiled=compiled)
    err = info.value
    assert text in str(err) and "f[1] of plant 'plant'" in str(err)
    assert (err.block, err.function) == ("plant 'plant'", "f[1]")
    assert 0.5 < err.time < 0.51 and err.state.shape == (4,) and np.all(np.isfinite(err.state))
    if fault == 4:
        assert isinstance(err.__cause__, ZeroDivisionError)
    part = err.response
    assert part.success is False and part.t[0] == 0.0 and part.t[-1] <= err.time
    assert part.t[-1] > 0.4 and np.all(np.isfinite(part.x))
    clean_loop, _ = loop_with(0)
    clean = simulate(clean_loop, part.t, sc.X0, compiled=False)
    np.testing.assert_allclose(part.x, clean.x, atol=1e-6)


@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
def test_a_bad_g_entry_is_named_even_where_it_multiplies_zero(bad):
    """An inf or NaN entry of g_i is named before it meets the drive, with no numpy
    warning from the product: where the drive is 0, inf * 0 would be a NaN of dx."""
    def g1(t, x):
        g = np.eye(2)
        if t > 0.1:            # (the plant's factory checks it at t = 0)
            g[0, 1] = bad      # multiplies the input's second channel, 0 below
        return g

    plant = bm.strict_feedback_plant([lambda t, x: np.zeros(2)] * 2,
                                     [lambda t, x: np.eye(2), g1], m=2)
    update = plant.bind(plant.params).update
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(UserFunctionError,
                           match=r"g\[1\] of plant 'plant' returned NaN or inf") as info:
            update(0.25, np.ones(4), np.array([1.0, 0.0]))
    assert (info.value.function, info.value.time) == ("g[1]", 0.25)
    np.testing.assert_array_equal(info.value.state, np.ones(4))


def test_a_reference_that_goes_bad():
    sc = paper_example()

    def yd(t):
        return paper_reference(t) if t < 0.3 else np.array([np.inf, 0.0])

    loop = bm.closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma, reference=yd)
    with pytest.raises(UserFunctionError, match=r"yd of reference 'reference' returned NaN or inf"):
        simulate(loop, T, sc.X0, compiled=False)


@pytest.mark.parametrize("value", [np.array([1e308, 1e308]), np.array([-1e308, 1e308]),
                                   np.array([[1e308, 1e308], [1e308, 1e308]]),
                                   np.full((5, 5), 1e308)])
def test_large_finite_values_pass_the_check_without_a_warning(value):
    """The check is entrywise: a sum of large finite entries would overflow to inf."""
    import warnings

    from bmppc_control._errors import checked_call

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = checked_call(lambda t, x: value, "plant 'p'", "g[0]", 0.0, np.zeros(2),
                           value.shape)
    np.testing.assert_array_equal(out, value)


@pytest.mark.parametrize("m", [2, 5])     # 4 entries are checked as floats, 25 by a ufunc
@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
def test_one_bad_entry_is_named_whatever_the_others(bad, m):
    from bmppc_control._errors import checked_call

    value = np.zeros((m, m))
    value[0, 0], value[-1, 0], value[0, -1] = 1e308, -1e308, bad
    with pytest.raises(UserFunctionError, match=r"g\[0\] of plant 'p' returned NaN or inf"):
        checked_call(lambda t, x: value, "plant 'p'", "g[0]", 0.0, np.zeros(m), (m, m))
    value[0, -1] = 0.0
    np.testing.assert_array_equal(
        checked_call(lambda t, x: value, "plant 'p'", "g[0]", 0.0, np.zeros(m), (m, m)), value)
