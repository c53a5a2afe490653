"""Performance functions (19) against the formula, and Remark 2's t_star."""

import math

import numpy as np
import pytest

from bmppc_control import (
    ExponentialPerformance,
)


def test_exponential_performance_values_and_t_star():
    rho = ExponentialPerformance([2.01, 3.0], 0.01, [1.0, 2.0])
    np.testing.assert_allclose(rho(0.5), [2 * math.exp(-0.5) + 0.01, 2.99 * math.exp(-1) + 0.01])
    np.testing.assert_allclose(rho.derivative(0.0), [-2.0, -5.98])
    ts = rho.t_star()
    np.testing.assert_allclose(ts, [math.log(2 / 2e-4), math.log(2.99 / 2e-4) / 2])
    np.testing.assert_allclose(rho(ts), 1.02 * 0.01)
    assert "rho0=[2.01, 3.0]" in repr(rho)


def test_scalar_sizes_are_evaluated_as_floats_and_the_sizes_are_read_only():
    rho = ExponentialPerformance(2.01, 0.01, 1.0)
    for t in (0.0, 0.37, 12.5):
        assert float(rho(t)) == (2.01 - 0.01) * math.exp(-t) + 0.01
    grid = np.array([[0.0], [1.0]])
    np.testing.assert_allclose(rho(grid), 2.0 * np.exp(-grid) + 0.01, rtol=1e-15)
    for name in ("rho0", "rho_inf", "rate"):
        with pytest.raises(AttributeError):
            setattr(rho, name, 3.0)
    with pytest.raises(ValueError):
        rho.rho0[...] = 3.0             # the arrays are read-only too
    assert float(rho(0.0)) == 2.01
