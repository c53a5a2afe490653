"""Steppers: each advance returns an immutable record of what it did (:mod:`.step`).

The driver (:mod:`bmppc_control.simulation.driver`) owns the rest: it adds up
the counters, checks the budgets, records the output times, watches the funnel
margin and locates the exit with its one event finder. A stepper only
integrates ``rhs(t, x)``:

- :class:`CvodeStepper`: SUNDIALS CVODE (BDF) through scikit-sundae, one
  internal step per advance, its own interpolant over that step;
- :class:`ScipyStepper`: any ``scipy.integrate.OdeSolver``, one step per
  advance, its dense output;
- :class:`~.compiled._stepper.CompiledRadauStepper` (in :mod:`.compiled`, with the
  integrator it runs, :mod:`bmppc_control.simulation.compiled._radau`): Radau IIA
  compiled with a loop, which takes up to 256 steps in one advance, records the
  output times they pass from their dense output, stops at the first step that
  ends outside a funnel and bisects the crossing on it (its own crossing, which
  the driver checks by the one boundary rule);
- :class:`RK4Stepper`: classical fixed-step RK4 through the output times
  (the sampled-data default); its interpolant re-steps from the step's start.

:func:`select` is the one place a ``method=`` value is turned into a stepper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, OdeSolver, Radau

from .compiled._stepper import CompiledRadauStepper, RadauDense
from .step import Dense, Margin, Rhs, Step, Stepper, clipped

#: scipy's solvers, selectable by name.
SCIPY_METHODS: dict[str, type[OdeSolver]] = {
    "Radau": Radau, "BDF": BDF, "LSODA": LSODA, "RK45": RK45, "RK23": RK23, "DOP853": DOP853,
}
#: The name of SUNDIALS CVODE (BDF, variable order 1-5) in ``method=``.
CVODE = "CVODE"


class CvodeStepper(Stepper):
    """SUNDIALS CVODE, BDF: one internal step per advance (``method="onestep"``), with
    ``tstop`` at the segment's end; CVODE's interpolant over that step is the dense
    output. No callback but the right-hand side."""

    def __init__(self, rhs: Rhs, t0: float, x0: np.ndarray, t_bound: float, *, rtol: float,
                 atol: float, max_step: float | None = None, first_step: float | None = None,
                 top: float | None = None) -> None:
        rhs = clipped(rhs, top)
        try:
            from sksundae.cvode import CVODE as _CVODE
        except ImportError:  # pragma: no cover - a dependency of the package
            raise ImportError("method='CVODE' needs scikit-sundae (pip install "
                              "scikit-sundae), or choose a scipy method such as 'Radau'") from None
        self.t_bound = float(t_bound)
        self._t, self._x = float(t0), np.array(x0, dtype=float)
        self._nfev = self._njev = 0          # CVODE's counters are cumulative

        def f(t, y, yp):
            yp[:] = rhs(t, np.array(y))

        self._solver = _CVODE(f, method="BDF", rtol=rtol, atol=atol, max_step=max_step or 0.0,
                              first_step=first_step or 0.0)
        self._solver.init_step(self._t, self._x)

    def advance(self, steps_left: int) -> Step:
        r = self._solver.step(self.t_bound, method="onestep", tstop=self.t_bound)
        nfev, njev = int(r.nfev), int(r.njev)
        work = dict(nfev=nfev - self._nfev, njev=njev - self._njev)
        self._nfev, self._njev = nfev, njev
        if not r.success:
            return Step(self._t, self._t, self._x.copy(), failure=f"CVODE: {r.message}", **work)
        t_old, self._t = self._t, float(np.ravel(r.t)[0])
        self._x = np.array(r.y, dtype=float).reshape(-1)
        return Step(t_old, self._t, self._x.copy(), self._interpolant(t_old, self._t),
                    nsteps=1, **work)

    def _interpolant(self, lo: float, hi: float) -> Dense:
        solver, t_bound = self._solver, self.t_bound

        def dense(tq: float) -> np.ndarray:
            # CVODE interpolates within its last internal step, which is [lo, hi]
            tq = min(max(tq, lo), hi)
            return np.array(solver.step(tq, method="normal", tstop=t_bound).y).reshape(-1)
        return dense


class ScipyStepper(Stepper):
    """A ``scipy.integrate.OdeSolver``: one step per advance, its dense output."""

    def __init__(self, rhs: Rhs, t0: float, x0: np.ndarray, t_bound: float, *,
                 solver: type[OdeSolver], rtol: float, atol: float,
                 max_step: float | None = None, first_step: float | None = None,
                 top: float | None = None) -> None:
        extra = {k: v for k, v in (("max_step", max_step), ("first_step", first_step))
                 if v is not None}
        self._solver = solver(clipped(rhs, top), float(t0), np.array(x0, dtype=float),
                              t_bound, rtol=rtol, atol=atol, **extra)
        self._work = (0, 0, 0)

    def advance(self, steps_left: int) -> Step:
        s = self._solver
        message = s.step()
        work = (int(s.nfev), int(s.njev), int(s.nlu))
        (df, dj, dl), self._work = (np.subtract(work, self._work)), work
        counts = dict(nfev=int(df), njev=int(dj), nlu=int(dl))
        if s.status == "failed":
            return Step(float(s.t), float(s.t), np.array(s.y), failure=str(message), **counts)
        return Step(float(s.t_old), float(s.t), np.array(s.y), s.dense_output(), nsteps=1,
                    **counts)


def _rk4_step(f: Rhs, t: float, x: np.ndarray, h: float) -> np.ndarray:
    k1 = f(t, x)
    k2 = f(t + h / 2, x + h / 2 * k1)
    k3 = f(t + h / 2, x + h / 2 * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class RK4Stepper(Stepper):
    """Classical RK4 with `substeps` equal steps over the segment (more where they would
    be longer than `max_step`), plus a node at every output time; its interpolant
    re-steps from the step's start (4 right-hand-side calls a point)."""

    def __init__(self, rhs: Rhs, t0: float, x0: np.ndarray, t_bound: float, *,
                 substeps: int = 1, max_step: float | None = None,
                 grid: np.ndarray | None = None, top: float | None = None) -> None:
        if max_step is not None:
            substeps = max(substeps, int(np.ceil((t_bound - t0) / max_step)))
        nodes = np.linspace(float(t0), t_bound, substeps + 1)
        if grid is not None and grid.size:
            nodes = np.union1d(nodes, grid[(grid >= t0) & (grid <= t_bound)])
        self._nodes, self._k = nodes, 1
        self._rhs = clipped(rhs, top)
        self._t, self._x = float(t0), np.array(x0, dtype=float)

    def advance(self, steps_left: int) -> Step:
        a, b, xa, f = self._t, float(self._nodes[self._k]), self._x, self._rhs
        self._t, self._x, self._k = b, _rk4_step(f, a, xa, b - a), self._k + 1

        def dense(tq: float) -> np.ndarray:
            return xa.copy() if tq == a else _rk4_step(f, a, xa, tq - a)
        return Step(a, b, self._x.copy(), dense, nsteps=1, nfev=4, dense_nfev=4)


@dataclass(frozen=True)
class Choice:
    """A stepper class and its options for one ``method=`` value (:func:`select`)."""

    cls: type[Stepper]
    options: dict
    name: str
    #: Whether the stepper takes the output times (``grid=``) and the funnel watch
    #: (``watched=``).
    takes_grid: bool = False

    def make(self, rhs: Rhs, t0: float, x0: np.ndarray, t_bound: float, *, grid: np.ndarray,
             top: float | None, watched: bool) -> Stepper:
        """The stepper over [t0, t_bound] from x0."""
        extra = dict(grid=grid) if self.takes_grid else {}
        if self.cls is CompiledRadauStepper:
            extra["watched"] = watched
        return self.cls(rhs, t0, x0, t_bound, top=top, **extra, **self.options)

    def loosened(self, factor: float, ceiling: float) -> Choice | None:
        """This choice with rtol and atol `factor` times larger, or None when it has no
        tolerances (RK4) or its rtol would pass `ceiling`."""
        if "rtol" not in self.options or self.options["rtol"] * factor > ceiling:
            return None
        tol = {k: self.options[k] * factor for k in ("rtol", "atol")}
        return Choice(self.cls, {**self.options, **tol}, self.name, self.takes_grid)

    def replay(self, rhs: Rhs, t0: float, x0: np.ndarray, t_bound: float,
               top: float | None) -> Stepper:
        """scipy's Radau from (t0, x0) on `rhs` at this choice's tolerances: the stepper
        that replays a compiled fault, whose call from Python says what it was."""
        tol = {k: self.options[k] for k in ("rtol", "atol")}
        return ScipyStepper(rhs, t0, x0, t_bound, solver=Radau, top=top, **tol)


def select(method, radau_loop=None, *, rtol: float = 1e-6, atol: float = 1e-8,
           max_step: float | None = None, first_step: float | None = None,
           substeps: int = 1) -> Choice:
    """The stepper for a ``method=`` value: the one place it is chosen.

    Parameters
    ----------
    method : str, OdeSolver subclass or Choice
        "CVODE", "rk4", one of :data:`SCIPY_METHODS`, or a scipy solver class; a
        :class:`Choice` a problem's backend made is taken as it is (a compiled sampled
        loop's stepper).
    radau_loop : CompiledLoop, optional
        A compiled loop with its Radau (``loop.radau``): "Radau" (the name) then runs
        compiled with it; the class ``scipy.integrate.Radau`` keeps scipy's.
    rtol, atol, max_step, first_step, substeps
        The stepper's options (`substeps` and `max_step` for "rk4", which takes no
        `first_step`: a ValueError).
    """
    if isinstance(method, Choice):
        return method
    tol = dict(rtol=rtol, atol=atol, max_step=max_step, first_step=first_step)
    if isinstance(method, str):
        if method == CVODE:
            return Choice(CvodeStepper, tol, CVODE)
        if method == "rk4":
            if first_step is not None:
                raise ValueError("first_step applies to the adaptive methods; 'rk4' takes "
                                 "equal steps (substeps per segment, none longer than "
                                 "max_step)")
            return Choice(RK4Stepper, {"substeps": substeps, "max_step": max_step}, "rk4",
                          takes_grid=True)
        if method == "Radau" and radau_loop is not None and radau_loop.radau is not None:
            return Choice(CompiledRadauStepper, dict(tol, loop=radau_loop), method,
                          takes_grid=True)
        if method in SCIPY_METHODS:
            return Choice(ScipyStepper, dict(tol, solver=SCIPY_METHODS[method]), method)
        raise ValueError(f"unknown method {method!r}; use {CVODE!r} (SUNDIALS), one of "
                         f"{sorted(SCIPY_METHODS)} or a scipy.integrate.OdeSolver subclass")
    if isinstance(method, type) and issubclass(method, OdeSolver):
        return Choice(ScipyStepper, dict(tol, solver=method), method.__name__)
    raise TypeError("method must be a solver name or a scipy.integrate.OdeSolver subclass")


__all__ = [
    "Choice", "clipped", "CompiledRadauStepper", "CVODE", "CvodeStepper", "Dense", "Margin",
    "RadauDense", "Rhs", "RK4Stepper", "SCIPY_METHODS", "ScipyStepper", "select", "Step",
    "Stepper",
]
