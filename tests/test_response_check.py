"""No report says "held" after an exit: check_response and constraint_report on every kind of run.

The oracles are the hand-written Section V equations of tests/independent.py:
the exit instant of standard PPC from an independent Radau run with a root-
finding event, and xi_{i,j} recomputed by hand on a plain python-control run.
"""

import control as ct
import numpy as np
import pytest
from independent import paper_signals, solve_paper

import bmppc_control as bm
from bmppc_control import check_response, constraint_report, paper_example, simulate


@pytest.fixture(scope="module")
def standard_exit_time():
    ref = solve_paper(np.linspace(0, 2, 201), modified=False)
    assert ref.status == 1
    return float(ref.t_events[0][0])


def _quiet_simulate(*args, **kwargs):
    return simulate(*args, on_exit="quiet", **kwargs)


def test_standard_ppc_exit_is_reported_as_an_exit(standard_exit_time):
    sc = paper_example(controller="standard_ppc")
    resp = _quiet_simulate(sc.closed_loop, np.linspace(0, 2, 201), sc.X0)
    rep = constraint_report(resp, sc.law)
    assert rep.held is False and rep.check.status == "exit"
    assert (rep.check.exit.step, rep.check.exit.channel) == (2, 1)
    assert rep.check.exit.time == pytest.approx(standard_exit_time, abs=1e-5)
    assert rep.check.valid_until == rep.check.exit.time
    assert rep.check.t_end == pytest.approx(standard_exit_time, abs=1e-5)
    text = str(rep)
    first = text.splitlines()[0]
    assert first.startswith("FUNNEL EXIT") and "0.3276" in first and "invalid" in first
    assert "held: True" not in text and "nan" not in text
    assert "not reached (the valid run ends at t = 0.3276" in text
    assert np.all(np.isnan(rep.steady_max_abs_e))


def test_plain_input_output_response_is_found_invalid_at_its_first_violation(
        standard_exit_time):
    """python-control's default RK45 carries on past the exit with success=True."""
    sc = paper_example(controller="standard_ppc")
    t = np.linspace(0, 1, 101)
    resp = ct.input_output_response(sc.closed_loop, t, 0, np.r_[sc.X0])
    assert resp.success   # what a user sees without the check
    # independent: xi_{2,j} by hand at every grid point (sigma = 0 for standard PPC)
    xi2 = np.array([[abs(c[3]) for c in paper_signals(tk, np.r_[resp.x[:, k], 0.0])]
                    for k, tk in enumerate(t)])
    first = int(np.flatnonzero(np.any(xi2 >= 1, axis=1))[0])
    chk = check_response(resp, sc.law)
    assert chk.status == "exit" and not chk.held
    assert chk.exit.time == t[first] and chk.valid_until == t[first - 1]
    assert (chk.exit.step, chk.exit.channel) == (2, int(np.argmax(xi2[first])))
    assert chk.valid_until < standard_exit_time <= chk.exit.time
    assert f"invalid from t = {t[first - 1]:.6g} s" in chk.message
    rep = constraint_report(resp, sc.law)
    assert rep.held is False and str(rep).startswith("FUNNEL EXIT")
    # the figures past the exit are not reported as steady-state results
    assert np.all(np.isnan(rep.steady_max_abs_e))


def test_plain_run_that_holds_and_a_short_one():
    sc = paper_example()
    t = np.linspace(0, 1, 101)
    resp = ct.input_output_response(sc.closed_loop, t, 0, np.r_[sc.X0, 0.0])
    chk = check_response(resp, sc.law)
    assert chk.status == "held" and chk.held and (chk.t_start, chk.t_end) == (0.0, 1.0)
    # the same run checked against the horizon it was meant to reach
    short = check_response(resp, sc.law, final_time=5.0)
    assert short.status == "stopped" and not short.held and "stopped" in short.message


def test_budget_stop_is_not_held():
    sc = paper_example()
    resp = _quiet_simulate(sc.closed_loop, np.linspace(0, 20, 2001), sc.X0, max_steps=40)
    rep = constraint_report(resp, sc.law, sc.sigma)
    assert rep.check.status == "stopped" and rep.held is False
    assert str(rep).startswith("STOPPED EARLY") and "max_steps=40" in str(rep)
    assert rep.check.t_end == resp.t[-1] < 20


def test_held_run_states_its_span():
    sc = paper_example()
    resp = simulate(sc.closed_loop, np.linspace(0, 2, 201), sc.X0)
    rep = constraint_report(resp, sc.law, sc.sigma)
    assert rep.held and str(rep).startswith("HELD: run on [0, 2] s")
    assert "<b>HELD: run on [0, 2] s" in rep._repr_html_()


def test_sweep_rows_say_status_and_span():
    def build(kind):
        sc = paper_example(controller=kind)
        return sc.closed_loop, sc.X0

    res = bm.sweep(build, ["bmppc", "standard_ppc"], np.linspace(0, 1, 101), n_jobs=1,
                   progress=False)
    assert res.column("status") == ["held", "exit"]
    assert res.column("held") == [True, False]
    assert res.column("t_end")[0] == 1.0 and res.column("t_end")[1] < 0.33
    assert [r is not None for r in res] == [True, True]          # iterable over its runs
    assert "1 held to the final time, 1 left a funnel" in str(res)
    assert "1 left a funnel" in res._repr_html_()


def test_check_response_rejects_what_it_cannot_check():
    sc = paper_example()
    with pytest.raises(TypeError, match="resp must be a control.TimeResponseData"):
        check_response("resp", sc.law)
    resp = simulate(sc.closed_loop, [0.0, 0.1], sc.X0)
    with pytest.raises(TypeError, match="law must be a funnel law"):
        check_response(resp, sc.plant)
    bare = ct.TimeResponseData(resp.t, resp.y[:2], output_labels=["x1[0]", "x1[1]"],
                               issiso=False)
    with pytest.raises(ValueError, match="lacks"):
        check_response(bare, sc.law)
