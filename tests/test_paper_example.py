"""Section V reproduced by running, checked against an independent right-hand side."""

import math

import numpy as np
import pytest
from independent import paper_signals, solve_paper

from bmppc_control import constraint_report, paper_example, simulate, theorem2_bounds

T = np.linspace(0.0, 20.0, 2001)
T_STAR = math.log(2.0 / (0.02 * 0.01))  # 2 e^{-t} = 0.02 * 0.01 (Remark 2's 2 % band)


@pytest.fixture(scope="module")
def reference():
    sol = solve_paper(T)
    assert sol.status == 0 and sol.t[-1] == 20.0
    sig = np.array([[paper_signals(t, z) for t, z in zip(sol.t, sol.y.T, strict=True)]])[0]
    return sol, sig


@pytest.fixture(scope="module")
def run():
    sc = paper_example()
    return sc, simulate(sc.closed_loop, T, sc.X0)


def test_independent_reference_reproduces_section_v_claims(reference):
    sol, sig = reference
    e, funnel, xi1, xi2, u = (sig[:, :, q] for q in range(5))
    # the modified constraints (PC) hold on [0, 20] with a positive margin
    assert np.min(funnel - np.abs(e)) > 1e-3
    assert np.max(np.abs(xi1)) < 1 and np.max(np.abs(xi2)) < 1
    ss = sol.t >= T_STAR
    eta_sigma = (0.8 / 4.1) * sol.y[4]
    # eta_{1,j} sigma lies in about [-0.007, -0.005] in the steady-state phase
    assert -0.0075 < eta_sigma[ss].min() < eta_sigma[ss].max() < -0.005
    # the modified steady-state bound rho_1 + eta_1 sigma stays below 0.005
    assert funnel[ss].max() < 0.005
    assert np.abs(e[ss]).max() < 0.005
    # all signals bounded
    assert np.abs(sol.y).max() < 5 and np.abs(u).max() < 20


def test_package_matches_independent_trajectory(reference, run):
    sol, _ = reference
    _, resp = run
    assert resp.success and resp.funnel_exit is None
    assert resp.t.shape == sol.t.shape
    assert np.max(np.abs(resp.x - sol.y)) < 1e-4


def test_constraint_report_matches_independent_figures(reference, run):
    sol, sig = reference
    sc, resp = run
    rep = constraint_report(resp, sc.law, sc.sigma)
    e, funnel = sig[:, :, 0].T, sig[:, :, 1].T
    assert rep.held
    np.testing.assert_allclose(rep.margin, np.min(funnel - np.abs(e), axis=1), atol=1e-4)
    np.testing.assert_allclose(rep.max_abs_xi[0], np.abs(sig[:, :, 2]).max(axis=0), atol=1e-3)
    np.testing.assert_allclose(rep.max_abs_xi[1], np.abs(sig[:, :, 3]).max(axis=0), atol=1e-3)
    np.testing.assert_allclose(rep.t_star, [T_STAR, T_STAR], rtol=1e-12)
    ss = sol.t >= T_STAR
    eta_sigma = (0.8 / 4.1) * sol.y[4][ss]
    np.testing.assert_allclose(rep.steady_eta_sigma,
                               [[eta_sigma.min(), eta_sigma.max()]] * 2, atol=1e-5)
    np.testing.assert_allclose(rep.steady_bound, funnel[:, ss].max(axis=1), atol=1e-5)
    np.testing.assert_allclose(rep.steady_max_abs_e, np.abs(e[:, ss]).max(axis=1), atol=1e-4)
    assert rep.theorem2_held is True


def test_theorem2_bounds_against_hand_formula(reference, run):
    sol, sig = reference
    sc, resp = run
    b = theorem2_bounds(sc.law, sc.sigma, resp)
    np.testing.assert_allclose(b.lower, [-0.8 * 0.02 * 20 / (4.1 * 10)] * 2, rtol=1e-12)
    u = sig[:, :, 4]
    du = np.abs(np.clip(u, -5, 5) - u).sum(axis=1)
    upper = 0.8 / 10 * np.maximum.accumulate(du)
    np.testing.assert_allclose(b.upper[0], upper, atol=2e-3)
    eta_sigma = (0.8 / 4.1) * sol.y[4]
    assert np.all(eta_sigma >= b.lower[0]) and np.all(eta_sigma <= upper + 1e-9)
