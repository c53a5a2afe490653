"""Background builds: a loop's compiled form built in a forked child while its runs take numpy.

With ``simulate(..., compiled=None)`` (the default) a loop whose compiled form
is neither built in this process nor in the disk cache runs on numpy, and
:func:`start` forks a child process, once per loop structure, that builds the
compiled form into the disk cache (numba's files and the ``.built`` marker)
at a lower priority, then leaves with ``os._exit``. A plain subprocess could
not do it: the generated module is bound to the user's own function objects,
which a forked child has and a new interpreter has not. A thread of this
process waits for the child and then loads the entry from the disk cache
(about a second), so that the runs after it take the compiled form without
paying for the load themselves.

Safety of the fork. No build starts while another thread of the process
runs, but for daemon threads (a Jupyter kernel's, this module's own): a fork
while a thread is inside a threaded OpenBLAS call leaves that call waiting
forever (OpenBLAS's fork handler shuts its workers down under it; a test
caught it), and a non-daemon thread may be making one. The parent forks
holding the package's compile lock (:data:`._kernels.LOCK`) and numba's
compiler lock, taken without waiting
(when another thread compiles, the fork waits for a later run), so that no
other thread holds either in the child; Python holds its import lock across
``os.fork`` itself. The child starts no thread, ignores SIGINT (a Ctrl-C
meant for the session does not cut the build short), points its standard
streams (file descriptors 0-2 and ``sys.std*``) at a log file in the cache
directory, closes every other inherited descriptor (a Jupyter kernel's
sockets, a pytest-xdist worker's channel, the pipe of whoever reads this
process's output), lowers its priority, and never returns into the
caller's code: it leaves by ``os._exit``, which runs no atexit handler and
flushes none of the parent's buffers.

Only where ``os.fork`` is safe: Linux (macOS's system libraries are not
fork-safe, Windows has no fork). ``BMPPC_BACKGROUND_BUILD=0`` turns the
builds off (the numpy path then, as before); the loop's
:attr:`SolverStats.note <bmppc_control.simulation.SolverStats>` says, on every
run, which of these applied.
"""

from __future__ import annotations

import contextlib
import gc
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from ._cache import cache_dir, untrusted
from ._numba_api import compiler_lock

#: The environment variable that turns background builds off ("0", "false", "no", "off").
ENV = "BMPPC_BACKGROUND_BUILD"
#: How much the child lowers its priority (``os.nice``): the lowest, so that it takes the
#: CPU time no one else wants. At 5 it took a share of a busy 2-core machine from the
#: session's first run (the paper example's 2.2-2.4x its hand-fused run became 3.0-3.4x);
#: at 19, 2.6x against 2.4x, and on an idle core it builds as fast.
NICE = 19
#: How long the child waits, at most, for the run that started it to end before it
#: builds (s): a short first run does not share the machine with the compiler (on a
#: 2-vCPU machine the build beside it made the paper example's first call 1.8-3.8x its
#: hand-fused run, against 1.65-2.2x with none), and a long one still has its build
#: meanwhile.
FIRST_RUN_WAIT = 10.0


@dataclass
class _Build:
    """One loop structure's background build, as this process knows it."""

    pid: int
    started: float
    state: str = "running"          # running, loading, built, failed
    reason: str = ""                # why it failed
    loaded_after: float = 0.0       # s from the start to the end of the load
    detail: str = ""                # how the load went, when not from the disk cache
    thread: threading.Thread | None = None


_BUILDS: dict = {}
_BUILDS_LOCK = threading.Lock()
#: The write ends of the pipes the children started by this process's running calls wait
#: on (:func:`release` closes them when the call ends)
_HELD: list = []


def _forget() -> None:
    """In any forked child (a multiprocessing worker, say): the builds are the parent's,
    whose threads do not run here; the child finds their entries on disk itself."""
    global _BUILDS_LOCK
    _BUILDS.clear()
    _HELD.clear()           # the parent's to close (the child's copies close at its exit)
    _BUILDS_LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget)


def refused() -> str | None:
    """Why this process does not build in the background, or None when it does."""
    if os.environ.get(ENV, "1").strip().lower() in ("0", "false", "no", "off"):
        return f"background builds are off ({ENV}={os.environ[ENV]})"
    if not sys.platform.startswith("linux") or not hasattr(os, "fork"):
        return f"background builds need a safe os.fork (Linux), not {sys.platform}"
    return None


def _cache_refused() -> str | None:
    """Why the cache directory cannot take a background build (not private, not writable),
    or None; decided without a warning (the note says it)."""
    directory = cache_dir()
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        why = untrusted(directory, "it")
        if why is None and not os.access(directory, os.W_OK):
            why = "it is not writable"
    except OSError as exc:
        why = f"it cannot be created or read ({exc.strerror or exc})"
    return None if why is None else f"the compile cache {directory} is not used: {why}"


def note(key) -> str | None:
    """The note of a run of the loop `key` while, or after, it is built in the background
    (None when it never was)."""
    with _BUILDS_LOCK:
        build = _BUILDS.get(key)
    if build is None:
        return None
    if build.state == "running":
        return (f"the compiled form is being built in the background (process {build.pid}, "
                f"started {time.monotonic() - build.started:.0f} s ago); this run used numpy, "
                "and the runs after the build take the compiled form")
    if build.state == "loading":
        return (f"the compiled form was built in the background (process {build.pid}) and is "
                "being loaded; this run used numpy")
    if build.state == "built":
        return (f"built in the background (process {build.pid}), loaded "
                f"{build.loaded_after:.0f} s after the build started"
                + (f" ({build.detail})" if build.detail else ""))
    return (f"the background build (process {build.pid}) failed: {build.reason}; the loop "
            "runs on numpy (simulate(..., compiled=True) builds it here and says why not)")


def built_note(key) -> str:
    """The note of a compiled run whose form was built in the background ("" otherwise)."""
    with _BUILDS_LOCK:
        build = _BUILDS.get(key)
    return note(key) or "" if build is not None and build.state == "built" else ""


def failed(key) -> bool:
    """Whether the background build of `key` failed (it is then not tried again)."""
    with _BUILDS_LOCK:
        build = _BUILDS.get(key)
    return build is not None and build.state == "failed"


def release() -> None:
    """Let the children this process started go on to build (the run that started them
    has ended): each waits for it at most :data:`FIRST_RUN_WAIT` s."""
    with _BUILDS_LOCK:
        held = list(_HELD)
        _HELD.clear()
    for fd in held:
        with contextlib.suppress(OSError):
            os.close(fd)


def wait(key) -> None:
    """Wait until the background build of `key`, if any, is built and loaded (or failed)."""
    release()
    with _BUILDS_LOCK:
        build = _BUILDS.get(key)
    if build is not None and build.thread is not None:
        build.thread.join()


def start(key, name: str, build: Callable[[], str], load: Callable[[], str]) -> str:
    """Fork a child that runs `build` (it returns "" when the entry `name` is in the disk
    cache, else why not), once for `key`; a thread of this process then runs `load`.
    Returns the run's note (why no build started, when none did)."""
    why = refused() or _cache_refused()
    if why is not None:
        return _not_built(why)
    from ._kernels import LOCK

    with _BUILDS_LOCK:
        started = key in _BUILDS
    if started:
        return note(key) or ""
    with _BUILDS_LOCK:
        if key in _BUILDS:          # another thread started it meanwhile
            return ""
        other = next((b for b in _BUILDS.values() if b.state == "running"), None)
        if other is not None:       # one build at a time: a session of many loops
            return _not_built(f"another loop is being built in the background (process "
                              f"{other.pid}); this one's build starts with a run after it")

        busy_threads = _working_threads()
        if busy_threads:
            return _not_built(f"none while other threads run here "
                              f"({', '.join(busy_threads[:3])}): a fork can hang a BLAS call "
                              "they make; a later run starts it once they have ended")
        # no other thread may hold a lock the child needs: take them, or try later
        numba_lock = compiler_lock()
        if not LOCK.acquire(blocking=False):
            return _not_built("another thread is compiling; it starts with a later run")
        try:
            if numba_lock is not None and not numba_lock.acquire(blocking=False):
                return _not_built("numba is compiling in another thread; it starts with "
                                  "a later run")
            try:
                read, write = os.pipe()
                go, held = os.pipe()        # closed by release(): the run has ended
                try:
                    pid = _fork()
                except OSError as exc:                            # no memory, no pids
                    for fd in (read, write, go, held):
                        os.close(fd)
                    return _not_built(f"os.fork failed ({exc})")
                if pid == 0:                                      # the child
                    _child(read, write, name, build, go)          # never returns
                os.close(write)
                os.close(go)
                _HELD.append(held)
            finally:
                if numba_lock is not None:
                    numba_lock.release()
        finally:
            LOCK.release()
        record = _Build(pid, time.monotonic())
        record.thread = threading.Thread(target=_watch, args=(record, read, load),
                                         name=f"bmppc-background-build-{pid}", daemon=True)
        _BUILDS[key] = record
    record.thread.start()
    return note(key) or ""


def busy(key) -> bool:
    """Whether `key` is being built or loaded in the background (the runs then leave its
    entry to the thread that loads it)."""
    with _BUILDS_LOCK:
        build = _BUILDS.get(key)
    return build is not None and build.state in ("running", "loading")


def _working_threads() -> list[str]:
    """The names of the other threads of this process that may be running user code: any
    but daemon threads (a Jupyter kernel's) and this module's own. A fork while one of
    them is inside a threaded OpenBLAS call leaves that call waiting forever on BLAS
    workers the fork shut down (OpenBLAS's fork handler), so none may run then."""
    me = threading.current_thread()      # this module's threads are daemon threads
    return [t.name for t in threading.enumerate() if t is not me and not t.daemon]


def fork_hazards() -> list[str]:
    """The threads of this process that forbid a fork (see the module's text): empty when
    a fork is safe as far as threads go. The one rule for every fork the package makes
    (this module's builds, :func:`~bmppc_control.sweep`'s workers)."""
    return _working_threads()


@contextlib.contextmanager
def fork_locks():
    """Hold, for a fork made inside, the locks a child may need: the package's compile
    lock and numba's compiler lock, waiting for them (a thread loading a compiled loop
    holds them for about a second), so that no other thread holds either in the child;
    Python's warning on any fork of a process with threads is silenced meanwhile."""
    import warnings

    from ._kernels import LOCK

    numba_lock = compiler_lock()
    with LOCK:
        if numba_lock is not None:
            numba_lock.acquire()
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=r".*fork\(\)",
                                        category=DeprecationWarning)
                yield
        finally:
            if numba_lock is not None:
                numba_lock.release()


def _not_built(why: str) -> str:
    """The note of a run on numpy whose loop gets no background build now, and why."""
    from ._kernels import NOT_BUILT

    return f"{NOT_BUILT}. No background build: {why}"


def _fork() -> int:
    import warnings

    with warnings.catch_warnings():
        # Python >= 3.12 warns on any fork of a process with threads; the locks the
        # child needs are held by this thread (above), and the child starts no thread
        warnings.filterwarnings("ignore", message=r".*fork\(\)", category=DeprecationWarning)
        return os.fork()


def _child(read: int, write: int, name: str, build: Callable[[], str], go: int) -> None:
    """The forked child: wait until the run that started it has ended (`go` reaches its
    end) or :data:`FIRST_RUN_WAIT` s have passed, build, say how it went through `write`,
    and leave."""
    code, kept = 1, []
    try:
        os.close(read)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        gc.disable()        # no finalizer of the parent's objects runs in the child
        log = os.open(cache_dir() / f"{name}.log", os.O_WRONLY | os.O_CREAT | os.O_TRUNC,
                      0o600)
        null = os.open(os.devnull, os.O_RDONLY)
        for fd, src in ((0, null), (1, log), (2, log)):
            os.dup2(src, fd)
        _close_inherited(keep={0, 1, 2, write, go})
        kept += [sys.stdin, sys.stdout, sys.stderr]    # never finalized: their fds are gone
        sys.stdin = open(0, closefd=False)             # noqa: SIM115 - lives until _exit
        sys.stdout = sys.stderr = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
        with contextlib.suppress(OSError):
            os.nice(NICE)
        from ._kernels import LOCK

        LOCK.release()          # held across the fork by this thread (start)
        numba_lock = compiler_lock()
        if numba_lock is not None:
            numba_lock.release()
        select.select([go], [], [], FIRST_RUN_WAIT)
        reason = build()
        os.write(write, reason.encode()[:4000])
        code = 0 if not reason else 1
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, never raised
        with contextlib.suppress(BaseException):
            os.write(write, f"{type(exc).__name__}: {exc}".encode()[:4000])
    finally:
        with contextlib.suppress(BaseException):
            sys.stdout.flush()
        os._exit(code)


def _close_inherited(keep: set) -> None:
    """Close every file descriptor but `keep` (the child's view of the parent's sockets,
    pipes and files)."""
    try:
        fds = sorted(int(f) for f in os.listdir("/proc/self/fd"))
    except OSError:
        fds = list(range(3, 1024))
    for fd in fds:
        if fd not in keep:
            with contextlib.suppress(OSError):
                os.close(fd)


def _watch(record: _Build, read: int, load: Callable[[], str]) -> None:
    """The parent's thread: wait for the child, then load its entry (or record why not)."""
    try:
        _, status = os.waitpid(record.pid, 0)
        code = os.waitstatus_to_exitcode(status)
    except ChildProcessError:           # reaped by someone else: the message says it
        code = None
    chunks = []
    with contextlib.suppress(OSError):  # what the child wrote (it has left: no waiting)
        os.set_blocking(read, False)
        while chunk := os.read(read, 4096):
            chunks.append(chunk)
    with contextlib.suppress(OSError):
        os.close(read)
    code = (1 if chunks else 0) if code is None else code
    reason = b"".join(chunks).decode(errors="replace").strip()
    if code != 0 or reason:
        record.reason = reason or f"it ended with code {code}"
        record.state = "failed"
        return
    record.state = "loading"
    try:
        record.detail = load()
    except BaseException as exc:  # noqa: BLE001 - recorded for the runs' note
        record.reason = f"loading it failed ({type(exc).__name__}: {exc})"
        record.state = "failed"
        return
    record.loaded_after = time.monotonic() - record.started
    record.state = "built"
