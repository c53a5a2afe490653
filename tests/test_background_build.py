"""With the defaults, a new loop's first runs take numpy while a forked child builds its
compiled form into the disk cache; the session's later runs and later processes take it.

Every check runs in a fresh interpreter with caches of its own (tmp_path), since
what is tested is process state: the child, the thread that loads its entry,
and the disk cache a second process finds.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from user_loop import LOOP as USER_LOOP

from bmppc_control.simulation import compiled
from bmppc_control.simulation.compiled import _background

pytest.importorskip("numba")
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux") or not hasattr(os, "fork"),
                                reason="background builds fork: Linux only")

ROOT = Path(__file__).resolve().parents[1]

# the compile-cache tests' small loop (one channel, one step; g = 1.5), and its grid
LOOP = USER_LOOP.format(gain=1.5) + """
T = np.linspace(0.0, 2.0, 21)

def run(**kw):
    resp = bm.simulate(loop(), T, [0.2], **kw)
    s = resp.solver_stats
    return {"path": s.path, "note": s.note, "x": resp.x.tolist()}
"""


def in_new_process(body: str, cache: Path, switch: str | None = "1", timeout: float = 900):
    """Run LOOP + `body` in a fresh interpreter with `cache` as the package's cache; its
    last stdout line, as JSON, and the whole stdout. numba's own cache is the caller's
    (``NUMBA_CACHE_DIR`` as it is set, or beside the package's files): the block kernels
    compiled there are the same in every process, and the loop's entry, in `cache`, is
    new (its numba index beside it, or under ``NUMBA_CACHE_DIR``, keyed by its path)."""
    env = {k: v for k, v in os.environ.items() if k != _background.ENV}
    env.update(BMPPC_CACHE_DIR=str(cache / "bmppc"))
    if switch is not None:
        env[_background.ENV] = switch
    out = subprocess.run([sys.executable, "-c", LOOP + textwrap.dedent(body)],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=timeout)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stdout


# The session: while a thread pool keeps numpy (and its threaded BLAS) busy, no build
# starts (a fork then could hang their BLAS calls); once it has ended, the next run forks,
# with a daemon thread still running as a Jupyter kernel's do. The child's file
# descriptors are read from /proc while it builds; later runs poll (bounded) until one
# takes the compiled form.
SESSION = """
import json, os, re, threading, time
from concurrent.futures import ThreadPoolExecutor

stop, quiet = threading.Event(), threading.Event()
def busy():
    a = np.random.default_rng(0).standard_normal((200, 200))
    while not stop.is_set():
        a = np.linalg.inv(a @ a.T + 200 * np.eye(200))
def heartbeat():
    while not quiet.is_set():
        time.sleep(0.01)
threading.Thread(target=heartbeat, daemon=True).start()
pool = ThreadPoolExecutor(2)
for _ in range(2):
    pool.submit(busy)

with_pool = run()
stop.set()
pool.shutdown()
first = run()
pid = int(re.search(r"process (\\d+)", first["note"]).group(1))
mine, err = os.readlink("/proc/self/fd/1"), os.readlink("/proc/self/fd/2")
fds = {}
for _ in range(200):          # until the child has pointed its streams away (bounded)
    try:
        fds = {int(fd): os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")}
    except (FileNotFoundError, ProcessLookupError):
        break                 # it has already left
    if fds.get(1) != mine:
        break
    time.sleep(0.05)
later = []
deadline = time.monotonic() + 600
while time.monotonic() < deadline:
    r = bm.simulate(loop(), [0.0, 0.01], [0.2])
    later.append(r.solver_stats.path)
    if r.solver_stats.path == "compiled":
        break
    time.sleep(1.0)
last = run()
quiet.set()
print(json.dumps({"with_pool": with_pool, "first": first, "fds": fds, "stdout": mine, "stderr": err,
                  "later": later, "last": last}))
"""


@pytest.mark.slow
def test_a_new_loop_is_built_in_the_background_and_found_by_later_processes(tmp_path):
    out, stdout = in_new_process(SESSION, tmp_path)
    with_pool, first, last = out["with_pool"], out["first"], out["last"]
    assert with_pool["path"] == "ordered", with_pool
    assert "No background build: none while other threads run here" in with_pool["note"]
    assert first["path"] == "ordered", first
    assert "being built in the background (process" in first["note"], first
    # the child holds none of the parent's descriptors: its streams go to a log in the
    # cache directory or to /dev/null, and the only others are its two pipes with the
    # parent (the one it reports through, the one it waits on for the run's end)
    if out["fds"]:
        fds = {int(fd): target for fd, target in out["fds"].items()}
        assert fds[0] == os.devnull and fds[1] == fds[2], fds
        assert Path(fds[1]).parent == tmp_path / "bmppc", fds
        # (any file it opened itself, as numba's modules, is a path)
        pipes = [v for k, v in fds.items() if k > 2 and v.startswith(("pipe:", "socket:"))]
        assert len(pipes) == 2 and all(p.startswith("pipe:") for p in pipes), fds
        assert out["stdout"] not in pipes and out["stderr"] not in pipes, (out, fds)
    assert stdout.count("\n") == 1, stdout          # nothing but this process's own line
    # a later run of the session takes the compiled form, and says where it came from
    assert out["later"][-1] == "compiled", out["later"]
    assert last["path"] == "compiled", last
    assert last["note"].startswith("built in the background (process"), last
    np.testing.assert_allclose(last["x"], first["x"], rtol=0, atol=1e-5)
    # a second process finds it in the disk cache and runs compiled at once
    second, _ = in_new_process("import json\nprint(json.dumps(run()))", tmp_path)
    assert second["path"] == "compiled" and second["note"] == "", second
    np.testing.assert_allclose(second["x"], first["x"], rtol=0, atol=1e-5)


@pytest.mark.slow
def test_a_build_waits_for_the_run_that_started_it(tmp_path):
    """The child builds once the run that forked it has ended (release), not beside it;
    unreleased, it waits up to FIRST_RUN_WAIT. A build that only writes a file shows it:
    nothing is written until release, and the build is done after it."""
    body = """
    import json, time
    from pathlib import Path
    from bmppc_control.simulation.compiled import _background
    _background.FIRST_RUN_WAIT = 600.0
    marker = Path(os.environ["BMPPC_CACHE_DIR"]) / "built-by-the-child"
    def build():
        marker.write_text("x")
        return ""
    note = _background.start("key", "bmppc_core_test", build, lambda: "")
    time.sleep(2.0)
    before = marker.exists()
    _background.release()
    _background.wait("key")
    print(json.dumps({"note": note, "before": before, "after": marker.exists(),
                      "state": _background._BUILDS["key"].state}))
    """
    out, _ = in_new_process("import os\n" + textwrap.dedent(body), tmp_path)
    assert "being built in the background" in out["note"], out
    assert not out["before"] and out["after"] and out["state"] == "built", out


def test_the_switch_turns_background_builds_off(tmp_path):
    body = "import json\nprint(json.dumps(run()))"
    off, _ = in_new_process(body, tmp_path, switch="0")
    assert off["path"] == "ordered", off
    assert off["note"] == f"{compiled.NOT_BUILT}. No background build: background builds are " \
        f"off ({_background.ENV}=0)", off
    assert not list((tmp_path / "bmppc").glob("bmppc_core_*")), "no build was started"


def test_no_background_build_into_a_cache_others_can_write(tmp_path):
    shared = tmp_path / "bmppc"
    shared.mkdir(mode=0o700)
    shared.chmod(0o777)
    body = "import json\nprint(json.dumps(run()))"
    out, _ = in_new_process(body, tmp_path)
    assert out["path"] == "ordered", out
    assert "others can write to it" in out["note"], out
    assert not list(shared.glob("bmppc_core_*")), "no build was started"


# a new process with empty caches (35 s of compiling); in the README's command,
# test_compiled checks the two meanings in-process
@pytest.mark.slow
def test_compiled_false_and_true_keep_their_meanings(tmp_path):
    body = """
    import json
    never = run(compiled=False)
    built = run(compiled=True)
    print(json.dumps({"never": never, "built": built,
                      "entries": len(list(bm.simulation.compiled.cache_dir().glob("*.built")))}))
    """
    out, _ = in_new_process(body, tmp_path)
    assert out["never"]["path"] == "ordered" and out["never"]["note"] == "", out["never"]
    assert out["built"]["path"] == "compiled" and out["built"]["note"] == "", out["built"]
    assert out["entries"] == 1
    np.testing.assert_allclose(out["built"]["x"], out["never"]["x"], rtol=0, atol=1e-5)


FAILING = """
import json, re, time

def g_untyped(t, x):            # numba does not compile getattr
    return getattr(np, "eye")(1)

def bad_loop():
    return loop(g_untyped)

notes = [bm.simulate(bad_loop(), [0.0, 0.01], [0.2]).solver_stats.note]
deadline = time.monotonic() + 600
while "failed" not in notes[-1] and time.monotonic() < deadline:
    time.sleep(1.0)
    notes.append(bm.simulate(bad_loop(), [0.0, 0.01], [0.2]).solver_stats.note)
again = bm.simulate(bad_loop(), [0.0, 0.01], [0.2])
pids = sorted({int(p) for n in notes for p in re.findall(r"process (\\d+)", n)})
print(json.dumps({"first": notes[0], "failed": notes[-1], "again": again.solver_stats.note,
                  "path": again.solver_stats.path, "pids": pids}))
"""


@pytest.mark.slow
def test_a_failed_background_build_is_reported_and_not_tried_again(tmp_path):
    out, _ = in_new_process(FAILING, tmp_path)
    assert "being built in the background" in out["first"], out
    assert "background build" in out["failed"] and "numba could not compile" in out["failed"]
    assert out["again"] == out["failed"] and out["path"] == "ordered", out
    assert len(out["pids"]) == 1, out                    # one child, never a second
