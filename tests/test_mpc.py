"""The MPC baseline of bmppc_control.blocks.mpc against independent derivations."""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.linalg as sla

from bmppc_control import paper_plant, simulate_sampled
from bmppc_control.analysis.comparison import compare
from bmppc_control.blocks.mpc import mpc_controller, mpc_loop, reference_derivative
from bmppc_control.blocks.performance import ExponentialPerformance
from bmppc_control.paper.example import PAPER_X0, paper_reference

DT, N, UBAR = 0.05, 8, 5.0
Q = np.diag([1e3, 1e3, 1.0, 1.0])
R = 1e-2 * np.eye(2)


def hand_model(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Section V's plant linearized at the origin by hand, x2' = -x2 - S x1 + u with
    S = [[2, -1], [-1, 2]], and its zoh discretization from one matrix exponential."""
    S = np.array([[2.0, -1.0], [-1.0, 2.0]])
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-S, -np.eye(2)]])
    B = np.vstack([np.zeros((2, 2)), np.eye(2)])
    M = sla.expm(np.block([[A, B], [np.zeros((2, 6))]]) * dt)
    return M[:4, :4], M[:4, 4:]


def hand_problem(dt: float):
    """The augmented model z = [x, r, v], the error map and the terminal weight, by hand."""
    Ad, Bd = hand_model(dt)
    A = np.eye(8)
    A[:4, :4] = Ad
    A[4:6, 6:8] = dt * np.eye(2)
    B = np.vstack([Bd, np.zeros((4, 2))])
    C = np.hstack([np.eye(4), -np.eye(4)])            # e = x - [r; v]
    P = sla.solve_discrete_are(Ad, Bd, Q, R)
    return A, B, C.T @ Q @ C, C.T @ P @ C


def riccati_first_move(z0: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The unconstrained finite-horizon LQ solution by the backward Riccati recursion:
    its first move and the whole open-loop plan (2, N)."""
    A, B, Qa, Pa = hand_problem(dt)
    S, gains = Pa, []
    for _ in range(N):
        K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
        S = Qa + A.T @ S @ (A - B @ K)
        gains.append(K)
    gains.reverse()
    z, plan = z0.copy(), []
    for K in gains:
        u = -K @ z
        plan.append(u)
        z = A @ z + B @ u
    return plan[0], np.array(plan).T


def plan_cost(z0: np.ndarray, plan: np.ndarray, dt: float) -> float:
    """Sum_{k<N} z'Qa z + u'R u + z_N' Pa z_N by direct simulation of the hand model."""
    A, B, Qa, Pa = hand_problem(dt)
    z, cost = z0.copy(), 0.0
    for k in range(N):
        u = plan[:, k]
        cost += z @ Qa @ z + u @ R @ u
        z = A @ z + B @ u
    return float(cost + z @ Pa @ z)


@pytest.fixture(scope="module")
def ctrl():
    return mpc_controller(paper_plant(), UBAR, dt=DT, horizon=N, Q=Q, R=R)


def test_model_is_the_hand_discretization(ctrl):
    Ad, Bd = hand_model(DT)
    np.testing.assert_allclose(ctrl.Ad, Ad, atol=1e-12)
    np.testing.assert_allclose(ctrl.Bd, Bd, atol=1e-12)


def test_inactive_constraint_first_move_is_the_riccati_solution(ctrl):
    # near the reference (yd(0) = [0, 1], yd'(0) = [1, 0]): the plan stays inside |u| < 5
    z0 = np.array([0.002, 0.998, 0.99, 0.005, 0.0, 1.0, 1.0, 0.0])
    u0, plan = riccati_first_move(z0, DT)
    assert np.abs(plan).max() < UBAR - 0.5                      # the constraint is inactive
    u = ctrl.output(0.0, ctrl.x0, z0)
    # SLSQP stops at ftol = 1e-9 on a cost of O(1): the moves agree to ~1e-4 of their size
    np.testing.assert_allclose(u, u0, rtol=0, atol=1e-4 * max(1.0, np.abs(u0).max()))


def test_active_constraint_meets_the_bound_and_beats_the_clipped_plan(ctrl):
    z0 = np.concatenate([PAPER_X0, paper_reference(0.0), [1.0, 0.0]])
    u_free, plan_free = riccati_first_move(z0, DT)
    assert np.abs(u_free).max() > UBAR                          # the constraint is active
    u = ctrl.output(0.0, ctrl.x0, z0)
    plan = ctrl.plan(0.0, ctrl.x0, z0)[:, :N]
    assert np.all(np.abs(plan) <= UBAR)
    big = np.abs(u_free) > UBAR
    np.testing.assert_allclose(u[big], UBAR * np.sign(u_free[big]), atol=1e-9)
    clipped = np.clip(plan_free, -UBAR, UBAR)
    assert plan_cost(z0, plan, DT) <= plan_cost(z0, clipped, DT) * (1 + 1e-9)
    assert plan_cost(z0, plan, DT) >= plan_cost(z0, plan_free, DT)   # the free optimum is lower


def test_same_first_move_as_python_controls_mpc_block(ctrl):
    stock = ctrl.ocp.create_mpc_iosystem()
    z0 = np.array([0.3, 0.8, 0.5, -0.2, 0.0, 1.0, 1.0, 0.0])
    ours = ctrl.output(0.0, ctrl.x0, z0)
    np.testing.assert_allclose(ours, stock.output(0.0, np.zeros(stock.nstates), z0), atol=1e-4)


def test_one_solve_per_sample_and_the_same_plan_as_a_new_block(ctrl):
    """The output and the next state of one sample come from one solve, and a plan the
    block has already solved is the one a new block solves."""
    z0 = np.array([0.1, 0.9, 0.7, -0.1, 0.0, 1.0, 1.0, 0.0])
    ctrl.reset_stats()
    u = ctrl.output(0.0, ctrl.x0, z0)
    xnext = ctrl.dynamics(0.0, ctrl.x0, z0)
    assert ctrl.stats["solves"] == 1 and ctrl.stats["failures"] == 0
    assert ctrl.stats["solve_time"] > 0
    np.testing.assert_array_equal(xnext.reshape(2, -1)[:, 0], u)
    fresh = mpc_controller(paper_plant(), UBAR, dt=DT, horizon=N, Q=Q, R=R)
    np.testing.assert_array_equal(fresh.output(0.0, fresh.x0, z0), u)
    ctrl.output(DT, xnext, z0)                        # the next sample: a new solve
    assert ctrl.stats["solves"] == 2
    ctrl.reset_stats()
    assert ctrl.stats == {"solves": 0, "failures": 0, "solve_time": 0.0}


def test_a_deep_copy_counts_its_own_solves_and_a_shallow_one_the_blocks(ctrl):
    """A deep copy (python-control's ``copy()`` makes one) is an independent block with
    the same configuration; a shallow copy evaluates the block's own callbacks, and its
    statistics are the block's."""
    import copy

    z0 = np.array([0.1, 0.9, 0.7, -0.1, 0.0, 1.0, 1.0, 0.0])
    ctrl.reset_stats()
    twin = ctrl.copy(name="twin")
    assert twin.stats["solves"] == 0 and twin.horizon == ctrl.horizon
    np.testing.assert_array_equal(twin.output(0.0, twin.x0, z0), ctrl.output(0.0, ctrl.x0, z0))
    assert twin.stats["solves"] == 1 and ctrl.stats["solves"] == 1
    shallow = copy.copy(ctrl)
    shallow.output(DT, twin.x0, z0)
    assert shallow.stats["solves"] == ctrl.stats["solves"] == 2


def test_trajectory_constraint_form_agrees(ctrl):
    other = mpc_controller(paper_plant(), UBAR, dt=DT, horizon=N, Q=Q, R=R,
                           constraint="trajectory")
    z0 = np.concatenate([PAPER_X0, paper_reference(0.0), [1.0, 0.0]])
    np.testing.assert_allclose(other.output(0.0, other.x0, z0), ctrl.output(0.0, ctrl.x0, z0),
                               atol=1e-3)


def test_signal_names(ctrl):
    assert ctrl.dt == DT
    assert ctrl.input_labels == ["x1[0]", "x1[1]", "x2[0]", "x2[1]", "yd[0]", "yd[1]",
                                 "yd_d1[0]", "yd_d1[1]"]
    assert ctrl.output_labels == ["u[0]", "u[1]"]
    assert ctrl.nstates == 2 * (N + 1) and ctrl.state_labels[0] == "mpc.plan0[0]"
    f = reference_derivative(2, DT)
    assert f.input_labels == ["yd[0]", "yd[1]"] and f.output_labels == ["yd_d1[0]", "yd_d1[1]"]
    assert list(f.params) == ["yd_filter.tau"]


def test_reference_derivative_on_a_ramp():
    dt, tau, slope = 0.1, 0.2, 3.0
    f = reference_derivative(1, dt, tau)
    x, outs = np.zeros(3), []
    for k in range(60):
        yd = [slope * k * dt]
        outs.append(f.output(k * dt, x, yd)[0])
        x = f.dynamics(k * dt, x, yd)
    assert outs[0] == 0.0                                   # no previous sample
    a = tau / (tau + dt)                                    # v_k = slope (1 - a^k)
    np.testing.assert_allclose(outs[1:], slope * (1 - a ** np.arange(1, 60)), rtol=1e-12)


@pytest.mark.parametrize("kwargs, exc, words", [
    ({"Q": np.eye(3)}, ValueError, "Q must have shape (4, 4)"),
    ({"R": -np.eye(2)}, ValueError, "R must be positive definite"),
    ({"Q": -np.eye(4)}, ValueError, "Q must be positive semidefinite"),
    ({"horizon": 0}, ValueError, "horizon must be >= 1"),
    ({"horizon": 2.5}, TypeError, "horizon must be an integer"),
    ({"dt": -0.1}, ValueError, "dt must be a finite sample period"),
    ({"ubar": 0.0}, ValueError, "ubar must be > 0"),
    ({"ubar": [5.0, 5.0, 5.0]}, ValueError, "ubar must be a scalar or have shape (2,)"),
    ({"constraint": "soft"}, ValueError, "constraint must be one of"),
    ({"P": np.eye(2)}, ValueError, "P must have shape (4, 4)"),
    ({"Q": np.full((4, 4), np.nan)}, ValueError, "Q must be finite"),
])
def test_bad_input(kwargs, exc, words):
    args = {"ubar": UBAR, "dt": DT, "horizon": N, "Q": Q, "R": R, **kwargs}
    ubar = args.pop("ubar")
    with pytest.raises(exc, match=re.escape(words)):
        mpc_controller(paper_plant(), ubar, **args)


def test_bad_plant():
    with pytest.raises(TypeError, match="plant must be a control.NonlinearIOSystem"):
        mpc_controller(np.eye(4), UBAR, dt=DT, horizon=N, Q=Q, R=R)
    with pytest.raises(ValueError, match="tau must be >= 0"):
        reference_derivative(2, DT, -1.0)


def test_short_closed_loop_run():
    loop = mpc_loop(paper_plant(), paper_reference, ubar=UBAR, dt=0.1, horizon=5, Q=Q, R=R)
    resp = simulate_sampled(loop, np.linspace(0, 1.5, 16), PAPER_X0)
    assert resp.success
    labels = list(resp.output_labels)
    for s in ["usat[0]", "u[0]", "yd_d1[0]", "e[0]", "e[1]"]:
        assert s in labels
    y = resp.outputs
    assert np.all(np.isfinite(y))
    u = y[[labels.index("u[0]"), labels.index("u[1]")]]
    assert np.all(np.abs(u) <= UBAR)
    e = y[[labels.index("e[0]"), labels.index("e[1]")]]
    # the first 0.3 s are at the bound; the error then falls well inside rho_1
    assert np.all(np.abs(e) < 2.0 * np.exp(-resp.time) + 0.01)
    assert loop.controller.mpc.stats["failures"] == 0
    assert loop.controller.mpc.stats["solves"] == 15
    table = compare({"mpc": resp}, nominal_rho=ExponentialPerformance(2.01, 0.01, 1.0),
                    measure_cost=False)
    assert table["mpc"]["nominal funnel held"] is True


def test_a_reference_block_is_refused_for_the_function_it_holds():
    """A reference block is callable, but called with t it evaluates its output at the
    input t (yd(0) at every t): mpc_loop asks for the function, as every builder does."""
    from bmppc_control import reference_signal

    with pytest.raises(TypeError, match=r"Pass the function itself \(a reference_signal "):
        mpc_loop(paper_plant(), reference_signal(paper_reference, 2), ubar=5.0, dt=0.05,
                 horizon=10, Q=np.eye(4), R=np.eye(2))
