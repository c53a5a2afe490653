"""The strict-feedback plant (1) with coupled, state-dependent g, written out by hand."""


import numpy as np

from bmppc_control import (
    strict_feedback_plant,
)


def test_plant_dynamics_with_coupled_state_dependent_g():
    m = 2
    f = [lambda t, x: np.array([x[0] * x[1], t]), lambda t, x: np.array([-x[2], np.sin(x[3])]),
         lambda t, x: np.array([x[5] ** 2, x[0] - x[4]])]
    g = [lambda t, x: np.array([[1.0, x[0]], [x[1], 2.0]]),
         lambda t, x: np.array([[np.cos(t), 1.0], [x[2], 3.0]]),
         lambda t, x: np.array([[2.0, x[5]], [0.5, 1.0 + x[4] ** 2]])]
    plant = strict_feedback_plant(f, g, m)
    assert plant.state_labels == ["x1[0]", "x1[1]", "x2[0]", "x2[1]", "x3[0]", "x3[1]"]
    assert plant.input_labels == ["usat[0]", "usat[1]"]
    x = np.array([0.3, -0.7, 1.1, 0.4, -0.2, 0.9])
    u = np.array([0.5, -1.5])
    t = 0.8
    x11, x12, x21, x22, x31, x32 = x
    want = [
        x11 * x12 + 1.0 * x21 + x11 * x22, t + x12 * x21 + 2.0 * x22,
        -x21 + np.cos(t) * x31 + 1.0 * x32, np.sin(x22) + x21 * x31 + 3.0 * x32,
        x32**2 + 2.0 * u[0] + x32 * u[1], x11 - x31 + 0.5 * u[0] + (1 + x31**2) * u[1],
    ]
    np.testing.assert_allclose(plant.dynamics(t, x, u), want, rtol=1e-14)
    np.testing.assert_allclose(plant.output(t, x, u), x)
