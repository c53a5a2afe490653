"""Many simulations at once: tuning sweeps, Monte Carlo, comparisons.

:func:`sweep` runs ``build(case)`` then :func:`~bmppc_control.simulate` for
every case on joblib (local processes by default, or any joblib backend,
e.g. a Dask cluster). A failed case (funnel exit, bad parameters, solver
failure) is recorded in its row and never aborts the sweep.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from control import NonlinearIOSystem, TimeResponseData

from .._display import cell, html_table, text_table
from ..analysis.reports import constraint_report
from ..blocks.law import FunnelLaw
from ..blocks.modification import SigmaGenerator
from ..blocks.wiring import subsystems
from ..simulation import simulate, simulate_keywords
from ..simulation.status import Status
from . import _forked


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
        ``status`` (a :class:`~bmppc_control.simulation.status.Status`: held,
        exit, stalled, stopped as :data:`~bmppc_control.analysis.STATUS`, FAILED
        for a case that raised, NOT_RUN for one an interruption left; a ``str``
        equal to "held", "exit", "stalled", "stopped", "failed", "not run"),
        ``success``, ``t_end`` (the last time the run covers),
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
        return cols, [[cell(r.get(c)) for c in cols] for r in self.rows]

    def summary(self) -> str:
        """One line: how many runs held, left a funnel, stalled at a boundary, stopped early
        or failed."""
        status = self.column("status")
        counts = {k: status.count(k) for k in (Status.HELD, Status.EXIT, Status.STALLED,
                                                  Status.STOPPED, Status.FAILED, Status.NOT_RUN)}
        text = (f"{len(self)} runs: {counts[Status.HELD]} held to the final time, "
                f"{counts[Status.EXIT]} left a funnel, {counts[Status.STALLED]} stalled at a "
                f"funnel boundary, {counts[Status.STOPPED]} stopped early, "
                f"{counts[Status.FAILED]} failed before or while simulating")
        not_run = counts[Status.NOT_RUN]
        return text + (f", {not_run} not run" if not_run else "")

    def __str__(self) -> str:
        return self.summary() + "\n" + text_table(*self._table())

    def __repr__(self) -> str:
        return f"<SweepResult: {self.summary()}>"

    def _repr_html_(self) -> str:
        import html

        return f"<div><b>{html.escape(self.summary())}</b>{html_table(*self._table())}</div>"

    def column(self, name: str) -> list:
        """One column of the summary, in case order."""
        return [r.get(name) for r in self.rows]

    def to_pandas(self):
        """The summary as a pandas DataFrame (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(self.rows)


def _blocks(loop: NonlinearIOSystem):
    subs = subsystems(loop)
    law = next((s for s in subs if isinstance(s, FunnelLaw)), None)
    gen = next((s for s in subs if isinstance(s, SigmaGenerator)), None)
    return law, gen


class CaseTimeout(Exception):
    """A sweep case ran past its ``case_timeout`` (build and simulation together)."""


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a :func:`sweep`; ``result`` holds the rows finished so far.

    Attributes
    ----------
    result : SweepResult
        Finished cases have their rows; the others have status "not run".
    """

    def __init__(self, result: SweepResult) -> None:
        super().__init__(f"sweep interrupted: {result.summary()}")
        self.result = result


def _case_row(case, message: str | None = None) -> dict[str, Any]:
    """The row of `case` before (or without) a run: status "failed", with `message`."""
    row: dict[str, Any] = ({f"case.{k}": v for k, v in case.items()} if isinstance(case, dict)
                           else {"case": case})
    row.update(status=Status.FAILED, success=False, t_end=None, exit_time=None, message=message,
               held=None, max_abs_xi=None, steady_bound=None, steady_max_abs_e=None,
               wall_time=None)
    return row


@contextmanager
def _time_limit(seconds: float | None):
    """Raise :class:`CaseTimeout` in this thread after `seconds` of wall time (a real-time
    timer: main threads of worker processes and of the caller; elsewhere no limit)."""
    usable = seconds is not None and hasattr(signal, "setitimer") and \
        threading.current_thread() is threading.main_thread()
    if not usable:
        yield
        return

    def expire(signum, frame):
        raise CaseTimeout(f"the case ran past case_timeout={seconds:g} s (build and "
                          "simulation together)")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _run_case(build, case, T, options, case_timeout=None
              ) -> tuple[TimeResponseData | None, dict]:
    row = _case_row(case)
    start = time.perf_counter()
    resp = None
    try:
        with _time_limit(case_timeout):
            loop, x0, params = _built(build, case)
            if params is not None:        # the case's over the sweep's params=
                options = {**options, "params": {**(options.get("params") or {}), **params}}
            # exits and solver failures are recorded in the row ("quiet": no warnings,
            # whose filters are not thread-safe on a threaded Dask worker)
            resp = simulate(loop, T, x0, **{"on_exit": "quiet", **options})
            row.update(success=bool(resp.success), message=resp.message,
                       t_end=float(resp.time[-1]),
                       status=Status.HELD if resp.success else Status.STOPPED)
            if resp.funnel_exit is not None:
                row.update(exit_time=resp.funnel_exit.time, status=Status.EXIT)
            law, gen = _blocks(loop)
            if law is not None:
                rep = constraint_report(resp, law, gen)
                # held: the run reached the final time with every funnel held; a run cut
                # short by a solver failure or a budget has not shown that
                row.update(held=rep.held, status=rep.check.status,
                           max_abs_xi=float(np.max(rep.max_abs_xi)),
                           steady_bound=float(np.nanmax(rep.steady_bound))
                           if np.any(np.isfinite(rep.steady_bound)) else None,
                           steady_max_abs_e=float(np.nanmax(rep.steady_max_abs_e))
                           if np.any(np.isfinite(rep.steady_max_abs_e)) else None)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001 - a failed case (SystemExit too) is data
        resp = None if isinstance(exc, CaseTimeout) else resp
        row.update(status=Status.FAILED, success=False, held=None,
                   message=f"{type(exc).__name__}: {exc}")
    row["wall_time"] = time.perf_counter() - start
    return resp, row


def _built(build, case) -> tuple:
    """``(loop, X0, params or None)`` of a case: what `build` returned, checked."""
    out = build(case)
    if not isinstance(out, (tuple, list)) or len(out) not in (2, 3):
        raise TypeError("build(case) must return (closed_loop, X0) or (closed_loop, X0, "
                        f"params), got {type(out).__name__}")
    params = out[2] if len(out) == 3 else None
    if params is not None and not isinstance(params, dict):
        raise TypeError("the params build(case) returns must be a dict of parameter "
                        f"overrides, got {type(params).__name__}")
    return out[0], out[1], params


def _prebuild(build, case) -> None:
    """Build the compiled form of a case's loop before any run (and into the disk cache),
    so that a sweep's runs do not start on numpy while it builds, and every worker and
    backend takes the same path: the cases of a sweep usually share their structure. By
    default not with a case_timeout: `build` and the build of the compiled form would run
    outside the case's time limit."""
    from ..simulation import compiled

    try:
        loop, _, params = _built(build, case)
        compiled.compile_loop(loop, params, wait=True)
    except Exception:  # noqa: BLE001 - the case's own run reports what is wrong with it
        pass


def _local(backend: str | None) -> bool:
    """Whether the runs go to local worker processes: joblib's loky, by name or as the
    active default."""
    from joblib.parallel import get_active_backend

    return backend in (None, "loky") and \
        type(get_active_backend()[0]).__name__ == "LokyBackend"


def _prebuild_all(build, cases: list, workers: int, backend: str | None, forked: bool
                  ) -> None:
    """:func:`_prebuild` each case: several at once, one per worker process, when the
    runs go to local worker processes; else here, one after the other.

    With forked workers (:mod:`._forked`) a single case builds here, so that every
    worker is forked with its compiled form loaded. Otherwise each worker writes the
    disk cache every run then loads from (in about a second), and keeps the form it
    built for the runs it takes. The loop-independent kernels compile in each worker
    too, so two structures take about the time of the longer build rather than of
    both (the Monte Carlo study's take 61 s and 22 s one after the other on a slow
    2-core machine; the whole study took 127-129 s with them side by side, 152-161 s
    before). A worker that dies here leaves the building to this process.
    """
    import joblib

    workers = min(len(cases), workers)
    try:
        if forked and workers > 1:
            list(_forked.start(lambda k: _prebuild(build, cases[k]), range(len(cases)),
                               workers))
            return
        if workers > 1 and _local(backend) and not forked:
            joblib.Parallel(n_jobs=workers, backend="loky")(
                joblib.delayed(_prebuild)(build, case) for case in cases)
            return
    except _worker_deaths():
        pass
    for case in cases:
        _prebuild(build, case)


def sweep(
    build: Callable[[Any], tuple[NonlinearIOSystem, Any]], cases: Sequence[Any], T, *,
    n_jobs: int | None = None, progress: bool = True, backend: str | None = None,
    case_timeout: float | None = None, prebuild: Sequence[Any] | None = None,
    **simulate_options,
) -> SweepResult:
    """Simulate ``build(case)`` for every case, in parallel, and summarize each run.

    Parameters
    ----------
    build : callable
        ``build(case) -> (closed_loop, X0)``, or ``(closed_loop, X0, params)``
        with the case's parameter overrides (applied over ``params=`` of
        `simulate_options`), so that cases that differ only in parameter values,
        a plant's included, can share one loop and one compiled form. It runs
        in worker processes, so it must be picklable (module-level functions,
        or functions defined in a notebook, work with joblib's default loky
        backend).
    cases : sequence
        The cases; dict cases get one summary column per key.
    T : array_like or float
        Time points (or final time) passed to :func:`~bmppc_control.simulate`.
    n_jobs : int, optional
        Number of workers (default: the number of CPUs; 1 runs in-process).
    progress : bool, optional
        Show a tqdm progress bar (terminal or Jupyter).
    backend : str, optional
        A joblib backend name: None for local processes, "loky", "threading",
        or "dask" for a Dask cluster (needs ``bmppc_control[distributed]`` and
        an active ``dask.distributed.Client``). A backend set with
        ``joblib.parallel_config`` is honoured when `backend` is None. With
        None, on Linux, in a process that runs no other thread, the workers
        are forks of this process: they start at once with its imports and
        with the compiled form the sweep built here (a new interpreter, as
        "loky" starts, takes a few seconds to import and load it), and
        `build` need not be picklable. Elsewhere None means "loky".
    case_timeout : float, optional
        Wall-time limit (s) of one case, `build` and the simulation together;
        a case past it is a failed row (:class:`CaseTimeout`). Enforced by a
        real-time timer in the process that runs the case (local processes and
        ``n_jobs=1``); threaded backends rely on ``max_wall_time`` instead.
        Without it, the compiled form of the first case's loop is built
        before the runs, so that every run of that structure (on every
        worker and backend) takes the compiled path; with it, each run takes
        whatever path is ready, as :func:`~bmppc_control.simulate` does.
    prebuild : sequence, optional
        The cases whose loops' compiled forms are built before the runs
        (default: the first case, or none with a `case_timeout`). Give one
        case of each loop structure the sweep holds (with and without a
        noise block, say), so that no run of any of them starts on numpy
        while its form builds; on local worker processes they build at
        once, one per worker. Not used with ``compiled=False``.
    **simulate_options
        Passed to :func:`~bmppc_control.simulate` (e.g. ``rtol``).

    Returns
    -------
    SweepResult
        One row per case, whatever happened to it: an exception in `build` or
        in user code (``SystemExit`` included), a timeout, or a worker process
        that died is a failed row, and the other rows are kept.

    Raises
    ------
    TypeError, ValueError
        For a non-callable `build`, non-sequence `cases`, a bad `n_jobs` or
        `case_timeout`, or a keyword simulate does not honour.
    SweepInterrupted
        On Ctrl-C (a KeyboardInterrupt), with ``.result``: the rows finished so far.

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
    if case_timeout is not None and not (np.isscalar(case_timeout) and
                                         np.isfinite(case_timeout) and case_timeout > 0):
        raise ValueError(f"case_timeout must be a number of seconds > 0, got {case_timeout!r}")
    # checked before any worker starts
    unknown = sorted(set(simulate_options) - set(simulate_keywords()))
    if unknown:
        raise TypeError(f"sweep passes its keywords to simulate, which does not honour "
                        f"{unknown}; it takes {sorted(simulate_keywords())}")
    if prebuild is not None and (isinstance(prebuild, (str, bytes)) or
                                 not isinstance(prebuild, Sequence)):
        raise TypeError("prebuild must be a sequence (list or tuple) of cases")
    cases = list(cases)
    if prebuild is None:
        prebuild = cases[:1] if case_timeout is None else []
    workers = min(len(cases), joblib.effective_n_jobs(n_jobs)) if cases else 1
    # local workers are forks of this process where that is safe (._forked)
    forked = backend is None and _local(None) and _forked.usable(workers)
    if simulate_options.get("compiled") is not False:
        _prebuild_all(build, list(prebuild), workers, backend, forked)
    runs: list = [None] * len(cases)
    rows: list = [None] * len(cases)
    bar = None

    def open_bar():
        nonlocal bar
        if progress and bar is None:     # after a fork: its monitor thread is not forked
            from tqdm.auto import tqdm

            bar = tqdm(total=len(cases), desc="sweep", unit="run")

    def run(indices, n):
        if forked and _forked.usable(n):
            done = _forked.start(lambda k: _indexed(k, build, cases[k], T, simulate_options,
                                                    case_timeout), indices, n)
        else:
            done = joblib.Parallel(n_jobs=n, return_as="generator_unordered")(
                joblib.delayed(_indexed)(k, build, cases[k], T, simulate_options, case_timeout)
                for k in indices)
        open_bar()
        for k, resp, row in done:
            runs[k], rows[k] = resp, row
            if bar is not None:
                bar.update(1)

    def run_dask():
        # the client's own futures: a case whose task keeps killing workers ends, once
        # the scheduler gives up on it (KilledWorker), as a failed row; joblib's Dask
        # backend would wait on it for ever
        from distributed import as_completed, get_client

        try:
            client = get_client()
        except ValueError:
            raise ValueError('backend="dask" needs an active dask.distributed.Client '
                             "(e.g. Client(LocalCluster()))") from None
        futures = {client.submit(_indexed, k, build, c, T, simulate_options, case_timeout,
                                 pure=False): k for k, c in enumerate(cases)}
        open_bar()
        try:
            for fut in as_completed(futures):
                k = futures[fut]
                try:
                    _, runs[k], rows[k] = fut.result()
                except Exception as exc:  # noqa: BLE001 - the task's fault is its row
                    rows[k] = _case_row(cases[k], f"the Dask task failed ({type(exc).__name__}"
                                        f": {exc}); a worker that dies on a case ends so")
                if bar is not None:
                    bar.update(1)
        finally:
            client.cancel([f for f in futures if not f.done()])

    try:
        if backend == "dask":
            run_dask()
            return SweepResult(runs, rows)
        # a named backend goes through parallel_config (which takes effect when it is
        # built, so only here), which also registers joblib's external backends
        deaths = _worker_deaths()
        with joblib.parallel_config(backend=backend) if backend is not None else nullcontext():
            try:
                run(range(len(cases)), workers)
            except deaths:
                # a case killed its worker: run the unfinished ones one at a time, each in
                # a worker of its own, so that only the case that kills is lost
                for k in [k for k, row in enumerate(rows) if row is None]:
                    try:
                        run([k], 2)
                    except deaths as exc:
                        rows[k] = _case_row(cases[k], "the worker process died while running "
                                            f"this case ({type(exc).__name__})")
                        if bar is not None:
                            bar.update(1)
    except KeyboardInterrupt:
        done = [row if row is not None else {**_case_row(c), "status": Status.NOT_RUN}
                for c, row in zip(cases, rows, strict=True)]
        raise SweepInterrupted(SweepResult(runs, done)) from None
    finally:
        if bar is not None:
            bar.close()
    return SweepResult(runs, rows)


def _indexed(k, build, case, T, options, case_timeout=None):
    resp, row = _run_case(build, case, T, options, case_timeout)
    return k, resp, row


def _worker_deaths() -> tuple:
    """The exceptions by which joblib says a worker process died."""
    from joblib.externals.loky.process_executor import TerminatedWorkerError

    out = [TerminatedWorkerError]
    try:
        from concurrent.futures.process import BrokenProcessPool
        out.append(BrokenProcessPool)
    except ImportError:  # pragma: no cover
        pass
    return tuple(out)


__all__ = [
    "CaseTimeout", "sweep", "SweepInterrupted", "SweepResult",
]
