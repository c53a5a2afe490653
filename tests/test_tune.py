"""tune: Remark 8's procedure, its goal on the paper plant, and its record of trials.

The goal is verified by simulating the returned parameters again with blocks
built by hand from the numbers (not with the result's own constructors), and
the output band is computed from the plant state and y_d(t) directly.
"""

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.paper.example import PAPER_X0, paper_fault_checks, paper_plant, paper_reference

# the module's fixture runs tune's search on the paper plant over 20 s
pytestmark = pytest.mark.slow

T20 = np.linspace(0.0, 20.0, 2001)


@pytest.fixture(scope="module")
def tuned():
    return bm.tune(paper_plant(), PAPER_X0, paper_reference, bm.saturation(5.0, m=2), 0.01,
                   checks=paper_fault_checks())


def test_tune_meets_the_fault_goal_on_the_paper_plant(tuned):
    assert tuned.met
    p = tuned.params
    rho = [bm.ExponentialPerformance(r0, ri, p["rate"])
           for r0, ri in zip(p["rho0"], p["rho_inf"], strict=True)]
    law = bm.ppc_law(k=p["k"], c=p["c"], mu=p["mu"], rho=rho, m=2)
    gen = bm.sigma_generator(2, beta=p["beta"], mu=p["mu"], gamma=p["gamma"], uhat=p["uhat"])
    bm.check_conditions(law, gen)                                   # (c1)
    sat = bm.saturation(5.0, m=2)
    nominal = bm.simulate(bm.closed_loop(paper_plant(), law, sat, gen,
                                         reference=paper_reference), T20, PAPER_X0)
    assert nominal.success and nominal.funnel_exit is None
    w = (T20 >= 4.0) & (T20 <= 5.0)
    yd = np.array([paper_reference(t) for t in T20[w]]).T
    assert np.max(np.abs(nominal.states[:2, w] - yd)) < 0.01     # band before the fault
    for name, check in paper_fault_checks().items():
        resp = bm.simulate(check(law, sat, gen), T20, PAPER_X0)
        assert resp.success and resp.funnel_exit is None, name
        assert resp.t[-1] == 20.0


def test_the_paper_parameters_do_not_ride_through(tuned):
    """The baseline the tuner improves on: Section V's parameters leave a funnel."""
    sc = bm.paper_example()
    exits = []
    for check in paper_fault_checks().values():
        resp = bm.simulate(check(sc.law, sc.saturation, sc.sigma), T20, PAPER_X0,
                           on_exit="quiet")
        exits.append(resp.funnel_exit)
    assert all(ex is not None and ex.time > 5.0 for ex in exits)


def test_trials_follow_remark_8(tuned):
    trials = tuned.trials
    step4 = [tr for tr in trials if tr.step.startswith("4")]
    step5 = [tr for tr in trials if tr.step.startswith("5")]
    assert step4 and trials[: len(step4)] == step4                 # step 4 comes first
    assert all(tr.params["gamma"] == 0.0 for tr in step4)           # step 1: gamma uhat/mu = 0
    for a, b in zip(step4, step4[1:], strict=False):                # c_n grows within rho_n
        if a.params["rho_inf"] == b.params["rho_inf"]:
            assert b.params["c"][-1] > a.params["c"][-1]
    gammas = [tr.params["gamma"] for tr in step5]
    assert gammas == sorted(gammas) and all(g > 0 for g in gammas)
    for tr in step5:                                                # (c1) strictly inside
        p = tr.params
        assert all(ci * p["gamma"] * p["uhat"] < p["mu"] * p["beta"] * ri
                   for ci, ri in zip(p["c"], p["rho_inf"], strict=True))
    assert any(tr.passed for tr in trials) and not all(tr.passed for tr in trials)
    assert "PASS" in str(tuned) and "fail" in str(tuned)


def test_an_unreachable_goal_is_reported_not_met():
    res = bm.tune(paper_plant(), PAPER_X0, paper_reference, bm.saturation(5.0, m=2), 0.01,
                  band=1e-5, T=6.0, rho_n_factors=(20,), c_n_values=(1,), k_n_values=(1,))
    assert not res.met and len(res.trials) == 1
    tr = res.trials[0]
    assert not tr.passed and tr.band is not None and tr.band > 1e-5
    assert "band" in tr.outcomes["nominal"]


def test_bad_inputs():
    sat = bm.saturation(5.0, m=2)
    with pytest.raises(TypeError, match="strict_feedback_plant"):
        bm.tune(bm.paper_example().closed_loop, PAPER_X0, paper_reference, sat, 0.01)
    with pytest.raises(ValueError, match="rho1_inf"):
        bm.tune(paper_plant(), PAPER_X0, paper_reference, sat, -0.01)
    with pytest.raises(ValueError, match="band_window"):
        bm.tune(paper_plant(), PAPER_X0, paper_reference, sat, 0.01, band_window=(5.0, 4.0))
    with pytest.raises(ValueError, match="enhancement fractions must be < 1"):
        bm.tune(paper_plant(), PAPER_X0, paper_reference, sat, 0.01, enhancement=(0.5, 1.0))
    with pytest.raises(TypeError, match="must be callable"):
        bm.tune(paper_plant(), PAPER_X0, paper_reference, sat, 0.01, checks={"x": 3})
    with pytest.raises(ValueError, match="c_n_values"):
        bm.tune(paper_plant(), PAPER_X0, paper_reference, sat, 0.01, c_n_values=())


def test_the_published_tuned_design_is_what_tune_returns(tuned):
    from bmppc_control.paper.studies import TUNED_PAPER

    assert tuned.design.m == TUNED_PAPER.m and set(tuned.params) == set(TUNED_PAPER.params)
    for key, want in TUNED_PAPER.params.items():
        assert np.allclose(tuned.params[key], want, rtol=1e-12), key
