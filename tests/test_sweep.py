"""sweep: local processes, in-process and a Dask LocalCluster give the same runs."""

import os

import numpy as np
import pytest

from bmppc_control import paper_example, simulate, sweep
from bmppc_control.paper.example import PAPER_X0

T = np.linspace(0.0, 2.0, 201)


def build(case):
    """Paper example with a perturbed initial state, or another controller, or bad gains."""
    sc = paper_example(case.get("controller", "bmppc"), X0=PAPER_X0 + case.get("dx", 0.0))
    if case.get("bad"):
        from bmppc_control import closed_loop, sigma_generator

        # violates (c1): c_2 gamma uhat = 0.02 * 30 = 0.6 >= mu beta rho_inf = 0.41
        closed_loop(sc.plant, sc.law, sc.saturation,
                    sigma_generator(2, beta=10.0, mu=4.1, gamma=0.02, uhat=30.0))
    return sc.closed_loop, sc.X0


CASES = [{"dx": d} for d in (0.0, 0.05, -0.05, 0.1)] + [
    {"controller": "standard_ppc"}, {"bad": True}]


@pytest.fixture(scope="module")
def local():
    return sweep(build, CASES, T, n_jobs=2, progress=False)


def test_local_processes_match_in_process_and_direct(local):
    seq = sweep(build, CASES, T, n_jobs=1, progress=False)
    assert len(local) == len(CASES) == len(seq)
    for k, case in enumerate(CASES[:4]):
        loop, x0 = build(case)
        direct = simulate(loop, T, x0)
        # worker processes may run other BLAS kernels: equal within the solver tolerance
        np.testing.assert_allclose(local.runs[k].x, direct.x, rtol=0, atol=1e-8)
        np.testing.assert_array_equal(seq.runs[k].x, direct.x)
        assert local.rows[k]["case.dx"] == case["dx"] and local.rows[k]["held"] is True
    assert local.column("success")[:4] == [True] * 4


def test_failures_are_rows_not_aborts(local):
    exit_row, bad_row = local.rows[4], local.rows[5]
    assert exit_row["success"] is False and exit_row["held"] is False
    assert exit_row["exit_time"] == pytest.approx(0.3277, abs=1e-3)
    assert "step i=2" in exit_row["message"]
    assert bad_row["success"] is False and local.runs[5] is None
    assert bad_row["message"].startswith("ValueError: condition (c1)")
    assert all(r["wall_time"] >= 0 for r in local.rows)


def test_dask_local_cluster_matches_local(local):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster):
        res = sweep(build, CASES, T, backend="dask", progress=False)
    assert res.column("success") == local.column("success")
    assert res.column("message") == local.column("message")
    for a, b in zip(res.runs, local.runs, strict=True):
        if a is None:
            assert b is None
        else:
            np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-8)


def test_bad_arguments():
    with pytest.raises(TypeError, match="build must be a callable"):
        sweep(3, CASES, T)
    with pytest.raises(TypeError, match="cases must be a sequence"):
        sweep(build, "abc", T)
    with pytest.raises(ValueError, match="n_jobs must be a nonzero int"):
        sweep(build, CASES, T, n_jobs=0)


def test_prebuild_builds_the_given_cases_first():
    """sweep builds the loops of `prebuild` (default: the first case) before any run, in
    process with n_jobs=1; a wavy saturation level has no compiled form, so nothing waits
    on numba here: what is checked is which cases are built, and when."""
    from bmppc_control import closed_loop, saturation

    built = []

    def record(case):
        built.append(case)
        sc = paper_example()
        wavy = saturation(lambda t: 5.0 + np.sin(t), m=2)
        return closed_loop(sc.plant, sc.law, wavy, sc.sigma, reference=sc.reference), sc.X0

    t = np.linspace(0.0, 0.1, 11)
    sweep(record, ["a", "b", "c"], t, n_jobs=1, progress=False, prebuild=["c", "b"])
    assert built == ["c", "b", "a", "b", "c"]
    built.clear()
    sweep(record, ["a", "b"], t, n_jobs=1, progress=False)
    assert built == ["a", "a", "b"]
    built.clear()
    sweep(record, ["a", "b"], t, n_jobs=1, progress=False, prebuild=["b"], compiled=False)
    assert built == ["a", "b"]
    with pytest.raises(TypeError, match="prebuild must be a sequence"):
        sweep(record, ["a"], t, prebuild="a")


def record_pid(case):
    """A loop with no compiled form (nothing waits on numba), and where it was built."""
    from bmppc_control import closed_loop, saturation

    log, name = case
    with open(log, "a") as fh:
        fh.write(f"{name} {os.getpid()}\n")
    sc = paper_example()
    wavy = saturation(lambda t: 5.0 + np.sin(t), m=2)
    return closed_loop(sc.plant, sc.law, wavy, sc.sigma, reference=sc.reference), sc.X0


def test_several_structures_prebuild_at_once_in_the_workers(tmp_path):
    """With local worker processes, the prebuild cases build in the workers, one each,
    before any run; in process (n_jobs=1) and on another backend they build here, in
    order."""
    import joblib

    t = np.linspace(0.0, 0.1, 11)

    def built(log):
        lines = [line.split() for line in log.read_text().splitlines()]
        return [(name, int(pid)) for name, pid in lines]

    log = tmp_path / "workers.txt"
    cases = [(str(log), name) for name in "abc"]
    res = sweep(record_pid, cases, t, n_jobs=2, progress=False, prebuild=cases[:2])
    assert res.column("success") == [True] * 3
    first = built(log)[:2]
    assert sorted(name for name, _ in first) == ["a", "b"]
    assert all(pid != os.getpid() for _, pid in first)
    assert len(built(log)) == 5 and all(pid != os.getpid() for _, pid in built(log))
    for n_jobs, backend, label in ((1, None, "one"), (2, "threading", "threads")):
        log = tmp_path / f"{label}.txt"
        cases = [(str(log), name) for name in "abc"]
        sweep(record_pid, cases, t, n_jobs=n_jobs, backend=backend, progress=False,
              prebuild=cases[:2])
        assert built(log)[:2] == [("a", os.getpid()), ("b", os.getpid())]
    log = tmp_path / "config.txt"
    cases = [(str(log), name) for name in "ab"]
    with joblib.parallel_config(backend="threading"):
        sweep(record_pid, cases, t, n_jobs=2, progress=False, prebuild=cases)
    assert built(log)[:2] == [("a", os.getpid()), ("b", os.getpid())]


def test_progress_bar_runs(capsys):
    res = sweep(build, CASES[:2], T, n_jobs=1, progress=True)
    assert res.column("success") == [True, True]
    assert "sweep" in capsys.readouterr().err


def _paper(case):
    sc = paper_example()
    return sc.closed_loop, sc.X0


def test_a_run_cut_short_is_not_held():
    """A budget stops the run before T with every funnel held so far: not 'held'."""
    res = sweep(_paper, [0], [0.0, 5.0, 10.0], n_jobs=1, progress=False, max_steps=20)
    row = res.rows[0]
    assert row["success"] is False and "max_steps" in row["message"]
    assert row["max_abs_xi"] < 1.0                  # nothing left a funnel ...
    assert row["held"] is False                     # ... but the run did not reach T


def faulty(case):
    """A build whose case 'exit' kills its worker, 'quit' raises SystemExit, 'hang' hangs
    and 'stop' is a Ctrl-C; other cases are the paper example."""
    import os
    import time

    if case == "exit":
        os._exit(3)
    if case == "quit":
        raise SystemExit("build called sys.exit")
    if case == "hang":
        time.sleep(120)
    if case == "stop":
        raise KeyboardInterrupt
    sc = paper_example()
    return sc.closed_loop, sc.X0


def test_a_dying_worker_costs_only_its_case():
    res = sweep(faulty, ["ok", "exit", "ok", "quit", "ok"], [0.0, 0.5], n_jobs=2,
                progress=False)
    assert res.column("status") == ["held", "failed", "held", "failed", "held"]
    assert "worker process died" in res.rows[1]["message"]
    assert res.rows[3]["message"] == "SystemExit: build called sys.exit"
    assert res.runs[0] is not None and res.runs[1] is None
    assert res.runs[2] is not None and res.runs[4] is not None   # the cases after it ran


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_a_hanging_case_times_out_as_a_failed_row(n_jobs):
    res = sweep(faulty, ["hang", "ok"], [0.0, 0.5], n_jobs=n_jobs, progress=False,
                case_timeout=3.0)
    assert res.column("status") == ["failed", "held"]
    assert "CaseTimeout: the case ran past case_timeout=3 s" in res.rows[0]["message"]
    # stopped by its timeout (left alone it would sleep 120 s and then hold), not before it
    assert res.rows[0]["wall_time"] >= 3.0 and res.runs[0] is None
    assert res.runs[1] is not None and res.rows[1]["message"] == res.runs[1].message


def test_ctrl_c_raises_with_the_rows_finished_so_far():
    from bmppc_control.design.sweep import SweepInterrupted

    with pytest.raises(SweepInterrupted) as info:
        sweep(faulty, ["ok", "stop", "ok"], [0.0, 0.5], n_jobs=1, progress=False)
    res = info.value.result
    assert res.column("status") == ["held", "not run", "not run"]
    assert isinstance(info.value, KeyboardInterrupt) and "1 held" in str(info.value)
    with pytest.raises(ValueError, match="case_timeout must be"):
        sweep(faulty, ["ok"], [0.0, 0.5], n_jobs=1, case_timeout=0.0)


@pytest.mark.slow     # a dask cluster's start and a worker's death: 15 s
def test_a_dying_dask_worker_does_not_hang_the_sweep():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster):
        res = sweep(faulty, ["ok", "exit", "ok"], [0.0, 0.5], backend="dask", progress=False)
    assert res.column("status") == ["held", "failed", "held"]
    assert "KilledWorker" in res.rows[1]["message"]
    assert res.runs[0] is not None and res.runs[1] is None and res.runs[2] is not None


_FORK_CHECK = r"""
import json, os, sys, threading
import numpy as np
from bmppc_control import paper_example, sweep
from bmppc_control.paper.example import PAPER_X0

sys.modules["json"].bmppc_mark = "set before the sweep"    # a fork keeps it, a new interpreter not
parent, offset = os.getpid(), 0.01                          # build is a closure over offset

def where(case):
    sc = paper_example(X0=PAPER_X0 + offset * case)
    return sc.closed_loop, sc.X0

def run(label):
    log = []
    build = lambda case: (print(json.dumps([os.getpid(), getattr(json, "bmppc_mark", None)]),
                                file=open(sys.argv[1], "a")), where(case))[1]
    res = sweep(build, [0.0, 1.0, -1.0, 2.0], [0.0, 0.5], n_jobs=2, progress=False,
                compiled=False)
    seen = [json.loads(line) for line in open(sys.argv[1])]
    os.remove(sys.argv[1])
    return {"label": label, "held": res.column("held"), "seen": seen, "parent": parent}

stop = threading.Event()
threading.Thread(target=stop.wait, daemon=True).start()     # as a Jupyter kernel's: forks
out = [run("with a daemon thread")]
threading.Thread(target=stop.wait).start()                  # may be in a BLAS call: no fork
out.append(run("with another thread"))
stop.set()
print(json.dumps(out))
"""


def test_local_workers_are_forks_unless_another_thread_runs(tmp_path):
    """backend=None on Linux, with only daemon threads besides this one (a Jupyter
    kernel's): the workers are forks (they keep what this process set, and a closure
    `build` runs there unpickled); with another thread running, which may be inside a
    threaded BLAS call a fork would leave hanging, they are loky's new interpreters."""
    import json
    import subprocess
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("forked workers are used on Linux only")
    out = subprocess.run([sys.executable, "-c", _FORK_CHECK, str(tmp_path / "log.txt")],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    alone, threaded = json.loads(out.stdout.strip().splitlines()[-1])
    for res in (alone, threaded):
        assert res["held"] == [True] * 4
        assert len(res["seen"]) == 4 and all(pid != res["parent"] for pid, _ in res["seen"])
    assert all(mark == "set before the sweep" for _, mark in alone["seen"])
    assert all(mark is None for _, mark in threaded["seen"])
