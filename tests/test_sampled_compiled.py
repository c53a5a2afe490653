"""The compiled sampled-data loop (``simulate_sampled(..., compiled=...)``) against the
numpy path.

Both paths take the same RK4 steps: the same nodes (each period's equal steps and a node at
each output time), the same stage times (read at most one bit before a cut), the same
zero-order-hold update sigma_{k+1} = sigma_k + (1 - e^{-beta dt}) / beta sigma'(t_k) with
the factor computed by the same function, and the same block functions (registered with
numba as they are). What may differ is floating-point evaluation order inside numba's
compiled kernels and its libm (sin, exp, log): each a few units in the last place per
evaluation. The loop is contracting inside its funnels, so such differences stay near
their size: a relative tolerance of 1e-10 on states, outputs and margins (about 1e6 ulps)
leaves room for their growth over a run of thousands of steps and is still far below any
difference one RK4 step more or less would make (the local error of a step of 2e-4 s is
about 1e-8 here). An exit is located by the driver's one event finder on the same RK4
interpolant: the same instant to its bisection tolerance.
"""

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.simulation.compiled import _sampled
from bmppc_control.simulation.driver import CROSSING_ULPS

pytest.importorskip("numba")

RTOL = 1e-10


def paper_loop(dt, **kw):
    sc = bm.paper_example()
    sat = kw.pop("sat", sc.saturation)
    return sc, bm.sampled_loop(sc.plant, sc.law, sat, sc.sigma, sc.reference, dt=dt, **kw)


@pytest.fixture(scope="module")
def built():
    """The paper's sampled loop, compiled once for the module (or loaded from the cache)."""
    sc, loop = paper_loop(2e-4)
    first = bm.simulate_sampled(loop, [0.0, 1e-3], sc.X0, compiled=True)
    assert first.solver_stats.path == "compiled"
    return sc, loop


def same(a, b, rtol=RTOL):
    """The two responses have the same shape, labels and values to `rtol`."""
    assert a.output_labels == b.output_labels and a.state_labels == b.state_labels
    assert a.t.shape == b.t.shape and a.x.shape == b.x.shape and a.y.shape == b.y.shape
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_allclose(b.x, a.x, rtol=rtol, atol=rtol)
    np.testing.assert_allclose(b.y, a.y, rtol=rtol, atol=rtol)
    np.testing.assert_allclose(b.margin, a.margin, rtol=rtol, atol=rtol)
    assert a.status == b.status and a.success == b.success
    assert a.solver_stats.nfev == b.solver_stats.nfev
    assert a.solver_stats.samples == b.solver_stats.samples
    assert (a.solver_stats.path, b.solver_stats.path) == ("numpy", "compiled")


def test_the_compiled_run_is_the_numpy_run(built):
    sc, loop = built
    T = np.linspace(0.0, 0.4, 41)         # output times off the sample instants too
    a = bm.simulate_sampled(loop, T, sc.X0, compiled=False)
    b = bm.simulate_sampled(loop, T, sc.X0)        # ready in this process: taken
    same(a, b)
    assert type(a.solver_stats) is type(b.solver_stats)
    assert (b.solver_stats.method, b.dt, b.title) == (a.solver_stats.method, a.dt, a.title)
    assert b.funnel_exit is None and b.message == a.message


@pytest.mark.parametrize("options", [
    {"substeps": 3}, {"max_step": 7e-5}, {"breakpoints": [0.0123456, 0.05]},
    {"max_steps": 57}, {"max_steps": 1},
])
def test_the_options_take_the_same_steps(built, options):
    sc, loop = built
    T = np.linspace(0.0, 0.06, 13)
    a = bm.simulate_sampled(loop, T, sc.X0, compiled=False, on_exit="quiet", **options)
    b = bm.simulate_sampled(loop, T, sc.X0, compiled=True, on_exit="quiet", **options)
    same(a, b)
    assert a.message == b.message


def test_an_exit_is_located_at_the_same_instant(built):
    """At dt = 1e-3 the paper design leaves its funnel at about 0.33 s (same structure:
    the period is a run-time value, so this takes the module's compiled loop)."""
    sc, loop = paper_loop(1e-3)
    T = np.linspace(0.0, 0.5, 51)
    a = bm.simulate_sampled(loop, T, sc.X0, compiled=False, on_exit="quiet")
    b = bm.simulate_sampled(loop, T, sc.X0, compiled=True, on_exit="quiet")
    ea, eb = a.funnel_exit, b.funnel_exit
    assert ea is not None and eb is not None and b.status == "exit"
    assert (ea.law, ea.step, ea.channel) == (eb.law, eb.step, eb.channel) == ("ppc", 2, 1)
    assert abs(ea.time - 0.33) < 0.01
    tol = CROSSING_ULPS * np.finfo(float).eps * max(ea.time, 1.0)
    assert abs(ea.time - eb.time) <= 2 * tol
    same(a, b)
    with pytest.raises(bm.FunnelExitError):
        bm.simulate_sampled(loop, T, sc.X0, compiled=True, on_exit="raise")


def test_parameter_overrides_need_no_new_build(built):
    sc, loop = built
    T = np.linspace(0.0, 0.05, 11)
    forms = len(_sampled._CACHE)
    for params in ({"sigma.beta": 12.0}, {"sigma.gamma": 0.01, "plant.damping": 1.2}):
        a = bm.simulate_sampled(loop, T, sc.X0, compiled=False, params=params)
        b = bm.simulate_sampled(loop, T, sc.X0, compiled=True, params=params)
        same(a, b)
        assert b.params.keys() == a.params.keys()
        assert all(np.array_equal(b.params[k], a.params[k]) for k in a.params)
        assert all(b.params[k] == v for k, v in params.items())
    assert len(_sampled._CACHE) == forms


def test_the_compiled_run_leaves_its_loop_as_it_was(built):
    from test_simulate_keeps_system import assert_unchanged, snapshot

    sc, loop = built
    before = snapshot(loop.plant) + snapshot(loop.controller)
    resp = bm.simulate_sampled(loop, np.linspace(0.0, 0.01, 3), sc.X0, compiled=True,
                               params={"sigma.beta": 12.0, "plant.damping": 1.1})
    assert resp.success and resp.solver_stats.path == "compiled"
    assert_unchanged(before)


def test_a_loop_without_a_compiled_form_falls_back_or_is_refused():
    sc, wavy = paper_loop(1e-3, sat=bm.saturation(lambda t: 5.0 + np.sin(t), m=2))
    T = np.linspace(0.0, 0.02, 3)
    resp = bm.simulate_sampled(wavy, T, sc.X0)
    assert resp.solver_stats.path == "numpy"
    assert "level other than a step_change" in resp.solver_stats.note
    with pytest.raises(ValueError, match="compiled=True, but this sampled loop has no "
                                         "compiled form: .*level other than a step"):
        bm.simulate_sampled(wavy, T, sc.X0, compiled=True)
    _, loop = paper_loop(1e-3)
    with pytest.raises(ValueError, match="method='RK45' runs on numpy"):
        bm.simulate_sampled(loop, T, sc.X0, method="RK45", compiled=True)
    assert bm.simulate_sampled(loop, T, sc.X0, method="RK45").solver_stats.path == "numpy"
    assert bm.simulate_sampled(loop, T, sc.X0, compiled=False).solver_stats.note == ""


@pytest.mark.slow
def test_a_forward_euler_block_compiles_too():
    """A sampled PID (forward Euler, x_{k+1} = x_k + dt f) without a sigma-generator: a
    structure of its own (its own build)."""
    pid = bm.pid_controller(25.0, 27.0, 8.0, m=2)
    loop = bm.sampled_loop(bm.paper_plant(), pid, bm.saturation(5.0, m=2), None,
                           bm.paper_example().reference, dt=1e-3)
    T = np.linspace(0.0, 0.5, 26)
    x0 = [-1.0, 1.6, 0.0, 0.0]
    a = bm.simulate_sampled(loop, T, x0, compiled=False, on_exit="quiet")
    b = bm.simulate_sampled(loop, T, x0, compiled=True, on_exit="quiet")
    same(a, b)
    # unstable at its period (tt = 1e-5 at dt = 0.05): the update diverges, a failure at
    # the same instant with the same message on both paths
    T = np.linspace(0.0, 10.0, 1001)
    fast = bm.sampled_loop(bm.paper_plant(), bm.pid_controller(25.0, 27.0, 8.0, m=2, tt=1e-5),
                           bm.saturation(5.0, m=2), None, bm.paper_example().reference,
                           dt=0.05)
    with np.errstate(over="ignore", invalid="ignore"):     # numpy overflows on the way
        a = bm.simulate_sampled(fast, T, x0, compiled=False, on_exit="quiet")
    b = bm.simulate_sampled(fast, T, x0, compiled=True, on_exit="quiet")
    assert a.status == b.status == "failed" and "not finite" in b.message
    assert a.message == b.message
    # the last point is the state before the update that diverged, on both paths; its
    # held outputs differ (the numpy path's are the diverged update's)
    a.y, b.y = a.y[:, :-1], b.y[:, :-1]
    same(a, b)


@pytest.mark.slow
def test_a_plant_diagram_with_a_declared_breakpoint_compiles_too():
    """The plant an interconnection (an actuator fault at 0.0501 s, between two samples,
    which it declares as a breakpoint): the same run on both paths."""
    import control as ct

    from bmppc_control.blocks.faults import actuator_effectiveness, step_change

    sc = bm.paper_example()
    act = actuator_effectiveness(step_change(0.0501, 1.0, 0.6), 2)
    plant = ct.interconnect([bm.paper_plant(input="ua"), act], inputs=act.input_labels,
                            outputs=sc.plant.output_labels, name="faulty")
    loop = bm.sampled_loop(plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=2e-4)
    T = np.linspace(0.0, 0.2, 21)
    a = bm.simulate_sampled(loop, T, sc.X0, compiled=False, on_exit="quiet")
    b = bm.simulate_sampled(loop, T, sc.X0, compiled=True, on_exit="quiet")
    same(a, b)


@pytest.mark.slow
def test_a_user_function_fault_is_reported_as_on_the_numpy_path():
    """A plant function that returns NaN after t = 0.1: the compiled step's fault is
    replayed on the plant's own functions, so the error names the same call."""
    sc = bm.paper_example()

    def f_bad(t, x):
        return np.array([np.nan if t > 0.1 else 0.0, 0.0]) - x[:2]

    plant = bm.strict_feedback_plant([lambda t, x: np.zeros(2), f_bad],
                                     [lambda t, x: np.eye(2), lambda t, x: np.eye(2)], 2)
    loop = bm.sampled_loop(plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=2e-4)
    errors = []
    for compiled in (False, True):
        with pytest.raises(bm.UserFunctionError) as info:
            bm.simulate_sampled(loop, np.linspace(0.0, 0.2, 21), sc.X0, compiled=compiled)
        errors.append(info.value)
    # the same call: block, function and time, and the state it was given, which the two
    # paths compute in another order (equal to the last bits, not always in them)
    a, b = errors
    assert (a.block, a.function) == (b.block, b.function) and b.function == "f[1]"
    assert a.time == pytest.approx(b.time, rel=1e-12)
    np.testing.assert_allclose(a.state, b.state, rtol=1e-12, atol=1e-15)
    assert errors[1].response.solver_stats.path == "compiled"


SESSION = """
import json, time
import numpy as np
import bmppc_control as bm
sc = bm.paper_example()
loop = bm.sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=1e-3)
T = np.linspace(0.0, 0.2, 21)
def run():
    s = bm.simulate_sampled(loop, T, sc.X0).solver_stats
    return {"path": s.path, "note": s.note}
calls = [run()]
deadline = time.monotonic() + WAIT
while calls[-1]["path"] != "compiled" and time.monotonic() < deadline:
    time.sleep(1.0)
    calls.append(run())
print(json.dumps({"first": calls[0], "last": calls[-1], "calls": len(calls)}))
"""


def _session(tmp_path, wait: float) -> dict:
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "BMPPC_BACKGROUND_BUILD": "1",
           "BMPPC_CACHE_DIR": str(tmp_path / "bmppc"), "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    out = subprocess.run([sys.executable, "-c", SESSION.replace("WAIT", str(wait))],
                         capture_output=True, text=True, env=env, timeout=wait + 300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="background builds fork")
def test_the_default_builds_in_the_background_and_later_processes_take_it(tmp_path):
    """compiled=None in a fresh process with empty caches: the first run takes numpy and
    starts the build; a later run of the session takes the compiled form, and so does a
    second process's first run (from the disk cache)."""
    first = _session(tmp_path, 600.0)
    assert first["first"]["path"] == "numpy"
    assert "being built in the background" in first["first"]["note"]
    assert first["last"]["path"] == "compiled", first
    assert "built in the background" in first["last"]["note"]
    second = _session(tmp_path, 0.0)
    assert second["first"]["path"] == "compiled" and second["first"]["note"] == ""
