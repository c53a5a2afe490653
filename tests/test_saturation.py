"""The saturation block (2) against a hand clip."""


import numpy as np
import pytest

from bmppc_control import (
    saturation,
)


def test_saturation_block():
    sat = saturation([1.0, 2.0, 3.0])
    assert sat.input_labels == ["u[0]", "u[1]", "u[2]"]
    assert sat.output_labels == ["usat[0]", "usat[1]", "usat[2]"]
    assert sat.output(0.0, [], [5.0, -5.0, 0.5]).tolist() == [1.0, -2.0, 0.5]
    assert sat.params == {"sat.ubar": pytest.approx(np.array([1.0, 2.0, 3.0]))}
