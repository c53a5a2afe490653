"""Scenario blocks: each one alone, and composed with the BM-PPC loop and the baselines.

Composition is checked against a second, independent construction of the same
physics (a constant actuator factor is a plant gain; a disturbance block is a
term in f_2; zero noise is no noise), not against the block's own output.
"""

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.blocks.faults import (
    actuator_effectiveness,
    disturbance,
    sensor_noise,
    step_change,
)
from bmppc_control.paper.example import PAPER_X0, paper_plant, paper_reference

T8 = np.linspace(0.0, 8.0, 801)


def bmppc_parts():
    sc = bm.paper_example()
    return sc.law, sc.saturation, sc.sigma


def signal(resp, name):
    return resp.outputs[resp.output_labels.index(name)]


def test_step_change():
    v = step_change(5.0, [5.0, 5.0], [3.0, 2.0])
    assert v(0.0).tolist() == [5.0, 5.0] and v(5.0).tolist() == [3.0, 2.0]
    with pytest.raises(ValueError, match="same shape"):
        step_change(1.0, 5.0, [3.0, 3.0])


def test_time_varying_saturation_in_the_loop():
    law, _, gen = bmppc_parts()
    sat = bm.saturation(step_change(5.0, 5.0, 4.0), m=2)
    loop = bm.closed_loop(paper_plant(), law, sat, gen, reference=paper_reference)
    resp = bm.simulate(loop, T8, PAPER_X0)
    usat = np.vstack([signal(resp, f"usat[{j}]") for j in range(2)])
    after = resp.t >= 5.0
    assert np.max(np.abs(usat[:, after])) <= 4.0 + 1e-12
    assert np.max(np.abs(usat[:, ~after])) == pytest.approx(5.0)  # saturated early on
    assert resp.success  # the drop 5 -> 4 is ridden through (docs/reliability)


def test_actuator_factor_equals_a_plant_gain():
    """ua = 0.7 usat into the paper plant is the paper plant with g_2 = 0.7 I."""
    law, sat, gen = bmppc_parts()
    act = actuator_effectiveness(0.7, 2)
    loop = bm.closed_loop(paper_plant(input="ua"), law, sat, gen, reference=paper_reference,
                          blocks=[act])
    resp = bm.simulate(loop, T8, PAPER_X0)
    same = bm.closed_loop(paper_plant(gain=0.7), law, sat, gen, reference=paper_reference)
    want = bm.simulate(same, T8, PAPER_X0)
    assert resp.success == want.success
    n = min(resp.t.size, want.t.size)
    assert np.max(np.abs(resp.x[:, :n] - want.x[:, :n])) < 1e-5
    np.testing.assert_allclose(signal(resp, "ua[0]"), 0.7 * signal(resp, "usat[0]"), rtol=1e-12)


def test_actuator_fault_step_and_bad_factors():
    act = actuator_effectiveness(step_change(5.0, 1.0, 0.6), 2)
    assert act.output(4.0, [], [2.0, -1.0]).tolist() == [2.0, -1.0]
    assert act.output(5.0, [], [2.0, -1.0]).tolist() == pytest.approx([1.2, -0.6])
    with pytest.raises(ValueError, match="factor.*> 0"):
        actuator_effectiveness(0.0, 2)
    with pytest.raises(ValueError, match="factor.*> 0"):
        actuator_effectiveness(lambda t: -1.0, 2)
    with pytest.raises(ValueError, match="scalar or shape"):
        actuator_effectiveness([1.0, 1.0, 1.0], 2)


def test_disturbance_block_equals_a_term_in_f2():
    law, sat, gen = bmppc_parts()

    def d(t):
        return np.array([[0.0, 0.0], [0.5 * np.sin(3 * t), -0.3]])

    loop = bm.closed_loop(paper_plant(disturbance=True), law, sat, gen,
                          reference=paper_reference, blocks=[disturbance(d, 2, 2)])
    resp = bm.simulate(loop, T8, PAPER_X0)
    f, g = paper_plant().functions()         # f_i(t, xbar) under the plant's params

    def f2(t, x):
        return f[1](t, x) + d(t)[1]

    by_hand = bm.strict_feedback_plant([f[0], f2], g, 2)
    want = bm.simulate(bm.closed_loop(by_hand, law, sat, gen, reference=paper_reference),
                       T8, PAPER_X0)
    assert resp.success and want.success
    assert np.max(np.abs(resp.x - want.x)) < 1e-5
    assert signal(resp, "d2[1]")[0] == pytest.approx(-0.3)


def test_sensor_noise_is_seeded_and_zero_noise_is_no_noise():
    a = sensor_noise(0.02, 2, 2, dt=0.01, seed=7)
    b = sensor_noise(0.02, 2, 2, dt=0.01, seed=7)
    c = sensor_noise(0.02, 2, 2, dt=0.01, seed=8)
    x = np.zeros(4)
    samples = np.array([a.output(k * 0.01 + 0.005, [], x) for k in range(4000)])
    assert np.array_equal(samples[::-1][0], b.output(3999 * 0.01 + 0.005, [], x))  # any order
    assert not np.array_equal(samples[0], c.output(0.005, [], x))
    assert np.std(samples) == pytest.approx(0.02, rel=0.05)
    assert np.array_equal(a.output(0.001, [], x), a.output(0.009, [], x))  # held over dt

    law, sat, gen = bmppc_parts()
    quiet = sensor_noise(0.0, 2, 2, dt=0.01, seed=1)
    loop = bm.closed_loop(paper_plant(output="xp"), law, sat, gen, reference=paper_reference,
                          blocks=[quiet])
    # both on the numpy path (whether the noisy loop's compiled form is ready depends on
    # what ran before in this process)
    resp = bm.simulate(loop, T8, PAPER_X0, compiled=False)
    want = bm.simulate(bm.paper_example().closed_loop, T8, PAPER_X0, compiled=False)
    assert np.max(np.abs(resp.x - want.x)) < 1e-9


def test_noisy_runs_reproduce():
    law, sat, gen = bmppc_parts()

    def run(seed):
        noise = sensor_noise(1e-3, 2, 2, dt=0.05, seed=seed)
        loop = bm.closed_loop(paper_plant(output="xp"), law, sat, gen,
                              reference=paper_reference, blocks=[noise])
        return bm.simulate(loop, np.linspace(0, 2, 201), PAPER_X0, on_exit="quiet")

    r1, r2, r3 = run(1), run(1), run(2)
    assert np.array_equal(r1.x, r2.x)
    assert not np.array_equal(r1.x, r3.x)


def test_scenarios_compose_with_the_baselines():
    sc = bm.paper_example("lqr")
    act = actuator_effectiveness(step_change(2.0, 1.0, 0.6), 2)
    loop = bm.closed_loop(paper_plant(input="ua"), sc.law, sc.saturation, None,
                          reference=paper_reference, blocks=[*sc.blocks, act])
    x0 = bm.blocks.linear.loop_initial_state(loop, paper_reference(0.0), PAPER_X0)
    resp = bm.simulate(loop, np.linspace(0, 4, 401), x0)
    late = resp.t >= 2.0
    np.testing.assert_allclose(signal(resp, "ua[1]")[late], 0.6 * signal(resp, "usat[1]")[late],
                               rtol=1e-12)
    sc = bm.paper_example("pid")
    loop = bm.closed_loop(paper_plant(disturbance=True), sc.law, sc.saturation, sc.sigma,
                          reference=paper_reference,
                          blocks=[*sc.blocks, disturbance(np.array([[0, 0], [0.2, 0.2]]), 2, 2)])
    x0 = bm.blocks.linear.loop_initial_state(loop, paper_reference(0.0), PAPER_X0)
    resp = bm.simulate(loop, np.linspace(0, 4, 401), x0)
    assert resp.success and np.all(np.isfinite(resp.x))


def test_wiring_errors_name_the_missing_signal():
    law, sat, gen = bmppc_parts()
    with pytest.raises(ValueError, match=r"reads \['ua\[0\]', 'ua\[1\]'\]"):
        bm.closed_loop(paper_plant(input="ua"), law, sat, gen, reference=paper_reference,
                       blocks=[disturbance(0.0, 2, 2)])
    with pytest.raises(ValueError, match=r"blocks\[0\] \('noise'\) reads"):
        bm.closed_loop(paper_plant(), law, sat, gen, reference=paper_reference,
                       blocks=[sensor_noise(0.0, 2, 2, dt=0.1, seed=0, inputs="xq",
                                            outputs="xm")])
    with pytest.raises(TypeError, match="seed must be an int"):
        sensor_noise(0.1, 2, 2, dt=0.1, seed=None)
    with pytest.raises(ValueError, match="dt must be"):
        sensor_noise(0.1, 2, 2, dt=0.0, seed=1)


def test_a_fault_run_equals_two_runs_joined_at_the_fault():
    """The solver restarts at step_change's jump: the same as stopping and restarting by hand."""
    law, sat, gen = bmppc_parts()

    def loop(factor):
        return bm.closed_loop(paper_plant(input="ua"), law, sat, gen, reference=paper_reference,
                              blocks=[actuator_effectiveness(factor, 2)])

    t = np.linspace(0.0, 8.0, 801)
    whole = bm.simulate(loop(step_change(5.0, 1.0, 0.8)), t, PAPER_X0)
    before = bm.simulate(loop(1.0), t[t <= 5.0], PAPER_X0)
    after = bm.simulate(loop(0.8), t[t >= 5.0], before.states[:, -1])
    joined = np.hstack([before.states, after.states[:, 1:]])
    assert whole.success and after.success
    assert np.max(np.abs(whole.states - joined)) < 1e-5


def test_noise_jumps_are_exact_breakpoints():
    noise = sensor_noise(0.01, 1, 1, dt=0.01, seed=3)
    cuts = noise.breakpoints(0.0, 5.0)
    assert cuts.size == 499 and np.allclose(cuts, np.arange(1, 500) * 0.01, rtol=0, atol=1e-12)
    x = np.zeros(1)
    for tk in cuts[::37]:
        left = noise.output(np.nextafter(tk, -np.inf), [], x)
        assert not np.array_equal(left, noise.output(tk, [], x))       # it jumps at tk ...
        assert np.array_equal(noise.output(tk, [], x), noise.output(tk + 0.009, [], x))  # holds
    assert sensor_noise(0.0, 1, 1, dt=0.01, seed=3).breakpoints(0.0, 5.0).size == 0


def test_noise_that_throws_a_measured_xi_out_is_an_exit_not_a_solver_failure():
    """Noise jumps can move the measured xi_2 past 1 at once; that is reported as the exit."""
    from bmppc_control.paper.studies import build_case, monte_carlo_cases

    case = next(c for c in monte_carlo_cases(1, seed=0)
                if c["design"] == "paper" and c["noise"] > 0)
    loop, x0, params = build_case({**case, "noise": 1e-4})
    resp = bm.simulate(loop, np.linspace(0.0, 6.0, 601), x0, params=params, on_exit="quiet")
    ex = resp.funnel_exit
    assert ex is not None and not resp.success and "funnel exit" in resp.message
    assert abs(ex.time * 100 - round(ex.time * 100)) < 1e-9          # at a noise jump
    assert abs(ex.xi) >= 1.0 and np.all(np.isfinite(resp.outputs))
