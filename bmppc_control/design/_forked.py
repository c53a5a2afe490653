"""A sweep's local workers as forks of this process.

joblib's default local backend (loky) starts each worker as a new
interpreter: it imports numpy, scipy, python-control and this package, and
loads the compiled loop from the disk cache, a few seconds per worker before
its first run. That start weighs more than the runs themselves in a sweep of
short compiled runs (64 paper runs of 10 s take about 2.5 s of compiled
work). A forked worker starts with what this process has: its imports, and
the compiled forms it has built or loaded, so a sweep builds its loop's
compiled form here and forks its workers after.

A fork follows the package's one rule for forks (that of the background
builds, :mod:`bmppc_control.simulation.compiled._background`): none while a
thread other than a daemon thread (a Jupyter kernel's) runs, since it may be
inside a threaded BLAS call that a fork would leave hanging, and none off
Linux; the sweep then uses loky. The fork is made holding the compile locks
(a thread loading a compiled loop has them for about a second), so that no
child inherits them held. The job (build, cases and options) is inherited by the workers with
the fork, never pickled: ``build`` may be a lambda or a closure. Each task
sends only its case index, and the worker sends back the case's
``(index, response, row)``, pickled by cloudpickle as loky's are.
"""

from __future__ import annotations

import multiprocessing
import pickle
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

#: The job the workers of the pool being forked run: set just before the fork, read by the
#: children (each has its own copy), cleared after the pool has ended.
_JOB: Callable | None = None


def usable(workers: int) -> bool:
    """Whether a sweep's `workers` local workers may be forks of this process: more than
    one worker, Linux, and no thread that forbids a fork."""
    from ..simulation.compiled._background import fork_hazards

    return workers > 1 and sys.platform.startswith("linux") and \
        "fork" in multiprocessing.get_all_start_methods() and not fork_hazards()


def _task(k: int) -> bytes:
    # by cloudpickle, as loky sends them: a response may hold a lambda (a wavy saturation
    # level among its params, say)
    import cloudpickle

    return cloudpickle.dumps(_JOB(k))


def start(job: Callable, indices: Iterable[int], workers: int) -> Iterator:
    """Fork `workers` worker processes now, and give them ``job(k)`` for every k of
    `indices`; return the results as they finish.

    The workers are forked before this returns, so a thread started after it (a
    progress bar's monitor) is not in them, and holding the compile locks
    (:func:`~bmppc_control.simulation.compiled._background.fork_locks`). A worker that dies raises
    ``concurrent.futures.process.BrokenProcessPool`` from the iterator, as it does for
    loky's workers; on any exception (Ctrl-C included) the tasks not yet started are
    cancelled and the running ones are not waited for.
    """
    from ..simulation.compiled._background import fork_locks

    global _JOB
    _JOB = job
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"))
    try:
        with fork_locks():
            futures = {pool.submit(_task, k) for k in indices}    # the first submit forks
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        _JOB = None
        raise
    return _results(pool, futures)


def _results(pool: ProcessPoolExecutor, pending: set) -> Iterator:
    global _JOB
    settled = False           # the pool's own thread has ended: the next fork is safe
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield pickle.loads(fut.result())
        settled = True
    except BrokenProcessPool:
        settled = True        # its workers are ended already: shutting down does not wait
        raise
    finally:
        pool.shutdown(wait=settled, cancel_futures=True)
        _JOB = None


__all__ = ["start", "usable"]
