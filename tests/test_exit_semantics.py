"""One definition of a funnel exit, on every path and method (issue 25, items 1-7).

An exit is ``|xi_{i,j}|`` reaching 1 (or a funnel <= 0), located by root finding
on xi and reported at the crossing with the step that crossed; a margin that
stays positive, however small, is a hold. Each number is checked against the
hand-written loops of ``independent.py`` (scipy Radau, the law written out,
crossings found by ``solve_ivp``'s events on the unguarded xi).
"""

import math

import control as ct
import numpy as np
import pytest
from independent import GenericLoop, solve_paper

from bmppc_control import (
    ExponentialPerformance,
    FunnelExitWarning,
    FunnelLaw,
    FunnelMarginWarning,
    PPCSignals,
    SolverWarning,
    check_response,
    closed_loop,
    paper_example,
    ppc_law,
    saturation,
    sigma_generator,
    simulate,
    strict_feedback_plant,
)
from bmppc_control.blocks.faults import step_change

# ---- item 1: a loop that rides its boundary in deep saturation holds ------------------


def _paper_oracle(ubar):
    f = [lambda t, x: np.zeros(2),
         lambda t, x: -x[2:4] - np.array([2 * x[0] - x[1] + x[0] ** 3 + math.sin(t),
                                          2 * x[1] - x[0] + x[1] ** 3 + math.cos(t)])]
    return GenericLoop(2, 2, f, [lambda t, x: np.eye(2)] * 2,
                       lambda t: np.array([math.sin(t), math.cos(t)]), [[2.01] * 2] * 2,
                       [[0.01] * 2] * 2, 1.0, [1.0, 1.0], [[0.8, 0.8], [1.0, 1.0]], 4.1, 10.0,
                       0.02, 20.0, ubar)


@pytest.mark.parametrize("compiled", [False, True])
def test_a_loop_riding_its_boundary_in_deep_saturation_holds(compiled):
    """ubar = 1e-3: sigma widens the funnels as fast as the deficiency grows, and the
    loop rides its step-2 boundary at a margin of about 1e-9 without crossing it (the
    oracle at rtol 1e-8). A hold, with a warning that the margin is below rtol."""
    sc, T = paper_example(), np.linspace(0, 2, 201)
    oracle = _paper_oracle(1e-3)
    sol = oracle.solve([-1.0, 1.6, 0.0, 0.0, 0.0], T, rtol=1e-8, atol=1e-10)
    assert sol.status == 0 and sol.t_events[0].size == 0
    want = min(1 - max(abs(v) for v in oracle.laws(t, z)[1]) for t, z in zip(sol.t, sol.y.T,
                                                                             strict=True))
    assert 1e-10 < want < 1e-8
    with pytest.warns(FunnelMarginWarning, match="below what rtol = 1e-08 resolves"):
        resp = simulate(sc.closed_loop, T, sc.X0, params={"sat.ubar": 1e-3}, rtol=1e-8,
                        atol=1e-10, compiled=compiled)
    assert resp.solver_stats.path == ("compiled" if compiled else "ordered")
    assert resp.success and resp.status == "finished" and resp.funnel_exit is None
    assert resp.min_margin == pytest.approx(want, rel=0.05)
    np.testing.assert_allclose(resp.x, sol.y, atol=1e-5)
    assert check_response(resp, sc.law).held


# ---- item 2: the initial check and the exit rule agree -------------------------------


def _integrator_loop(ubar=1.0):
    plant = strict_feedback_plant([lambda t, x: np.zeros(1)], [lambda t, x: np.eye(1)], m=1)
    rho = ExponentialPerformance(1.0, 0.05, 1.0)
    law = ppc_law(1.0, 1.0, 1.0, [rho], m=1)
    loop = closed_loop(plant, law, saturation(ubar, m=1), sigma_generator(1, 1.0, 1.0, 0.0, 10.0),
                       reference=lambda t: np.zeros(1))
    oracle = GenericLoop(1, 1, [lambda t, x: np.zeros(1)], [lambda t, x: np.eye(1)],
                         lambda t: np.zeros(1), [[1.0]], [[0.05]], 1.0, [1.0], [[1.0]], 1.0,
                         1.0, 0.0, 10.0, ubar)
    return loop, law, oracle


def test_an_initial_state_just_inside_its_funnel_is_accepted_and_holds():
    """x' = sat(u), |xi(0)| = 1 - 1e-9, moving inward: the initial check accepts it, and
    the run holds (the old step-end rule called it an exit at t = 1.2e-8 s)."""
    loop, law, oracle = _integrator_loop()
    T = np.linspace(0, 1, 101)
    x0 = 1.0 - 1e-9
    with pytest.warns(FunnelMarginWarning):
        resp = simulate(loop, T, [x0], rtol=1e-8, atol=1e-10)
    assert resp.success and resp.funnel_exit is None
    assert resp.margin[0] == pytest.approx(1e-9, rel=1e-6) and np.all(resp.margin > 0)
    sol = oracle.solve([x0, 0.0], T, rtol=1e-8, atol=1e-10)
    assert sol.status == 0
    np.testing.assert_allclose(resp.x, sol.y, atol=1e-6)


@pytest.mark.parametrize("x0", [1.0, 1.0 + 1e-9])
def test_an_initial_state_on_or_beyond_its_boundary_is_refused(x0):
    loop, _, _ = _integrator_loop()
    with pytest.raises(ValueError, match=r"outside the funnels \(\|xi\(0\)\| >= 1\)"):
        simulate(loop, [0.0, 1.0], [x0])


# ---- item 3: every method reports the crossing itself, and no point past it ----------


@pytest.fixture(scope="module")
def standard_ppc_exit():
    ref = solve_paper(np.linspace(0, 1, 101), modified=False, rtol=1e-12, atol=1e-14)
    assert ref.status == 1
    return float(ref.t_events[0][0])


@pytest.mark.parametrize("method", ["Radau", "CVODE", "BDF", "LSODA", "RK45"])
@pytest.mark.parametrize(("rtol", "bound"), [(1e-6, 5e-5), (1e-8, 1e-6)])
def test_exit_times_agree_with_the_oracle_on_every_method(standard_ppc_exit, method, rtol,
                                                          bound):
    """Standard PPC on Section V leaves its step-2 funnel at 0.32767 s. At rtol 1e-8 every
    method is within 1e-6 s of the oracle (at rtol 1e-12); at the defaults within 5e-5 s
    (measured: 1.5e-5 for CVODE, the widest). The response ends at the crossing, where
    |xi| >= 1, with no point past it."""
    sc = paper_example("standard_ppc")
    with pytest.warns(FunnelExitWarning):
        resp = simulate(sc.closed_loop, np.linspace(0, 1, 101), sc.X0, method=method,
                        rtol=rtol, atol=rtol * 1e-2)
    ex = resp.funnel_exit
    assert resp.status == "exit" and (ex.step, ex.channel) == (2, 1)
    assert abs(ex.time - standard_ppc_exit) < bound
    assert 1.0 <= abs(ex.xi) < 1.0 + 1e-9
    assert resp.t[-1] == ex.time and np.all(resp.t[:-1] < ex.time)
    assert resp.margin[-1] <= 0 and np.all(resp.margin[:-1] > 0)


def test_the_compiled_radau_exit_agrees_with_the_oracle(standard_ppc_exit):
    sc = paper_example("standard_ppc")
    with pytest.warns(FunnelExitWarning):
        resp = simulate(sc.closed_loop, np.linspace(0, 1, 101), sc.X0, rtol=1e-8, atol=1e-10,
                        compiled=True)
    assert resp.solver_stats.path == "compiled"
    assert abs(resp.funnel_exit.time - standard_ppc_exit) < 1e-6
    assert 1.0 <= abs(resp.funnel_exit.xi) < 1.0 + 1e-9 and resp.t[-1] == resp.funnel_exit.time


# ---- items 4-6: a jump of the reference ----------------------------------------------


def _jump_loop(reference):
    """x1' = x2, x2' = -x2 + sat(u), ubar 20; the output funnel is 0.067 wide at t = 2 s,
    where the reference jumps by 1: a certain exit of step 1 there."""
    plant = strict_feedback_plant([lambda t, x: np.zeros(1), lambda t, x: -x[1:2]],
                                  [lambda t, x: np.eye(1)] * 2, m=1)
    rho = [ExponentialPerformance(1.0, 0.05, 2.0), ExponentialPerformance(4.0, 0.5, 2.0)]
    law = ppc_law([2.0, 2.0], [1.0, 1.0], 2.0, rho, m=1)
    return closed_loop(plant, law, saturation(20.0, m=1), sigma_generator(1, 5.0, 2.0, 0.0, 20.0),
                       reference=reference), law


@pytest.fixture(scope="module")
def xi_at_the_jump():
    """xi_1 at t = 2 s just after the jump to -0.5, from the oracle's state at 2 s."""
    ref = GenericLoop(2, 1, [lambda t, x: np.zeros(1), lambda t, x: -x[1:2]],
                      [lambda t, x: np.eye(1)] * 2, lambda t: np.array([0.5]), [[1.0], [4.0]],
                      [[0.05], [0.5]], 2.0, [2.0, 2.0], [[1.0], [1.0]], 2.0, 5.0, 0.0, 20.0, 20.0)
    sol = ref.solve([0.5, 0.0, 0.0], [0.0, 2.0], rtol=1e-10, atol=1e-12)
    x1, _, s = sol.y[:, -1]
    rho1 = (1.0 - 0.05) * math.exp(-4.0) + 0.05
    return (x1 + 0.5) / (rho1 + s / 2.0)


def _jump_down(t):
    return np.array([0.5 if t < 2.0 else -0.5])


@pytest.mark.parametrize(("method", "compiled"), [("Radau", False), ("Radau", True),
                                                  ("RK45", False), ("BDF", False),
                                                  ("CVODE", False), ("LSODA", False)])
def test_a_declared_reference_jump_is_an_exit_of_the_output_funnel_at_the_jump(
        xi_at_the_jump, method, compiled):
    """step_change declares its instant and the reference block passes it on (a compiled
    loop takes a plain function, with the instant as breakpoints=), so the run restarts
    there, finds the funnel left at the jump itself and blames step 1: step 2's xi at that
    instant is a value made by the guard (4.9e10 with the old one)."""
    if compiled:
        loop, law = _jump_loop(_jump_down)
        extra = {"breakpoints": [2.0], "compiled": True}
    else:
        loop, law = _jump_loop(step_change(2.0, [0.5], [-0.5]))
        extra = {"compiled": False}
    with pytest.warns(FunnelExitWarning, match="t = 2 s: step i=1, channel j=0"):
        resp = simulate(loop, np.linspace(0, 4, 401), [0.5, 0.0], method=method, **extra)
    assert resp.solver_stats.path == ("compiled" if compiled else "ordered")
    ex = resp.funnel_exit
    assert ex.time == 2.0 and (ex.step, ex.channel) == (1, 0)
    assert ex.xi == pytest.approx(xi_at_the_jump, rel=1e-5)
    check = check_response(resp, law)
    assert check.status == "exit" and check.exit.step == 1


@pytest.mark.parametrize("method", ["LSODA", "Radau", "CVODE"])
def test_an_undeclared_jump_is_an_exit_reported_after_it_not_before(xi_at_the_jump, method):
    """A square-wave reference the loop does not declare: the crossing is bracketed down to
    the jump, and the instant reported is the first one found with the funnel left (the old
    root estimate fell a hair before it, with |xi| = 0 there)."""
    def square(t):
        return np.array([0.5 if (t % 4.0) < 2.0 else -0.5])

    loop, _ = _jump_loop(square)
    with pytest.warns(FunnelExitWarning, match="step i=1, channel j=0"):
        resp = simulate(loop, np.linspace(0, 4, 401), [0.5, 0.0], method=method)
    ex = resp.funnel_exit
    assert 2.0 <= ex.time <= 2.0 + 1e-12 and resp.t[-1] == ex.time
    assert ex.xi == pytest.approx(xi_at_the_jump, rel=1e-4)


# ---- item 7: the budgets bound CVODE too ---------------------------------------------


def _chatter():
    """x' = -1e200 sign(x) from t = 0.5 s: the steps shrink until t + h = t."""
    return ct.nlsys(lambda t, x, u, p: [-1e200 * np.sign(x[0]) if t > 0.5 else -x[0]],
                    lambda t, x, u, p: x, inputs=0, outputs=["y"], states=["x"], name="chatter")


def test_cvode_stops_at_its_step_budget_where_it_cannot_advance():
    with pytest.warns(SolverWarning, match=r"step budget max_steps=3000 used up at t = 0\.5"):
        resp = simulate(_chatter(), np.linspace(0, 1, 11), [1.0], method="CVODE",
                        max_steps=3000)
    assert resp.status == "budget" and resp.solver_stats.nsteps == 3000
    assert "max_steps=3000" in resp.message and resp.t[-1] == pytest.approx(0.5)


def test_cvode_without_a_budget_fails_where_it_cannot_advance_instead_of_grinding():
    with pytest.warns(SolverWarning, match=r"^CVODE: .*\(at t = 0\.5"):
        resp = simulate(_chatter(), np.linspace(0, 1, 11), [1.0], method="CVODE")
    assert resp.status == "failed" and not resp.success
    # one call of CvodeStepper.MAX_CALL_STEPS steps that cannot move t, maybe one before it
    assert resp.solver_stats.nsteps <= 2 * 5000 + 100 and resp.t[-1] == pytest.approx(0.5)


def test_an_initial_state_outside_names_only_the_step_that_is_out():
    """x1(0) = 3.1 leaves step 1 of channel 1 (|x - yd| = 2.1 > 2.01); its alpha_1 is then
    undefined and step 2's xi is the guard's, so the message names step 1 alone."""
    sc = paper_example()
    with pytest.raises(ValueError, match="outside the funnels") as info:
        simulate(sc.closed_loop, [0.0, 1.0], [-1.0, 3.1, 0.0, 0.0])
    assert "step i=1, channel j=1" in str(info.value)
    assert "step i=2, channel j=1" not in str(info.value)


class _RideThenLeave(FunnelLaw):
    """Test double: |xi| rides at 1 - 1e-9 on [0.2, 0.6), then grows through 1 at 0.7 s."""

    n, m = 1, 1

    def signals(self, t, u_in, params=None):
        ride = 0.5 + 2.5 * t if t < 0.2 else 1 - 1e-9 if t < 0.6 else 1 - 1e-9 + (t - 0.6) * 1e-8
        return PPCSignals(np.array([[ride]]), np.zeros((1, 1)), np.ones((1, 1)))


def test_an_exit_after_a_ride_below_rtol_says_the_tolerances_do_not_resolve_it():
    """A crossing after a stretch whose margin (1e-9) is below rtol: the exit's message
    says the tolerances did not resolve that stretch."""
    law = _RideThenLeave(None, lambda t, x, u, p: np.zeros(1), inputs=["x1[0]"],
                         outputs=["u[0]"], name="ride")
    plant = ct.nlsys(lambda t, x, u, p: -x + u, None, inputs=["u[0]"], states=["x1[0]"],
                     outputs=["x1[0]"], name="p")
    loop = ct.interconnect([plant, law], inplist=[], outlist=["x1[0]"])
    note = r"before it, the funnel margin came within .* below what rtol = 1e-06 resolves"
    with pytest.warns(FunnelExitWarning, match=note):
        resp = simulate(loop, np.linspace(0, 1, 101), [1.0])
    # xi moves 1e-8 per second near 1, where its spacing is 1.1e-16: the crossing instant
    # is resolved to about 1e-8 s
    assert resp.funnel_exit.time == pytest.approx(0.7, abs=1e-7)


def test_an_excursion_seen_only_at_an_output_time_is_located_on_every_method():
    """A reference bump of 2 ms peaks on the output time 0.5 s; x stays at 0 (ubar 1e-14),
    so |xi_1| = yd(t) / rho(t) crosses 1 where 0.8 exp(-((t - 0.5)/1e-3)^2) = rho(t)."""
    from scipy.optimize import brentq

    def yd(t):
        return np.array([0.8 * math.exp(-(((t - 0.5) / 1e-3) ** 2))])

    def rho(t):
        return 0.95 * math.exp(-t) + 0.05

    t_cross = brentq(lambda t: yd(t)[0] - rho(t), 0.49, 0.5, xtol=1e-15)
    plant = strict_feedback_plant([lambda t, x: np.zeros(1)], [lambda t, x: np.eye(1)], m=1)
    law = ppc_law(1.0, 1e-300, 1.0, [ExponentialPerformance(1.0, 0.05, 1.0)], m=1)
    loop = closed_loop(plant, law, saturation(1e-14, m=1),
                       sigma_generator(1, 1.0, 1.0, 0.0, 10.0), reference=yd)
    for method in ("Radau", "RK45", "LSODA", "CVODE"):
        with pytest.warns(FunnelExitWarning):
            resp = simulate(loop, np.linspace(0, 1, 11), [0.0], method=method, compiled=False)
        assert resp.funnel_exit.time == pytest.approx(t_cross, abs=1e-9), method
        assert resp.t[-1] == resp.funnel_exit.time


def test_a_controller_that_diverges_at_its_samples_ends_the_run_as_a_failure():
    """A sampled PID whose back-calculation is far faster than its period (tt = 1e-5 s at
    dt = 0.05 s: the forward-Euler factor 1 - dt/tt = -4999 per sample) overflows at its
    updates: the run stops with status "failed" and says so, instead of a traceback from
    the solver's start."""
    import warnings

    import bmppc_control as bm
    from bmppc_control.paper.example import paper_reference

    pid = bm.pid_controller(25.0, 27.0, 8.0, m=2, tt=1e-5)
    loop = bm.sampled_loop(bm.paper_plant(), pid, bm.saturation(5.0, m=2), None,
                           paper_reference, dt=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", bm.SolverWarning)
        resp = bm.simulate_sampled(loop, np.linspace(0.0, 10.0, 1001), [-1.0, 1.6, 0.0, 0.0],
                                   method="Radau", on_exit="quiet")
    assert not resp.success and resp.status == "failed"
    assert "not finite" in resp.message and resp.funnel_exit is None
    assert np.all(np.isfinite(resp.x))
