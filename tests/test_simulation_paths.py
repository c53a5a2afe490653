"""Every path through the one driver gives the same run: numpy or compiled, scipy or CVODE.

The paths differ only in what evaluates the loop and in the stepper; the
cuts, the funnel watch and the exit record are the driver's. Checked here:
declared breakpoints restart every path, with the same result on the numpy
and the compiled path; an exit is found at the same instant on both.
"""

import numpy as np
import pytest

from bmppc_control import (
    ExponentialPerformance,
    FunnelExitWarning,
    closed_loop,
    paper_example,
    ppc_law,
    saturation,
    sigma_generator,
    simulate,
    strict_feedback_plant,
)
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
    for method in ("Radau", "CVODE"):
        numpy_run, fast_run = runs[False, method], runs[True, method]
        steps = numpy_run.solver_stats.nsteps, fast_run.solver_stats.nsteps
        assert abs(steps[0] - steps[1]) <= 0.05 * steps[0], (method, steps)
        # the same steps to rounding: agreement at the solver's tolerance (rtol 1e-6)
        np.testing.assert_allclose(fast_run.x, numpy_run.x, atol=1e-6)
    np.testing.assert_allclose(runs[False, "CVODE"].x[0:2], runs[False, "Radau"].x[0:2],
                               atol=1e-4)


def three_step_exit_loop(m: int = 2):
    """A coupled 3-step plant whose third step leaves its funnel (c_3 too small for (c2)),
    written with functions numba compiles (closures over arrays only)."""
    rng = np.random.default_rng(300 + m)
    W = [rng.uniform(-1, 1, (m, m)) for _ in range(3)]

    def f_i():
        def f(t, xb):
            return -0.5 * xb[-m:] + 0.2 * np.sin(t + np.sum(xb)) * np.ones(m)
        return f

    def g_i(Wi):
        def g(t, xb):
            cpl = np.tanh(Wi * (1.0 + xb[:m].sum() + 0.3 * np.cos(t)))
            return 1.5 * np.eye(m) + 0.4 * (cpl - np.diag(np.diag(cpl)))
        return g

    plant = strict_feedback_plant([f_i() for _ in range(3)], [g_i(Wi) for Wi in W], m)
    rho = [ExponentialPerformance(1.5, 0.05, 1.0), ExponentialPerformance(6.0, 1.0, 1.0),
           ExponentialPerformance(12.0, 2.0, 1.0)]
    law = ppc_law([1.0, 0.5, 0.5], [0.5, 0.5, 0.02], 2.0, rho, m=m)
    loop = closed_loop(plant, law, saturation(2.0, m=m), sigma_generator(m, 5.0, 2.0, 0.0, 5.0),
                       reference=lambda t: 0.5 * np.sin(t + np.arange(m)))
    return loop, 0.2 * np.ones(3 * m)


def test_an_exit_is_found_at_the_same_instant_on_every_path():
    loop, x0 = three_step_exit_loop()
    t = np.linspace(0.0, 5.0, 251)
    times = {}
    for compiled, method in PATHS[:2]:     # Radau, numpy and compiled (on CVODE: solvers.md)
        with pytest.warns(FunnelExitWarning):
            resp = simulate(loop, t, x0, rtol=1e-9, atol=1e-11, compiled=compiled,
                            method=method)
        assert isinstance(resp, SimulationResponse) and not resp.success
        assert resp.solver_stats.path == ("compiled" if compiled else "ordered")
        assert resp.t[-1] == resp.funnel_exit.time
        times[compiled, method] = (resp.funnel_exit.time, resp.funnel_exit.step)
    first = next(iter(times.values()))
    assert 0.0 < first[0] < 5.0
    for value in times.values():
        assert value[1] == first[1]
        assert value[0] == pytest.approx(first[0], abs=1e-6), times
