"""Baselines on Section V, each against an independent hand-written right-hand side."""

import math
import warnings

import numpy as np
import pytest
from independent import linear_rhs, pid_rhs, refmod_rhs, refmod_xi, solve_paper
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are

from bmppc_control import FunnelExitWarning, paper_example, simulate
from bmppc_control.paper.example import CONTROLLERS

T = np.linspace(0.0, 20.0, 2001)
T_STAR = math.log(2.0 / (0.02 * 0.01))
X0 = [-1.0, 1.6, 0.0, 0.0]


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name in CONTROLLERS:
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


def test_lqr_gain_and_trajectory_against_riccati_by_hand(runs):
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-2, 1, -1, 0], [1, -2, 0, -1]], dtype=float)
    B = np.vstack([np.zeros((2, 2)), np.eye(2)])
    Q = np.diag([400.0, 400.0, 1.0, 1.0])  # Bryson: 1/0.05^2, 1/1^2
    R = np.eye(2) / 25.0                    # Bryson: 1/5^2
    P = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    sc, resp = runs["lqr"]
    np.testing.assert_allclose(sc.law.K, K, rtol=1e-6)
    # unit DC gain from yd to x1 on the linearization
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    np.testing.assert_allclose(-C @ np.linalg.solve(A - B @ K, B) @ sc.law.N, np.eye(2),
                               atol=1e-9)
    sol = solve_ivp(linear_rhs(K, sc.law.N), (0, 20), X0, method="Radau", t_eval=T,
                    rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(resp.x - sol.y)) < 1e-4


def test_pid_matches_independent(runs):
    kp, ki, kd = 25.0, 27.0, 8.0
    tt = math.sqrt((kp / ki) * (kd / kp))
    sol = solve_ivp(pid_rhs(kp, ki, kd, tt), (0, 20), [*X0, 0, 0], method="Radau", t_eval=T,
                    rtol=1e-10, atol=1e-12)
    sc, resp = runs["pid"]
    assert sc.law.nstates == 2
    assert np.max(np.abs(resp.x - sol.y)) < 1e-4
    # the linearization x'' + x' + 2x = u under this PID has a triple pole at -3
    char = np.poly1d([1, 1 + kd, 2 + kp, ki])
    np.testing.assert_allclose(np.sort(char.r.real), [-3, -3, -3], atol=1e-4)


def test_baselines_drop_into_interconnect_by_name():
    """Each baseline law plugs into control.interconnect in place of the BM-PPC law."""
    import control as ct

    from bmppc_control import paper_plant, reference_signal, saturation
    from bmppc_control.paper.example import paper_reference

    for name in ("lqr", "pid"):
        law = paper_example(name).law
        loop = ct.interconnect([paper_plant(), saturation(5.0, m=2), law,
                                reference_signal(paper_reference, 2)], inplist=[],
                               outlist=["x1[0]", "x1[1]"])
        resp = simulate(loop, np.linspace(0, 2, 21), X0)
        assert resp.success and resp.x.shape[1] == 21
