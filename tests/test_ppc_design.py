"""ppc_design's small-signal family (issue 27): the ideal input, the small-signal floor,
the refusals, the flexible joint's figures and the noise tolerance, each against a
derivation of its own (analytic derivatives, the linearization's frequency response,
reruns). The small-signal floor is the band of that family, not of the law: the design
tool as a whole (both families, the front) is tested in test_ppc_front.py."""

import warnings

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.design.ppc import (
    XI_HOLD,
    DesignWarning,
    K_from_gains,
    gains_from_K,
    ideal_input,
    log_boost,
    tolerance,
)
from bmppc_control.design.ppc.verify import held, run
from bmppc_control.design.tune import Design
from bmppc_control.paper.plants import (
    flexible_joint,
    lag_chain,
    motor_arm,
    two_link_arm,
)
from bmppc_control.paper.plants import mass_spring_damper as msd

A_REF = 0.5


def ref(t):
    return np.array([A_REF * np.sin(t)])


def window_band(res):
    """max |e_j| over the band window, per channel: what the small-signal floor predicts
    (res.band runs on to 3T, where the law's band may grow past it: the motor arm's is
    1.6x its floor from 15 s to 60 s, 1.0x over [15, 20] s)."""
    resp = res.verification.response
    t = np.asarray(resp.time)
    inside = (t >= res.band_window[0]) & (t <= res.band_window[1])
    e = np.array([resp.outputs[resp.output_labels.index(f"e[{j}]")] for j in
                  range(res.ideal_peak.size)])
    return np.max(np.abs(e[:, inside]), axis=1)


def small_signal(*args, **kwargs):
    """ppc_design in the small-signal regime alone, without the front."""
    return bm.ppc_design(*args, families=("small-signal",), front=False, progress=False,
                         **kwargs)


FJ_X0 = np.array([0.3, 0.0, 0.3, 0.0])


def fj_ideal_input(t):
    """u_d of the flexible joint by hand: x3d = (x1'' + 5 sin x1 + 40 x1) / 40,
    u_d = x3d'' - 40 (x1 - x3d), with the derivatives of A sin t written out."""
    x1, d1, d2, d4 = (A_REF * np.sin(t), A_REF * np.cos(t), -A_REF * np.sin(t),
                      A_REF * np.sin(t))
    x3 = (d2 + 5 * np.sin(x1) + 40 * x1) / 40
    sin_dd = -np.sin(x1) * d1 ** 2 + np.cos(x1) * d2
    x3_dd = (d4 + 5 * sin_dd + 40 * d2) / 40
    return x3_dd - 40 * (x1 - x3)


def test_ideal_input_matches_the_hand_inversion():
    t = np.arange(0.0, 20.0, 0.01)
    _, ud = ideal_input(flexible_joint(), ref, t)
    exact = fj_ideal_input(t)
    # local degree-5 fits over 0.1 s: the error is that of the fits, far below 1e-4 of u_d
    assert np.max(np.abs(ud[0] - exact)) < 1e-4 * np.max(np.abs(exact))


def test_gains_and_K_are_inverse_and_the_boost_is_one_at_small_signal():
    K = np.array([[30.0, 3.0], [0.5, 0.2], [1.2, 2.0]])
    assert np.allclose(K_from_gains(gains_from_K(K)), K)
    assert log_boost(1e-9) == pytest.approx(1.0)
    # the describing function of T(x) = 2 atanh(x): 1 + x^2 / 4 + ... for small x
    assert log_boost(0.1) == pytest.approx(1 + 0.1 ** 2 / 4, rel=1e-4)


def test_design_record_takes_per_channel_entries_and_per_step_rates():
    d = Design((1.0, 2.0), ((0.5, 0.6), (1.0, 1.1)), ((0.1, 0.2), (3.0, 4.0)),
               ((0.5, 0.6), (3.1, 4.1)), (0.5, 1.0), 10.0, 4.1, 0.01, 5.0, 2)
    assert Design.from_params(d.params, 2) == d
    assert d.rates() == (0.5, 1.0)
    assert d.enhancement_bound() == pytest.approx(min(10 * 0.1 / 0.5, 10 * 0.2 / 0.6,
                                                      10 * 3 / 1.0, 10 * 4 / 1.1))
    law = d.law()
    assert np.allclose(law.rho_inf(), [[0.1, 0.2], [3.0, 4.0]])


def test_a_saturation_below_the_ideal_peak_is_refused_with_the_numbers():
    t = np.arange(0.0, 20.0, 0.01)
    peak = float(np.max(np.abs(fj_ideal_input(t))))
    with pytest.raises(ValueError, match="below the peak input exact tracking needs") as exc:
        bm.ppc_design(flexible_joint(), FJ_X0, ref, bm.saturation(0.8 * peak, m=1),
                      on_infeasible="raise", progress=False)
    assert f"{peak:.4g}" in str(exc.value) and f"{0.8 * peak:.4g}" in str(exc.value)


def test_a_request_no_design_meets_is_refused_with_what_each_candidate_missed():
    """1e-5 on the mass-spring-damper: the small-signal design holds at its own floor, and
    the refusal says by how much its verified band misses the request (no claim that the
    law cannot)."""
    with pytest.raises(ValueError, match=r"no design meets every requirement: small-signal: "
                                         r"nominal: band \[[0-9.e-]+\] above the requested "
                                         r"\[1e-05\]") as exc:
        small_signal(msd(), [0.2, 0.0], ref, bm.saturation(1.5, m=1), T=10.0,
                     rho1_inf=1e-5, on_infeasible="raise")
    assert "cannot" not in str(exc.value)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"plant": "not a plant"}, TypeError, "strict_feedback_plant"),
    ({"X0": [0.0]}, ValueError, "n\\*m = 2"),
    ({"horizon": 5.0}, ValueError, "horizon must be >= T"),
    ({"xi_outer": 1.0}, ValueError, "xi_outer"),
    ({"on_infeasible": "ignore"}, ValueError, "on_infeasible"),
    ({"families": ("linear",)}, ValueError, "families must be some of"),
    ({"spec": 0.01}, TypeError, "spec must be a Specification"),
    ({"noise_std": -1.0}, ValueError, "noise_std"),
])
def test_bad_arguments_name_what_to_change(kwargs, error, match):
    args = {"plant": msd(), "X0": [0.2, 0.0], "reference": ref,
            "sat": bm.saturation(1.5, m=1), "T": 10.0, "progress": False}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        bm.ppc_design(args.pop("plant"), args.pop("X0"), args.pop("reference"),
                      args.pop("sat"), **args)


@pytest.fixture(scope="module")
def fj_design():
    return small_signal(flexible_joint(), FJ_X0, ref, bm.saturation(2.5, m=1), T=20.0)


@pytest.mark.slow
def test_flexible_joint_holds_three_horizons_at_its_floor(fj_design):
    res = fj_design
    assert res.feasible and res.holds and res.verification.response.time[-1] == pytest.approx(60.0)
    # the Done-when: late band over [15, 20] s at most 0.05; from 15 s to 3T
    # (the reported band) within 0.5-1.5 of the small-signal floor
    assert res.band_window == (15.0, 20.0)
    resp = res.verification.response
    t = np.asarray(resp.time)
    e = np.abs(resp.outputs[resp.output_labels.index("e[0]")])
    assert np.max(e[(t >= 15.0) & (t <= 20.0)]) <= 0.05
    floor = res.small_signal_floor
    assert 0.5 * floor[0] <= res.band[0] <= 1.5 * floor[0]
    assert res.ideal_peak[0] == pytest.approx(np.max(np.abs(fj_ideal_input(
        np.arange(0, 20, 0.01)))), rel=1e-4)
    text = str(res)
    assert "holds every funnel for 60 s" in text and "small-signal floor" in text
    assert "<table>" in res._repr_html_()


@pytest.mark.slow
def test_the_floor_is_the_linearized_loops_steady_amplitude(fj_design):
    """The floor (the small-signal law on the plant's model, its last window) against
    the frequency response of the linearization with the same K at the reference's
    frequency: they differ by the plant's nonlinearity, 5 (x - sin x) against 45 x at
    x = 0.5, about 1 %, and by the transient left in the last window."""
    res = fj_design
    A = np.array([[0, 1, 0, 0], [-45, 0, 40, 0], [0, 0, 0, 1], [40, 0, -40, 0]], float)
    B = np.array([[0], [0], [0], [1.0]])
    Kf = res.K[:, 0][None, :]
    H = np.linalg.solve(1j * np.eye(4) - (A - B @ Kf), B * Kf[0, 0])[0, 0] - 1.0
    assert res.small_signal_floor[0] == pytest.approx(A_REF * abs(H), rel=0.05)


def test_an_actuator_below_the_ideal_peak_is_answered_before_any_design():
    t = np.arange(0.0, 10.0, 0.01)
    peak = float(np.max(np.abs(A_REF * (np.cos(t) - np.sin(t) + np.sin(t)))))  # x1''+x1'+x1
    with pytest.warns(DesignWarning, match="below the peak input"):
        res = bm.ppc_design(msd(), [0.2, 0.0], ref, bm.saturation(0.8 * peak, m=1),
                            T=10.0, progress=False)
    assert not res.feasible and res.design is None and not res.candidates
    assert any("below the peak input" in s for s in res.notes)
    assert res.wall_time < 5.0          # the ideal input only: no design was attempted
    with pytest.raises(ValueError, match="no design: .*below the peak input"):
        res.law()


@pytest.fixture(scope="module")
def msd_design():
    return small_signal(msd(), [0.2, 0.0], ref, bm.saturation(1.5, m=1), T=4.0)


def holds_with_noise(res, std, seed=0):
    return held(run(res.task, res.design, noise_std=std, seed=seed))


def test_a_run_that_rides_its_boundary_is_not_taken_for_a_hold(msd_design):
    """The mass-spring-damper over T = 4 s: its second candidate ran to the end without
    an exit, but with |xi_1| within 1e-8 of 1 at 0.97 s, and was accepted; at sensor
    noise of std 1e-9 it exited. A hold now needs room, every |xi| below XI_HOLD, on
    the response's own xi (constraint_report), and survives negligible noise."""
    res = msd_design
    rep = bm.constraint_report(res.verification.response, res.law(), final_time=res.horizon)
    assert rep.held and res.holds and res.verification.room
    assert np.max(rep.max_abs_xi) < XI_HOLD
    assert holds_with_noise(res, 1e-9)
    # its rho_1 settles after the band window starts (T = 4 is short): said, not hidden
    t_star = float(np.max(res.design.rho()[0].t_star()))
    assert (t_star > res.band_window[0]) == any("settles" in s for s in res.notes)


@pytest.mark.slow
def test_noise_tolerance_brackets_hold_and_exit(msd_design):
    tol = tolerance(msd_design.task, msd_design.design, "noise", horizon=msd_design.horizon)
    assert 0 < tol.survived < tol.breaks < np.inf and tol.breaks / tol.survived <= 1.34
    assert holds_with_noise(msd_design, tol.survived / 2.0, seed=1)
    assert not holds_with_noise(msd_design, tol.breaks * 2.0, seed=1)


@pytest.mark.slow
def test_flexible_joint_noise_tolerance_holds_below_and_exits_above(fj_design):
    """The reported tolerance is a bracket found by bisection on seed 0; the design is
    run again just below and just above it on another seed, so the figure is the
    design's, not the seed's (a factor 2 each side covers the seed-to-seed spread)."""
    tol = tolerance(fj_design.task, fj_design.design, "noise", horizon=fj_design.horizon)
    assert 1e-4 <= tol.survived < tol.breaks <= 3e-2 and tol.breaks / tol.survived <= 1.34
    assert holds_with_noise(fj_design, tol.survived / 2.0, seed=1)
    assert not holds_with_noise(fj_design, tol.breaks * 2.0, seed=1)


@pytest.mark.slow
def test_motor_arm_holds_three_horizons_at_its_floor():
    """Order 3, the actuator at 1.5x the ideal peak: the band is within 0.5-1.5 of the
    predicted floor, and the floor is a small fraction of the reference's amplitude."""
    plant = motor_arm()
    t = np.arange(0.0, 20.0, 0.01)
    _, ud = ideal_input(plant, ref, t)
    res = small_signal(plant, [0.2, 0.0, 0.0], ref, bm.saturation(1.5 * np.max(np.abs(ud)), m=1))
    floor = res.small_signal_floor
    assert res.holds and res.verification.response.time[-1] == pytest.approx(60.0)
    assert 0.5 * floor[0] <= window_band(res)[0] <= 1.5 * floor[0]
    assert floor[0] < 0.05 * A_REF


@pytest.mark.slow
def test_two_link_arm_each_channels_band_is_at_its_floor():
    """m = 2 with coupled g: k_1 is shared by the channels, so each channel's outer
    funnel is 2 k_1 / (G_{1,j} r); none may be below its own floor / xi_outer (one was,
    at 0.06 of it, and the band came out 3x the floor). Then each channel's band is
    within 0.5-1.5 of its floor."""
    plant = two_link_arm()

    def ref2(t):
        return np.array([0.5 * np.sin(t), 0.4 * np.cos(t)])

    _, ud = ideal_input(plant, ref2, np.arange(0.0, 20.0, 0.01))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", bm.FunnelExitWarning)
        res = small_signal(plant, [0.3, -0.2, 0.0, 0.0], ref2,
                           bm.saturation(1.5 * np.max(np.abs(ud), axis=1), m=2))
    floor = res.small_signal_floor
    assert res.holds and res.verification.response.time[-1] == pytest.approx(60.0)
    assert np.all(np.asarray(res.design.rho_inf[0]) >= floor / 0.6 * (1 - 1e-9))
    band = window_band(res)
    assert np.all((0.5 * floor <= band) & (band <= 1.5 * floor))


@pytest.mark.slow
@pytest.mark.parametrize("n", [4, 6, 8])
def test_lag_chain_holds_three_horizons_at_a_small_floor(n):
    """Generic chains of order 4, 6, 8, the actuator at 1.5x the ideal peak, X0 on the
    ideal trajectory but for 0.05 on x_1: each design holds for 3T, its band within
    0.5-1.5 of the floor, the floor under 0.15 of the reference's amplitude (stage 1
    an integrator, so the floor is about the reference's rate over step 1's bandwidth,
    which the lags' rate bounds; it grows with n: 0.027, 0.059, 0.10 of it measured)."""
    plant = lag_chain(n)
    xd, ud = ideal_input(plant, ref, np.arange(0.0, 20.0, 0.01))
    x0 = xd[:, :, 0].ravel().copy()
    x0[0] += 0.05
    res = small_signal(plant, x0, ref, bm.saturation(1.5 * np.max(np.abs(ud)), m=1))
    floor = res.small_signal_floor
    assert res.feasible and res.holds
    assert res.verification.response.time[-1] == pytest.approx(60.0)
    assert 0.5 * floor[0] <= window_band(res)[0] <= 1.5 * floor[0]
    assert floor[0] < 0.15 * A_REF


@pytest.mark.slow
def test_a_shared_k1_gives_no_channel_less_than_it_asked_and_says_when_more():
    """Two uncoupled mass-spring-dampers with input gains 1 and 3: their G_1 differ, and
    k_1 of (13) is one number, so the channels' funnels 2 k_1 / (G_{1,j} r) cannot both
    be the 0.3 requested. None is below it, and the wider one is named in the notes."""
    G2 = np.array([[1.0, 0.0], [0.0, 3.0]])
    plant = bm.strict_feedback_plant(
        [lambda t, x: np.zeros(2), lambda t, x: -x[:2] - x[2:4]],
        [lambda t, x: np.eye(2), lambda t, x: G2 * 1.0], 2)

    def ref2(t):
        return np.array([A_REF * np.sin(t), A_REF * np.cos(t)])

    res = small_signal(plant, [0.2, 0.3, 0.0, 0.0], ref2, bm.saturation([1.5, 1.5], m=2),
                       T=10.0, rho1_inf=0.3)
    rho1 = np.asarray(res.design.rho_inf[0])
    assert res.holds and np.all(rho1 >= 0.3 * (1 - 1e-9))
    wider = set(np.flatnonzero(rho1 > 1.01 * 0.3).tolist())
    noted = {int(s.split()[1].rstrip(":")) for s in res.notes if "rho1_inf is" in s}
    assert len(wider) >= 1 and noted == wider
