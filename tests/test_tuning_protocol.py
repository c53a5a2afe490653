"""The shared specification and the tuning protocol: scores by hand, and the tuned
baselines of Section V held to the specification."""

import math
import warnings

import control as ct
import numpy as np
import pytest

from bmppc_control import BMPPCWarning, ExponentialPerformance, paper_example
from bmppc_control.analysis.specification import Specification
from bmppc_control.design.protocol import MARGIN, TUNING_BUDGET, grid, tune_baseline
from bmppc_control.paper.example import PAPER_SPEC, TUNED, TUNING_SPACE

RHO = ExponentialPerformance(2.01, 0.01, 1.0)
T_STAR = math.log(2.0 / (0.02 * 0.01))          # 2 e^{-t} = 0.02 * 0.01


def _response(t, e, success=True):
    resp = ct.TimeResponseData(t, np.atleast_2d(e), output_labels=["e[0]"], issiso=False)
    resp.success = success
    return resp


def test_grid_is_log_spaced_and_within_budget():
    pts = grid({"a": (1e-3, 1e-1), "b": (1.0, 8.0)}, budget=16)
    assert len(pts) == 16
    assert sorted({p["a"] for p in pts}) == pytest.approx([1e-3, 10 ** (-7 / 3), 10 ** (-5 / 3),
                                                           1e-1])
    assert sorted({p["b"] for p in pts}) == pytest.approx([1.0, 2.0, 4.0, 8.0])
    assert len(grid({"a": (1.0, 2.0)}, budget=16)) == 16
    assert len(grid({"a": (1.0, 2.0), "b": (1, 2), "c": (1, 2)}, budget=16)) == 8   # 2^3
    with pytest.raises(ValueError, match=r"space\['a'\] must be \(low, high\)"):
        grid({"a": (0.0, 1.0)})
    with pytest.raises(ValueError, match="at least one parameter"):
        grid({})


def test_score_is_the_worst_ratio_to_what_the_task_allows():
    spec = Specification(RHO, band=0.01, T=20.0)
    assert spec.t_star == pytest.approx(T_STAR, abs=2e-3)
    t = np.linspace(0.0, 20.0, 2001)
    rho = 2 * np.exp(-t) + 0.01
    # half the funnel everywhere: ratio 0.5 before t*, and against min(rho, 0.01) after
    half = 0.5 * rho
    expected = np.max(np.where(t >= spec.t_star, half / np.minimum(rho, 0.01), 0.5))
    assert spec.score(_response(t, half)) == pytest.approx(expected, rel=1e-12)
    assert spec.meets(_response(t, half))
    # a steady error of 0.013: misses the band by 30 %
    e = np.where(t < 12.0, 0.5 * rho, 0.013)
    assert spec.score(_response(t, e)) == pytest.approx(1.3, rel=1e-12)
    assert spec.miss(_response(t, e)) == "misses it by 30 %"
    # a run that stopped early meets nothing
    assert spec.score(_response(t[:40], half[:40])) == math.inf
    assert spec.miss(_response(t[:40], half[:40])) == "ended at 0.39 s"
    assert spec.score(_response(t, half, success=False)) == math.inf
    with pytest.raises(ValueError, match="no outputs e"):
        spec.score(ct.TimeResponseData(t, t[None], output_labels=["y"], issiso=False))
    with pytest.raises(TypeError, match="PerformanceFunction"):
        Specification(0.01, band=0.01, T=20.0)
    with pytest.raises(ValueError, match="band"):
        Specification(RHO, band=-1.0, T=20.0)


def test_tuned_baselines_meet_the_section_v_specification():
    """The regression guard: each controller, with the parameters the protocol kept,
    meets |e| < rho_1(t) for 20 s and |e| < 0.01 from t* (score < 1)."""
    t = np.linspace(0.0, 20.0, 2001)
    for name in TUNED:
        sc = paper_example(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BMPPCWarning)
            resp = sc.simulate(t)
        assert PAPER_SPEC.score(resp) < 1.0, (name, PAPER_SPEC.miss(resp))


#: How much better than TUNED's steady ratio the search may find on another machine's
#: arithmetic: 1 %, and 3 % for the MPC, whose SLSQP solves take another path on another
#: machine (measured 2026-12-25 on this one, at 8e7cb71 as after it: the search keeps
#: x1_max 2.2e-4 and never tries TUNED's 4.6e-4; at x2_max 30 its steady ratio is 0.0892
#: against TUNED's 0.0911, 2.1 % apart; TUNED was kept on the machine that published it)
TIE = {name: 0.03 if name == "mpc" else 0.01 for name in TUNING_SPACE}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(TUNING_SPACE))
def test_the_protocol_keeps_the_published_tuning(name):
    """Running the search again gives back :data:`TUNED`, or one as good (so the table's
    parameters are the protocol's, not a hand choice): TUNED meets the specification with
    the protocol's margin, and no trial that does so has a steady ratio more than
    :data:`TIE` below it. TUNED is read from the trials when the search tried it, else run
    on its own: the search refines around its coarse stage's best, and on a near tie that
    may fall either way on another machine's arithmetic (the MPC's SLSQP solves here) it
    refines elsewhere."""
    with warnings.catch_warnings():
        warnings.filterwarnings(    # python-control's MPC solver notes
            "ignore", "unable to solve optimal control problem", UserWarning)
        result = tune_baseline(name, lambda **p: paper_example(name, tuning=p),
                               TUNING_SPACE[name], PAPER_SPEC)
    assert len(result.trials) <= TUNING_BUDGET
    kept = [(sc, st) for p, sc, st in result.trials
            if all(p[k] == pytest.approx(v, rel=1e-9) for k, v in TUNED[name].items())]
    if kept:
        score, steady = kept[0]
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BMPPCWarning)
            warnings.filterwarnings(
                "ignore", "unable to solve optimal control problem", UserWarning)
            resp = paper_example(name, tuning=TUNED[name]).simulate(
                np.linspace(0.0, PAPER_SPEC.T, int(100 * PAPER_SPEC.T) + 1))
        score, steady = PAPER_SPEC.score(resp), PAPER_SPEC.steady(resp)
    assert score < MARGIN and result.meets
    assert steady <= result.steady * (1.0 + TIE[name]), (name, steady, str(result))
