"""The driver's own pieces: the boundary rule, the event finder, the budgets, the
stepper records and the one place a stepper is chosen."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import RK45, Radau

from bmppc_control.simulation import STATUS, Status
from bmppc_control.simulation.driver import (
    Limits,
    Problem,
    integrate,
    locate,
    outside,
    step_exit,
)
from bmppc_control.simulation.step import Stepper
from bmppc_control.simulation.steppers import (
    Choice,
    CompiledRadauStepper,
    CvodeStepper,
    RK4Stepper,
    ScipyStepper,
    Step,
    select,
)

EPS = np.finfo(float).eps


def linear_step(t_old=0.0, t_new=1.0, **kw):
    """A step of x' = 1 from x(t_old) = t_old: x(t) = t."""
    return Step(t_old, t_new, np.array([t_new]), lambda t: np.array([t]), nsteps=1, **kw)


def test_the_boundary_rule_counts_zero_negative_and_nan_as_outside():
    assert outside(0.0) and outside(-1e-300) and outside(float("nan"))
    assert not outside(1e-300)


def test_the_event_finder_reports_the_first_instant_outside_at_a_jump():
    # margin 1 before t = 0.5, -1e-12 from there on: the exit is 0.5 within a few ulps,
    # never a point before the jump (still inside)
    def margin(t, x):
        return 1.0 if x[0] < 0.5 else -1e-12
    te, xe, nfev = locate(margin, linear_step(), 0.0, 1.0, np.array([1.0]))
    assert 0.5 <= te <= 0.5 + 8 * EPS and outside(margin(te, xe)) and nfev == 0


def test_the_event_finder_counts_the_rhs_calls_of_an_interpolant_that_re_steps():
    def margin(t, x):
        return 0.3 - x[0]                     # crosses at t = 0.3
    te, _, nfev = locate(margin, linear_step(dense_nfev=4), 0.0, 1.0, np.array([1.0]))
    assert abs(te - 0.3) < 8 * EPS
    assert nfev > 0 and nfev % 4 == 0         # 4 per probe of the interpolant


def test_without_an_interpolant_the_step_end_is_the_exit():
    step = Step(0.0, 1.0, np.array([1.0]))
    te, xe, _ = locate(lambda t, x: 0.3 - x[0], step, 0.0, 1.0, step.y)
    assert te == 1.0 and xe[0] == 1.0


def test_an_own_crossing_inside_the_funnel_is_not_an_exit_there():
    def margin(t, x):
        return 0.3 - x[0]
    # the integrator's own crossing at 0.25 (margin 0.05 > 0) fails the boundary rule:
    # the event finder locates the crossing on the interpolant instead
    te, _, _ = step_exit(margin, linear_step(crossing=0.25))
    assert abs(te - 0.3) < 8 * EPS
    # one outside passes it as it is
    assert step_exit(margin, linear_step(crossing=0.75))[0] == 0.75
    # a step that ends inside has no exit
    assert step_exit(lambda t, x: 2.0 - x[0], linear_step(crossing=0.75)) is None


def test_budgets_are_checked_by_the_driver_limits():
    lim = Limits(max_steps=10, max_wall_time=None, start=0.0)
    assert lim.left(9, 1.0) is None and lim.steps_left(9) == 1
    assert "max_steps=10" in lim.left(10, 1.0)
    assert "max_wall_time" in Limits(None, 0.0, start=-1.0).left(0, 1.0)


@pytest.mark.parametrize("cls", [ScipyStepper, RK4Stepper, CvodeStepper])
def test_every_stepper_returns_an_immutable_record_and_keeps_no_budget(cls):
    opts = {"solver": Radau} if cls is ScipyStepper else {}
    if cls is RK4Stepper:
        opts["substeps"] = 100
    else:
        opts.update(rtol=1e-8, atol=1e-10)
    st = cls(lambda t, x: -x, 0.0, np.array([1.0]), 1.0, **opts)
    step = st.advance(1)
    assert step.nsteps == 1 and step.t_new > step.t_old == 0.0 and step.nfev > 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        step.t_new = 2.0
    # the interpolant reproduces x = exp(-t) inside the step, and the step's end
    tm = 0.5 * (step.t_old + step.t_new)
    tol = 1e-7
    assert abs(step.dense(tm)[0] - np.exp(-tm)) < tol
    assert abs(step.y[0] - np.exp(-step.t_new)) < tol


def test_the_stepper_is_chosen_in_one_place():
    class Loop:               # what select reads of a compiled loop
        radau = object()
    assert select("Radau", Loop()).cls is CompiledRadauStepper
    assert select("Radau").cls is ScipyStepper          # no compiled loop
    assert select(Radau, Loop()).cls is ScipyStepper    # the class keeps scipy's
    assert select(RK45).name == "RK45" and select("CVODE").cls is CvodeStepper
    with pytest.raises(ValueError, match="first_step applies to the adaptive methods"):
        select("rk4", first_step=0.1)
    with pytest.raises(ValueError, match="unknown method 'Radua'"):
        select("Radua")
    with pytest.raises(TypeError, match="method must be a solver name"):
        select(3)


def test_one_status_type_reads_as_the_strings_of_earlier_releases():
    assert Status.EXIT == "exit" and f"{Status.NOT_RUN}" == "not run"
    assert str(Status.FINISHED) == "finished" and Status("stalled") is Status.STALLED
    assert set(STATUS) == {"finished", "exit", "stalled", "failed", "budget", "error"}


class _Creeping(Stepper):
    """x' = 1 from (t0, x0), in steps of 0.01 (cut at t_bound); at rtol below 1e-7 it
    cannot get past t = 1, creeping in steps of 1e-16 s, as a tight Radau does where the
    mapping's slope outruns its error estimate."""

    def __init__(self, rhs, t0, x0, t_bound, *, rtol, atol, top=None):
        self.t, self.x0, self.t0, self.t_bound, self.tight = t0, x0[0], t0, t_bound, rtol < 1e-7

    def advance(self, steps_left):
        t_old = self.t
        h = 1e-16 if self.tight and t_old >= 1.0 else 0.01
        self.t = min(t_old + h, self.t_bound) if t_old + h > t_old else np.nextafter(t_old, 2)
        x0, t0 = self.x0, self.t0
        return Step(t_old, self.t, np.array([x0 + self.t - t0]),
                    lambda tq: np.array([x0 + tq - t0]), nsteps=1, nfev=1)


class _Ramp(Problem):
    """x' = 1, one funnel whose margin is ``margin(x)``."""

    nx, watched = 1, True

    def __init__(self, margin):
        self._margin = margin

    def rhs(self, t, x):
        return np.ones(1)

    def margin(self, t, x):
        return self._margin(x[0])

    def observe(self, t, x):
        return x, x, self._margin(x[0])


def _creep(margin):
    grid = np.linspace(0.0, 2.0, 5)
    choice = Choice(_Creeping, {"rtol": 1e-8, "atol": 1e-10}, "creeping")
    return integrate(_Ramp(margin), grid, np.zeros(1), cuts=np.zeros(0), method=choice,
                     rtol=1e-8, atol=1e-10)


def test_a_stall_next_to_a_boundary_is_taken_on_at_looser_tolerances_to_its_crossing():
    # at t = 1 the margin is 1e-4 (below NEAR_BOUNDARY) and falls through 0 at 1 + 1e-7:
    # the tight stepper creeps, the retry at 1e3 times its tolerances crosses
    traj = _creep(lambda x: 1e3 * (1.0 + 1e-7 - x))
    assert traj.status is Status.EXIT
    assert traj.exit_point[0] == pytest.approx(1.0 + 1e-7, abs=8 * EPS)
    assert outside(traj.margin[-1]) and traj.t[-1] == traj.exit_point[0]
    # the output times before the stall are recorded as they were
    np.testing.assert_array_equal(traj.t[:3], [0.0, 0.5, 1.0])


def test_a_stall_the_retry_does_not_cross_stays_a_stall_and_far_from_one_a_failure():
    # a margin that stays at 1e-4: no crossing within RETRY_SPAN, so the run stalled
    near = _creep(lambda x: 1e-4)
    assert near.status is Status.STALLED and near.exit_point is None
    assert near.t[-1] == pytest.approx(1.0, abs=1e-12) and "advanced t by" in near.message
    # far from a boundary there is nothing to retry for: the solver's failure
    far = _creep(lambda x: 0.5)
    assert far.status is Status.FAILED and far.exit_point is None
