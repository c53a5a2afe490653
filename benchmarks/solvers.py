"""Solver choice for `simulate` on the paper example, by measurement.

Reference: an independent hand-written monolithic right-hand side on Radau
at rtol 1e-10, atol 1e-12. Each candidate runs through `simulate` (the
block diagram); we report wall time, rhs calls and the max state error.
Run: python benchmarks/solvers.py
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy.integrate import solve_ivp


def monolithic_rhs(t, z):
    """Section V closed loop written out by hand (independent of the package)."""
    x1, x2, s = z[0:2], z[2:4], z[4]
    yd = np.array([np.sin(t), np.cos(t)])
    rho = 2.0 * np.exp(-t) + 0.01
    xi1 = np.clip((x1 - yd) / (rho + 0.8 / 4.1 * s), -1 + 1e-15, 1 - 1e-15)
    a1 = -np.log((1 + xi1) / (1 - xi1))
    xi2 = np.clip((x2 - a1) / (rho + 1.0 / 4.1 * s), -1 + 1e-15, 1 - 1e-15)
    u = -np.log((1 + xi2) / (1 - xi2))
    us = np.clip(u, -5.0, 5.0)
    f = np.array([2 * x1[0] - x1[1] + x1[0] ** 3 + np.sin(t),
                  2 * x1[1] - x1[0] + x1[1] ** 3 + np.cos(t)])
    ds = -10.0 * s + 4.1 * np.sum(np.abs(us - u)) + 0.02 * min(np.sum(np.abs(u)) - 20.0, 0.0)
    return np.concatenate([x2, -x2 - f + us, [ds]])


def main() -> None:
    # imported here: benchmarks/fresh.py imports monolithic_rhs before timing the package's
    # import
    from bmppc_control import paper_example, simulate

    t = np.linspace(0.0, 20.0, 2001)
    z0 = np.array([-1.0, 1.6, 0.0, 0.0, 0.0])
    start = time.perf_counter()
    ref = solve_ivp(monolithic_rhs, (0, 20), z0, method="Radau", t_eval=t, rtol=1e-10, atol=1e-12)
    print(f"reference Radau 1e-10: {time.perf_counter() - start:.2f} s, nfev {ref.nfev}")
    sc = paper_example()
    rows = []
    for method, rtol, atol in [("Radau", 1e-6, 1e-8), ("Radau", 1e-5, 1e-7), ("BDF", 1e-6, 1e-8),
                               ("LSODA", 1e-6, 1e-8), ("RK45", 1e-6, 1e-8), ("RK45", 1e-3, 1e-6)]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = simulate(sc.closed_loop, t, sc.X0, method=method, rtol=rtol, atol=atol)
        n = r.t.size
        err = np.max(np.abs(r.x[:, :n] - ref.y[:, :n]))
        st = r.solver_stats
        rows.append((method, rtol, atol, st.wall_time, st.nfev, st.nsteps, err, r.success))
    print(f"{'method':8} {'rtol':>7} {'atol':>7} {'wall s':>8} {'nfev':>8} {'steps':>7} "
          f"{'max err':>9} ok")
    for m, rt, at, w, nf, ns, e, ok in rows:
        print(f"{m:8} {rt:7.0e} {at:7.0e} {w:8.2f} {nf:8d} {ns:7d} {e:9.2e} {ok}")


if __name__ == "__main__":
    main()
