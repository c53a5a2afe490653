"""A run never changes the system it was given, so runs on one loop object are independent.

Each run's parameters (the loop's, merged with its overrides) flow one way into
what evaluates the loop: the ordered pass binds them, and python-control's own
passes (a diagram with an algebraic loop) run on a private copy. Checked here:
a run leaves the system and every block as they were, in the parameters
python-control evaluates them with too, and two threads simulating the same
loop object with different parameters each get exactly the run they would get
alone, on every path that evaluates a loop on numpy.
"""

import copy
from concurrent.futures import ThreadPoolExecutor

import control as ct
import numpy as np
import pytest

from bmppc_control import paper_example, sampled_loop, simulate, simulate_sampled
from bmppc_control.blocks.wiring import subsystems

T = np.linspace(0.0, 1.0, 101)        # short: the race shows from the first steps
UBARS = (5.0, 50.0)                   # saturation active (5) and not (50) on the paper loop
PAIRS = 4                             # thread pairs per check, to make an interleaving likely


def _snapshot(sys) -> list:
    """Deep copies of the parameters of `sys` and of every block in it, at every level:
    the ``params`` each declares and the ``_current_params`` python-control evaluates
    it with."""
    systems = [sys, *subsystems(sys)]
    for sub in list(systems[1:]):
        if isinstance(sub, ct.InterconnectedSystem):
            systems += subsystems(sub)
    return [(s.name, copy.deepcopy(s.params), copy.deepcopy(s._current_params))
            for s in systems]


def _equal(a, b) -> bool:
    """Deep equality of nested lists, tuples, dicts and arrays."""
    if isinstance(a, dict) or isinstance(b, dict):
        return isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys() and \
            all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and \
            all(_equal(p, q) for p, q in zip(a, b, strict=True))
    return bool(np.array_equal(np.asarray(a), np.asarray(b)))


def _holds(params: dict, overrides: dict) -> bool:
    """Whether `params` (a response's, in canonical form) hold the values `overrides` set."""
    return all(np.all(np.asarray(params[k]) == v) for k, v in overrides.items())


def _cycle_loop():
    """A loop python-control evaluates (an algebraic loop: ``a``'s feedthrough is not
    declared), with a gain k in a parameter: x' = -(1 - k) x."""
    a = ct.nlsys(lambda t, x, u, p: -x + u, lambda t, x, u, p: x, inputs=["v"], outputs=["w"],
                 states=["xa"], name="a")
    b = ct.nlsys(None, lambda t, x, u, p: p["k"] * u, inputs=["w"], outputs=["v"], name="b",
                 params={"k": 0.5})
    return ct.interconnect([a, b], inplist=[], outlist=["w"])


def _same_alone_and_together(run, overrides):
    """`run(params)` for each of `overrides`, alone, then in two threads at once
    (`PAIRS` times): each threaded run equals its lone run bit for bit and reports its
    own parameters."""
    alone = [run(p) for p in overrides]
    for a, p in zip(alone, overrides, strict=True):
        assert _holds(a.params, p)
    with ThreadPoolExecutor(max_workers=2) as pool:
        for _ in range(PAIRS):
            together = list(pool.map(run, overrides))
            for lone, both, p in zip(alone, together, overrides, strict=True):
                assert _holds(both.params, p), (p, both.params)
                assert np.array_equal(both.t, lone.t), p
                assert np.array_equal(both.x, lone.x), (p, np.max(np.abs(both.x - lone.x)))
                assert np.array_equal(both.y, lone.y), p
    return alone


@pytest.mark.parametrize("case", ["ordered", "compiled", "python-control"])
def test_simulate_leaves_the_system_as_it_was(case):
    """After a run with overrides the system and every block hold the parameters they
    held before, and python-control evaluates the system as before."""
    if case == "python-control":
        loop, x0, overrides = _cycle_loop(), [1.0], {"k": 0.9}
    else:
        sc = paper_example()
        loop, x0, overrides = sc.closed_loop, sc.X0, {"sat.ubar": 50.0, "sigma.beta": 12.0}
    z = np.full(loop.nstates, 0.2)
    before, rhs = _snapshot(loop), loop._rhs(0.3, z, np.zeros(0))
    resp = simulate(loop, T, x0, params=overrides, compiled=case == "compiled",
                    on_exit="quiet")
    assert resp.solver_stats.path == case
    assert _holds(resp.params, overrides)
    assert _equal(_snapshot(loop), before)
    np.testing.assert_array_equal(loop._rhs(0.3, z, np.zeros(0)), rhs)


def test_simulate_sampled_leaves_the_loop_as_it_was():
    sc = paper_example()
    loop = sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=1e-3)
    before = [_snapshot(loop.plant), _snapshot(loop.controller)]
    resp = simulate_sampled(loop, T, sc.X0, params={"sat.ubar": 5.0}, on_exit="quiet")
    assert _holds(resp.params, {"sat.ubar": 5.0})
    assert _equal([_snapshot(loop.plant), _snapshot(loop.controller)], before)


@pytest.mark.parametrize("compiled", [False, True])
def test_two_threads_on_one_loop_object_run_as_alone(compiled):
    """The paper loop, one object, ubar 5 and 50 in two threads (the ordered pass, and the
    compiled form, whose exit details and initial check are the ordered pass's)."""
    sc = paper_example()
    loop = sc.closed_loop

    def run(p):
        resp = simulate(loop, T, sc.X0, params=p, compiled=compiled, on_exit="quiet")
        assert resp.solver_stats.path == ("compiled" if compiled else "ordered")
        return resp

    lone5, lone50 = _same_alone_and_together(run, [{"sat.ubar": u} for u in UBARS])
    # the two runs differ: ubar = 5 saturates the command, 50 does not
    usat = [r.y[[r.output_labels.index(f"usat[{j}]") for j in (0, 1)]] for r in
            (lone5, lone50)]
    assert np.max(np.abs(usat[0])) <= 5.0 + 1e-12 < np.max(np.abs(usat[1]))


def test_two_threads_on_one_loop_python_control_passes():
    """A loop with an algebraic loop (python-control's own passes), k 0.2 and 0.9."""
    loop = _cycle_loop()

    def run(p):
        return simulate(loop, T, [1.0], params=p, compiled=False)

    lone = _same_alone_and_together(run, [{"k": 0.2}, {"k": 0.9}])
    for r, k in zip(lone, (0.2, 0.9), strict=True):
        assert r.solver_stats.path == "python-control"
        np.testing.assert_allclose(r.x[0], np.exp(-(1 - k) * r.t), rtol=1e-5)


def test_two_threads_on_one_sampled_loop_run_as_alone():
    sc = paper_example()
    loop = sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=1e-3)

    def run(p):
        return simulate_sampled(loop, T[:51], sc.X0, params=p, on_exit="quiet")

    _same_alone_and_together(run, [{"sat.ubar": u} for u in UBARS])


def test_held_noise_drawn_in_two_threads_is_the_noise_of_one():
    """A sensor-noise block's samples, drawn by two threads at once (as two runs of one
    noise loop draw them), are those one thread draws: the seed's, in order."""
    import sys
    import threading

    from bmppc_control import sensor_noise

    ref = sensor_noise(0.01, 2, 2, dt=0.01, seed=7).noise.table(50.0)
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)         # switch threads often: inside a draw, if it can
    try:
        for _ in range(10):
            noise = sensor_noise(0.01, 2, 2, dt=0.01, seed=7).noise
            start = threading.Barrier(2)

            def draw(noise=noise, start=start):
                start.wait()
                for t in np.arange(0.0, 50.0, 0.25):
                    noise.table(t)

            threads = [threading.Thread(target=draw) for _ in range(2)]
            for th in threads:
                th.start()
            for th in threads:
                th.join()
            got = noise.table(50.0)
            assert got.shape == ref.shape
            np.testing.assert_array_equal(got, ref)
    finally:
        sys.setswitchinterval(interval)


def test_two_threads_on_one_mpc_block_run_as_alone():
    """One MPC loop object, so one MPCController, run by two threads at once from two
    initial states for two lengths: each run is the one it is alone, bit for bit, and the
    statistics each thread reads count its own solves only."""
    import sys
    import threading

    from bmppc_control import paper_plant
    from bmppc_control.blocks.mpc import mpc_loop
    from bmppc_control.paper.example import PAPER_X0, paper_reference

    loop = mpc_loop(paper_plant(), paper_reference, ubar=5.0, dt=0.1, horizon=5,
                    Q=np.diag([1e3, 1e3, 1.0, 1.0]), R=1e-2 * np.eye(2))
    mpc = loop.controller.mpc
    cases = [(np.linspace(0.0, 0.6, 7), PAPER_X0), (np.linspace(0.0, 1.0, 11), [0.5, 0.5, 0, 0])]

    def run(case):
        t, x0 = case
        mpc.reset_stats()
        resp = simulate_sampled(loop, t, x0)
        return resp, mpc.stats

    alone = [run(c) for c in cases]
    for (resp, stats), (t, _) in zip(alone, cases, strict=True):
        assert resp.success and stats["solves"] == t.size - 1 and stats["failures"] == 0
    mpc.reset_stats()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)         # switch threads often: inside a solve, if it can
    try:
        for _ in range(2):
            start, got = threading.Barrier(2), [None, None]

            def worker(i, start=start, got=got):
                start.wait()
                got[i] = run(cases[i])

            threads = [threading.Thread(target=worker, args=(i,)) for i in range(2)]
            for th in threads:
                th.start()
            for th in threads:
                th.join()
            for (lone, lone_stats), (both, stats) in zip(alone, got, strict=True):
                assert np.array_equal(both.t, lone.t)
                assert np.array_equal(both.y, lone.y), np.max(np.abs(both.y - lone.y))
                assert (stats["solves"], stats["failures"]) == \
                    (lone_stats["solves"], lone_stats["failures"])
                assert stats["solve_time"] > 0
    finally:
        sys.setswitchinterval(interval)
    assert mpc.stats == {"solves": 0, "failures": 0, "solve_time": 0.0}   # this thread's own
