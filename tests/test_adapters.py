"""Controllers built the python-control way drop in for the law through the adapters.

Checked against the controllers' own equations written out here: u = kp (yd - x1)
plus an integral, and u = -K (x - xd) with xd = (yd, 0).
"""

import control as ct
import numpy as np
import pytest

from bmppc_control import (
    closed_loop,
    error_feedback,
    paper_plant,
    paper_reference,
    saturation,
    simulate,
    state_feedback,
)
from bmppc_control.paper.example import PAPER_X0


def test_error_feedback_is_C_of_yd_minus_x1():
    kp, ki = 3.0, 2.0
    pi = ct.append(*[ct.tf2ss(ct.tf([kp, ki], [1.0, 0.0]))] * 2)    # default names u[j] -> y[j]
    law = error_feedback(pi)
    assert law.input_labels == ["x1[0]", "x1[1]", "yd[0]", "yd[1]"]
    assert law.output_labels == ["u[0]", "u[1]"]
    # linear in the error yd - x1 only: shifting x1 and yd together changes nothing
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, u_in = rng.normal(size=law.nstates), rng.normal(size=4)
        shift = np.r_[rng.normal(size=2)] * np.ones(2)
        moved = u_in + np.r_[shift, shift]
        np.testing.assert_allclose(law.output(0.0, x, moved), law.output(0.0, x, u_in),
                                   atol=1e-12)
        np.testing.assert_allclose(law.dynamics(0.0, x, moved), law.dynamics(0.0, x, u_in),
                                   atol=1e-12)
    # C(s) = kp + ki / s: with zero state u = kp e, and du/dt = ki e for a constant e
    z = np.zeros(law.nstates)
    e = np.array([0.5, -0.25])
    u0 = law.output(0.0, z, np.r_[np.zeros(2), e])
    np.testing.assert_allclose(u0, kp * e, atol=1e-12)
    dz = law.dynamics(0.0, z, np.r_[np.zeros(2), e])
    du = law.output(0.0, z + 1e-6 * dz, np.r_[np.zeros(2), e]) - u0
    np.testing.assert_allclose(du / 1e-6, ki * e, rtol=1e-6)


def test_state_feedback_matches_its_gain():
    plant = paper_plant()
    lin = ct.linearize(plant, np.zeros(4), np.zeros(2))
    K, _, _ = ct.lqr(lin, np.diag([400.0, 400.0, 1.0, 1.0]), np.eye(2) / 25)
    ctrl, _ = ct.create_statefbk_iosystem(lin, K)
    law = state_feedback(ctrl, plant.output_labels)
    assert law.input_labels == plant.output_labels + ["yd[0]", "yd[1]"]
    rng = np.random.default_rng(2)
    for _ in range(5):
        x, yd = rng.normal(size=4), rng.normal(size=2)
        xd = np.r_[yd, 0.0, 0.0]
        np.testing.assert_allclose(law.output(0.0, [], np.r_[x, yd]), -K @ (x - xd),
                                   atol=1e-12)
    loop = closed_loop(plant, law, saturation(5.0, m=2), None, reference=paper_reference)
    resp = simulate(loop, np.linspace(0, 5, 501), PAPER_X0)
    assert resp.success and np.all(np.isfinite(resp.y))


def test_adapted_pid_runs_in_the_loop():
    c = ct.tf2ss(ct.tf([8.25, 25.27, 27.0], [0.01, 1.0, 0.0]))      # filtered PID per channel
    loop = closed_loop(paper_plant(), error_feedback(ct.append(c, c)), saturation(5.0, m=2),
                       None, reference=paper_reference)
    resp = simulate(loop, np.linspace(0, 10, 1001), PAPER_X0)
    e = resp.outputs[[resp.output_labels.index(f"e[{j}]") for j in range(2)]]
    assert resp.success and np.max(np.abs(e[:, -200:])) < 0.2


def test_adapters_refuse_mismatched_controllers():
    with pytest.raises(ValueError, match="m = 2 inputs"):
        error_feedback(ct.tf2ss(ct.tf(1, [1, 1])), m=2)
    with pytest.raises(ValueError, match="create_statefbk_iosystem controller"):
        state_feedback(ct.ss([], [], [], np.zeros((2, 4))), ["x1[0]", "x1[1]"])
    with pytest.raises(TypeError, match="controller must be a python-control system"):
        error_feedback("pid")
