"""Every path through the one driver gives the same run: numpy or compiled, scipy or CVODE.

The paths differ only in what evaluates the loop and in the stepper; the
cuts, the funnel watch and the exit record are the driver's. Checked here:
declared breakpoints restart every path, with the same result on the numpy
and the compiled path; an exit is found at the same instant on both.
"""

import numpy as np
import pytest
from test_compiled import compilable_problem

from bmppc_control import FunnelExitWarning, closed_loop, paper_example, simulate
from bmppc_control.simulation import SimulationResponse

PATHS = [(False, "Radau"), (True, "Radau"), (False, "CVODE"), (True, "CVODE")]


def test_breakpoints_restart_every_path_and_give_the_same_run():
    sc = paper_example()
    t = np.linspace(0.0, 2.0, 201)
    cuts = [0.5, 1.0, 1.5]
    runs = {}
    for compiled, method in PATHS:
        cut = simulate(sc.closed_loop, t, sc.X0, compiled=compiled, method=method,
                       breakpoints=cuts)
        plain = simulate(sc.closed_loop, t, sc.X0, compiled=compiled, method=method)
        assert cut.solver_stats.path == ("compiled" if compiled else "ordered")
        assert cut.success and plain.success
        # the restarts are taken: they change the steps, so the run differs in its last bits
        assert not np.array_equal(cut.x, plain.x), (compiled, method)
        runs[compiled, method] = cut
    # the same run to rounding, which the steps amplify up to each method's own error
    # on this loop (docs/solvers.md: Radau 4.6e-6 on every state, CVODE 4.7e-4)
    for method, atol in (("Radau", 1e-6), ("CVODE", 1e-4)):
        numpy_run, fast_run = runs[False, method], runs[True, method]
        steps = numpy_run.solver_stats.nsteps, fast_run.solver_stats.nsteps
        assert abs(steps[0] - steps[1]) <= 0.05 * steps[0], (method, steps)
        np.testing.assert_allclose(fast_run.x, numpy_run.x, atol=atol)
    np.testing.assert_allclose(runs[False, "CVODE"].x[0:2], runs[False, "Radau"].x[0:2],
                               atol=1e-4)


def test_an_exit_is_found_at_the_same_instant_on_every_path():
    # the n = 3 exit problem of test_generic_plants, written so that numba compiles it
    loop, independent, x0 = compilable_problem(3, 2, 2.0)
    t = np.linspace(0.0, 3.0, 151)
    sol = independent.solve(np.append(x0, 0.0), t)
    assert sol.status == 1
    t_exit = float(sol.t_events[0][0])
    times = {}
    for compiled, method in PATHS[:2]:     # Radau, numpy and compiled (on CVODE: solvers.md)
        with pytest.warns(FunnelExitWarning, match="step i=3"):
            resp = simulate(loop, t, x0, rtol=1e-9, atol=1e-11, compiled=compiled,
                            method=method)
        assert isinstance(resp, SimulationResponse) and not resp.success
        assert resp.solver_stats.path == ("compiled" if compiled else "ordered")
        assert resp.t[-1] == resp.funnel_exit.time
        times[compiled] = resp.funnel_exit.time
    assert times[True] == pytest.approx(times[False], abs=1e-6)
    assert times[False] == pytest.approx(t_exit, abs=1e-6)


@pytest.mark.slow
def test_fault_and_noise_blocks_run_compiled_as_on_the_numpy_path():
    from bmppc_control.blocks.faults import actuator_effectiveness, sensor_noise, step_change
    from bmppc_control.paper.example import paper_plant, paper_reference

    sc = paper_example()

    def loop(std=1e-5):
        return closed_loop(paper_plant(input="ua", output="xp"), sc.law, sc.saturation,
                           sc.sigma, reference=paper_reference,
                           blocks=[actuator_effectiveness(step_change(1.0, 1.0, 0.6), 2),
                                   sensor_noise(std, 2, 2, dt=0.05, seed=4)])

    t = np.linspace(0.0, 3.0, 301)
    slow = simulate(loop(), t, sc.X0, compiled=False)
    fast = simulate(loop(), t, sc.X0, compiled=True)
    assert fast.solver_stats.path == "compiled" and slow.solver_stats.path == "ordered"
    assert slow.success and fast.success
    # the same noise samples and the same fault instant: the same run to the method's error
    np.testing.assert_allclose(fast.x, slow.x, atol=1e-6)
    # (the outputs include u, the law's high-gain function of the states)
    np.testing.assert_allclose(fast.outputs, slow.outputs, rtol=1e-4, atol=1e-6)
    # and the noise is there: without it the compiled run differs
    quiet = simulate(loop(0.0), t, sc.X0, compiled=True)
    assert np.max(np.abs(fast.x - quiet.x)) > 1e-7


def test_radau_by_name_and_scipys_radau_class_agree_on_a_compiled_loop():
    from scipy.integrate import Radau

    sc = paper_example()
    t = np.linspace(0.0, 2.0, 201)
    own = simulate(sc.closed_loop, t, sc.X0, compiled=True)              # compiled Radau IIA
    scipys = simulate(sc.closed_loop, t, sc.X0, compiled=True, method=Radau)
    assert own.solver_stats.path == scipys.solver_stats.path == "compiled"
    assert own.success and scipys.success
    # two implementations of one method: different steps, the same run to its tolerance
    assert own.solver_stats.nsteps != scipys.solver_stats.nsteps
    np.testing.assert_allclose(own.x, scipys.x, atol=1e-6)
