"""Side-by-side figures of merit of several closed-loop runs."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from control import NonlinearIOSystem, TimeResponseData

from .._display import cell, csv_text, html_table, text_table
from ..blocks.law import FunnelLaw
from ..blocks.modification import SigmaGenerator
from ..blocks.performance import PerformanceFunction, steady_state_time
from .plotting import controller_blocks, first_funnel_rho, named_results
from .reports import constraint_report, law_inputs, vector_signal

#: Columns of :func:`compare`, with their meaning. Effort is the applied input usat,
#: what the actuator delivers; the commanded u has columns of its own. A run that
#: ended early (a funnel exit) shows "ended" where a column needs time it does not have.
COLUMNS = {
    "controller": "run name",
    "IAE": "integral of sum_j |e_j| dt over the run",
    "IAE transient": "integral of sum_j |e_j| dt over [0, t*)",
    "ISE": "integral of sum_j e_j^2 dt over the run",
    "max|e| [1 s..t*)": "max |e_j| after the initial error has been left, before t*",
    "max|e| steady": "max |e_j| for t >= t* (nominal rho_1 within 2 % of rho_inf)",
    "settling time": "first time from which every |e_j| stays below the steady band",
    "nominal funnel held": "|e_j| < rho_{1,j} on the whole run",
    "own funnel held": "the controller's own (modified) constraints held (all |xi| < 1)",
    "own steady width": "max half width of the controller's step-1 funnel for t >= t*",
    "exit time": "time of a funnel exit, if any",
    "end time": "last time point of the run",
    "int|usat|": "applied effort, integral of sum_j |usat_j| dt",
    "int usat^2": "applied energy, integral of sum_j usat_j^2 dt",
    "TV(usat)": "total variation of the applied input, sum_j sum_k |usat_j(t_k+1) - usat_j(t_k)|",
    "saturated time [s]": "time with some |u_j| > ubar_j",
    "int|u| commanded": "integral of sum_j |u_j| dt (commands the plant may not receive)",
    "peak|u| commanded": "max |u_j| over the run",
    "controller states": "states of the law plus its modification and filter blocks",
    "cost per call [us]": "measured wall time of one controller evaluation",
}

#: The columns a run that ended before the others' horizon cannot fill.
_NEEDS_HORIZON = ("IAE", "IAE transient", "max|e| [1 s..t*)", "nominal funnel held", "ISE",
                  "int|usat|", "int usat^2", "TV(usat)", "saturated time [s]",
                  "int|u| commanded", "settling time", "max|e| steady")


@dataclass
class ComparisonTable:
    """Rows of figures of merit, one per run; prints in a terminal and renders in Jupyter.

    Attributes
    ----------
    rows : list of dict
        One dict per run, keyed by :data:`COLUMNS`.
    horizon : float or None
        The longest run's end time; a row that ended before it shows "ended"
        in the columns it cannot fill (their value is None).
    """

    rows: list[dict] = field(default_factory=list)
    horizon: float | None = None

    @property
    def columns(self) -> list[str]:
        """Column names."""
        return list(COLUMNS)

    def __getitem__(self, name: str) -> dict:
        for row in self.rows:
            if row["controller"] == name:
                return row
        raise KeyError(f"no run named {name!r}; runs are {[r['controller'] for r in self.rows]}")

    def __len__(self) -> int:
        return len(self.rows)

    def _cells(self) -> list[list[str]]:
        def one(r, c):
            ended = self.horizon is not None and r["end time"] < self.horizon * (1 - 1e-9)
            return "ended" if (r[c] is None and ended and c in _NEEDS_HORIZON) else cell(r[c])
        return [[r["controller"]] + [one(r, c) for c in self.columns[1:]] for r in self.rows]

    def __str__(self) -> str:
        return text_table(self.columns, self._cells())

    def __repr__(self) -> str:
        return str(self)

    def _repr_html_(self) -> str:
        return html_table(self.columns, self._cells())

    def to_csv(self, path=None) -> str:
        """Write the table as CSV (raw numbers) to `path` and return the text."""
        return csv_text(self.columns, self.rows, path)

    def to_pandas(self):
        """The table as a pandas DataFrame indexed by controller (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(self.rows, columns=self.columns).set_index("controller")


def _integral(t, y) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if t.size > 1 else 0.0


def _cost_us(blocks: list[NonlinearIOSystem], inputs: list[np.ndarray], t: float,
             calls: int = 500, repeats: int = 5, budget: float = 0.05) -> float:
    """Median wall time (us) of one evaluation of every controller block: `calls` calls
    per repeat, fewer for a block slower than `budget` s per repeat (an MPC solve), each
    at its own instant, so that a block that caches its last solve (the MPC) solves anew."""
    states = [np.zeros(b.nstates) for b in blocks]

    def once(tk):
        for b, x, u in zip(blocks, states, inputs, strict=True):
            b.output(tk, x, u)
            if b.nstates:
                b.dynamics(tk, x, u)

    start = time.perf_counter()
    once(t)
    first = time.perf_counter() - start
    calls = max(1, min(calls, int(budget / max(first, 1e-9))))
    times = []
    for r in range(repeats):
        start = time.perf_counter()
        for k in range(calls):
            once(t + 1e-9 * (1 + k + r * calls))
        times.append((time.perf_counter() - start) / calls)
    return float(np.median(times) * 1e6)


def _figures(name: str, resp: TimeResponseData, nominal_rho, band: float,
             steady_band: float | None, horizon: float) -> dict:
    """The columns of :data:`COLUMNS` that the response alone gives."""
    t = np.asarray(resp.time, dtype=float)
    m = sum(1 for s in resp.output_labels if s.startswith("e["))
    if m == 0:
        raise ValueError(
            f"results[{name!r}] has no outputs e[j] (the tracking errors x1[j] - yd[j]) "
            f"among {list(resp.output_labels)}. Build the loop with closed_loop, which "
            "adds them, or add ct.summing_junction(inputs=['x1', '-yd'], output='e', "
            "dimension=m) to the interconnect and list e[j] in its outputs")
    e, u = np.abs(vector_signal(resp, "e", m)), vector_signal(resp, "u", m)
    usat = vector_signal(resp, "usat", m)
    emax = np.max(e, axis=0)
    row = dict.fromkeys(COLUMNS)
    row["controller"] = name
    full = t[-1] >= horizon * (1 - 1e-9)      # the run covers the horizon of the others
    t_star = np.inf
    if nominal_rho is not None:
        rho1 = np.array([np.broadcast_to(nominal_rho(tk), (m,)) for tk in t]).T
        held = bool(np.all(e < rho1))
        row["nominal funnel held"] = held if (full or not held) else None
        t_star = float(np.min(steady_state_time(nominal_rho, t, band)))
    tr = t < t_star
    row["IAE transient"] = _integral(t[tr], np.sum(e[:, tr], axis=0)) \
        if t[-1] >= min(t_star, horizon) else None
    mid = (t >= 1.0) & tr
    row["max|e| [1 s..t*)"] = float(np.max(emax[mid])) \
        if mid.any() and t[-1] >= min(t_star, horizon) else None
    ex = getattr(resp, "funnel_exit", None)
    row["exit time"] = None if ex is None else ex.time
    row["end time"] = float(t[-1])
    row["peak|u| commanded"] = float(np.max(np.abs(u)))
    if full:
        ss = t >= t_star
        row["IAE"] = _integral(t, np.sum(e, axis=0))
        row["ISE"] = _integral(t, np.sum(e**2, axis=0))
        row["max|e| steady"] = float(np.max(emax[ss])) if ss.any() else None
        if steady_band is not None:
            out = np.nonzero(emax >= steady_band)[0]
            row["settling time"] = (float(t[0]) if out.size == 0 else
                                    float(t[out[-1] + 1]) if out[-1] + 1 < t.size else None)
        row["int|usat|"] = _integral(t, np.sum(np.abs(usat), axis=0))
        row["int usat^2"] = _integral(t, np.sum(usat**2, axis=0))
        row["TV(usat)"] = float(np.sum(np.abs(np.diff(usat, axis=1))))
        sat_on = np.any(np.abs(u - usat) > 1e-12, axis=0).astype(float)
        row["saturated time [s]"] = _integral(t, sat_on)
        row["int|u| commanded"] = _integral(t, np.sum(np.abs(u), axis=0))
    return row


def compare(
    results: Mapping[str, TimeResponseData] | Sequence[TimeResponseData],
    scenarios: Mapping[str, object] | None = None, *,
    nominal_rho: PerformanceFunction | None = None, band: float = 1.02,
    steady_band: float | None = None, measure_cost: bool = True,
) -> ComparisonTable:
    """Tabulate figures of merit of several runs on the same plant (:data:`COLUMNS`).

    Parameters
    ----------
    results : mapping of name to TimeResponseData, or a sequence
        Closed-loop responses with outputs ``x{i}[j]``, ``u[j]``, ``usat[j]``,
        ``e[j]``; runs that ended early at a funnel exit are fine.
    scenarios : mapping of name to Scenario, law or (law, sigma), optional
        The blocks of each run: a :class:`~bmppc_control.Scenario` (or any
        object with ``law`` and ``sigma``), the law block alone, or a
        ``(law, sigma)`` pair. Needed for the controller's own funnel, its
        state count and its cost per call.
    nominal_rho : PerformanceFunction, optional
        Nominal rho_1 of the task (default: the first funnel law's rho_1);
        defines t* and the nominal-funnel column.
    band : float, optional
        Steady-state band of Remark 2 (default 1.02): t* is where the nominal
        rho_1 is within this factor of rho_inf.
    steady_band : float, optional
        The error band of "settling time" (default the nominal rho_inf).
    measure_cost : bool, optional
        Time the controller blocks (default True).

    Returns
    -------
    ComparisonTable
        Always the same dependency-free type (``.to_pandas()`` converts).
        "own funnel held" is True only for a run that reached its final time
        with every funnel kept (see :func:`~bmppc_control.check_response`).

    Raises
    ------
    ValueError
        For a run without the outputs ``e[j]``, ``u[j]`` or ``usat[j]``.
    TypeError
        For a `scenarios` entry that is none of the above.

    Examples
    --------
    >>> from bmppc_control import paper_example, simulate
    >>> from bmppc_control.analysis.comparison import compare
    >>> sc = paper_example()
    >>> resp = simulate(sc.closed_loop, [0.0, 0.5, 1.0], sc.X0)
    >>> table = compare({"bmppc": resp}, {"bmppc": sc}, measure_cost=False)
    >>> table["bmppc"]["controller states"], table["bmppc"]["own funnel held"]
    (1, True)
    """
    named = named_results(results)
    scenarios = dict(scenarios or {})
    unknown = set(scenarios) - set(named)
    if unknown:
        raise ValueError(f"scenarios {sorted(unknown)} have no matching run in results")
    blocks_of = {name: controller_blocks(entry, name) for name, entry in scenarios.items()}
    extra_of = {name: tuple(getattr(entry, "blocks", ()) or ())
                for name, entry in scenarios.items()}
    if nominal_rho is None:
        nominal_rho = first_funnel_rho(scenarios)
    horizon = max(float(np.asarray(r.time)[-1]) for r in named.values())
    if steady_band is None and nominal_rho is not None:
        steady_band = float(np.min(nominal_rho.rho_inf))
    table = ComparisonTable(horizon=horizon)
    for name, resp in named.items():
        row = _figures(name, resp, nominal_rho, band, steady_band, horizon)
        law, mod = blocks_of.get(name, (None, None))
        if law is not None:
            blocks = [law] + ([mod] if mod is not None else []) + list(extra_of.get(name, ()))
            row["controller states"] = int(sum(b.nstates for b in blocks))
            if isinstance(law, FunnelLaw):
                rep = constraint_report(resp, law, mod if isinstance(mod, SigmaGenerator)
                                        else None, band)
                # held only to the final time; a grid violation of a plain run counts too
                row["own funnel held"] = rep.held
                if rep.check.exit is not None:
                    row["exit time"] = rep.check.exit.time
                row["own steady width"] = (float(np.nanmax(rep.steady_bound))
                                           if np.any(np.isfinite(rep.steady_bound)) else None)
            if measure_cost:
                row["cost per call [us]"] = _cost_us(
                    blocks, [law_inputs(resp, b)[:, 0] for b in blocks], float(resp.time[0]))
        table.rows.append(row)
    return table


__all__ = [
    "COLUMNS", "compare", "ComparisonTable",
]
