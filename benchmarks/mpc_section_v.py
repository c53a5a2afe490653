"""The MPC baseline (:mod:`bmppc_control.blocks.mpc`) on Section V: a stated tuning search.

Run from the repository root, with one BLAS thread (python-control's shooting
problem is small; a multithreaded BLAS spinning between SLSQP iterations made
each solve about 5-10x slower on a shared 2-core machine)::

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/mpc_section_v.py

Search (budget: 12 closed-loop runs of 20 s, one solve per sample):

- the horizon/period trade-off: dt in {0.1, 0.05, 0.02} s x N in {5, 10, 20}
  steps, at Q = diag(1e4, 1e4, 1, 1), R = 1e-2 I;
- the error weight at dt = 0.05 s, N = 10: q1 in {1e2, 1e3, 1e5}.

Score, the shared specification: |e_j| < rho_1(t) = 2 e^{-t} + 0.01 on
[0, 20] and max|e| < 0.01 for t >= t* = 9.21 s; then IAE over [0, 20].
The rows are printed as one JSON object each.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from bmppc_control import paper_plant, simulate_sampled
from bmppc_control.blocks.mpc import mpc_loop
from bmppc_control.paper.example import PAPER_X0, paper_reference

T_END, T_STAR, RHO_INF = 20.0, 9.21, 0.01


def run(dt: float, N: int, q1: float, q2: float = 1.0, r: float = 1e-2, tau: float = 0.0,
        t_end: float = T_END) -> dict:
    """One closed-loop run of the MPC baseline and its figures."""
    loop = mpc_loop(paper_plant(), paper_reference, ubar=5.0, dt=dt, horizon=N,
                    Q=np.diag([q1, q1, q2, q2]), R=r * np.eye(2), tau=tau)
    start = time.perf_counter()
    resp = simulate_sampled(loop, np.linspace(0, t_end, int(round(t_end * 100)) + 1), PAPER_X0,
                            substeps=max(1, int(round(dt / 0.005))))
    wall = time.perf_counter() - start
    t, labels = resp.time, list(resp.output_labels)
    e = resp.outputs[[labels.index("e[0]"), labels.index("e[1]")]]
    u = resp.outputs[[labels.index("u[0]"), labels.index("u[1]")]]
    a = np.sum(np.abs(e), axis=0)
    rho = 2.0 * np.exp(-t) + RHO_INF
    inside = np.all(np.abs(e) < RHO_INF, axis=0)
    outside = np.flatnonzero(~inside)
    settle = 0.0 if outside.size == 0 else (float(t[outside[-1] + 1])
                                            if outside[-1] + 1 < t.size else None)
    st = loop.controller.mpc.stats
    return {"dt": dt, "N": N, "q1": q1, "q2": q2, "r": r, "tau": tau,
            "IAE": float(np.sum(0.5 * (a[1:] + a[:-1]) * np.diff(t))),
            "max|e| t>=t*": float(np.abs(e[:, t >= T_STAR]).max()),
            "funnel held": bool(np.all(np.abs(e) < rho)),
            "steady < 0.01": bool(np.abs(e[:, t >= T_STAR]).max() < RHO_INF),
            "settling [s]": settle, "peak |u|": float(np.abs(u).max()),
            "wall [s]": wall, "solves": st["solves"], "failures": st["failures"],
            "per solve [ms]": 1e3 * st["solve_time"] / max(1, st["solves"])}


GRID = [(dt, N, 1e4) for dt in (0.1, 0.05, 0.02) for N in (5, 10, 20)] + \
       [(0.05, 10, q1) for q1 in (1e2, 1e3, 1e5)]

if __name__ == "__main__":
    for dt, N, q1 in GRID:
        print(json.dumps(run(dt, N, q1)), flush=True)
    sys.exit(0)
