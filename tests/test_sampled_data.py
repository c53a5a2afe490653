"""Sampled-data control: discrete blocks, the hybrid loop, and exits between samples.

Checks against independent derivations: the closed-form zero-order-hold
solution of (8), the exact recursion x_{k+1} = (1 - K dt) x_k of an
integrator under sampled proportional feedback, and first-order convergence
of the sampled BM-PPC loop to the continuous one as dt -> 0.
"""

import warnings

import control as ct
import numpy as np
import pytest
from independent import paper_signals

import bmppc_control as bm
from bmppc_control.blocks.sampled import SampledLoop, sampled, sampled_controller, sampled_loop
from bmppc_control.paper.example import PAPER_X0, paper_reference
from bmppc_control.simulation.sampled import simulate_sampled

T1 = np.linspace(0.0, 1.0, 101)


def paper_sampled(dt):
    sc = bm.paper_example()
    return sc, sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=dt)


def test_sampled_sigma_generator_is_the_exact_zoh_solution():
    beta, mu, gamma, uhat, dt = 10.0, 4.1, 0.02, 20.0, 0.05
    gen = sampled(bm.sigma_generator(2, beta=beta, mu=mu, gamma=gamma, uhat=uhat), dt)
    assert gen.isdtime(strict=True) and gen.dt == dt
    u, usat, s0 = np.array([7.0, -1.0]), np.array([5.0, -1.0]), 0.3
    # held input w = mu ||usat - u||_1 + gamma min(||u||_1 - uhat, 0) = 4.1*2 + 0.02*(8 - 20)
    w = mu * 2.0 + gamma * (8.0 - uhat)
    want = np.exp(-beta * dt) * s0 + (1 - np.exp(-beta * dt)) / beta * w
    got = gen.dynamics(0.0, [s0], np.concatenate([u, usat]))
    assert got[0] == pytest.approx(want, rel=1e-13)
    assert gen.output(0.0, [s0], np.concatenate([u, usat]))[0] == s0


def test_sampled_static_blocks_keep_their_function_and_class():
    sc = bm.paper_example()
    law = sampled(sc.law, 1e-3)
    assert isinstance(law, bm.PPCLaw) and law.dt == 1e-3 and sc.law.dt == 0
    u_in = [-1.0, 1.6, 0.0, 0.0, 0.0, 1.0, 0.05]
    assert np.array_equal(law.output(0.2, [], u_in), sc.law.output(0.2, [], u_in))
    assert law.input_labels == sc.law.input_labels
    sat = sampled(sc.saturation, 1e-3)
    assert sat.output(0.0, [], [7.0, -9.0]).tolist() == [5.0, -5.0]


def test_forward_euler_for_other_dynamic_blocks_and_zoh_for_lti():
    pid = bm.pid_controller(25.0, 27.0, 8.0, m=1)
    d = sampled(pid, 0.01)
    x, u = np.array([0.2]), np.array([0.1, 0.0, 0.3, 0.1])
    want = x + 0.01 * pid.dynamics(0.0, x, u)
    assert np.allclose(d.dynamics(0.0, x, u), want, rtol=1e-14)
    lti = ct.ss([[-2.0]], [[1.0]], [[1.0]], [[0.0]])
    dl = sampled(lti, 0.1)
    assert dl.A[0, 0] == pytest.approx(np.exp(-0.2))
    assert dl.B[0, 0] == pytest.approx((1 - np.exp(-0.2)) / 2)


def test_hybrid_loop_matches_the_exact_recursion():
    """x' = u, u_k = -K x_k held: x(k dt) = (1 - K dt)^k x0 exactly."""
    K, dt, x0 = 3.0, 0.05, 2.0
    plant = bm.strict_feedback_plant(f=[lambda t, x: np.zeros(1)], g=[lambda t, x: np.eye(1)],
                                     m=1)
    ctrl = ct.nlsys(None, lambda t, x, u, p: -K * u, inputs=["x1[0]"], outputs=["usat[0]"],
                    dt=dt, name="p")
    loop = SampledLoop(plant, ctrl)
    t = np.arange(0, 21) * dt
    resp = simulate_sampled(loop, t, [x0])
    assert resp.success and resp.funnel_exit is None
    want = (1 - K * dt) ** np.arange(21) * x0
    assert np.allclose(resp.states[0], want, rtol=1e-12, atol=1e-14)
    # between samples the state moves linearly under the held command
    mid = simulate_sampled(loop, [0.0, dt / 2, dt], [x0])
    assert mid.states[0, 1] == pytest.approx(x0 - K * x0 * dt / 2, rel=1e-12)


def test_sampled_bmppc_converges_to_the_continuous_loop_at_first_order():
    sc = bm.paper_example()
    cont = bm.simulate(sc.closed_loop, T1, sc.X0)
    errs = []
    for dt in (1e-4, 2e-4):
        _, loop = paper_sampled(dt)
        resp = simulate_sampled(loop, T1, sc.X0)
        assert resp.success and resp.t.size == T1.size
        errs.append(np.max(np.abs(resp.states[:4] - cont.states[:4])))
    assert errs[0] < 3e-4
    assert 1.6 < errs[1] / errs[0] < 2.4      # zero-order hold: error ~ dt


def test_rk4_and_solve_ivp_agree_on_the_exit():
    _, loop = paper_sampled(1e-3)
    a = simulate_sampled(loop, T1, PAPER_X0, on_exit="quiet")
    b = simulate_sampled(loop, T1, PAPER_X0, on_exit="quiet", method="RK45")
    assert a.funnel_exit is not None and b.funnel_exit is not None
    assert a.funnel_exit.time == pytest.approx(b.funnel_exit.time, abs=1e-9)
    assert (a.funnel_exit.step, a.funnel_exit.channel) == (b.funnel_exit.step,
                                                           b.funnel_exit.channel)


def test_too_slow_sampling_is_reported_at_the_exit():
    sc, loop = paper_sampled(1e-3)
    with pytest.warns(bm.FunnelExitWarning, match="funnel exit"):
        resp = simulate_sampled(loop, T1, sc.X0)
    ex = resp.funnel_exit
    assert not resp.success and 0.2 < ex.time < 0.5 and resp.t[-1] == ex.time
    # |xi| = 1 at the reported instant, recomputed from the returned state by the law
    lab = resp.output_labels
    x = resp.outputs[:4, -1]
    sigma = resp.outputs[lab.index("sigma"), -1]
    u_in = np.concatenate([x, paper_reference(ex.time), [sigma]])
    xi = sc.law.signals(ex.time, u_in).xi
    assert np.max(np.abs(xi)) == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.isfinite(resp.outputs))
    with pytest.raises(bm.FunnelExitError):
        simulate_sampled(loop, T1, sc.X0, on_exit="raise")


def test_sampled_baselines_compose():
    """Sampled LQR and PID (static gain, Euler-discretized PID) on the paper plant."""
    for name in ("lqr", "pid"):
        sc = bm.paper_example(name)
        ctrl = sampled_controller(sc.law, sc.saturation, None, sc.reference, dt=1e-3,
                                  blocks=sc.blocks)
        x0c = bm.blocks.linear.loop_initial_state(ctrl, sc.reference(0.0))  # filter at rest
        resp = simulate_sampled(SampledLoop(sc.plant, ctrl), T1, sc.X0[:4], controller_X0=x0c)
        cont = bm.simulate(sc.closed_loop, T1, sc.X0)
        assert resp.success
        assert np.max(np.abs(resp.states[:4] - cont.states[:4])) < 0.05


def test_bad_inputs():
    sc = bm.paper_example()
    with pytest.raises(ValueError, match="dt must be a finite sample period"):
        sampled(sc.law, -1.0)
    with pytest.raises(TypeError, match="dt must be a sample period"):
        sampled(sc.law, True)
    with pytest.raises(TypeError, match="interconnection"):
        sampled(sc.closed_loop, 0.1)
    with pytest.raises(ValueError, match="already discrete"):
        sampled(sampled(sc.law, 0.1), 0.1)
    with pytest.raises(TypeError, match="reference must be a callable"):
        sampled_controller(sc.law, sc.saturation, sc.sigma, None, dt=0.1)
    ctrl = sampled_controller(sc.law, sc.saturation, sc.sigma, sc.reference, dt=1e-3)
    with pytest.raises(ValueError, match="must be discrete-time"):
        SampledLoop(sc.plant, sc.law)
    with pytest.raises(ValueError, match="must be continuous-time"):
        SampledLoop(sampled(sc.plant, 0.1), ctrl)
    with pytest.raises(ValueError, match="does not output"):
        SampledLoop(bm.paper_plant(output="xp"), ctrl)
    loop = SampledLoop(sc.plant, ctrl)
    with pytest.raises(ValueError, match="method must be one of"):
        simulate_sampled(loop, T1, sc.X0, method="euler")
    with pytest.raises(ValueError, match="substeps"):
        simulate_sampled(loop, T1, sc.X0, substeps=0)
    with pytest.raises(ValueError, match="X0 must hold the 4 states"):
        simulate_sampled(loop, T1, [0.0, 1.0])
    with pytest.raises(ValueError, match="outside the funnels"):
        simulate_sampled(loop, T1, [3.0, 1.6, 0.0, 0.0])
    with pytest.raises(TypeError, match="SampledLoop"):
        simulate_sampled(sc.closed_loop, T1, sc.X0)


def test_wall_time_budget_stops_the_run():
    sc, loop = paper_sampled(1e-5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", bm.SolverWarning)
        resp = simulate_sampled(loop, T1, sc.X0, max_wall_time=0.2)
    assert not resp.success and "max_wall_time" in resp.message
    assert resp.t[-1] < 1.0


def test_condition_c1_is_checked_under_parameter_overrides():
    _, loop = paper_sampled(1e-3)
    with pytest.raises(ValueError, match=r"condition \(c1\)"):
        simulate_sampled(loop, T1, PAPER_X0, params={"sigma.uhat": 30.0})


def test_cvode_and_max_steps_run_through_the_same_driver():
    """simulate_sampled takes simulate's options: CVODE between samples finds the exit rk4
    finds, and a step budget ends the run as it ends simulate's."""
    _, loop = paper_sampled(1e-3)
    a = simulate_sampled(loop, T1, PAPER_X0, on_exit="quiet")
    c = simulate_sampled(loop, T1, PAPER_X0, on_exit="quiet", method="CVODE", rtol=1e-9,
                         atol=1e-11)
    assert c.funnel_exit is not None
    assert c.funnel_exit.time == pytest.approx(a.funnel_exit.time, abs=1e-6)
    assert (c.funnel_exit.step, c.funnel_exit.channel) == (a.funnel_exit.step,
                                                           a.funnel_exit.channel)
    with pytest.warns(bm.SolverWarning, match="step budget max_steps=25"):
        cut = simulate_sampled(loop, T1, PAPER_X0, max_steps=25)
    assert not cut.success and cut.solver_stats.samples <= 26 and cut.t[-1] < a.t[-1]


def _held_integrator(dt, K, plant):
    """`plant` (input ``usat[0]``, output ``x1[0]``) under u_k = -K x1(t_k), held."""
    ctrl = ct.nlsys(None, lambda t, x, u, p: -K * u, inputs=["x1[0]"], outputs=["usat[0]"],
                    dt=dt, name="p")
    return SampledLoop(plant, ctrl)


def _exact_held_run(x0, K, t, rate):
    """x' = rate(t) u with u_k = -K x_k held on [t_k, t_k+1): x_{k+1} = x_k + u_k times
    the integral of `rate` over the period, taken here on each side of its one jump."""
    x = [x0]
    for a, b in zip(t[:-1], t[1:], strict=True):
        x.append(x[-1] - K * x[-1] * rate(a, b))
    return np.array(x)


def test_a_blocks_jump_between_samples_restarts_the_plant_and_holds_the_command():
    """An actuator losing 40% at t = 0.125 s, between the samples at 0.1 and 0.15 s:
    x' = lambda(t) u, u_k = -K x_k. The run restarts at the jump (the block declares it)
    and the controller still updates only at the samples, so RK4 is exact on each piece
    (fails before: one RK4 step across the jump, or a controller update at the jump)."""
    from bmppc_control.blocks.faults import actuator_effectiveness, step_change

    K, dt, x0, tj = 3.0, 0.05, 2.0, 0.125
    plant = ct.interconnect(
        [actuator_effectiveness(step_change(tj, 1.0, 0.6), 1),
         bm.strict_feedback_plant(f=[lambda t, x: np.zeros(1)], g=[lambda t, x: np.eye(1)],
                                  m=1, input="ua")],
        inputs=["usat[0]"], outputs=["x1[0]"])
    t = np.arange(0, 11) * dt

    def lam_integral(a, b):
        return 1.0 * (min(b, tj) - min(a, tj)) + 0.6 * (max(b, tj) - max(a, tj))

    resp = simulate_sampled(_held_integrator(dt, K, plant), t, [x0])
    assert resp.success and resp.solver_stats.samples == 10
    want = _exact_held_run(x0, K, t, lam_integral)
    np.testing.assert_allclose(resp.states[0], want, rtol=1e-12, atol=1e-14)
    # the state at the jump itself: the held command, the old effectiveness
    mid = simulate_sampled(_held_integrator(dt, K, plant), [0.0, 0.1, tj, 0.15], [x0])
    x_k = want[2]
    assert mid.states[0, 2] == pytest.approx(x_k - K * x_k * (tj - 0.1), rel=1e-12)


def test_declared_breakpoints_cut_the_sampled_run_as_they_cut_simulate():
    """A jump in a user's f that no block declares: breakpoints= restarts the plant
    there (RK4 exact on each piece, against the hand recursion); without it one RK4
    step crosses the jump and misses."""
    K, dt, x0, tj = 2.0, 0.1, 1.0, 0.23
    plant = bm.strict_feedback_plant(
        f=[lambda t, x: np.array([1.0 if t >= tj else 0.0])], g=[lambda t, x: np.eye(1)], m=1)
    loop = _held_integrator(dt, K, plant)
    t = np.arange(0, 6) * dt
    want = [x0]                   # x' = d(t) + u_k: x_{k+1} = x_k + u_k dt + (time past tj)
    for a, b in zip(t[:-1], t[1:], strict=True):
        want.append(want[-1] * (1 - K * (b - a)) + max(b, tj) - max(a, tj))
    cut = simulate_sampled(loop, t, [x0], breakpoints=[tj])
    plain = simulate_sampled(loop, t, [x0])
    np.testing.assert_allclose(cut.states[0], want, rtol=1e-12, atol=1e-14)
    assert np.max(np.abs(plain.states[0] - want)) > 1e-3
    assert cut.solver_stats.samples == plain.solver_stats.samples == 5
    with pytest.raises(TypeError, match="breakpoints must be an array of times"):
        simulate_sampled(loop, t, [x0], breakpoints=["later"])
    with pytest.raises(ValueError, match="breakpoints must be finite"):
        simulate_sampled(loop, t, [x0], breakpoints=[np.nan])


def test_step_options_and_the_response_options_are_simulates():
    """max_step bounds the RK4 steps as substeps does (the same nodes, the same run),
    first_step is refused for the fixed-step method, and max_step reaches an adaptive
    one; return_x and squeeze shape the response as simulate's."""
    _, loop = paper_sampled(1e-3)
    t = np.linspace(0.0, 0.1, 11)
    four = simulate_sampled(loop, t, PAPER_X0, substeps=4)
    bounded = simulate_sampled(loop, t, PAPER_X0, max_step=1e-3 / 3.5)
    assert np.array_equal(four.states, bounded.states)
    assert bounded.solver_stats.nfev == four.solver_stats.nfev
    with pytest.raises(ValueError, match="first_step applies to the adaptive methods"):
        simulate_sampled(loop, t, PAPER_X0, first_step=1e-4)
    with pytest.raises(ValueError, match="max_step must be a finite number"):
        simulate_sampled(loop, t, PAPER_X0, max_step=-1.0)
    free = simulate_sampled(loop, t, PAPER_X0, method="RK45")
    small = simulate_sampled(loop, t, PAPER_X0, method="RK45", max_step=1e-4, first_step=1e-5)
    assert small.solver_stats.nfev > free.solver_stats.nfev
    np.testing.assert_allclose(small.states, free.states, atol=1e-5)
    tt, y, x = simulate_sampled(loop, t, PAPER_X0, return_x=True)
    assert x.shape == four.states.shape and y.shape == four.outputs.shape


def test_simulate_sampled_takes_every_run_option_of_simulate_with_its_default():
    """The options of a run (not of what evaluates a continuous loop: its inputs, the
    compiled form, python-control's solver keywords, the method) are shared."""
    import inspect

    from bmppc_control.simulation.options import DEFAULT_ATOL, DEFAULT_RTOL

    cont = inspect.signature(bm.simulate).parameters
    samp = inspect.signature(simulate_sampled).parameters
    continuous_only = {"sys", "T", "X0", "inputs", "compiled", "solve_ivp_kwargs", "method",
                       "kwargs"}
    shared = set(cont) - continuous_only
    assert shared <= set(samp), sorted(shared - set(samp))
    resolved = {"rtol": DEFAULT_RTOL, "atol": DEFAULT_ATOL}    # simulate's None means these
    for name in sorted(shared):
        assert samp[name].default == resolved.get(name, cont[name].default), name


def test_a_sampled_block_is_bound_once_by_the_ordered_pass(monkeypatch):
    """sampled() gives a copy whose callbacks are its own, so the controller's ordered
    pass binds the sampled law once per parameter dict, as it binds a continuous one
    (before, the copy kept the original's callbacks and bound at every call), and with
    the same result as python-control's own evaluation of the copy."""
    from bmppc_control.simulation.diagram import OrderedDiagram

    sc = bm.paper_example()
    ctrl = sampled_controller(sc.law, sc.saturation, sc.sigma, paper_reference, dt=1e-3)
    law = next(b for b in ctrl.syslist if isinstance(b, bm.PPCLaw))
    assert law.outfcn.__self__ is law and law is not sc.law
    ctrl._update_params({})
    diagram = OrderedDiagram(ctrl)
    x, u = np.array([0.3]), np.array([-0.9, 1.5, 0.1, -0.2])
    first = diagram.evaluate(0.2, x, u)
    binds = []
    real = bm.PPCLaw.bind
    monkeypatch.setattr(bm.PPCLaw, "bind", lambda self, p: binds.append(self) or real(self, p))
    for _ in range(3):
        again = diagram.evaluate(0.2, x, u)
    assert binds == []
    for got, want in zip(again, first, strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(again[1], ctrl._out(0.2, x, u))
    np.testing.assert_array_equal(again[0], ctrl._rhs(0.2, x, u))


# --- the checks read a sampled-data response (issue 25, item 11) ------------------------------

def test_a_held_sampled_run_is_checked_and_reported_like_a_continuous_one():
    sc, loop = paper_sampled(2e-4)
    resp = simulate_sampled(loop, T1, sc.X0)
    assert resp.success and resp.funnel_exit is None
    lab = resp.output_labels
    x = resp.outputs[[lab.index(s) for s in sc.plant.output_labels]]
    sigma = resp.outputs[lab.index("sigma")]
    # e[j] = x1[j](t) - yd_j(t), as closed_loop's error junction, on the live plant state
    e = resp.outputs[[lab.index(f"e[{j}]") for j in range(2)]]
    np.testing.assert_array_equal(e, x[:2] - np.array([paper_reference(t) for t in T1]).T)
    chk = bm.check_response(resp, sc.law)
    assert chk.status == "held" and chk.valid_until == 1.0
    rep = bm.constraint_report(resp, sc.law, sc.sigma)
    assert rep.held and str(rep).startswith("HELD: run on [0, 1] s")
    assert rep.theorem2_held is True
    # independent: xi_{i,j} of (12)/(15) by hand on the live x(t) and the held sigma_k, the
    # values the run's own funnel watch judged between the samples
    by_hand = np.array([[[c[2], c[3]] for c in paper_signals(t, np.r_[x[:, k], sigma[k]])]
                        for k, t in enumerate(T1)])             # (N, channel, step)
    np.testing.assert_allclose(rep.xi, by_hand.transpose(2, 1, 0), rtol=0, atol=1e-12)
    assert np.max(np.abs(by_hand)) < 1


def test_a_sampled_run_that_leaves_its_funnel_is_reported_as_an_exit():
    sc, loop = paper_sampled(1e-3)
    resp = simulate_sampled(loop, T1, sc.X0, on_exit="quiet")
    ex = resp.funnel_exit
    assert ex is not None
    for chk in (bm.check_response(resp, sc.law), bm.constraint_report(resp, sc.law).check):
        assert chk.status == "exit" and chk.exit == ex and chk.valid_until == ex.time
    assert bm.constraint_report(resp, sc.law, sc.sigma).held is False
