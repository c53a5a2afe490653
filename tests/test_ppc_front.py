"""ppc_design as a whole on Section V: requests met or refused, requirements verified, the
front of designs between a tight band and robustness. Every figure is checked by
running what the tool returns, as a user would (simulate on res.closed_loop()), not by
the tool's own report."""

import warnings

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.analysis.specification import true_error
from bmppc_control.design.ppc import DesignWarning
from bmppc_control.design.ppc.task import NOISE_SEEDS
from bmppc_control.paper.example import PAPER_SPEC


@pytest.fixture(scope="module")
def sc():
    return bm.paper_example()


def user_run(res, sc, T, compiled=None, **noise):
    """`res`'s design run as a user would: its closed loop (with sensor noise when asked),
    from the scenario's X0 (sigma at 0), over T."""
    loop = res.noisy_loop(**noise) if noise else res.closed_loop()
    x0 = np.zeros(loop.nstates)
    x0[:4] = sc.X0
    return bm.simulate(loop, np.linspace(0.0, T, int(100 * T) + 1), x0, on_exit="quiet",
                       compiled=compiled)


def late_max(resp, start, stop=np.inf):
    t = np.asarray(resp.time)
    return np.max(np.abs(true_error(resp)[:, (t >= start) & (t <= stop)]), axis=1)


def test_section_v_to_the_paper_spec_is_as_tight_as_the_paper_design(sc):
    """From the plant's model alone, spec=PAPER_SPEC: a design that holds for 20 s, meets
    the spec and whose late max|e| over [15, 20] s is at most 0.0020 (the paper's hand
    design: 0.0018 / 0.0019)."""
    res = bm.ppc_design(sc.plant, sc.X0, sc.reference, sc.saturation, spec=PAPER_SPEC,
                        front=False, progress=False)
    assert res.feasible and res.design is not None
    resp = user_run(res, sc, 20.0)
    assert resp.success and resp.funnel_exit is None
    assert PAPER_SPEC.meets(resp)
    assert np.all(late_max(resp, 15.0, 20.0) <= 0.0020)
    # the record's band is its own nominal run's, from 15 s to 3T: the same run again
    again = user_run(res, sc, 60.0, compiled=True)
    np.testing.assert_allclose(late_max(again, 15.0), res.band, rtol=1e-9)
    # the small-signal design is one candidate: it misses the spec, and says so
    small = [c for c in res.candidates if c.family == "small-signal"]
    assert small and not small[0].verification.met
    assert "specification: misses it by" in " ".join(small[0].verification.misses())


@pytest.mark.slow
@pytest.mark.parametrize("request_", [0.01, 0.005])
def test_feasible_means_the_verified_band_is_at_most_the_request(sc, request_):
    """rho1_inf = 0.01 was reported feasible with a band of 0.013 / 0.016 (1-DOF small-
    signal design), and 0.005 refused as "below the tracking floor 0.006": now both are
    met, by a run of what is returned from the band window's start to 3T."""
    res = bm.ppc_design(sc.plant, sc.X0, sc.reference, sc.saturation, rho1_inf=request_,
                        front=False, progress=False)
    assert res.feasible
    resp = user_run(res, sc, 60.0)
    assert resp.success and np.all(late_max(resp, res.band_window[0]) <= request_)


@pytest.mark.slow
def test_section_v_under_sensor_noise_meets_the_spec_on_other_seeds_too(sc):
    """noise_std = 1e-4: the chosen design meets PAPER_SPEC under that noise on the
    verification's seeds and on one it never saw, run as a user would."""
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        res = bm.ppc_design(sc.plant, sc.X0, sc.reference, sc.saturation, spec=PAPER_SPEC,
                            noise_std=1e-4, front=False, progress=False)
    if not res.feasible:            # then it warns, and every candidate says what it missed
        assert any(isinstance(w.message, DesignWarning) for w in seen)
        assert res.notes and "no design meets every requirement" in res.notes[-1]
        for c in res.candidates:
            assert not c.verification.met and c.verification.misses()
        # measured 2026-12-25: the small-signal design holds under that noise but misses
        # the spec's band; every barrier design leaves its funnel under it
        fams = {c.family: c.verification for c in res.candidates}
        assert fams["small-signal"].holds
        return
    for seed in (*NOISE_SEEDS, 7):
        resp = user_run(res, sc, 20.0, std=1e-4, seed=seed)
        assert resp.success and PAPER_SPEC.meets(resp), seed


@pytest.mark.slow
def test_the_front_holds_a_design_with_a_safe_period_of_10_ms_that_holds_sampled(sc):
    """The small-signal design's safe sample period on Section V is 10 ms or more, and
    that design holds when its sampled-data loop runs at 0.9x that period, as a user
    would run it (simulate_sampled over the tolerances' horizon)."""
    res = bm.ppc_design(sc.plant, sc.X0, sc.reference, sc.saturation,
                        families=("small-signal",), progress=False)
    assert len(res.front) == 1
    point = res.front[0]
    assert point.safe_period >= 0.010 and point.safe_period < point.tolerances.period.breaks
    loop = bm.sampled_loop(sc.plant, point.law(), sc.saturation, point.sigma_generator(),
                           sc.reference, dt=0.9 * point.safe_period)
    T = point.tolerances.horizon
    resp = bm.simulate_sampled(loop, np.linspace(0.0, T, int(100 * T) + 1), sc.X0,
                               on_exit="quiet")
    assert resp.success and resp.funnel_exit is None


def _point(band, noise, period, lag):
    from bmppc_control.design.ppc import FrontPoint, Tolerance, Tolerances

    tol = Tolerances(Tolerance(noise, 2 * noise), Tolerance(period, 2 * period),
                     Tolerance(lag, 2 * lag), 20.0)
    return FrontPoint(None, "barrier", np.array([band]), tol, None, None)


def test_the_front_keeps_exactly_the_designs_no_other_beats_on_every_count():
    from bmppc_control.design.ppc import pareto

    tight = _point(1e-4, 1e-8, 1e-5, 1e-5)
    robust = _point(1e-2, 1e-3, 1e-2, 1e-2)
    beaten = _point(2e-2, 1e-4, 1e-3, 1e-3)         # looser and less robust than robust
    between = _point(1e-3, 1e-6, 1e-2, 1e-4)        # tighter than robust, worse elsewhere
    front = pareto([beaten, robust, between, tight])
    assert front == (tight, between, robust)        # tightest first
    # a design that survives nothing tried has an infinite reciprocal: kept only if tightest
    fragile = _point(1e-5, 0.0, 0.0, 0.0)
    assert pareto([fragile, robust]) == (fragile, robust)
    assert pareto([_point(1e-2, 0.0, 0.0, 0.0), robust]) == (robust,)
