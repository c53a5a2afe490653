"""Robustness of every controller (issue 26): the lag block, the bisection, the margins,
and one noise limit on the paper example, each against an independent derivation."""

import control as ct
import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.analysis.robustness import (
    Axis,
    Threshold,
    log_bisect,
    loop_margins,
    robustness,
    spread_corners,
)
from bmppc_control.analysis.specification import Specification, true_error
from bmppc_control.blocks.faults import actuator_lag, sensor_noise
from bmppc_control.paper.example import PAPER_SPEC, paper_plant, paper_reference

SHORT = Specification(PAPER_SPEC.rho, band=0.01, T=1.0)


def signal(resp, name):
    return np.asarray(resp.outputs)[list(resp.output_labels).index(name)]


# --- the actuator lag block ----------------------------------------------------------------

def test_actuator_lag_step_response_is_the_analytic_one():
    tau = np.array([0.02, 0.05])
    lag = actuator_lag(tau, 2)
    t = np.linspace(0.0, 0.3, 301)
    # ct.step_response: matrix exponential of the LTI block, exact to rounding
    step = ct.step_response(lag, t)
    for j in range(2):
        expect = 1.0 - np.exp(-t / tau[j])
        np.testing.assert_allclose(step.outputs[j, j], expect, atol=1e-10)
        np.testing.assert_allclose(step.outputs[1 - j, j], 0.0, atol=1e-14)  # decoupled
    # through an ODE solver as a nonlinear simulation would see it (its tolerance)
    resp = ct.input_output_response(lag, t, np.ones((2, t.size)),
                                    solve_ivp_kwargs={"rtol": 1e-8, "atol": 1e-10})
    np.testing.assert_allclose(resp.outputs, 1.0 - np.exp(-t / tau[:, None]), atol=1e-6)


def test_actuator_lag_in_the_loop_is_the_first_order_filter_of_usat():
    sc = bm.paper_example("lqr")
    tau = 0.05
    loop = bm.closed_loop(paper_plant(input="ua"), sc.law, sc.saturation, None,
                          reference=paper_reference, blocks=[*sc.blocks, actuator_lag(tau, 2)])
    t = np.linspace(0.0, 2.0, 4001)
    x0 = bm.blocks.linear.loop_initial_state(loop, paper_reference(0.0), sc.X0[:4])
    resp = bm.simulate(loop, t, x0, compiled=False, rtol=1e-9, atol=1e-11)
    # exact first-order-hold solution of tau ua' = usat - ua on the recorded usat
    h = t[1] - t[0]
    a = np.exp(-h / tau)
    b1 = 1 - tau / h * (1 - a)                       # weight of usat at the step's end
    for j in range(2):
        usat, ua = signal(resp, f"usat[{j}]"), signal(resp, f"ua[{j}]")
        rec = np.zeros_like(ua)
        for k in range(t.size - 1):
            rec[k + 1] = a * rec[k] + (1 - a - b1) * usat[k] + b1 * usat[k + 1]
        # error of the hold: O(h^2 |usat''|) per unit time, |usat| <= 5 with kinks
        np.testing.assert_allclose(ua, rec, atol=5e-3)
        assert np.max(np.abs(ua - usat)) > 0.1        # the lag is really there


def test_actuator_lag_rejects_bad_input():
    with pytest.raises(ValueError, match="tau must be > 0"):
        actuator_lag(0.0, 2)
    with pytest.raises(ValueError, match="one time constant per channel"):
        actuator_lag([0.1, 0.2, 0.3], 2)
    with pytest.raises(TypeError, match="not a function of t"):
        actuator_lag(lambda t: 0.1, 2)


# --- the bisection --------------------------------------------------------------------------

@pytest.mark.parametrize("v0", [2e-9, 3.7e-6, 0.0123, 0.49])
def test_log_bisect_finds_a_known_threshold_to_its_resolution(v0):
    calls = []

    def passes(v):
        calls.append(v)
        return v <= v0

    th = log_bisect(passes, 1e-9, 0.5, 9)
    assert len(calls) == 9                                         # the stated budget
    assert th.resolution == pytest.approx((0.5 / 1e-9) ** (2.0**-9))
    lo = th.survived if th.survived is not None else 1e-9         # the assumed ends
    hi = th.breaks if th.breaks is not None else 0.5
    assert lo <= v0 < hi
    assert hi / lo <= th.resolution * (1 + 1e-9)


def test_log_bisect_says_when_it_never_passed_or_never_failed():
    low = log_bisect(lambda v: False, 1e-3, 1.0, 4)
    assert low.survived is None and low.cell().startswith("<")
    high = log_bisect(lambda v: (True, ""), 1e-3, 1.0, 4)
    assert high.breaks is None and high.cell().startswith(">=")
    why = log_bisect(lambda v: (v < 0.1, "exit"), 1e-3, 1.0, 4)
    assert why.why == "exit"
    with pytest.raises(ValueError, match="0 < lo < hi"):
        log_bisect(lambda v: True, 1.0, 0.5, 3)
    with pytest.raises(ValueError, match="runs must be"):
        log_bisect(lambda v: True, 0.1, 0.5, 0)


def test_spread_corners_are_distinct_sign_vectors_with_both_extremes():
    c = spread_corners(5, 8)
    assert c.shape == (8, 5) and len({tuple(r) for r in c}) == 8
    assert (c[0] == -1).all() and (c[1] == 1).all()


# --- margins --------------------------------------------------------------------------------

def hand_loop_margins(K, mg):
    """Check `mg` against loops built here from the plant's linearization and u = -K x."""
    lin = ct.linearize(paper_plant(), np.zeros(4), np.zeros(2))
    for k in range(2):
        o = 1 - k
        # channel k broken at the plant input, channel o closed: u_o = -K_o x
        L = ct.ss(lin.A - lin.B[:, [o]] @ K[[o], :], lin.B[:, [k]], K[[k], :], 0.0)
        gm, pm, wcg, wcp = ct.margin(L)
        ch = mg.per_channel[k]
        assert ch["pm"] == pytest.approx(pm, rel=1e-6)
        assert ch["wgc"] == pytest.approx(wcp, rel=1e-6)
        assert ch["delay"] == pytest.approx(np.deg2rad(pm) / wcp, rel=1e-6)
        assert np.isinf(gm) == np.isinf(ch["gm"])
        # the crossover by definition, without the margin routine: |L(j w)| = 1 there
        Ljw = complex(np.squeeze(L(1j * ch["wgc"])))
        assert abs(Ljw) == pytest.approx(1.0, rel=1e-6)
        assert 180 + np.degrees(np.angle(Ljw)) == pytest.approx(ch["pm"], abs=1e-4)


def test_lqr_margins_match_a_loop_built_by_hand():
    sc = bm.paper_example("lqr")
    mg, why = loop_margins(sc)
    assert why == ""
    hand_loop_margins(sc.law.K, mg)
    assert mg.phase >= 60.0      # an LQR loop's guaranteed phase margin


def test_margins_of_a_two_dof_scenario_leave_the_reference_filter_out():
    """A user's Scenario with a yd-derivative filter among its blocks: the filter reads
    only yd, so the loop at the plant input is u = -K x's."""
    from bmppc_control.paper.example import Scenario

    plant, sat = paper_plant(), bm.saturation(5.0, m=2)
    lin = ct.linearize(plant, np.zeros(4), np.zeros(2))
    K, _, _ = ct.lqr(lin.A, lin.B, np.diag([1e4, 1e4, 1.0, 1.0]), np.eye(2) / 25)
    tf = 0.01
    filt = ct.ss(-np.eye(2) / tf, np.eye(2) / tf, -np.eye(2) / tf, np.eye(2) / tf,
                 inputs=["yd[0]", "yd[1]"], outputs=["vd[0]", "vd[1]"], name="ydfilter")
    law = ct.ss([], [], [], np.hstack([-K, K[:, :2], K[:, 2:]]),
                inputs=list(plant.state_labels) + ["yd[0]", "yd[1]", "vd[0]", "vd[1]"],
                outputs=["u[0]", "u[1]"], name="lqr2")
    loop = bm.closed_loop(plant, law, sat, None, reference=paper_reference, blocks=[filt])
    sc = Scenario(plant, sat, None, law, paper_reference, loop, np.zeros(4), "lqr2", (filt,))
    mg, why = loop_margins(sc)
    assert why == ""
    hand_loop_margins(K, mg)


def test_margins_are_withheld_from_funnel_laws_with_the_reason():
    mg, why = loop_margins(bm.paper_example("bmppc"))
    assert mg is None and "PPCLaw" in why and "not a linear loop" in why


# --- the specification ----------------------------------------------------------------------

def test_spec_judges_the_true_error_under_noise():
    sc = bm.paper_example()
    noise = sensor_noise(1e-3, 2, 2, dt=0.01, seed=0)
    loop = bm.closed_loop(paper_plant(output="xp"), sc.law, sc.saturation, sc.sigma,
                          reference=paper_reference, blocks=[noise])
    resp = bm.simulate(loop, np.linspace(0.0, 0.2, 21), sc.X0, on_exit="quiet")
    e = true_error(resp)
    yd = np.array([paper_reference(tk) for tk in resp.time]).T
    xp1 = np.array([signal(resp, f"xp1[{j}]") for j in range(2)])
    np.testing.assert_allclose(e, xp1 - yd, atol=1e-12)
    # the ratio to what the task allows, by hand, on the true error
    spec = Specification(bm.ExponentialPerformance(2.01, 0.01, 20.0), band=0.05, T=0.2)
    allowed = 2 * np.exp(-20.0 * resp.time) + 0.01
    allowed = np.where(resp.time >= spec.t_star, np.minimum(allowed, 0.05), allowed)
    hand = np.max(np.abs(xp1 - yd), axis=0) / allowed
    r, t1 = spec.ratio(resp)
    assert r == pytest.approx(hand.max(), rel=1e-12)
    assert t1 == pytest.approx(resp.time[np.argmax(hand >= 1)]) and not spec(resp)


# --- one noise limit on the paper example ---------------------------------------------------

def direct_noise_run(std, seed):
    """The noisy BM-PPC loop built and judged here, not by robustness()."""
    sc = bm.paper_example()
    loop = bm.closed_loop(paper_plant(output="xp"), sc.law, sc.saturation, sc.sigma,
                          reference=paper_reference,
                          blocks=[sensor_noise(std, 2, 2, dt=0.01, seed=seed)])
    resp = bm.simulate(loop, np.linspace(0.0, 20.0, 2001), sc.X0, on_exit="quiet",
                       compiled=True)
    t = resp.time
    if not resp.success or t[-1] < 20.0:
        return False
    e = np.array([signal(resp, f"xp1[{j}]") for j in range(2)]) - \
        np.array([paper_reference(tk) for tk in t]).T
    allowed = np.where(t >= np.log(2 / (0.02 * 0.01)), 0.01, 2 * np.exp(-t) + 0.01)
    return bool(np.all(np.abs(e) < allowed))


def test_bmppc_noise_limit_just_below_passes_and_just_above_fails():
    axes = {"noise": Axis("noise", 1e-9, 1e-3, 5, "", "noise std")}
    table = robustness({"bmppc": bm.paper_example()}, spec=PAPER_SPEC, axes=axes,
                       noise_seeds=(0,), margins=False)
    th = table["bmppc"].axes["noise"]
    assert th.survived is not None and th.breaks is not None
    assert th.breaks / th.survived <= th.resolution * (1 + 1e-9)
    assert direct_noise_run(th.survived, 0)
    assert not direct_noise_run(th.breaks, 0)
    assert "seed 0" in th.why


# --- the table ------------------------------------------------------------------------------

def test_table_prints_renders_and_writes_csv(tmp_path):
    table = robustness({"pid": bm.paper_example("pid"), "bmppc": bm.paper_example()},
                       spec=SHORT, axes=())
    pid = table["pid"]
    assert pid.nominal and pid.margins is not None and pid.runs == 1
    assert table["bmppc"].margins is None
    table.rows[0].axes["noise"] = Threshold(1e-4, 2e-4, [], 2.0, "seed 0: exit")
    text = str(table)
    assert "phase margin [deg]" in text and "0.0001 / 0.0002" in text
    pid_line = next(line for line in text.splitlines() if line.startswith("pid "))
    # an infinite gain margin (no phase crossover) prints as inf, a finite one as its value
    assert ("inf" in pid_line.split()) == bool(np.isposinf(pid.margins.gain))
    assert np.isposinf(pid.margins.gain) or f"{20 * np.log10(pid.margins.gain):.4g}" in pid_line
    assert "pid: noise std 0.0002: seed 0: exit" in text
    assert "bmppc: no margins" in text
    assert table._repr_html_().count("<tr>") == 3
    csv = table.to_csv(tmp_path / "r.csv")
    assert csv.splitlines()[0].startswith("controller,nominal")
    assert (tmp_path / "r.csv").read_text() == csv
    assert len(csv.splitlines()) == 3


def test_robustness_rejects_bad_arguments():
    with pytest.raises(TypeError, match="non-empty mapping"):
        robustness([bm.paper_example()], spec=SHORT)
    with pytest.raises(TypeError, match="must be a Scenario"):
        robustness({"x": object()}, spec=SHORT)
    with pytest.raises(ValueError, match="unknown axes"):
        robustness({"pid": bm.paper_example("pid")}, spec=SHORT, axes=("wind",))
    with pytest.raises(ValueError, match="defaults to spec.T"):
        robustness({"pid": bm.paper_example("pid")}, spec=lambda resp: True)
    with pytest.raises(TypeError, match="spec must be a callable"):
        robustness({"pid": bm.paper_example("pid")}, spec=3)
