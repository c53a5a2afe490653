"""ppc_design (issue 27): the ideal input, the floor, the infeasible requests, the
flexible joint's Done-when figures and the noise tolerance, each against a derivation
of its own (analytic derivatives, the linearization's frequency response, reruns)."""

import warnings

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.design.ppc_design import (
    XI_HOLD,
    DesignWarning,
    K_from_gains,
    gains_from_K,
    ideal_input,
    log_boost,
)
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


def test_a_request_below_the_floor_is_refused_with_the_numbers():
    with pytest.raises(ValueError, match="below the tracking floor") as exc:
        bm.ppc_design(msd(), [0.2, 0.0], ref, bm.saturation(1.5, m=1), T=10.0,
                      rho1_inf=1e-5, on_infeasible="raise", progress=False)
    assert "1e-05" in str(exc.value)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"plant": "not a plant"}, TypeError, "strict_feedback_plant"),
    ({"X0": [0.0]}, ValueError, "n\\*m = 2"),
    ({"horizon": 5.0}, ValueError, "horizon must be >= T"),
    ({"xi_outer": 1.0}, ValueError, "xi_outer"),
    ({"on_infeasible": "ignore"}, ValueError, "on_infeasible"),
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
    return bm.ppc_design(flexible_joint(), FJ_X0, ref, bm.saturation(2.5, m=1), T=20.0,
                         progress=False)


@pytest.mark.slow
def test_flexible_joint_holds_three_horizons_at_its_floor(fj_design):
    res = fj_design
    assert res.feasible and res.holds and res.verification.time[-1] == pytest.approx(60.0)
    # the Done-when: late band over [15, 20] s at most 0.05, within 0.5-1.5 floor
    assert res.band_window == (15.0, 20.0)
    assert res.band[0] <= 0.05
    assert 0.5 * res.floor[0] <= res.band[0] <= 1.5 * res.floor[0]
    assert res.ideal_peak[0] == pytest.approx(np.max(np.abs(fj_ideal_input(
        np.arange(0, 20, 0.01)))), rel=1e-4)
    text = str(res)
    assert "holds every funnel for 60 s" in text and "floor" in text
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
    assert res.floor[0] == pytest.approx(A_REF * abs(H), rel=0.05)


@pytest.mark.slow
def test_an_actuator_below_the_ideal_peak_warns_and_says_infeasible():
    t = np.arange(0.0, 10.0, 0.01)
    peak = float(np.max(np.abs(A_REF * (np.cos(t) - np.sin(t) + np.sin(t)))))  # x1''+x1'+x1
    with pytest.warns(DesignWarning, match="below the peak input"):
        try:
            res = bm.ppc_design(msd(), [0.2, 0.0], ref, bm.saturation(0.8 * peak, m=1),
                                T=10.0, progress=False)
        except ValueError as exc:           # no design holds: said with the numbers
            assert "below the peak input" in str(exc)
            return
    assert not res.feasible and any("below the peak input" in s for s in res.notes)


@pytest.fixture(scope="module")
def msd_design():
    return bm.ppc_design(msd(), [0.2, 0.0], ref, bm.saturation(1.5, m=1), T=4.0,
                         progress=False)


def test_a_run_that_rides_its_boundary_is_not_taken_for_a_hold(msd_design):
    """The mass-spring-damper over T = 4 s: its second candidate ran to the end without
    an exit, but with |xi_1| within 1e-8 of 1 at 0.97 s, and was accepted; at sensor
    noise of std 1e-9 it exited. A hold now needs room, every |xi| below XI_HOLD, on
    the response's own xi (constraint_report), and survives negligible noise."""
    res = msd_design
    rep = bm.constraint_report(res.verification, res.law(), final_time=res.horizon)
    assert rep.held and res.holds and np.max(rep.max_abs_xi) < XI_HOLD
    assert res.holds_with_noise(1e-9)
    # its rho_1 settles after the band window starts (T = 4 is short): said, not hidden
    t_star = float(np.max(res.design.rho()[0].t_star()))
    assert (t_star > res.band_window[0]) == any("settles" in s for s in res.notes)


@pytest.mark.slow
def test_noise_tolerance_brackets_hold_and_exit(msd_design):
    lo, hi = msd_design.find_noise_tolerance(low=1e-4, high=1.0, ratio=1.5)
    assert 1e-4 <= lo < hi <= 1.0 and hi / lo <= 1.5
    assert msd_design.holds_with_noise(lo / 2.0, seed=1)
    assert not msd_design.holds_with_noise(hi * 2.0, seed=1)


@pytest.mark.slow
def test_flexible_joint_noise_tolerance_holds_below_and_exits_above(fj_design):
    """The reported tolerance is a bracket found by bisection on seed 0; the design is
    run again just below and just above it on another seed, so the figure is the
    design's, not the seed's (a factor 2 each side covers the seed-to-seed spread)."""
    lo, hi = fj_design.find_noise_tolerance(low=1e-4, high=3e-2, ratio=2.0)
    assert 1e-4 <= lo < hi <= 3e-2 and hi / lo <= 2.0
    assert fj_design.holds_with_noise(lo / 2.0, seed=1)
    assert not fj_design.holds_with_noise(hi * 2.0, seed=1)


@pytest.mark.slow
def test_motor_arm_holds_three_horizons_at_its_floor():
    """Order 3, the actuator at 1.5x the ideal peak: the band is within 0.5-1.5 of the
    predicted floor, and the floor is a small fraction of the reference's amplitude."""
    plant = motor_arm()
    t = np.arange(0.0, 20.0, 0.01)
    _, ud = ideal_input(plant, ref, t)
    res = bm.ppc_design(plant, [0.2, 0.0, 0.0], ref, bm.saturation(1.5 * np.max(np.abs(ud)), m=1),
                        progress=False)
    assert res.holds and res.verification.time[-1] == pytest.approx(60.0)
    assert 0.5 * res.floor[0] <= res.band[0] <= 1.5 * res.floor[0]
    assert res.floor[0] < 0.05 * A_REF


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
        res = bm.ppc_design(plant, [0.3, -0.2, 0.0, 0.0], ref2,
                            bm.saturation(1.5 * np.max(np.abs(ud), axis=1), m=2),
                            compiled=None, progress=False)
    assert res.holds and res.verification.time[-1] == pytest.approx(60.0)
    assert np.all(np.asarray(res.design.rho_inf[0]) >= res.floor / 0.6 * (1 - 1e-9))
    assert np.all((0.5 * res.floor <= res.band) & (res.band <= 1.5 * res.floor))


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
    res = bm.ppc_design(plant, x0, ref, bm.saturation(1.5 * np.max(np.abs(ud)), m=1),
                        progress=False)
    assert res.feasible and res.holds and res.verification.time[-1] == pytest.approx(60.0)
    assert 0.5 * res.floor[0] <= res.band[0] <= 1.5 * res.floor[0]
    assert res.floor[0] < 0.15 * A_REF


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

    res = bm.ppc_design(plant, [0.2, 0.3, 0.0, 0.0], ref2, bm.saturation([1.5, 1.5], m=2),
                        T=10.0, rho1_inf=0.3, progress=False)
    rho1 = np.asarray(res.design.rho_inf[0])
    assert res.holds and np.all(rho1 >= 0.3 * (1 - 1e-9))
    wider = set(np.flatnonzero(rho1 > 1.01 * 0.3).tolist())
    noted = {int(s.split()[1].rstrip(":")) for s in res.notes if "rho1_inf is" in s}
    assert len(wider) >= 1 and noted == wider
