"""Many simulations at once: tuning sweeps, Monte Carlo, comparisons.

:func:`sweep` runs ``build(case)`` then :func:`~bmppc_control.simulate` for
every case on joblib (local processes by default, or any joblib backend,
e.g. a Dask cluster). A failed case (funnel exit, bad parameters, solver
failure) is recorded in its row and never aborts the sweep.
"""

from __future__ import annotations

import inspect
import os
import time
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem, TimeResponseData

from .analysis import constraint_report
from .law import FunnelLaw
from .modification import SigmaGenerator
from .simulation import ALIASES, simulate

#: The keywords sweep may pass on to simulate (checked before any worker starts).
_SIMULATE_KEYWORDS = (set(inspect.signature(simulate).parameters) - {"sys", "T", "X0", "kwargs"}
                      | set(ALIASES))


@dataclass
class SweepResult:
    """Runs and summary rows of a :func:`sweep`, in case order.

    Attributes
    ----------
    runs : list of TimeResponseData or None
        The responses (None where the case failed before simulating);
        iterating over the result gives them.
    rows : list of dict
        Per case: its parameters (``case.*`` for a dict case, else ``case``),
        ``status`` ("held", "exit", "stopped" as
        :data:`~bmppc_control.analysis.STATUS`, or "failed" for a case that
        raised), ``success``, ``t_end`` (the last time the run covers),
        ``exit_time``, ``message``, ``held`` (True only for a run that reached
        the final time with every funnel held), ``max_abs_xi``,
        ``steady_bound``, ``steady_max_abs_e`` and ``wall_time`` (s).
    """

    runs: list
    rows: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self):
        """The runs, in case order (None where a case failed before simulating)."""
        return iter(self.runs)

    def _table(self) -> tuple[list[str], list[list[str]]]:
        cols = [c for c in self.rows[0] if c != "message"] if self.rows else []

        def fmt(v):
            if v is None:
                return "-"
            if isinstance(v, (bool, np.bool_)):
                return "yes" if v else "no"
            if isinstance(v, (float, np.floating)):
                return f"{v:.4g}"
            return str(v)

        return cols, [[fmt(r.get(c)) for c in cols] for r in self.rows]

    def summary(self) -> str:
        """One line: how many runs held, left a funnel, stopped early or failed."""
        status = self.column("status")
        counts = {k: status.count(k) for k in ("held", "exit", "stopped", "failed")}
        return (f"{len(self)} runs: {counts['held']} held to the final time, {counts['exit']} "
                f"left a funnel, {counts['stopped']} stopped early, {counts['failed']} failed "
                "before or while simulating")

    def __str__(self) -> str:
        cols, cells = self._table()
        widths = [max([len(c)] + [len(row[k]) for row in cells]) for k, c in enumerate(cols)]
        lines = [self.summary(), "  ".join(c.rjust(w) for c, w in zip(cols, widths, strict=True))]
        lines += ["  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True))
                  for row in cells]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"<SweepResult: {self.summary()}>"

    def _repr_html_(self) -> str:
        import html

        cols, cells = self._table()
        head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in row) + "</tr>"
                       for row in cells)
        return (f"<div><b>{html.escape(self.summary())}</b><table><thead><tr>{head}</tr>"
                f"</thead><tbody>{body}</tbody></table></div>")

    def column(self, name: str) -> list:
        """One column of the summary, in case order."""
        return [r.get(name) for r in self.rows]

    def to_pandas(self):
        """The summary as a pandas DataFrame (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(self.rows)


def _blocks(loop: NonlinearIOSystem):
    subs = loop.syslist if isinstance(loop, InterconnectedSystem) else [loop]
    law = next((s for s in subs if isinstance(s, FunnelLaw)), None)
    gen = next((s for s in subs if isinstance(s, SigmaGenerator)), None)
    return law, gen


def _run_case(build, case, T, options) -> tuple[TimeResponseData | None, dict]:
    row: dict[str, Any] = ({f"case.{k}": v for k, v in case.items()} if isinstance(case, dict)
                           else {"case": case})
    row.update(status="failed", success=False, t_end=None, exit_time=None, message=None,
               held=None, max_abs_xi=None, steady_bound=None, steady_max_abs_e=None)
    start = time.perf_counter()
    resp = None
    try:
        loop, x0 = build(case)
        # exits and solver failures are recorded in the row ("quiet": no warnings, whose
        # filters are not thread-safe on a threaded Dask worker)
        resp = simulate(loop, T, x0, **{"on_exit": "quiet", **options})
        row.update(success=bool(resp.success), message=resp.message,
                   t_end=float(resp.time[-1]),
                   status="held" if resp.success else "stopped")
        if resp.funnel_exit is not None:
            row.update(exit_time=resp.funnel_exit.time, status="exit")
        law, gen = _blocks(loop)
        if law is not None:
            rep = constraint_report(resp, law, gen)
            # held: the run reached the final time and every funnel held; a run cut short
            # by a solver failure or a budget has not shown that, whatever it held so far
            row.update(held=rep.held, status=rep.check.status,
                       max_abs_xi=float(np.max(rep.max_abs_xi)),
                       steady_bound=float(np.nanmax(rep.steady_bound))
                       if np.any(np.isfinite(rep.steady_bound)) else None,
                       steady_max_abs_e=float(np.nanmax(rep.steady_max_abs_e))
                       if np.any(np.isfinite(rep.steady_max_abs_e)) else None)
    except Exception as exc:  # noqa: BLE001 - a failed case is data, reported in its row
        row["message"] = f"{type(exc).__name__}: {exc}"
    row["wall_time"] = time.perf_counter() - start
    return resp, row


def sweep(
    build: Callable[[Any], tuple[NonlinearIOSystem, Any]], cases: Sequence[Any], T, *,
    n_jobs: int | None = None, progress: bool = True, backend: str | None = None,
    **simulate_options,
) -> SweepResult:
    """Simulate ``build(case)`` for every case, in parallel, and summarize each run.

    Parameters
    ----------
    build : callable
        ``build(case) -> (closed_loop, X0)``. It runs in worker processes, so
        it must be picklable (module-level functions, or functions defined in
        a notebook, work with joblib's default loky backend).
    cases : sequence
        The cases; dict cases get one summary column per key.
    T : array_like or float
        Time points (or final time) passed to :func:`~bmppc_control.simulate`.
    n_jobs : int, optional
        Number of workers (default: the number of CPUs; 1 runs in-process).
    progress : bool, optional
        Show a tqdm progress bar (terminal or Jupyter).
    backend : str, optional
        A joblib backend name: None for local processes ("loky"), "threading",
        or "dask" for a Dask cluster (needs ``bmppc_control[distributed]`` and
        an active ``dask.distributed.Client``). A backend set with
        ``joblib.parallel_config`` is honoured when `backend` is None.
    **simulate_options
        Passed to :func:`~bmppc_control.simulate` (e.g. ``rtol``).

    Returns
    -------
    SweepResult

    Raises
    ------
    TypeError, ValueError
        For a non-callable `build`, non-sequence `cases` or a bad `n_jobs`.

    Examples
    --------
    >>> from bmppc_control import paper_example, sweep
    >>> def build(x11):
    ...     sc = paper_example(X0=[x11, 1.6, 0.0, 0.0])
    ...     return sc.closed_loop, sc.X0
    >>> res = sweep(build, [-1.0, -0.5], [0.0, 0.5, 1.0], n_jobs=1, progress=False)
    >>> res.column("success"), res.column("held")
    ([True, True], [True, True])
    """
    import joblib

    if not callable(build):
        raise TypeError("build must be a callable build(case) -> (closed_loop, X0)")
    if isinstance(cases, (str, bytes)) or not isinstance(cases, Sequence):
        raise TypeError("cases must be a sequence (list or tuple) of cases")
    if n_jobs is None:
        n_jobs = os.cpu_count() or 1
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs == 0:
        raise ValueError(f"n_jobs must be a nonzero int (-1 for all CPUs), got {n_jobs!r}")
    unknown = sorted(set(simulate_options) - _SIMULATE_KEYWORDS)
    if unknown:
        raise TypeError(f"sweep passes its keywords to simulate, which does not honour "
                        f"{unknown}; it takes {sorted(_SIMULATE_KEYWORDS)}")
    cases = list(cases)
    runs: list = [None] * len(cases)
    rows: list = [None] * len(cases)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(cases), desc="sweep", unit="run")
    jobs = (joblib.delayed(_indexed)(k, build, c, T, simulate_options)
            for k, c in enumerate(cases))
    # a named backend goes through parallel_config, which also registers joblib's
    # external backends ("dask") on first use
    config = joblib.parallel_config(backend=backend) if backend is not None else nullcontext()
    try:
        with config:
            parallel = joblib.Parallel(n_jobs=n_jobs, return_as="generator_unordered")
            for k, resp, row in parallel(jobs):
                runs[k], rows[k] = resp, row
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return SweepResult(runs, rows)


def _indexed(k, build, case, T, options):
    resp, row = _run_case(build, case, T, options)
    return k, resp, row
