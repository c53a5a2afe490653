"""Per-run parameter overrides are checked as the constructors check them (merge_params)."""

import control as ct
import numpy as np
import pytest
from independent import GenericLoop, paper_loop

import bmppc_control as bm
from bmppc_control import paper_example, simulate
from bmppc_control.blocks.conditions import merge_params

T = np.linspace(0.0, 1.0, 11)


@pytest.fixture(scope="module")
def base():
    sc = paper_example()
    return sc, simulate(sc.closed_loop, T, sc.X0, compiled=False)


@pytest.mark.parametrize("compiled", [None, False])
@pytest.mark.parametrize(("override", "exc", "text"), [
    ({"sat.ubar": float("nan")}, ValueError, "sat.ubar must be finite"),
    ({"sat.ubar": float("inf")}, ValueError, "sat.ubar must be finite"),
    ({"sat.ubar": -5.0}, ValueError, "sat.ubar must be > 0"),
    ({"sat.ubar": 0.0}, ValueError, "sat.ubar must be > 0"),
    ({"sat.ubar": [5.0, 5.0, 5.0]}, ValueError, "shape (2,)"),
    ({"sigma.beta": float("nan")}, ValueError, "beta must be finite"),
    ({"ppc.k": [1.0, -1.0]}, ValueError, "k must be > 0"),
    ({"ppc.c": [[0.8, 0.8, 0.8]]}, ValueError, "c must be a scalar"),
    ({"sigma.gama": 0.0}, KeyError, "unknown parameter key(s) ['sigma.gama']"),
    ({"ppc.K": 1.0}, KeyError, "'ppc.k'"),
])
def test_bad_overrides_are_refused_before_the_run(base, compiled, override, exc, text):
    sc, _ = base
    with pytest.raises(exc) as info:
        simulate(sc.closed_loop, T, sc.X0, params=override, compiled=compiled)
    assert text in str(info.value)


@pytest.mark.parametrize("compiled", [None, False])
@pytest.mark.parametrize("override", [
    {"sat.ubar": [5.0, 5.0]}, {"sat.ubar": 5},
    {"ppc.c": [[0.8, 0.8], [1.0, 1.0]]}, {"ppc.c": [0.8, 1.0]}, {"ppc.k": [1, 1]},
    {"sigma.gamma": 0.02},
])
def test_every_form_the_constructor_takes_gives_the_same_run(base, compiled, override):
    sc, ref = base
    resp = simulate(sc.closed_loop, T, sc.X0, params=override, compiled=compiled)
    # the same values as Section V's, written differently: the run of the defaults
    assert resp.success
    np.testing.assert_allclose(resp.x, ref.x, atol=1e-6)


def test_an_override_changes_the_saturation_on_both_paths():
    sc = paper_example()
    T20 = np.linspace(0.0, 2.0, 201)
    for compiled in (None, False):
        resp = simulate(sc.closed_loop, T20, sc.X0, params={"sat.ubar": [4.0, 6.0]},
                        compiled=compiled, on_exit="quiet")
        usat = resp.outputs[[resp.output_labels.index(f"usat[{j}]") for j in range(2)]]
        assert np.max(np.abs(usat[0])) <= 4.0 + 1e-12 < np.max(np.abs(usat[1])) <= 6.0 + 1e-12


def test_merge_params_puts_values_in_canonical_form():
    sc = paper_example()
    blocks = sc.closed_loop.syslist
    eff = merge_params(blocks, sc.closed_loop.params, {"ppc.c": [0.8, 1.0], "sat.ubar": 5})
    assert eff["ppc.c"].shape == (2, 2) and eff["sat.ubar"].tolist() == [5.0, 5.0]
    with pytest.raises(ValueError, match=r"condition \(c1\)"):
        merge_params(blocks, sc.closed_loop.params, {"sigma.uhat": 30.0})
    with pytest.raises(TypeError, match="params must be a dict"):
        merge_params(blocks, sc.closed_loop.params, [("ppc.k", 1.0)])


def test_baseline_overrides_are_checked_too():
    pid = bm.paper_example("pid")
    with pytest.raises(ValueError, match="kp must be > 0"):
        simulate(pid.closed_loop, T, pid.X0, params={"pid.kp": -1.0})
    with pytest.raises(ValueError, match="changes whether the PID has a derivative term"):
        simulate(pid.closed_loop, T, pid.X0, params={"pid.kd": 0.0})
    ref = bm.paper_example("refmod_ppc")
    with pytest.raises(ValueError, match="beta must be > 0"):
        simulate(ref.closed_loop, T, ref.X0, params={"refmod.beta": 0.0})


# --- one meaning per documented form, on every path (issue 25, item 8) -----------------------

#: The tolerances of the runs compared with the independent loop below. Each run is within
#: about 0.3 rtol of it (2.3e-10 relative, measured on the paper loop); the bound is 100 rtol,
#: while reading c = (0.3, 1.0) per channel moves the states by 5e-2.
TIGHT = {"rtol": 1e-9, "atol": 1e-11}
AGREE = 100 * TIGHT["rtol"]


def plain(loop, t, x0, params, **solver):
    """The run of plain `control.input_output_response` (controller states from 0)."""
    x0 = np.r_[x0, np.zeros(loop.nstates - len(x0))]
    if solver:
        return ct.input_output_response(loop, t, 0, x0, params=params,
                                        solve_ivp_method="Radau", solve_ivp_kwargs=solver)
    return ct.input_output_response(loop, t, 0, x0, params=params)


def _build_paper(case):
    sc = paper_example()
    return sc.closed_loop, sc.X0


def test_per_step_c_is_one_value_per_step_through_simulate_sweep_and_plain_python_control():
    """The issue's run: c = (0.3, 1.0) per step. The independent loop, written by hand with
    c_{1,j} = 0.3 and c_{2,j} = 1.0, holds; so must every path, and say so."""
    sc = paper_example()
    t = np.linspace(0.0, 1.0, 101)             # the per-channel reading left at 0.57 s
    override = {"ppc.c": [0.3, 1.0]}
    ref = paper_loop(c=[[0.3, 0.3], [1.0, 1.0]]).solve(np.r_[sc.X0, 0.0], t)
    assert ref.status == 0                     # held, by the hand-written event
    runs = {
        "simulate": simulate(sc.closed_loop, t, sc.X0, params=override, **TIGHT),
        "sweep": bm.sweep(_build_paper, [0], t, n_jobs=1, progress=False, params=override,
                          **TIGHT).runs[0],
        "plain": plain(sc.closed_loop, t, sc.X0, override, **TIGHT),
    }
    xi_by_hand = np.max(np.abs([ref_xi for k in range(t.size)
                                for ref_xi in paper_loop(c=[[0.3, 0.3], [1.0, 1.0]]).laws(
                                    t[k], ref.y[:, k])[1]]))
    for name, resp in runs.items():
        err = np.max(np.abs(resp.x - ref.y) / (1.0 + np.abs(ref.y)))
        assert err < AGREE, f"{name}: {err:.3g} from the independent loop"
        rep = bm.constraint_report(resp, sc.law)   # reads the run's own resp.params
        assert rep.check.status == "held", f"{name}: {rep.check.message}"
        assert np.max(rep.max_abs_xi) == pytest.approx(xi_by_hand, abs=1e-4), name


def test_per_step_c_with_more_channels_than_steps_runs_on_plain_python_control():
    """n = 2 steps, m = 3 channels: c of shape (n,) is per step, as the independent loop has it
    (this shape used to end inside the solver with a numpy broadcast error)."""
    n, m = 2, 3
    f = [lambda t, x: -0.5 * x[-m:], lambda t, x: -0.5 * x[-m:] + 0.2 * np.sin(t)]
    g = [lambda t, x: np.eye(m), lambda t, x: 1.5 * np.eye(m)]

    def yd(t):
        return 0.5 * np.sin(t + np.arange(m))

    rho = bm.ExponentialPerformance(3.0, 0.05, 1.0)
    law = bm.ppc_law(1.0, [0.4, 0.4], 2.0, [rho, rho], m=m)
    loop = bm.closed_loop(bm.strict_feedback_plant(f, g, m), law, bm.saturation(0.3, m=m),
                          bm.sigma_generator(m, 5.0, 2.0, 0.05, 10.0), reference=yd)
    x0 = np.r_[yd(0.0) + 0.3 * (-1.0) ** np.arange(m), np.zeros(m)]
    t = np.linspace(0.0, 1.0, 51)
    override = {"ppc.c": [0.5, 0.6]}
    ref = GenericLoop(n, m, f, g, yd, [[3.0] * m] * n, [[0.05] * m] * n, 1.0, [1.0, 1.0],
                      [[0.5] * m, [0.6] * m], 2.0, 5.0, 0.05, 10.0, 0.3
                      ).solve(np.r_[x0, 0.0], t)
    assert ref.status == 0
    for resp in (plain(loop, t, x0, override, **TIGHT),
                 simulate(loop, t, x0, params=override, **TIGHT)):
        assert np.max(np.abs(resp.x - ref.y) / (1.0 + np.abs(ref.y))) < AGREE
        assert bm.check_response(resp, law).held


@pytest.mark.parametrize(("controller", "form", "canonical"), [
    ("bmppc", {"ppc.c": [0.6, 1.0]}, {"ppc.c": np.array([[0.6, 0.6], [1.0, 1.0]])}),
    ("bmppc", {"ppc.c": 0.6}, {"ppc.c": np.full((2, 2), 0.6)}),
    ("bmppc", {"ppc.c": [[0.6, 0.7], [1.0, 0.9]]}, {"ppc.c": np.array([[0.6, 0.7],
                                                                       [1.0, 0.9]])}),
    ("bmppc", {"ppc.k": 2}, {"ppc.k": np.array([2.0, 2.0])}),
    ("bmppc", {"ppc.k": [1.5, 1]}, {"ppc.k": np.array([1.5, 1.0])}),
    ("bmppc", {"ppc.mu": 5, "sigma.mu": 5}, {"ppc.mu": 5.0, "sigma.mu": 5.0}),
    ("bmppc", {"sat.ubar": [1, 1.5]}, {"sat.ubar": np.array([1.0, 1.5])}),
    ("bmppc", {"sat.ubar": 1}, {"sat.ubar": np.array([1.0, 1.0])}),
    ("bmppc", {"sigma.beta": 12, "sigma.gamma": 0}, {"sigma.beta": 12.0, "sigma.gamma": 0.0}),
    ("standard_ppc", {"ppc.k": [2, 1]}, {"ppc.k": np.array([2.0, 1.0])}),
    ("standard_ppc", {"ppc.k": 2.0}, {"ppc.k": np.array([2.0, 2.0])}),
    ("refmod_ppc", {"refmod.beta": 12, "sat.ubar": 1}, {"refmod.beta": 12.0,
                                                        "sat.ubar": np.array([1.0, 1.0])}),
    ("pid", {"pid.kp": 20, "pid.tt": [0.5, 0.6]}, {"pid.kp": np.array([20.0, 20.0]),
                                                  "pid.tt": np.array([0.5, 0.6])}),
])
def test_every_documented_form_means_its_canonical_value_on_plain_python_control(
        controller, form, canonical):
    """Each form the constructors take gives, through python-control's own callbacks, the run
    of its canonical value (the one simulate and the checks use) to the last bit."""
    sc = paper_example(controller)
    t = np.linspace(0.0, 0.3, 31)
    a, b = plain(sc.closed_loop, t, sc.X0, form), plain(sc.closed_loop, t, sc.X0, canonical)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(b.x, plain(sc.closed_loop, t, sc.X0, None).x)   # it did change
    eff = merge_params(sc.closed_loop.syslist, sc.closed_loop.params, form)
    for key, val in canonical.items():
        np.testing.assert_array_equal(eff[key], val)


@pytest.mark.parametrize(("override", "exc", "text"), [
    ({"ppc.c": [0.3, 1.0, 2.0]}, ValueError,
     "ppc.c must be a scalar, shape (2,) (one per step) or (2, 2) (step x channel), "
     "got shape (3,)"),
    ({"ppc.k": [1.0]}, ValueError, "ppc.k must be a scalar or shape (2,) (one gain per step)"),
    ({"sat.ubar": [5.0]}, ValueError, "sat.ubar must be a scalar or shape (2,)"),
    ({"sat.ubar": [5.0, 5.0, 5.0]}, ValueError, "sat.ubar must be a scalar or shape (2,)"),
    ({"sigma.beta": [10.0]}, TypeError, "sigma.beta must be a real scalar"),
    ({"ppc.mu": "4.1"}, TypeError, "ppc.mu must be a real scalar"),
])
def test_plain_python_control_refuses_an_undocumented_form_as_simulate_does(override, exc,
                                                                            text):
    sc = paper_example()
    t = np.linspace(0.0, 0.1, 11)
    for run in (lambda: plain(sc.closed_loop, t, sc.X0, override),
                lambda: simulate(sc.closed_loop, t, sc.X0, params=override)):
        with pytest.raises(exc) as info:
            run()
        assert text in str(info.value)
