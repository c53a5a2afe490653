"""Benchmarks of the simulation engine, each a ratio to a baseline run in the same process.

The baseline is the hand-fused numpy right-hand side of the same loop
(benchmarks/solvers.py for the paper example, benchmarks/arm.py for the
two-link arm) on scipy's Radau at rtol 1e-6, atol 1e-8. Each figure is a
median over repeats with its min and max.

1. ``warm``: the paper example, 20 s, once its compiled form is ready (the
   second call in a process whose cache holds it), for the default method
   and for CVODE; the errors of e[j] = x1j - ydj and sigma against a tight
   reference (Radau, rtol 1e-12, atol 1e-14); the numpy path too.
2. ``fresh``: the first call in a fresh process (benchmarks/fresh.py) with
   empty caches (the package's and numba's) and the default options, for the
   paper example and for a two-link arm whose functions read module globals;
   the same process then calls simulate back to back as a user would (for a
   minute for the arm), until the background build's compiled form runs;
   then the first call of a second fresh process sharing the cache the first
   one built. Each case has caches of its own; the pair runs ``--repeats``
   times for the arm, ``--paper-repeats`` (9) for the paper example.
   ``fresh.goals`` holds the issue's figures (python-control and the package
   imported first) against their goals.
3. ``sweep``: 64 paper runs from nearby initial states on 2 workers, against
   64 sequential hand-fused runs.
4. ``fault``: a 20 s paper run with the 40% actuator-effectiveness fault at
   5 s and seeded sensor noise (std 1e-6, held 0.01 s), against the paper
   example's hand-fused run.
5. ``sampled``: the sampled-data paper run (held command, dt = 2e-4 s, where the
   paper's design holds), 20 s, method "rk4" with one step a period, once its
   compiled form is ready (the second call in a process whose cache holds it),
   against the hand-fused run of the same process; the numpy path's run once, and
   the largest difference of the compiled run's states from it.
6. ``scaling`` (not run by default): wall time per simulated second for n in
   {1, 2, 4, 8} and m in {1, 2, 4} on a generic coupled chain whose stages are
   fast enough to track (``lag_chain``), each with a ``ppc_design`` design
   (actuator at 1.5x the ideal peak), compiled, over 20 s; each row also gives
   the design's time, its 3T verification and its band against the floor.

Run: ``python benchmarks/run.py [--repeats 5] [--paper-repeats 9]
[--only warm fresh sweep fault sampled scaling] [--rows 8x4]``;
results go to benchmarks/results.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import control as ct
import numpy as np
import scipy
from scipy.integrate import solve_ivp

import bmppc_control as bm
from bmppc_control.paper.plants import lag_chain

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from solvers import monolithic_rhs  # noqa: E402  (hand-written, independent of the package)

T = np.linspace(0.0, 20.0, 2001)
Z0 = np.array([-1.0, 1.6, 0.0, 0.0, 0.0])


def timed(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return out, spread(times)


def spread(values: list) -> dict:
    """Median, min and max of `values`, and how many there are."""
    return {"median": statistics.median(values), "min": min(values), "max": max(values),
            "runs": len(values)}


def ratio(a: dict, b: dict) -> dict:
    """a / b as a median with the spread of a's runs over b's median."""
    return {"median": a["median"] / b["median"], "min": a["min"] / b["median"],
            "max": a["max"] / b["median"]}


def anchor(repeats: int) -> dict:
    return timed(lambda: solve_ivp(monolithic_rhs, (0, 20), Z0, method="Radau", t_eval=T,
                                   rtol=1e-6, atol=1e-8), repeats)[1]


def signal_errors(x: np.ndarray, ref: np.ndarray) -> dict:
    """max |e_j - e_j,ref| (e = x1 - yd: yd cancels) and max |sigma - sigma_ref|."""
    return {"e": float(np.max(np.abs(x[0:2] - ref[0:2]))),
            "sigma": float(np.max(np.abs(x[4] - ref[4]))),
            "all_states": float(np.max(np.abs(x - ref)))}


def warm(repeats: int) -> dict:
    ref = solve_ivp(monolithic_rhs, (0, 20), Z0, method="Radau", t_eval=T, rtol=1e-12,
                    atol=1e-14).y
    base = anchor(repeats)
    sc = bm.paper_example()
    first = bm.simulate(sc.closed_loop, T, sc.X0, compiled=True)   # built, or loaded
    out = {"hand_fused_radau_s": base, "warmup_path": first.solver_stats.path, "runs": {}}
    for label, kw in (("default", {}), ("CVODE", {"method": "CVODE"}),
                      ("numpy path", {"compiled": False})):
        resp, t = timed(lambda kw=kw: bm.simulate(sc.closed_loop, T, sc.X0, **kw),
                        repeats if label != "numpy path" else max(1, repeats // 2))
        out["runs"][label] = {"s": t, "ratio": ratio(t, base), "path": resp.solver_stats.path,
                              "method": resp.solver_stats.method,
                              "nfev": resp.solver_stats.nfev, "nsteps": resp.solver_stats.nsteps,
                              "errors": signal_errors(resp.x, ref)}
    fused = solve_ivp(monolithic_rhs, (0, 20), Z0, method="Radau", t_eval=T, rtol=1e-6,
                      atol=1e-8)
    out["hand_fused_errors"] = signal_errors(fused.y, ref)
    return out


def _fresh(case: str, cache: Path, numba_cache: Path, *flags: str) -> dict:
    env = {**os.environ, "BMPPC_CACHE_DIR": str(cache), "NUMBA_CACHE_DIR": str(numba_cache)}
    cmd = [sys.executable, str(HERE / "fresh.py"), case, *flags]
    load = os.getloadavg()[0]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    return {**json.loads(out.stdout.strip().splitlines()[-1]),
            "load_1min": [load, os.getloadavg()[0]]}


#: The issue's figures (issue 28): what each fresh row must reach, as ratios to the
#: hand-fused run of the same process; python-control and the package imported first.
GOALS = {"arm_first_call": 3.0, "arm_compiled_within_s": 60.0, "arm_compiled_ratio": 0.2,
         "arm_second_process": 0.6, "paper_first_call": 2.0}


def fresh(repeats: int, paper_repeats: int = 0) -> dict:
    """Each case's first process (empty caches of its own; a session that then calls
    simulate back to back for a minute, and until a call runs compiled from the
    background build) and a second process sharing the cache the first built,
    `repeats` times for the arm and ``max(repeats, paper_repeats)`` times for the paper
    example (its first call takes 2-3 s, on a machine whose speed changes by as much
    from one minute to the next: its median needs more processes than the arm's):
    medians and spreads of the ratios, the issue's figures against their goals, and
    the runs."""
    runs: dict = {}
    for r in range(max(repeats, paper_repeats)):
        with tempfile.TemporaryDirectory() as tmp:
            cases = (("paper", "0"), ("arm", "60")) if r < repeats else (("paper", "0"),)
            for case, seconds in cases:
                cache, numba_cache = Path(tmp) / case / "bmppc", Path(tmp) / case / "numba"
                runs.setdefault(f"{case}_first_call_empty_caches", []).append(
                    _fresh(case, cache, numba_cache, "--session", seconds))
                runs.setdefault(f"{case}_second_process_shared_cache", []).append(
                    _fresh(case, cache, numba_cache))
    out = {}
    for rs in runs.values():
        for r in rs:
            if "session" in r:
                r["session_summary"] = _session_summary(r.pop("session"))
    for key, rs in runs.items():
        keys = ["ratio", "after_control_ratio", "after_import_ratio", "import_s",
                "control_import_s", "first_call_s", "hand_fused_radau_s"]
        keys += [k for k in ("compiled_after_s", "compiled_ratio", "compiled_ratio_max")
                 if all(r.get(k) is not None for r in rs)]
        out[key] = {**{k: spread([r[k] for r in rs]) for k in keys},
                    "paths": sorted({r["path"] for r in rs}), "runs": rs}
    arm, paper = out["arm_first_call_empty_caches"], out["paper_first_call_empty_caches"]
    second = out["arm_second_process_shared_cache"]
    figures = {
        "arm_first_call": arm["after_import_ratio"]["median"],
        "arm_compiled_within_s": arm.get("compiled_after_s", {}).get("median"),
        "arm_compiled_ratio": arm.get("compiled_ratio", {}).get("median"),
        "arm_second_process": second["after_import_ratio"]["median"],
        "paper_first_call": paper["after_import_ratio"]["median"]}
    out["goals"] = {k: {"median": v, "goal": GOALS[k],
                        "met": v is not None and v <= GOALS[k]} for k, v in figures.items()}
    out["goals"]["arm_second_process_paths"] = second["paths"]
    return out


def _session_summary(calls: list) -> dict:
    """A session's calls (benchmarks/fresh.py --session) in a few figures."""
    slow = [c["ratio"] for c in calls if c["path"] != "compiled"]
    fast = [c["ratio"] for c in calls if c["path"] == "compiled"]
    first = next((c["note"] for c in calls if c["path"] == "compiled"), None)
    return {"numpy_calls": len(slow),
            "numpy_ratio_median": statistics.median(slow) if slow else None,
            "compiled_calls": len(fast),
            "compiled_ratio_min_median_max": [min(fast), statistics.median(fast), max(fast)]
            if fast else None,
            "first_compiled_ratios": fast[:3], "first_compiled_note": first,
            "last_call_at_s": calls[-1]["at_s"]}


def _paper_case(dx):
    sc = bm.paper_example(X0=bm.paper.example.PAPER_X0 + np.asarray(dx))
    return sc.closed_loop, sc.X0


def sweep(n_runs: int, n_jobs: int, horizon: float = 20.0) -> dict:
    """`n_runs` paper runs of `horizon` s from perturbed initial states on `n_jobs` workers,
    against the same runs made one after the other with the hand-fused right-hand side."""
    rng = np.random.default_rng(0)
    cases = [tuple(d) for d in rng.uniform(-0.05, 0.05, (n_runs, 4))]
    grid = T[T <= horizon]
    start = time.perf_counter()
    fused = [solve_ivp(monolithic_rhs, (0, horizon), np.append(Z0[:4] + np.asarray(d), 0.0),
                       method="Radau", t_eval=grid, rtol=1e-6, atol=1e-8) for d in cases]
    t_fused = time.perf_counter() - start
    load = os.getloadavg()[0]
    start = time.perf_counter()
    res = bm.sweep(_paper_case, cases, grid, n_jobs=n_jobs, progress=False)
    t_sweep = time.perf_counter() - start
    diff = max(float(np.max(np.abs(r.x[0:2] - f.y[0:2])))
               for r, f in zip(res.runs, fused, strict=True))
    return {"runs": n_runs, "horizon_s": horizon, "n_jobs": n_jobs,
            "hand_fused_sequential_s": t_fused, "sweep_s": t_sweep, "ratio": t_sweep / t_fused,
            "all_success": all(res.column("success")),
            "paths": sorted({r.solver_stats.path for r in res.runs}),
            "max_x1_difference_vs_hand_fused": diff, "load_1min": [load, os.getloadavg()[0]]}


def fault(repeats: int) -> dict:
    from bmppc_control.blocks.faults import actuator_effectiveness, sensor_noise, step_change
    from bmppc_control.paper.example import paper_plant, paper_reference

    sc = bm.paper_example()
    loop = bm.closed_loop(paper_plant(input="ua", output="xp"), sc.law, sc.saturation, sc.sigma,
                          reference=paper_reference,
                          blocks=[actuator_effectiveness(step_change(5.0, 1.0, 0.6), 2),
                                  sensor_noise(1e-6, 2, 2, dt=0.01, seed=1)])
    base = anchor(repeats)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bm.simulate(loop, T, sc.X0, compiled=True) if _compilable(loop) else None
        resp, t = timed(lambda: bm.simulate(loop, T, sc.X0, on_exit="quiet"), repeats)
    return {"hand_fused_radau_s": base, "s": t, "ratio": ratio(t, base),
            "path": resp.solver_stats.path, "note": resp.solver_stats.note,
            "held": bool(resp.success), "nsteps": resp.solver_stats.nsteps}


def sampled(repeats: int) -> dict:
    """The sampled paper run (dt = 2e-4 s, 20 s, rk4, substeps 1), compiled and warm,
    against the hand-fused run; the numpy path's run once; the machine's load."""
    sc = bm.paper_example()
    loop = bm.sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=2e-4)
    load = os.getloadavg()[0]
    start = time.perf_counter()
    first = bm.simulate_sampled(loop, T, sc.X0, compiled=True)     # built, or loaded
    first_s = time.perf_counter() - start
    base = anchor(repeats)
    resp, t = timed(lambda: bm.simulate_sampled(loop, T, sc.X0), repeats)
    slow, t_numpy = timed(lambda: bm.simulate_sampled(loop, T, sc.X0, compiled=False), 1)
    st = resp.solver_stats
    return {"hand_fused_radau_s": base, "s": t, "ratio": ratio(t, base),
            "first_call_s": first_s, "first_call_path": first.solver_stats.path,
            "path": st.path, "method": st.method, "samples": st.samples, "nfev": st.nfev,
            "held": bool(resp.success and resp.funnel_exit is None),
            "numpy_path": {"s": t_numpy, "ratio": ratio(t_numpy, base),
                           "path": slow.solver_stats.path, "nfev": slow.solver_stats.nfev},
            "max_state_difference_vs_numpy": float(np.max(np.abs(resp.x - slow.x))),
            "load_1min": [load, os.getloadavg()[0]], "date": time.strftime("%F")}


def _compilable(loop) -> bool:
    try:
        bm.simulation.compiled.compile_loop(loop, wait=False)
    except bm.simulation.compiled.NotCompilable:
        return False
    return True


def chain_reference(m: int):
    """y_d = 0.5 sin(t + j) on channel j, the growth table's reference."""
    return lambda t: 0.5 * np.sin(t + np.arange(m))


def designed_loop(n: int, m: int, T: float = 20.0):
    """The lag chain with a ppc_design design: the actuator at 1.5x the ideal peak of
    each channel (feasible), X0 on the ideal trajectory but for 0.05 on each x_1j.
    Returns (the design's result, X0)."""
    from bmppc_control.design.ppc import ideal_input

    plant = lag_chain(n, m)
    ref = chain_reference(m)
    xd, ud = ideal_input(plant, ref, np.arange(0.0, T, 0.01))
    x0 = xd[:, :, 0].ravel().copy()
    x0[:m] += 0.05
    res = bm.ppc_design(plant, x0, ref, bm.saturation(1.5 * np.max(np.abs(ud), axis=1), m=m),
                        T=T, families=("small-signal",), front=False, progress=False)
    return res, x0


def scaling(ns, ms, horizon: float, budget: float) -> list:
    """Wall time per simulated second of ppc_design's loops on the lag chains, with
    each design's verification (3T) and band against its floor."""
    rows = []
    for n in ns:
        for m in ms:
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    res, x0 = designed_loop(n, m)
                except ValueError as exc:          # no design held: reported as such
                    rows.append({"n": n, "m": m, "design_error": str(exc),
                                 "design_s": time.perf_counter() - start})
                    print(rows[-1], flush=True)
                    continue
                design_s = time.perf_counter() - start
                loop = res.closed_loop()
                t = np.linspace(0, horizon, int(100 * horizon) + 1)
                start = time.perf_counter()
                bm.simulate(loop, [0.0, 1e-3], x0, compiled=True)  # builds it (or loads it)
                compile_s = time.perf_counter() - start
                resp, tm = timed(lambda loop=loop, x0=x0, t=t: bm.simulate(
                    loop, t, x0, max_wall_time=budget, on_exit="quiet"), 1)
            ex = resp.funnel_exit
            outcome = ("held" if resp.success and ex is None else
                       f"exit at {ex.time:.3f} s (step {ex.step})" if ex is not None else
                       f"stopped at {resp.t[-1]:.3f} s (budget)")
            rows.append({"n": n, "m": m, "states": loop.nstates, "horizon_s": horizon,
                         "simulated_s": float(resp.t[-1]),
                         "wall_per_sim_second": tm["median"] / max(resp.t[-1], 1e-9),
                         "compile_or_load_s": compile_s, "path": resp.solver_stats.path,
                         "success": bool(resp.success), "outcome": outcome,
                         "rhs_calls": resp.solver_stats.nfev, "design_s": design_s,
                         "design_holds_3T": res.holds, "floor": res.small_signal_floor.tolist(),
                         "band": res.band.tolist(), "ideal_peak": res.ideal_peak.tolist(),
                         "date": time.strftime("%F")})
            print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--paper-repeats", type=int, default=9,
                   help="fresh: processes of the paper example's first call (at least "
                        "--repeats)")
    p.add_argument("--json", type=Path, default=HERE / "results.json")
    p.add_argument("--only", nargs="*", default=["warm", "fresh", "sweep", "fault", "sampled"])
    p.add_argument("--rows", nargs="*", default=None, metavar="NxM",
                   help="scaling: only these (n, m) rows, e.g. 8x4, merged into the "
                        "results' table (default: every row)")
    a = p.parse_args(argv)
    res = {"machine": {"python": platform.python_version(), "machine": platform.machine(),
                       "cpus": os.cpu_count(), "numpy": np.__version__,
                       "scipy": scipy.__version__, "control": ct.__version__,
                       "date": time.strftime("%F")}}
    if "warm" in a.only:
        res["warm"] = warm(a.repeats)
    if "fresh" in a.only:
        res["fresh"] = fresh(a.repeats, a.paper_repeats)
    if "sweep" in a.only:
        res["sweep"] = sweep(64, 2)
        res["sweep_10s"] = sweep(64, 2, 10.0)
    if "fault" in a.only:
        res["fault"] = fault(a.repeats)
    if "sampled" in a.only:
        res["sampled"] = sampled(a.repeats)
    old = json.loads(a.json.read_text()) if a.json.exists() else {}
    old = old if "warm" in old or "fresh" in old else {}
    if "scaling" in a.only and a.rows is None:
        res["scaling"] = scaling((1, 2, 4, 8), (1, 2, 4), 20.0, 600.0)
    elif "scaling" in a.only:
        pairs = [tuple(int(v) for v in r.lower().split("x")) for r in a.rows]
        new = [row for n, m in pairs for row in scaling((n,), (m,), 20.0, 600.0)]
        keep = [r for r in old.get("scaling", []) if (r["n"], r["m"]) not in pairs]
        res["scaling"] = sorted(keep + new, key=lambda r: (r["n"], r["m"]))
    a.json.write_text(json.dumps({**old, **res}, indent=2))
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
