"""The numba path of simulate: same equations, same trajectories, same exits, clear refusals."""

import contextlib
import warnings

import numpy as np
import pytest
from independent import GenericLoop

import bmppc_control as bm
from bmppc_control.blocks.faults import disturbance, step_change
from bmppc_control.paper.example import (
    PAPER_X0,
    paper_fault_checks,
    paper_plant,
    paper_reference,
)
from bmppc_control.simulation import compiled
from bmppc_control.simulation.compiled._user import stable
from bmppc_control.simulation.diagram import OrderedDiagram

pytest.importorskip("numba")


def compilable_problem(n, m, ubar):
    """The coupled plant of test_generic_plants, written with closures numba can type."""
    rng = np.random.default_rng(100 * n + m)
    W = [rng.uniform(-1, 1, (m, m)) for _ in range(n)]

    def f_i():
        def f(t, xb):
            return -0.5 * xb[-m:] + 0.2 * np.sin(t + np.sum(xb)) * np.ones(m)
        return f

    def g_i(Wi):
        def g(t, xb):
            cpl = np.tanh(Wi * (1.0 + xb[:m].sum() + 0.3 * np.cos(t)))
            return 1.5 * np.eye(m) + 0.4 * (cpl - np.diag(np.diag(cpl)))
        return g

    def yd(t):
        return 0.5 * np.sin(t + np.arange(m))

    f, g = [f_i() for _ in range(n)], [g_i(W[i]) for i in range(n)]
    x0 = np.zeros(n * m)
    x0[:m] = yd(0.0) + 0.3 * (-1.0) ** np.arange(m)
    rho0, rho_inf, c = np.full((n, m), 3.0), np.full((n, m), 0.05), np.full((n, m), 0.5)
    k, mu, beta, gamma, uhat = [1.0] * n, 2.0, 5.0, 0.05, 10.0
    rho = [bm.ExponentialPerformance(rho0[i], rho_inf[i], 1.0) for i in range(n)]
    loop = bm.closed_loop(bm.strict_feedback_plant(f, g, m), bm.ppc_law(k, c, mu, rho),
                          bm.saturation(ubar, m=m), bm.sigma_generator(m, beta, mu, gamma, uhat),
                          reference=yd)
    ref = GenericLoop(n, m, f, g, yd, rho0, rho_inf, 1.0, k, c, mu, beta, gamma, uhat, ubar)
    return loop, ref, x0


def assert_rhs_is_the_numpy_pass(loop, fast, *, seed, draws, times=(0.0, 10.0),
                                 inputs=lambda t: np.zeros(0)) -> OrderedDiagram:
    """The compiled right-hand side equals the blocks' numpy pass at `draws` random states
    and times (the loop inputs at t from `inputs`); returns that pass."""
    diagram = OrderedDiagram(loop)
    loop._update_params({})
    rng = np.random.default_rng(seed)
    for _ in range(draws):
        z, t = rng.normal(size=loop.nstates) * 0.6, rng.uniform(*times)
        np.testing.assert_allclose(fast.rhs(t, z), diagram.dynamics(t, z, inputs(t)),
                                   rtol=1e-12, atol=1e-12)
    return diagram


def test_paper_loop_rhs_equals_the_numpy_pass():
    sc = bm.paper_example()
    fast = compiled.compile_loop(sc.closed_loop)
    diagram = assert_rhs_is_the_numpy_pass(sc.closed_loop, fast, seed=1, draws=20)
    # far outside the funnels (solver probes): still finite, still equal
    z = np.array([5.0, -4.0, 30.0, -30.0, -2.0])
    assert np.all(np.isfinite(fast.rhs(0.5, z)))
    np.testing.assert_allclose(fast.rhs(0.5, z), diagram.dynamics(0.5, z, np.zeros(0)),
                               rtol=1e-12)


def _baseline_loop(name):
    sc = bm.paper_example()
    if name == "faults":
        # the fault study's saturation level drop at 5 s (5 -> 3), and d_2 stepping from 0
        # to (0.2, -0.1) at 1 s: one loop, so that the suite compiles one more, not two
        drop = paper_fault_checks()["ubar 5->3"](sc.law, sc.saturation, sc.sigma)
        d = step_change(1.0, np.zeros((2, 2)), np.array([[0.0, 0.0], [0.2, -0.1]]))
        sat = next(b for b in drop.syslist if b.name == "sat")
        return bm.closed_loop(paper_plant(disturbance=True), sc.law, sat, sc.sigma,
                              reference=paper_reference, blocks=[disturbance(d, 2, 2)])
    return bm.paper_example(name).closed_loop


# each case compiles a loop of its own (7-10 s): standard PPC shares the law's form with
# the paper loop, and refmod's form is the one left to the slow group (CI runs it), so
# that the README's command stays under 6 minutes
@pytest.mark.parametrize(("name", "horizon", "exits"), [
    pytest.param("standard_ppc", 1.0, True, marks=pytest.mark.slow),
    pytest.param("refmod_ppc", 2.0, False, marks=pytest.mark.slow),
    ("pid", 2.0, False), ("faults", 8.0, True)])
def test_baselines_and_scenarios_compile_to_the_numpy_pass(name, horizon, exits):
    """The comparison's baselines, and a step in the saturation level with a stepped
    disturbance, run compiled: the same right-hand side as the blocks' numpy pass, the
    same trajectory and the same exit."""
    loop = _baseline_loop(name)
    fast = compiled.compile_loop(loop, horizon=horizon)
    assert_rhs_is_the_numpy_pass(loop, fast, seed=2, draws=10)
    t = np.linspace(0, horizon, int(100 * horizon) + 1)
    # a baseline's derivative filter starts at rest on yd(0): the scenario's whole X0
    x0 = bm.paper_example(name).X0 if name != "faults" else PAPER_X0
    exit_warns = pytest.warns(bm.FunnelExitWarning, match="funnel exit of law") if exits \
        else contextlib.nullcontext()
    with exit_warns:
        got = bm.simulate(loop, t, x0)
        want = bm.simulate(loop, t, x0, compiled=False)
    assert got.solver_stats.path == "compiled" and want.solver_stats.path == "ordered"
    assert got.success == want.success and got.t.size == want.t.size
    # each state against its own size (the tuned PID's integral states reach ~1e3)
    scale = 1 + np.max(np.abs(want.x), axis=1, keepdims=True)
    assert np.max(np.abs(got.x - want.x) / scale) < 1e-4
    assert (want.funnel_exit is not None) == exits   # standard PPC at 0.3277 s, faults 7.445 s
    if exits:
        # the two Radau implementations differ by their own error: at the defaults the
        # faults loop's exit times differ by 1.3e-6 s on one machine, 3e-9 s at rtol 1e-9;
        # so the instants are compared at rtol 1e-8, where each is within 1e-6 s
        with pytest.warns(bm.FunnelExitWarning, match="funnel exit of law"):
            got, want = (bm.simulate(loop, t, PAPER_X0, rtol=1e-8, atol=1e-10, compiled=c)
                         for c in (True, False))
        assert got.funnel_exit.time == pytest.approx(want.funnel_exit.time, abs=1e-6)
        assert (got.funnel_exit.step, got.funnel_exit.channel) == \
            (want.funnel_exit.step, want.funnel_exit.channel)


def test_paper_example_compiled_matches_numpy_path():
    sc = bm.paper_example()
    t = np.linspace(0, 20, 2001)
    fast = bm.simulate(sc.closed_loop, t, sc.X0, compiled=True)   # built here if need be
    slow = bm.simulate(sc.closed_loop, t, sc.X0, compiled=False)
    assert fast.solver_stats.path == "compiled" and slow.solver_stats.path == "ordered"
    assert fast.success and fast.x.shape == slow.x.shape
    assert np.max(np.abs(fast.x - slow.x)) < 1e-4
    assert fast.output_labels == slow.output_labels and fast.state_labels == slow.state_labels
    rep_fast = bm.constraint_report(fast, sc.law, sc.sigma)
    rep_slow = bm.constraint_report(slow, sc.law, sc.sigma)
    assert rep_fast.held and rep_slow.held
    np.testing.assert_allclose(rep_fast.max_abs_xi, rep_slow.max_abs_xi, atol=1e-3)


@pytest.mark.parametrize(("n", "m"), [pytest.param(1, 1, marks=pytest.mark.slow), (3, 2)])
def test_generic_compiled_matches_independent_loop(n, m):
    loop, ref, x0 = compilable_problem(n, m, 0.3)
    t = np.linspace(0.0, 3.0, 151)
    want = ref.solve(np.append(x0, 0.0), t)
    assert want.status == 0
    resp = bm.simulate(loop, t, x0, rtol=1e-9, atol=1e-11, compiled=True)
    assert resp.solver_stats.path == "compiled" and resp.success
    assert np.max(np.abs(resp.x - want.y) / (1.0 + np.abs(want.y))) < 1e-5


def test_compiled_exit_time_matches_independent_loop():
    loop, ref, x0 = compilable_problem(3, 1, 1.0)
    t = np.linspace(0.0, 3.0, 151)
    want = ref.solve(np.append(x0, 0.0), t)
    assert want.status == 1
    with pytest.warns(bm.FunnelExitWarning, match=r"step i=3"):
        resp = bm.simulate(loop, t, x0, rtol=1e-9, atol=1e-11, compiled=True)
    assert resp.solver_stats.path == "compiled"
    assert resp.funnel_exit.time == pytest.approx(want.t_events[0][0], abs=1e-6)
    assert resp.t[-1] == pytest.approx(want.t_events[0][0], abs=1e-6)
    assert np.all(np.isfinite(resp.outputs))


def test_loops_without_a_compiled_form_are_refused_with_the_reason():
    W = [np.eye(1)]  # a plant function closing over a list: numba cannot take it
    plant = bm.strict_feedback_plant([lambda t, x: -x], [lambda t, x: W[0]], 1)
    rho = [bm.ExponentialPerformance(2.0, 0.1, 1.0)]
    loop = bm.closed_loop(plant, bm.ppc_law(1.0, 0.5, 2.0, rho, m=1), bm.saturation(5.0, m=1),
                          bm.sigma_generator(1, 5.0, 2.0, 0.0, 0.0),
                          reference=lambda t: np.array([np.sin(t)]))
    with pytest.raises(bm.NoCompiledForm,
                       match=r"compiled=True, but .*a global it reads, holds other"):
        bm.simulate(loop, [0.0, 0.5], [0.3], compiled=True)
    resp = bm.simulate(loop, [0.0, 0.5], [0.3])
    assert resp.solver_stats.path == "ordered"
    assert "closure" in resp.solver_stats.note
    sc = bm.paper_example()
    wavy = bm.closed_loop(sc.plant, sc.law, bm.saturation(lambda t: 5.0 + np.sin(t), m=2),
                          sc.sigma, reference=paper_reference)
    with pytest.raises(ValueError, match="has no compiled form: .*level other than a step"):
        bm.simulate(wavy, [0.0, 0.1], sc.X0, compiled=True)
    # a step to a level the numpy path refuses when the run gets there: not compiled either
    bad = bm.closed_loop(sc.plant, sc.law, bm.saturation(step_change(1.0, 5.0, -1.0), m=2),
                         sc.sigma, reference=paper_reference)
    with pytest.raises(ValueError, match="has no compiled form: .*levels > 0"):
        bm.simulate(bad, [0.0, 0.1], sc.X0, compiled=True)
    wind = bm.closed_loop(paper_plant(disturbance=True), sc.law, sc.saturation, sc.sigma,
                          reference=paper_reference,
                          blocks=[disturbance(lambda t: 0.1 * np.sin(t), 2, 2)])
    with pytest.raises(ValueError, match="only a constant or a step_change d is compiled"):
        bm.simulate(wind, [0.0, 0.1], sc.X0, compiled=True)


def test_a_loop_with_inputs_compiles_with_its_input_table():
    """yd as loop inputs (python-control's way): the compiled core interpolates the run's
    table as the numpy path does, and the response's inputs and outputs are the same."""
    sc = bm.paper_example()
    loop = bm.closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma)   # yd as inputs
    t = np.linspace(0, 2, 2001)
    U = np.array([paper_reference(tk) for tk in t]).T
    fast = compiled.compile_loop(loop, inputs=(t, U), horizon=2.0)
    diagram = assert_rhs_is_the_numpy_pass(      # beyond the table too: held there
        loop, fast, seed=3, draws=10, times=(-0.5, 2.5),
        inputs=lambda tk: np.array([np.interp(tk, t, row) for row in U]))
    with pytest.warns(bm.SampledReferenceWarning, match=r"vary over T"):   # both runs warn
        got = bm.simulate(loop, t, sc.X0, inputs=U)
        want = bm.simulate(loop, t, sc.X0, inputs=U, compiled=False)
    assert got.solver_stats.path == "compiled" and want.solver_stats.path == "ordered"
    assert got.success and want.success
    np.testing.assert_array_equal(got.u, U)
    np.testing.assert_allclose(got.x, want.x, atol=1e-4)
    for j in range(0, t.size, 50):   # the outputs are the loop's outputs at those states
        np.testing.assert_allclose(got.y[:, j], diagram.output(t[j], got.x[:, j], U[:, j]),
                                   rtol=1e-12, atol=1e-12)


def test_same_structure_compiles_once():
    first = compiled.compile_loop(bm.paper_example().closed_loop)
    other = bm.paper_example(X0=PAPER_X0 + 0.01).closed_loop
    second = compiled.compile_loop(other, {"sigma.gamma": 0.05})  # new values, same structure
    # the same compiled core serves both; only the parameter vector differs
    assert second.core is first.core
    assert not np.array_equal(second.P, first.P)
    z = np.array([0.0, 1.0, 0.0, 0.0, 0.0])     # on the reference: u = 0, ||u||_1 < uhat
    # gamma enters (8) through the enhancement term -uhat: d sigma/dt = -gamma uhat
    assert first.rhs(0.0, z)[-1] == pytest.approx(-0.02 * 20.0)
    assert second.rhs(0.0, z)[-1] == pytest.approx(-0.05 * 20.0)


def test_lti_blocks_of_one_shape_share_one_compiled_loop():
    """A StateSpace block's matrices are run-time values: actuator lags of two time
    constants run on one compiled core, each at its own rate, as its numpy pass."""
    from bmppc_control.blocks.faults import actuator_lag

    sc = bm.paper_example()
    fast, rates = [], []
    z = np.array([-0.9, 1.5, 0.1, 0.2, 0.01, 0.5, -0.4])   # plant, then sigma and lag
    for tau in (0.002, 0.05):
        loop = bm.closed_loop(paper_plant(input="ua"), sc.law, sc.saturation, sc.sigma,
                              reference=paper_reference, blocks=[actuator_lag(tau, 2)])
        fast.append(compiled.compile_loop(loop))
        want = OrderedDiagram(loop).dynamics(0.3, z, np.zeros(0))
        np.testing.assert_allclose(fast[-1].rhs(0.3, z), want, rtol=1e-12, atol=1e-12)
        rates.append(want[[k for k, s in enumerate(loop.state_labels) if "ua[" in s]])
    assert fast[0].core is fast[1].core
    # ua' = (usat - ua) / tau: the rates differ by the ratio of the time constants
    np.testing.assert_allclose(rates[0], rates[1] * 0.05 / 0.002, rtol=1e-12)


def test_stable_descriptions_follow_code_and_closure_values():
    def make(a):
        return lambda t, x: a * x

    assert stable(make(np.ones(2))) == stable(make(np.ones(2)))
    assert stable(make(np.ones(2))) != stable(make(np.zeros(2)))
    assert stable(make([1.0])) is None  # a list: compiled in memory, never cached


def test_without_numba_the_numpy_path_runs(monkeypatch):
    monkeypatch.setattr(compiled, "available", lambda: False)
    sc = bm.paper_example()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        resp = bm.simulate(sc.closed_loop, [0.0, 0.5, 1.0], sc.X0)
    assert resp.solver_stats.path == "ordered" and resp.solver_stats.note == ""


def _spring(x, stiffness):         # a helper a user's plant function calls
    return -stiffness * x


STIFFNESS = 2.0


def _f_with_helper(t, x):
    return _spring(x[:1], STIFFNESS) + 0.1 * np.sin(t) * np.ones(1)


def test_plant_functions_that_call_module_helpers_compile():
    """numba cannot call a plain Python function: the helpers a plant function reads from
    its module are compiled with it, and the run equals the numpy path."""
    rho = [bm.ExponentialPerformance(1.0, 0.05, 1.0)]
    loop = bm.closed_loop(bm.strict_feedback_plant([_f_with_helper], [lambda t, x: np.eye(1)],
                                                   1),
                          bm.ppc_law(1.0, 0.5, 2.0, rho, m=1), bm.saturation(2.0, m=1),
                          bm.sigma_generator(1, 5.0, 2.0, 0.0, 1.0),
                          reference=lambda t: np.array([0.5 * np.sin(t)]))
    t = np.linspace(0.0, 2.0, 101)
    fast = bm.simulate(loop, t, [0.2], compiled=True)
    slow = bm.simulate(loop, t, [0.2], compiled=False)
    assert fast.solver_stats.path == "compiled" and fast.success
    np.testing.assert_allclose(fast.x, slow.x, atol=1e-6)


def test_plants_differing_in_coefficients_share_one_compiled_loop():
    """paper_plant's coefficients are its params: they are read at run time (a Monte
    Carlo draw does not compile again), and each draw's run equals an independent loop
    that calls the same plant functions with its own numbers."""
    from bmppc_control.paper.example import paper_plant, paper_reference

    sc = bm.paper_example()
    rho0, rho_inf = np.full((2, 2), 2.01), np.full((2, 2), 0.01)
    c = np.array([[0.8, 0.8], [1.0, 1.0]])
    t = np.linspace(0.0, 3.0, 151)
    loops = []
    for coeff in ({"stiffness": 2.3, "gain": 0.9}, {"stiffness": 1.7, "cubic": 1.2}):
        plant = paper_plant(**coeff)
        loop = bm.closed_loop(plant, sc.law, sc.saturation, sc.sigma, reference=paper_reference)
        ref = GenericLoop(2, 2, *plant.functions(), paper_reference, rho0, rho_inf, 1.0,
                          [1.0, 1.0], c, 4.1, 10.0, 0.02, 20.0, 5.0)
        want = ref.solve(np.append(PAPER_X0, 0.0), t)
        resp = bm.simulate(loop, t, PAPER_X0, rtol=1e-9, atol=1e-11, compiled=True)
        assert resp.solver_stats.path == "compiled" and resp.success and want.status == 0
        assert np.max(np.abs(resp.x - want.y) / (1.0 + np.abs(want.y))) < 1e-5
        loops.append(compiled.compile_loop(loop))
    nominal = compiled.compile_loop(sc.closed_loop)
    # one compiled core for the nominal plant and both draws
    assert loops[0].core is nominal.core and loops[1].core is nominal.core
    assert np.isin([2.3, 0.9], loops[0].P).all() and np.isin([1.7, 1.2], loops[1].P).all()
    assert not np.isin([2.3, 1.7], nominal.P).any()


def test_a_closure_float_is_lifted_only_where_its_source_is_the_code():
    from bmppc_control.simulation.compiled._user import described, lifted

    a = 2.5
    two = [lambda t, x: a * x, lambda t, x: -a * x]    # two lambdas on one line
    for fn, sign in zip(two, (1.0, -1.0), strict=True):
        out, values = lifted(fn)
        assert values.tolist() == [2.5] and out(0.0, np.ones(2), values).tolist() == \
            [sign * 2.5] * 2
    assert described(two[0], "f").key != described(two[1], "f").key
    # no source to recompile (made by exec): compiled as it is, its value in the key
    ns = {}
    exec("def make(a):\n    return lambda t, x: a * x\n", ns)  # noqa: S102
    assert lifted(ns["make"](1.0)) is None
    assert described(ns["make"](1.0), "f").key != described(ns["make"](2.0), "f").key
    # ints (shapes, indices) and arrays stay constants; only the floats are lifted
    m, w = 2, np.ones(2)
    out, values = lifted(lambda t, x: a * w * np.zeros(m))
    assert values.tolist() == [2.5] and out(0.0, None, values).shape == (2,)


def test_a_def_calling_an_imported_modules_function_is_lifted_on_every_python():
    """``np.sin(t)`` with ``np`` bound by a module-level import compiles, from 3.13 on,
    as LOAD_ATTR + PUSH_NULL, not as a method load: the check that the source is the
    code compiles it below the module's imports, or no such def would be lifted."""
    import ast

    from bmppc_control.simulation.compiled._user import _imported, lifted

    def make(a, b):
        def f(t, x):
            y = np.array([a * x[0],
                          x[1]])                        # a call split over lines
            return np.dot(y, y) + np.sin(b * t) + contextlib.__name__.count("x")
        return f

    out, values = lifted(make(1.5, 2.0))
    assert values.tolist() == [1.5, 2.0]
    assert out(0.5, np.array([1.0, 2.0]), values) == make(1.5, 2.0)(0.5, np.array([1.0, 2.0]))
    tree = ast.parse("from __future__ import annotations\nimport os.path, numpy as np\n"
                     "from a.b import c as d, e\nfrom f import *\ntry:\n    import g\n"
                     "except ImportError:\n    pass\ndef h():\n    import i\n")
    assert _imported(tree) == ("d", "e", "g", "np", "os")

def test_outputs_recorded_by_the_compiled_integrator_are_the_loops_outputs():
    """The compiled Radau records the signals at each output time it passes; they are
    what python-control's own output map gives at the recorded (t, x)."""
    sc = bm.paper_example()
    t = np.linspace(0.0, 5.0, 501)
    resp = bm.simulate(sc.closed_loop, t, sc.X0, compiled=True)
    assert resp.solver_stats.path == "compiled" and resp.t.size == t.size
    for k in range(0, t.size, 25):
        want = sc.closed_loop.output(resp.t[k], resp.x[:, k], [])
        np.testing.assert_allclose(resp.outputs[:, k], want, rtol=1e-12, atol=1e-12)


def test_kernels_and_integrator_are_compiled_from_files_named_by_the_key():
    """numba keys its cache by the file of the function it compiles, not by the files of
    what that calls: the block kernels (which call the equations in blocks/) and the
    integrator (which calls _radau.py) are compiled from the disk cache's files named by
    the cache key, which follows every file compiled code depends on
    (test_compiled_forms), so that a changed equation is compiled again."""
    import importlib.metadata
    from pathlib import Path

    from bmppc_control.simulation.compiled import _cache, _integrator, _kernels, _loop

    compiled.compile_loop(bm.paper_example().closed_loop)
    version = importlib.metadata.version("numba")
    advance = _loop.integrator(_kernels.numba_module())
    path = Path(advance.py_func.__code__.co_filename)
    assert path.parent == _cache.private_dir()
    assert path.name == f"bmppc_integrator_{_cache.cache_key(_integrator.source(), {}, version)}.py"
    kernel = Path(_kernels.BLOCK_KERNELS["_sigma"].py_func.__code__.co_filename)
    assert kernel.parent == _cache.private_dir() and kernel.name.startswith("bmppc_kernels_")
    text = kernel.read_text()
    assert "def _sigma(" in text and "def _law_log(" in text
    digest = kernel.stem.split("_")[-1]
    assert _cache.cache_key(text[len(_cache._HEADER):], {}, version) == digest
