"""The barrier mappings T against their closed forms; the guard's continuation."""

import math

import numpy as np
import pytest

from bmppc_control import (
    get_mapping,
)
from bmppc_control.blocks.mappings import DEFAULT_EDGE


@pytest.mark.parametrize("s", [-0.99, -0.5, 0.0, 0.3, 0.9, 0.999999])
def test_mappings_match_closed_forms(s):
    log, tan = get_mapping("log"), get_mapping("tan")
    assert float(log(s)) == pytest.approx(math.log((1 + s) / (1 - s)), rel=1e-12, abs=1e-15)
    assert float(tan(s)) == pytest.approx(math.tan(math.pi * s / 2), rel=1e-9, abs=1e-15)
    h = 1e-4 * (1 - abs(s))
    for T in (log, tan):
        num = (float(T(s + h)) - float(T(s - h))) / (2 * h)
        assert float(T.derivative(np.float64(s))) == pytest.approx(num, rel=1e-5)


@pytest.mark.parametrize("name", ["log", "tan"])
def test_guarded_mapping_is_finite_odd_increasing_and_continuous(name):
    T = get_mapping(name)
    s = np.concatenate([np.linspace(-3, 3, 2001), [-1.0, 1.0, 1 - DEFAULT_EDGE, 1e300]])
    v = T(s)
    assert np.all(np.isfinite(v))
    order = np.argsort(s)
    assert np.all(np.diff(v[order]) >= 0)
    np.testing.assert_allclose(T(-s), -v)
    edge = 1 - DEFAULT_EDGE
    inner = float(T.value(np.float64(edge)))
    assert float(T(edge)) == inner
    # beyond the edge the guard holds T(1 - edge): bounded, so a solver can take the step
    # that crosses a boundary and the driver locates the crossing on xi
    for beyond in (edge + 1e-16, 1.0, 1.5, 1e300):
        assert float(T(beyond)) == inner and float(T(-beyond)) == -inner
        assert float(T.guarded_derivative(beyond)) == 0.0
    assert float(T.guarded_derivative(0.5)) == float(T.derivative(np.float64(0.5)))
