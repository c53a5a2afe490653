"""The dependency-ordered pass equals python-control's repeated passes, block for block."""


import control as ct
import numpy as np
import pytest

from bmppc_control import paper_example, paper_plant, reference_signal, simulate
from bmppc_control.paper.example import CONTROLLERS, PAPER_X0, paper_reference
from bmppc_control.simulation.diagram import OrderedDiagram, feedthrough_inputs


def lag_loop():
    sc = paper_example()
    plant = paper_plant()
    plant.update_names(inputs=["ua[0]", "ua[1]"])
    lag = ct.nlsys(ct.append(ct.ss(ct.tf(1, [0.01, 1])), ct.ss(ct.tf(1, [0.01, 1]))),
                   inputs=["usat[0]", "usat[1]"], outputs=["ua[0]", "ua[1]"],
                   states=["l0", "l1"], name="actuator")
    err = ct.summing_junction(inputs=["x1", "-yd"], output="e", dimension=2, name="error")
    outs = sc.closed_loop.output_labels
    return ct.interconnect([plant, lag, sc.saturation, sc.sigma, sc.law, err,
                            reference_signal(paper_reference, 2)], inplist=[], outlist=outs,
                           outputs=outs)


LOOPS = {name: (lambda name=name: paper_example(name).closed_loop) for name in CONTROLLERS
         if name != "mpc"}                       # a sampled loop: tests/test_mpc.py
LOOPS["actuator lag"] = lag_loop


@pytest.mark.parametrize("name", list(LOOPS))
def test_ordered_pass_equals_python_control(name):
    loop = LOOPS[name]()
    loop._update_params({})
    fast = OrderedDiagram(loop)
    rng = np.random.default_rng(1)
    for _ in range(30):
        x = rng.normal(scale=0.7, size=loop.nstates)
        t = float(rng.uniform(0, 20))
        u = np.zeros(0)
        np.testing.assert_array_equal(fast.dynamics(t, x, u), loop._rhs(t, x, u))
        np.testing.assert_array_equal(fast.output(t, x, u), loop._out(t, x, u))


@pytest.mark.parametrize("name", list(LOOPS))
def test_an_output_times_pass_gives_the_outputs_and_each_laws_own_signals(name):
    """One pass at an output time: python-control's outputs, the block inputs of the
    ordinary pass, and each funnel law's signals as the law evaluates them from its
    inputs (exactly: the funnel watch takes them instead of evaluating the law again)."""
    loop = LOOPS[name]()
    loop._update_params({})
    fast = OrderedDiagram(loop)
    laws = [fast.model.blocks[k] for k in fast.model.laws]
    rng = np.random.default_rng(2)
    for _ in range(20):
        x = rng.normal(scale=0.7, size=loop.nstates)
        t = float(rng.uniform(0, 20))
        ulist, out, known = fast.observe(t, x, np.zeros(0))
        np.testing.assert_array_equal(out, loop._out(t, x, np.zeros(0)))
        np.testing.assert_array_equal(ulist, fast.inputs_and_outputs(t, x, np.zeros(0))[0])
        assert len(known) == len(laws)
        for slot, sig in zip(laws, known, strict=True):
            own = slot.sys.signals(t, ulist[slot.inputs])
            for a, b in zip(sig, own, strict=True):
                np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(out[[loop.output_labels.index(f"u[{j}]")
                                               for j in range(slot.sys.m)]], own.alpha[-1])


def test_order_and_declared_feedthrough():
    fast = OrderedDiagram(paper_example("pid").closed_loop)
    order = [fast.sys.syslist[k].name for k in fast.order]
    assert order.index("pid") < order.index("sat")   # pid's output does not read usat
    pid = paper_example("pid").law
    mask = feedthrough_inputs(pid)
    assert [n for n, f in zip(pid.input_labels, mask, strict=True) if not f] == [
        "usat[0]", "usat[1]"]
    assert not feedthrough_inputs(paper_plant()).any()


def test_cycle_falls_back_to_python_control():
    """A block of unknown feedthrough in a cycle: the ordered pass refuses, simulate still runs."""
    a = ct.nlsys(lambda t, x, u, p: -x + u, lambda t, x, u, p: x, inputs=["v"], outputs=["w"],
                 states=["xa"], name="a")          # output = state, feedthrough not declared
    b = ct.nlsys(None, lambda t, x, u, p: 0.5 * u, inputs=["w"], outputs=["v"], name="b")
    loop = ct.interconnect([a, b], inplist=[], outlist=["w"])
    with pytest.raises(ValueError, match="algebraic loop"):
        OrderedDiagram(loop)
    resp = simulate(loop, np.linspace(0, 1, 11), [1.0])
    np.testing.assert_allclose(resp.x[0], np.exp(-0.5 * resp.t), rtol=1e-5)


def test_simulate_unchanged_by_the_ordered_pass():
    """Same trajectory through the ordered pass and through python-control's own system."""
    sc = paper_example()
    t = np.linspace(0, 3, 301)
    fast = simulate(sc.closed_loop, t, PAPER_X0, compiled=False)
    assert fast.solver_stats.path == "ordered"
    ref = ct.input_output_response(sc.closed_loop, t, 0, np.append(PAPER_X0, 0.0),
                                   solve_ivp_method="Radau",
                                   solve_ivp_kwargs={"rtol": 1e-6, "atol": 1e-8})
    np.testing.assert_allclose(fast.x, ref.x, atol=1e-12)


def test_the_pass_evaluates_the_parameters_it_is_given_and_changes_no_block():
    """A pass binds the parameters it is made with (the system's own by default), to the
    independent right-hand side and to python-control's own evaluation under them; it
    does not write them into the blocks, nor follow what python-control is given later."""
    from independent import paper_rhs

    loop = paper_example().closed_loop
    before = [dict(sub._current_params) for sub in loop.syslist]
    own, slower = OrderedDiagram(loop), OrderedDiagram(loop, {"sigma.beta": 3.0})
    assert [sub._current_params for sub in loop.syslist] == before
    x, t = np.array([0.2, 0.8, 0.3, 0.1, 0.3]), 0.4     # inside every funnel
    expected = paper_rhs(t, x)
    np.testing.assert_allclose(own.dynamics(t, x, []), expected, rtol=1e-12)
    expected[4] += (10.0 - 3.0) * x[4]                # eq. (8) with beta = 3 instead of 10
    np.testing.assert_allclose(slower.dynamics(t, x, []), expected, rtol=1e-12)
    np.testing.assert_array_equal(slower.dynamics(t, x, []),
                                  loop.dynamics(t, x, [], {"sigma.beta": 3.0}))
    loop._update_params({"sigma.beta": 5.0})          # the caller's system, changed after
    np.testing.assert_allclose(own.dynamics(t, x, []), paper_rhs(t, x), rtol=1e-12)
    np.testing.assert_allclose(slower.dynamics(t, x, []), expected, rtol=1e-12)


def test_dynamics_leaves_out_blocks_that_feed_only_loop_outputs():
    """The right-hand side evaluates the blocks with states and what their inputs read; a
    monitor block read only by the loop's outputs runs for the outputs alone."""
    sc = paper_example()
    calls = []

    def monitor(t, x, u, params):
        calls.append(t)
        return 2.0 * u

    mon = ct.nlsys(None, monitor, inputs=["e[0]", "e[1]"], outputs=["m[0]", "m[1]"],
                   name="monitor")
    blocks = list(sc.closed_loop.syslist) + [mon]
    outs = list(sc.closed_loop.output_labels) + ["m[0]", "m[1]"]
    loop = ct.interconnect(blocks, inplist=[], outlist=outs, outputs=outs)
    loop._update_params({})
    fast = OrderedDiagram(loop)
    x, t = np.array([0.2, 0.8, 0.3, 0.1, 0.3]), 0.4
    np.testing.assert_array_equal(fast.dynamics(t, x, []), loop._rhs(t, x, []))
    calls.clear()
    fast.dynamics(t, x, [])
    assert calls == []
    y = fast.output(t, x, [])
    assert calls == [t]
    np.testing.assert_array_equal(y, loop._out(t, x, []))
    np.testing.assert_allclose(y[-2:], 2.0 * (x[:2] - [np.sin(t), np.cos(t)]), rtol=1e-14)


def test_a_replaced_or_copied_callback_is_called_as_python_control_calls_it():
    """A block of this package whose update was replaced on a copy (a sampled
    sigma-generator) is evaluated through the replacement, not through its own bind."""
    from bmppc_control import sampled, sigma_generator
    from bmppc_control.simulation.diagram import bound

    gen = sigma_generator(2, beta=10, mu=4.1, gamma=0.02, uhat=20)
    disc = sampled(gen, 0.01)
    gen._update_params({})
    disc._update_params({})
    x, u = np.array([0.3]), np.array([6.0, -1.0, 5.0, -1.0])
    np.testing.assert_array_equal(bound(disc).update(0.0, x, u), disc._rhs(0.0, x, u))
    np.testing.assert_array_equal(bound(gen).update(0.0, x, u), gen._rhs(0.0, x, u))
    # the zoh step x+ = x + (1 - e^{-beta dt}) / beta * rate, not the rate
    rate = -10 * 0.3 + 4.1 * 1.0 + 0.02 * min(7.0 - 20, 0.0)    # ||u||_1 = 7, |usat - u| = 1
    np.testing.assert_allclose(bound(disc).update(0.0, x, u),
                               [0.3 + (1 - np.exp(-0.1)) / 10 * rate], rtol=1e-14)

    class Doubled(type(gen)):           # a subclass that overrides the callback, not bind
        def _rate(self, t, x, u, params):
            return 2.0 * super()._rate(t, x, u, params)

    twice = Doubled(2, gen.norm, gen.keys, dict(gen.params), "doubled")
    twice._update_params({})
    np.testing.assert_allclose(bound(twice).update(0.0, x, u), [2.0 * rate], rtol=1e-14)
