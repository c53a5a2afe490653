"""Performance benchmarks of issue 5, measured as ratios in one process.

Target 1: `simulate` with its defaults on the 20 s paper example against a
hand-fused monolithic numpy right-hand side on scipy's Radau (rtol 1e-6,
atol 1e-8), with the max state error of each against a tight reference
(Radau, rtol 1e-10). Also the ratio against plain
`control.input_output_response` with its defaults (RK45) on the same
interconnected system.

Target 2: `sweep` of 64 paper-example runs from initial states near the
paper's against 64 sequential runs of the hand-fused Radau baseline.

Target 3: wall time per simulated second for n, m in {1, 2, 4, 8} on a
generic coupled plant, and how it grows.

Run: ``python benchmarks/run.py [--repeats 5] [--json benchmarks/results.json] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import control as ct
import numpy as np
import scipy
from scipy.integrate import solve_ivp

import bmppc_control as bm

sys.path.insert(0, str(Path(__file__).parent))
from solvers import monolithic_rhs  # noqa: E402  (hand-written, independent of the package)

T = np.linspace(0.0, 20.0, 2001)
Z0 = np.array([-1.0, 1.6, 0.0, 0.0, 0.0])


def timed(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return out, {"median": statistics.median(times), "min": min(times), "max": max(times),
                 "runs": repeats}


def target1(repeats: int, with_rk45: bool) -> dict:
    ref = solve_ivp(monolithic_rhs, (0, 20), Z0, method="Radau", t_eval=T, rtol=1e-10,
                    atol=1e-12)
    fused, t_fused = timed(lambda: solve_ivp(monolithic_rhs, (0, 20), Z0, method="Radau",
                                             t_eval=T, rtol=1e-6, atol=1e-8), repeats)
    sc = bm.paper_example()
    start = time.perf_counter()
    first = bm.simulate(sc.closed_loop, T, sc.X0)  # compiles the loop, or loads it from disk
    first_s = time.perf_counter() - start
    resp, t_sim = timed(lambda: bm.simulate(sc.closed_loop, T, sc.X0), repeats)
    numpy_path, t_numpy = timed(lambda: bm.simulate(sc.closed_loop, T, sc.X0, compiled=False),
                                max(1, repeats // 2))
    out = {
        "hand_fused_radau_s": t_fused, "simulate_s": t_sim, "path": resp.solver_stats.path,
        "ratio_simulate_over_hand_fused": t_sim["median"] / t_fused["median"],
        "first_simulate_in_process_s": first_s, "first_path": first.solver_stats.path,
        "simulate_numpy_path_s": t_numpy,
        "ratio_numpy_path_over_hand_fused": t_numpy["median"] / t_fused["median"],
        "max_state_error_numpy_path": float(np.max(np.abs(numpy_path.x - ref.y))),
        "max_state_error_simulate": float(np.max(np.abs(resp.x - ref.y))),
        "max_state_error_hand_fused": float(np.max(np.abs(fused.y - ref.y))),
        "rhs_calls_simulate": resp.solver_stats.nfev, "rhs_calls_hand_fused": int(fused.nfev),
    }
    if with_rk45:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plain, t_plain = timed(lambda: ct.input_output_response(
                sc.closed_loop, T, 0, Z0), 1)
        out["plain_input_output_response_rk45_s"] = t_plain
        out["ratio_simulate_over_plain_iosys"] = t_sim["median"] / t_plain["median"]
        out["max_state_error_plain_iosys"] = float(np.max(np.abs(plain.x - ref.y)))
    return out


def _paper_case(dx):
    sc = bm.paper_example(X0=bm.examples.PAPER_X0 + np.asarray(dx))
    return sc.closed_loop, sc.X0


def target2(n_runs: int, n_jobs: int | None) -> dict:
    rng = np.random.default_rng(0)
    cases = [tuple(d) for d in rng.uniform(-0.05, 0.05, (n_runs, 4))]
    start = time.perf_counter()
    fused = [solve_ivp(monolithic_rhs, (0, 20), np.append(Z0[:4] + np.asarray(d), 0.0),
                       method="Radau", t_eval=T, rtol=1e-6, atol=1e-8) for d in cases]
    t_fused = time.perf_counter() - start
    start = time.perf_counter()
    res = bm.sweep(_paper_case, cases, T, n_jobs=n_jobs, progress=False)
    t_sweep = time.perf_counter() - start
    diff = max(float(np.max(np.abs(r.x - f.y))) for r, f in zip(res.runs, fused, strict=True))
    return {"runs": n_runs, "n_jobs": n_jobs or os.cpu_count(), "hand_fused_sequential_s": t_fused,
            "sweep_s": t_sweep, "ratio_sweep_over_sequential_hand_fused": t_sweep / t_fused,
            "all_success": all(res.column("success")),
            "paths": sorted({r.solver_stats.path for r in res.runs}),
            "max_state_difference_sweep_vs_hand_fused": diff}


def generic_loop(n: int, m: int):
    rng = np.random.default_rng(10 * n + m)
    W = [rng.uniform(-1, 1, (m, m)) for _ in range(n)]

    def f(i):
        return lambda t, xb: -0.5 * xb[-m:] + 0.2 * np.sin(t + np.sum(xb)) * np.ones(m)

    def g(Wi):  # closes over one array (numba compiles it), not the list W
        def gi(t, xb):
            cpl = np.tanh(Wi * (1.0 + xb[:m].sum()))
            return 1.5 * np.eye(m) + 0.4 * (cpl - np.diag(np.diag(cpl)))
        return gi

    plant = bm.strict_feedback_plant([f(i) for i in range(n)], [g(W[i]) for i in range(n)], m)
    rho = [bm.ExponentialPerformance(3.0, 0.05, 1.0)] * n
    law = bm.ppc_law(1.0, 0.5, 2.0, rho, m=m)
    gen = bm.sigma_generator(m, 5.0, 2.0, 0.05, 10.0)
    loop = bm.closed_loop(plant, law, bm.saturation(0.3 * m, m=m), gen,
                          reference=lambda t: 0.5 * np.sin(t + np.arange(m)))
    x0 = np.zeros(n * m)
    x0[:m] = 0.5 * np.sin(np.arange(m)) + 0.3 * (-1.0) ** np.arange(m)
    return loop, x0


def target3(sizes, horizon: float, budget: float) -> list:
    rows = []
    for n in sizes:
        for m in sizes:
            loop, x0 = generic_loop(n, m)
            t = np.linspace(0, horizon, int(100 * horizon) + 1)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                start = time.perf_counter()
                bm.simulate(loop, [0.0, 1e-3], x0)  # compiles this structure (or loads it)
                compile_s = time.perf_counter() - start
                resp, tm = timed(lambda loop=loop, x0=x0, t=t: bm.simulate(
                    loop, t, x0, max_wall_time=budget), 1)
            ex = resp.funnel_exit
            outcome = ("held" if resp.success else
                       f"exit at {ex.time:.3f} s (step {ex.step})" if ex is not None else
                       f"stopped at {resp.t[-1]:.3f} s (budget)")
            rows.append({"n": n, "m": m, "states": loop.nstates, "horizon_s": horizon,
                         "simulated_s": float(resp.t[-1]),
                         "wall_per_sim_second": tm["median"] / max(resp.t[-1], 1e-9),
                         "compile_or_load_s": compile_s, "path": resp.solver_stats.path,
                         "success": bool(resp.success), "outcome": outcome,
                         "rhs_calls": resp.solver_stats.nfev})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", type=Path, default=Path(__file__).parent / "results.json")
    p.add_argument("--quick", action="store_true", help="skip the slow RK45 baseline, small sizes")
    p.add_argument("--only", nargs="*", default=["1", "2", "3"], help="targets to run")
    a = p.parse_args(argv)
    info = {"python": platform.python_version(), "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(), "numpy": np.__version__,
            "scipy": scipy.__version__, "control": ct.__version__, "date": time.strftime("%F")}
    res = {"machine": info}
    if "1" in a.only:
        res["target1"] = target1(a.repeats, not a.quick)
    if "2" in a.only:
        res["target2"] = target2(8 if a.quick else 64, None)
    if "3" in a.only:
        res["target3"] = target3((1, 2) if a.quick else (1, 2, 4, 8), 1.0 if a.quick else 2.0,
                                 60.0)
    print(f"machine: {info}")
    if "target1" in res:
        _print1(res["target1"])
    if "target2" in res:
        t2 = res["target2"]
        print(f"target 2 ({t2['runs']} runs, {t2['n_jobs']} workers): "
              f"sweep {t2['sweep_s']:.1f} s vs sequential hand-fused "
              f"{t2['hand_fused_sequential_s']:.1f} s: ratio "
              f"{t2['ratio_sweep_over_sequential_hand_fused']:.2f} (target <= 0.5); all success "
              f"{t2['all_success']}; max state difference "
              f"{t2['max_state_difference_sweep_vs_hand_fused']:.1e}")
    if "target3" in res:
        _print3(res["target3"])
    a.json.write_text(json.dumps(res, indent=2))
    print(f"wrote {a.json}")
    return 0


def _print1(t1: dict) -> None:
    print("target 1 (paper example, 20 s):")
    print(f"  hand-fused Radau: median {t1['hand_fused_radau_s']['median']:.3f} s "
          f"[{t1['hand_fused_radau_s']['min']:.3f}, {t1['hand_fused_radau_s']['max']:.3f}], "
          f"max err {t1['max_state_error_hand_fused']:.2e}, {t1['rhs_calls_hand_fused']} rhs")
    print(f"  simulate:         median {t1['simulate_s']['median']:.3f} s "
          f"[{t1['simulate_s']['min']:.3f}, {t1['simulate_s']['max']:.3f}], "
          f"max err {t1['max_state_error_simulate']:.2e}, {t1['rhs_calls_simulate']} rhs")
    print(f"  ratio simulate / hand-fused: {t1['ratio_simulate_over_hand_fused']:.2f} "
          f"(target <= 1.0; path {t1['path']})")
    print(f"  first simulate in this process (compile or disk-cache load included): "
          f"{t1['first_simulate_in_process_s']:.2f} s")
    print(f"  numpy path (compiled=False): median {t1['simulate_numpy_path_s']['median']:.3f} s, "
          f"ratio {t1['ratio_numpy_path_over_hand_fused']:.2f}, "
          f"max err {t1['max_state_error_numpy_path']:.2e}")
    if "ratio_simulate_over_plain_iosys" in t1:
        print(f"  plain input_output_response (RK45): "
              f"{t1['plain_input_output_response_rk45_s']['median']:.1f} s, "
              f"ratio simulate / plain = {t1['ratio_simulate_over_plain_iosys']:.3f}")


def _print3(rows: list) -> None:
    print("target 3 (wall time per simulated second):")
    print(f"  {'n':>2} {'m':>2} {'states':>6} {'s per sim s':>12} {'rhs calls':>10} "
          f"{'compile s':>9} {'path':>9}  outcome")
    for r in rows:
        print(f"  {r['n']:2d} {r['m']:2d} {r['states']:6d} {r['wall_per_sim_second']:12.3f} "
              f"{r['rhs_calls']:10d} {r['compile_or_load_s']:9.2f} {r['path']:>9}  {r['outcome']}")


if __name__ == "__main__":
    sys.exit(main())
