"""Funnel exits are detected, reported and end the run; guarded evaluations stay finite."""


import control as ct
import numpy as np
import pytest
from independent import solve_paper

from bmppc_control import (
    FunnelExitError,
    FunnelExitWarning,
    FunnelLaw,
    PPCSignals,
    SampledReferenceWarning,
    check_response,
    paper_example,
    paper_reference,
    reference_signal,
    simulate,
)

T = np.linspace(0.0, 20.0, 2001)


def standard_ppc_loop():
    """The Section V loop with sigma held at 0 (standard PPC, no generator)."""
    sc = paper_example()
    zero = ct.nlsys(None, lambda t, x, u, p: np.zeros(1), inputs=0, outputs=["sigma"],
                    name="zero")
    err = ct.summing_junction(inputs=["x1", "-yd"], output="e", dimension=2, name="error")
    outs = [*sc.closed_loop.output_labels]
    loop = ct.interconnect([sc.plant, sc.saturation, sc.law, err, reference_signal(
        paper_reference, 2), zero], inplist=[], outlist=outs, outputs=outs)
    return sc, loop


def test_standard_ppc_exit_matches_independent_event():
    ref = solve_paper(T, modified=False)
    assert ref.status == 1
    t_exit = ref.t_events[0][0]
    assert 0.3 < t_exit < 0.36  # the paper's Section II motivation: an early exit
    sc, loop = standard_ppc_loop()
    with pytest.warns(FunnelExitWarning, match=r"t = 0\.32\d+ s: step i=2, channel j=1"):
        resp = simulate(loop, T, sc.X0)
    assert resp.success is False
    assert "step i=2, channel j=1" in resp.message
    ex = resp.funnel_exit
    assert (ex.step, ex.channel, ex.law) == (2, 1, "ppc")
    assert ex.time == pytest.approx(t_exit, abs=1e-5)
    assert abs(ex.xi) == pytest.approx(1.0, abs=1e-6)
    # the response runs up to the exit instant, no further, and is finite
    assert resp.t[-1] == pytest.approx(t_exit, abs=1e-5)
    assert np.all(resp.t[:-1] < t_exit) and np.all(np.isfinite(resp.outputs))
    # prompt: the solver did not grind on with tiny steps near the boundary
    assert resp.solver_stats.nsteps < 200


def test_on_exit_raise():
    sc, loop = standard_ppc_loop()
    with pytest.raises(FunnelExitError, match="step i=2") as info:
        simulate(loop, T, sc.X0, on_exit="raise")
    assert info.value.exit.step == 2
    assert info.value.response.t[-1] == pytest.approx(info.value.exit.time)


def test_guarded_law_is_finite_everywhere():
    sc = paper_example()
    law = sc.law
    rng = np.random.default_rng(0)
    for _ in range(200):
        u_in = rng.normal(scale=50.0, size=law.ninputs)
        u_in[-1] = rng.uniform(-100.0, 100.0)  # sigma values that make funnels non-positive
        assert np.all(np.isfinite(law.output(rng.uniform(0, 20), [], u_in)))
    # python-control's placeholder pass: all-zero inputs
    assert np.all(np.isfinite(law.output(0.0, [], np.zeros(law.ninputs))))
    # the closed loop's right-hand side stays finite far outside the funnels
    for _ in range(50):
        x = rng.normal(scale=20.0, size=sc.closed_loop.nstates)
        assert np.all(np.isfinite(sc.closed_loop.dynamics(rng.uniform(0, 20), x, [])))


def test_loose_tolerances_still_report_the_exit():
    sc, loop = standard_ppc_loop()
    with pytest.warns(FunnelExitWarning, match="funnel exit of law 'ppc'"):
        resp = simulate(loop, np.linspace(0, 2, 21), sc.X0, method="RK23", rtol=1e-2, atol=1e-2)
    assert resp.success is False and resp.funnel_exit is not None
    assert resp.funnel_exit.time < 0.5


class SpikeLaw(FunnelLaw):
    """Test double: |xi| exceeds 1 only for about 2 ms around t = 0.5."""

    n, m = 1, 1

    def signals(self, t, u_in, params=None):
        xi = np.array([[1.5 * np.exp(-(((t - 0.5) / 1e-3) ** 2))]])
        return PPCSignals(xi, -xi, np.ones((1, 1)))


def test_excursion_between_solver_steps_is_not_a_silent_success():
    law = SpikeLaw(None, lambda t, x, u, p: np.zeros(1), inputs=["x1[0]"], outputs=["u[0]"],
                   name="spike")
    plant = ct.nlsys(lambda t, x, u, p: -x + u, None, inputs=["u[0]"], states=["x1[0]"],
                     outputs=["x1[0]"], name="p")
    loop = ct.interconnect([plant, law], inplist=[], outlist=["x1[0]"])
    # seen at the output time 0.5, located at the spike's rising edge, where it is 1
    t_cross = 0.5 - 1e-3 * np.sqrt(np.log(1.5))
    with pytest.warns(FunnelExitWarning, match="law 'spike' at t = 0.49936"):
        resp = simulate(loop, np.linspace(0, 1, 11), [1.0])
    assert resp.success is False
    assert resp.funnel_exit.time == pytest.approx(t_cross, abs=1e-12)
    assert resp.t[-1] == resp.funnel_exit.time and resp.solver_stats.nsteps < 50


def test_solver_statistics_and_params_recorded():
    sc = paper_example()
    resp = simulate(sc.closed_loop, np.linspace(0, 1, 11), sc.X0)
    st = resp.solver_stats
    assert st.method == "Radau" and st.nfev > 0 and st.nsteps > 0 and st.njev > 0
    assert resp.params["sigma.beta"] == 10.0 and resp.params["ppc.mu"] == 4.1


def test_params_override_changes_the_run():
    sc = paper_example()
    t = np.linspace(0, 12, 121)
    base = simulate(sc.closed_loop, t, sc.X0)
    off = simulate(sc.closed_loop, t, sc.X0, params={"sigma.gamma": 0.0})
    s = base.outputs[base.output_labels.index("sigma")]
    s_off = off.outputs[off.output_labels.index("sigma")]
    # without the enhancement term sigma stays >= 0 (eq. (8) with gamma = 0)
    assert np.min(s_off) >= -1e-12 and np.min(s) < -0.01


def test_full_state_x0_and_loop_inputs():
    """A loop without a reference block takes yd as inputs; X0 may include sigma."""
    from bmppc_control import closed_loop

    sc = paper_example()
    loop = closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma)
    assert loop.input_labels == ["yd[0]", "yd[1]"]
    t = np.linspace(0, 2, 201)
    yd = np.array([np.sin(t), np.cos(t)])
    with pytest.warns(SampledReferenceWarning, match="interpolated linearly"):
        r1 = simulate(loop, t, np.append(sc.X0, 0.0), inputs=yd)
    r2 = simulate(sc.closed_loop, t, sc.X0)
    assert np.max(np.abs(r1.x - r2.x)) < 1e-4


def test_step_and_wall_time_budgets_end_the_run_cleanly():
    from bmppc_control import SolverWarning

    sc = paper_example()
    with pytest.warns(SolverWarning, match="step budget max_steps=40"):
        resp = simulate(sc.closed_loop, T, sc.X0, max_steps=40)
    assert resp.success is False and resp.funnel_exit is None
    assert resp.solver_stats.nsteps == 40 and 0 < resp.t[-1] < 20
    assert np.all(np.isfinite(resp.x))
    # the partial run equals the start of the full run on every grid point it reached,
    # and ends at the solver's last accepted step, between two grid points
    full = simulate(sc.closed_loop, T, sc.X0)
    on_grid = np.isin(resp.t, T)
    assert on_grid[:-1].all() and not on_grid[-1]
    np.testing.assert_array_equal(resp.x[:, :-1], full.x[:, :resp.t.size - 1])
    assert T[resp.t.size - 2] < resp.t[-1] < T[resp.t.size - 1]
    assert f"at t = {resp.t[-1]:.6g} s" in resp.message
    # a sparse grid: the stop is still where the budget ran out, not at t = 0
    with pytest.warns(SolverWarning, match="step budget"):
        sparse = simulate(sc.closed_loop, [0.0, 20.0], sc.X0, max_steps=40)
    assert sparse.t[-1] == resp.t[-1] and np.all(sparse.x[:, -1] == resp.x[:, -1])
    # well below the compiled run's whole time (about 0.05 s; the budget is checked
    # every 256 steps there)
    with pytest.warns(SolverWarning, match="wall-time budget"):
        r2 = simulate(sc.closed_loop, T, sc.X0, max_wall_time=0.005)
    assert r2.success is False and r2.t[-1] < 20
    for bad in (dict(max_steps=0), dict(max_steps=2.5), dict(max_wall_time=-1.0)):
        with pytest.raises(ValueError, match="max_"):
            simulate(sc.closed_loop, T, sc.X0, **bad)


class LateSpikeLaw(SpikeLaw):
    """Test double: a brief excursion at t = 0.5, then a real exit at t = 0.8."""

    def signals(self, t, u_in, params=None):
        spike = 1.5 * np.exp(-(((t - 0.5) / 1e-3) ** 2))
        xi = np.array([[max(spike, 1.25 * t)]])
        return PPCSignals(xi, -xi, np.ones((1, 1)))


def test_earliest_violation_wins_over_a_later_event():
    law = LateSpikeLaw(None, lambda t, x, u, p: np.zeros(1), inputs=["x1[0]"],
                       outputs=["u[0]"], name="late")
    plant = ct.nlsys(lambda t, x, u, p: -x + u, None, inputs=["u[0]"], states=["x1[0]"],
                     outputs=["x1[0]"], name="p")
    loop = ct.interconnect([plant, law], inplist=[], outlist=["x1[0]"])
    # the spike 1.5 exp(-((t - 0.5) / 1e-3)^2) reaches |xi| = 1 at 0.5 - 1e-3 sqrt(ln 1.5):
    # seen at the output time 0.5, and located between it and the last point inside
    t_cross = 0.5 - 1e-3 * np.sqrt(np.log(1.5))
    with pytest.warns(FunnelExitWarning, match="t = 0.49936"):
        resp = simulate(loop, np.linspace(0, 1, 11), [1.0])
    assert resp.funnel_exit.time == pytest.approx(t_cross, abs=1e-12)
    assert resp.t[-1] == resp.funnel_exit.time and abs(resp.funnel_exit.xi) >= 1


def flexible_joint():
    """A 4th-order single-channel chain (a flexible-joint arm) whose xi_2 runs into -1 at
    t = 1.3295 s; alpha_2 blows up there, so xi_3 and xi_4 reach 1 within nanoseconds."""
    from independent import GenericLoop

    from bmppc_control import (
        ExponentialPerformance,
        closed_loop,
        ppc_law,
        saturation,
        sigma_generator,
        strict_feedback_plant,
    )

    f = [lambda t, x: np.zeros(1), lambda t, x: np.array([-5.0 * np.sin(x[0]) - 40.0 * x[0]]),
         lambda t, x: np.zeros(1), lambda t, x: np.array([40.0 * (x[0] - x[2])])]
    g = [lambda t, x: np.eye(1), lambda t, x: 40.0 * np.eye(1), lambda t, x: np.eye(1),
         lambda t, x: np.eye(1)]
    k, c = [0.5, 0.25, 0.5, 1.0], [0.5, 2.0, 5.0, 20.0]
    rho0, rho_inf = (1.2, 2.02, 4.04, 10.1), (0.05, 2.0, 4.0, 10.0)

    def yd(t):
        return np.array([0.5 * np.sin(t)])

    rho = [ExponentialPerformance(a, b, 0.5) for a, b in zip(rho0, rho_inf, strict=True)]
    loop = closed_loop(strict_feedback_plant(f, g, 1), ppc_law(k, c, 4.1, rho, m=1),
                       saturation(2.5, m=1), sigma_generator(1, 10.0, 4.1, 0.0, 5.0),
                       reference=yd)
    ref = GenericLoop(4, 1, f, g, yd, [[r] for r in rho0], [[r] for r in rho_inf], 0.5, k,
                      [[v] for v in c], 4.1, 10.0, 0.0, 5.0, 2.5)
    return loop, ref


@pytest.fixture(scope="module")
def flexible_joint_exit():
    """The exit instant from the independent loop, located by root finding (Radau at
    rtol 1e-6: 0.2 s; at 1e-8 it takes 68 s and agrees to 1e-8 s)."""
    loop, ref = flexible_joint()
    sol = ref.solve([0.3, 0.0, 0.3, 0.0, 0.0], np.linspace(0, 1.5, 151), rtol=1e-6, atol=1e-8)
    assert sol.status == 1
    return loop, float(sol.t_events[0][0])


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize(("rtol", "atol"), [(1e-6, 1e-8), (1e-8, 1e-10), (1e-10, 1e-12)])
def test_a_run_into_a_funnel_boundary_ends_at_it_as_an_exit(flexible_joint_exit, compiled,
                                                             rtol, atol):
    """The chain runs into its boundary within nanoseconds on steps 2-4. At every
    tolerance the run locates the crossing, at the oracle's exit instant, in a few
    thousand steps at most: a tight Radau that cannot follow the margin's fall through
    3e-8 (at rtol 1e-8 and 1e-10) is taken on at looser tolerances from where it
    stalled, and crosses there (driver.RETRY_FACTOR)."""
    loop, t_exit = flexible_joint_exit
    assert t_exit == pytest.approx(1.3295, abs=1e-3)
    with pytest.warns(FunnelExitWarning, match="funnel exit of law 'ppc'"):
        resp = simulate(loop, np.linspace(0, 3, 301), [0.3, 0.0, 0.3, 0.0], rtol=rtol,
                        atol=atol, compiled=compiled)
    assert resp.status == "exit" and resp.success is False
    assert resp.solver_stats.nsteps < 3000
    assert resp.funnel_exit.time == pytest.approx(t_exit, abs=1e-6)
    assert resp.funnel_exit.step in (2, 3, 4) and abs(resp.funnel_exit.xi) >= 1
    assert resp.t[-1] == resp.funnel_exit.time and resp.min_margin <= 0
    law = next(b for b in loop.syslist if isinstance(b, FunnelLaw))
    assert check_response(resp, law).status == "exit"


def test_a_budget_stop_reports_the_work_done_on_every_stepper():
    from bmppc_control import SolverWarning

    sc = paper_example()
    for method in ("Radau", "CVODE"):
        with pytest.warns(SolverWarning, match="step budget max_steps=40"):
            resp = simulate(sc.closed_loop, T, sc.X0, max_steps=40, method=method)
        stats = resp.solver_stats
        # every accepted step takes at least one right-hand-side call
        assert stats.nsteps == 40 and stats.nfev >= 40, (method, stats)
