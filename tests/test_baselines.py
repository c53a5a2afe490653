"""Baselines on Section V, each against an independent hand-written right-hand side."""

import math
import warnings

import numpy as np
import pytest
from independent import (
    linear_rhs,
    lqr2dof_rhs,
    pid_error_rhs,
    pid_rhs,
    refmod_rhs,
    refmod_xi,
    solve_paper,
)
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are

from bmppc_control import FunnelExitWarning, paper_example, simulate
from bmppc_control.paper.example import CONTROLLERS, DERIVATIVE_TAU, TUNED

T = np.linspace(0.0, 20.0, 2001)
T_STAR = math.log(2.0 / (0.02 * 0.01))
X0 = [-1.0, 1.6, 0.0, 0.0]


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name in CONTROLLERS:
        if name == "mpc":                         # a sampled loop: tests/test_mpc.py
            continue
        sc = paper_example(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FunnelExitWarning)
            out[name] = (sc, simulate(sc.closed_loop, T, sc.X0))
    return out


def test_all_five_run_and_only_standard_ppc_exits(runs):
    for name, (_, resp) in runs.items():
        assert resp.success == (name != "standard_ppc"), name
    sc, resp = runs["standard_ppc"]
    with pytest.warns(FunnelExitWarning, match="step i=2, channel j=1"):
        simulate(sc.closed_loop, T, sc.X0)
    ref = solve_paper(T, modified=False)
    assert resp.funnel_exit.time == pytest.approx(ref.t_events[0][0], abs=1e-5)
    assert resp.funnel_exit.time == pytest.approx(0.33, abs=0.01)


def test_refmod_matches_independent_and_holds_its_funnel(runs):
    sol = solve_ivp(refmod_rhs, (0, 20), [*X0, 0, 0, 0, 0], method="Radau", t_eval=T,
                    rtol=1e-10, atol=1e-12)
    assert sol.success
    xi = np.array([refmod_xi(t, z) for t, z in zip(sol.t, sol.y.T, strict=True)])
    # the modified constraint (74) and the step-2 funnel hold for 20 s
    assert np.max(np.abs(xi)) < 1
    e = sol.y[0:2] - np.array([np.sin(T), np.cos(T)])
    ss = T >= T_STAR
    assert np.max(np.abs(e[:, ss])) < 0.01
    sc, resp = runs["refmod_ppc"]
    assert resp.x.shape == sol.y.shape
    assert np.max(np.abs(resp.x - sol.y)) < 1e-4
    # two filter states per channel: 2m = 4 controller states vs BM-PPC's 1
    assert sc.sigma.nstates == 4 and runs["bmppc"][0].sigma.nstates == 1


def test_bmppc_band_tighter_than_refmod(runs):
    """The paper's claim: BM-PPC's steady-state band < 0.005 vs about 0.01."""
    from bmppc_control import constraint_report

    bm = constraint_report(runs["bmppc"][1], runs["bmppc"][0].law, runs["bmppc"][0].sigma)
    rm = constraint_report(runs["refmod_ppc"][1], runs["refmod_ppc"][0].law)
    assert np.all(bm.steady_bound < 0.005)
    assert np.all(rm.steady_bound > 0.01) and np.all(rm.steady_bound < 0.011)
    assert rm.held and bm.held


A_LIN = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-2, 1, -1, 0], [1, -2, 0, -1]], dtype=float)
B_LIN = np.vstack([np.zeros((2, 2)), np.eye(2)])
R_LIN = np.eye(2) / 25.0                    # Bryson: 1/5^2


def _bryson(p):
    return np.diag([1 / p["x1_max"] ** 2] * 2 + [1 / p.get("x2_max", 1.0) ** 2] * 2)


def _rest(n_filters):
    """X0 with every hand-written filter at rest on yd(0) = (0, 1)."""
    return [*X0, 0.0, 1.0] + [0.0, 0.0] * (n_filters - 1)


def test_lqr_gain_and_trajectory_against_riccati_by_hand(runs):
    p = TUNED["lqr"]
    P = solve_continuous_are(A_LIN, B_LIN, _bryson(p), R_LIN)
    K = np.linalg.solve(R_LIN, B_LIN.T @ P)
    sc, resp = runs["lqr"]
    np.testing.assert_allclose(sc.law.K, K, rtol=1e-6, atol=1e-9 * np.abs(K).max())
    sol = solve_ivp(lqr2dof_rhs(K, DERIVATIVE_TAU), (0, 20), _rest(2), method="Radau",
                    t_eval=T, rtol=1e-10, atol=1e-12)
    assert sol.success and resp.x.shape == sol.y.shape
    assert np.max(np.abs(resp.x - sol.y)) < 1e-4
    # the one-degree-of-freedom form keeps its unit DC gain from yd to x1
    from bmppc_control import lqr_controller, paper_plant
    dc = lqr_controller(paper_plant(), _bryson(p), R_LIN, feedforward="dc")
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    np.testing.assert_allclose(-C @ np.linalg.solve(A_LIN - B_LIN @ K, B_LIN) @ dc.N,
                               np.eye(2), atol=1e-9)
    resp_dc = simulate(_loop_with(dc), T, X0)
    sol = solve_ivp(linear_rhs(K, dc.N), (0, 20), X0, method="Radau", t_eval=T,
                    rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(resp_dc.x - sol.y)) < 1e-4


def _loop_with(law, blocks=()):
    from bmppc_control import closed_loop, paper_plant, saturation
    from bmppc_control.paper.example import paper_reference
    return closed_loop(paper_plant(), law, saturation(5.0, m=2), None,
                       reference=paper_reference, blocks=blocks)


def test_lqi_gain_and_trajectory_against_augmented_riccati_by_hand(runs):
    p = TUNED["lqi"]
    Aa = np.block([[A_LIN, np.zeros((4, 2))], [np.eye(2, 4), np.zeros((2, 2))]])
    Ba = np.vstack([B_LIN, np.zeros((2, 2))])
    Qa = np.diag([1 / p["x1_max"] ** 2] * 2 + [1.0] * 2 + [1 / p["z_max"] ** 2] * 2)
    Ka = np.linalg.solve(R_LIN, Ba.T @ solve_continuous_are(Aa, Ba, Qa, R_LIN))
    K, Ki = Ka[:, :4], Ka[:, 4:]
    sc, resp = runs["lqi"]
    # zeros of the decoupled weights come out as +-1e-10 of 5000 from either Riccati solver
    np.testing.assert_allclose(sc.law.K, K, rtol=1e-6, atol=1e-9 * np.abs(K).max())
    np.testing.assert_allclose(sc.law.Ki, Ki, rtol=1e-6, atol=1e-9 * np.abs(Ki).max())
    # the default tracking time is the slowest closed-loop pole's time constant
    poles = np.linalg.eigvals(Aa - Ba @ Ka)
    assert sc.law.tt == pytest.approx(1 / np.min(np.abs(poles.real)), rel=1e-9)
    sol = solve_ivp(lqr2dof_rhs(K, DERIVATIVE_TAU, Ki, sc.law.tt), (0, 20), [*_rest(2), 0, 0],
                    method="Radau", t_eval=T, rtol=1e-10, atol=1e-12)
    assert sol.success and np.max(np.abs(resp.x - sol.y)) < 1e-4


def test_pid_matches_independent(runs):
    w = TUNED["pid"]["omega"]
    kp, ki, kd = 3 * w**2 - 2, w**3, 3 * w - 1
    tt = TUNED["pid"]["tt_scale"] * math.sqrt((kp / ki) * (kd / kp))
    sol = solve_ivp(pid_error_rhs(kp, ki, kd, tt, DERIVATIVE_TAU), (0, 20), [*_rest(1), 0, 0],
                    method="Radau", t_eval=T, rtol=1e-10, atol=1e-12)
    sc, resp = runs["pid"]
    assert sc.law.nstates == 2 and sc.law.input_labels[4:6] == ["yd[0]", "yd[1]"]
    # the integral states reach ~1e3 (ki = omega^3 ~ 3e4, a stiff loop): each state's
    # error against its own size over the run, the scale simulate's rtol = 1e-6 works at
    scale = 1 + np.max(np.abs(sol.y), axis=1, keepdims=True)
    assert np.max(np.abs(resp.x - sol.y) / scale) < 1e-5
    # the linearization x'' + x' + 2x = u under this PID has a triple pole at -omega
    char = np.poly1d([1, 1 + kd, 2 + kp, ki])
    np.testing.assert_allclose(np.sort(char.r.real), [-w] * 3, rtol=1e-3)
    # the derivative on the measurement (no yd') against its own hand-written loop
    from bmppc_control import pid_controller
    meas = pid_controller(25.0, 27.0, 8.0, m=2)
    resp = simulate(_loop_with(meas), T, X0)
    sol = solve_ivp(pid_rhs(25.0, 27.0, 8.0, math.sqrt(8.0 / 27.0)), (0, 20), [*X0, 0, 0],
                    method="Radau", t_eval=T, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(resp.x - sol.y)) < 1e-4


def test_baselines_drop_into_interconnect_by_name():
    """Each baseline law plugs into control.interconnect in place of the BM-PPC law."""
    import control as ct

    from bmppc_control import paper_plant, reference_signal, saturation
    from bmppc_control.paper.example import paper_reference

    for name in ("lqr", "lqi", "pid"):
        sc = paper_example(name)
        loop = ct.interconnect([paper_plant(), saturation(5.0, m=2), sc.law, *sc.blocks,
                                reference_signal(paper_reference, 2)], inplist=[],
                               outlist=["x1[0]", "x1[1]"])
        resp = simulate(loop, np.linspace(0, 2, 21), sc.X0)
        assert resp.success and resp.x.shape[1] == 21


@pytest.mark.parametrize("name", ["lqr", "lqi"])
def test_lqr_and_lqi_blocks_declare_their_design(name):
    """The LQR and LQI blocks are StateSpace subclasses whose gains are declared
    attributes, not attributes patched onto a StateSpace: an instance holds what a
    StateSpace holds and its class's declared names, the gains are the block's matrices
    and read-only, and the compiled path takes the block as it takes any LTI block."""
    import control as ct

    from bmppc_control.blocks.linear import LQIController, LQRController
    from bmppc_control.simulation.compiled import _kernels

    cls = LQRController if name == "lqr" else LQIController
    sc = paper_example(name)
    law = sc.law
    assert type(law) is cls and isinstance(law, ct.StateSpace)
    extra = set(vars(law)) - set(vars(ct.StateSpace(law)))
    assert extra == set(cls.__annotations__)
    nx = 4
    if name == "lqr":
        np.testing.assert_array_equal(law.D, np.hstack([-law.K, law.N]))
    else:
        np.testing.assert_array_equal(law.C, -law.Ki)
        np.testing.assert_array_equal(law.D[:, :nx + law.N.shape[1]], np.hstack([-law.K, law.N]))
        assert isinstance(law.tt, float)
    with pytest.raises(ValueError, match="read-only"):
        law.K[0, 0] = 0.0
    # the compiled path's LTI form (tests/test_compiled_block_kinds.py runs it)
    assert _kernels.emit.dispatch(cls) is _kernels.emit.dispatch(ct.StateSpace)
