"""feasible_rho0 by hand: rho_0 from the initial errors and |xi(0)| <= xi0."""

import math

import numpy as np

from bmppc_control import (
    feasible_rho0,
)


def test_feasible_rho0_by_hand():
    x0, yd0 = [-1.0, 1.6, 0.0, 0.0], [0.0, 1.0]
    rho0 = feasible_rho0(x0, yd0, k=1.0, rho_inf=0.01, xi0=0.5)
    # step 1: |x1 - yd| / 0.5
    np.testing.assert_allclose(rho0[0], [2.0, 1.2])
    # step 2: alpha1 = -ln((1 + xi1)/(1 - xi1)) with xi1 = d1 / rho0_1 = (-0.5, 0.5)
    a1 = -math.log(0.5 / 1.5), -math.log(1.5 / 0.5)
    np.testing.assert_allclose(rho0[1], [abs(0 - a1[0]) / 0.5, abs(0 - a1[1]) / 0.5])
    # a state on the reference gets the floor 1.01 rho_inf
    np.testing.assert_allclose(feasible_rho0([0.0], [0.0], 1.0, 0.2), [[0.202]])
