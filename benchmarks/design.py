"""The design's wall time on issue 27's flexible joint: ``python benchmarks/design.py``.

Each run is a fresh process that imports the package, then times
``ppc_design(flexible_joint(), X0, 0.5 sin t, saturation(2.5), T=20)`` (the design,
its rounds and its 3T verification; not the noise tolerance, found on first use).
Three processes with empty caches (``BMPPC_CACHE_DIR`` and ``NUMBA_CACHE_DIR`` in a
new temporary directory each: a user's first design, compiling its loop), then
three sharing one cache that a first process filled (a user's later designs).
Each process also times the paper example's hand-fused numpy Radau run first, the
anchor of ``benchmarks/run.py``, so that a slow machine shows as a slow anchor.
Prints JSON and writes it under ``"design"`` in benchmarks/results.json.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).parent

CHILD = r"""
import json, sys, time
sys.path.insert(0, {here!r})
import numpy as np
from scipy.integrate import solve_ivp
from solvers import monolithic_rhs
start = time.perf_counter()
solve_ivp(monolithic_rhs, (0, 20), np.array([-1.0, 1.6, 0.0, 0.0, 0.0]), method="Radau",
          t_eval=np.linspace(0, 20, 2001), rtol=1e-6, atol=1e-8)
anchor = time.perf_counter() - start
import bmppc_control as bm
from bmppc_control.paper.plants import flexible_joint
start = time.perf_counter()
res = bm.ppc_design(flexible_joint(), [0.3, 0.0, 0.3, 0.0],
                    lambda t: np.array([0.5 * np.sin(t)]), bm.saturation(2.5, m=1),
                    T=20.0, families=("small-signal",), front=False, progress=False)
print(json.dumps({{"design_s": time.perf_counter() - start, "anchor_s": anchor,
                  "holds": res.holds, "band": float(res.band[0]),
                  "floor": float(res.small_signal_floor[0])}}))
"""


def one(cache: str) -> dict:
    env = {**os.environ, "BMPPC_CACHE_DIR": cache, "NUMBA_CACHE_DIR": cache}
    out = subprocess.run([sys.executable, "-c", CHILD.format(here=str(HERE))], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def summary(runs: list) -> dict:
    d = [r["design_s"] for r in runs]
    return {"median_s": statistics.median(d), "min_s": min(d), "max_s": max(d),
            "anchor_median_s": statistics.median(r["anchor_s"] for r in runs), "runs": runs}


def main() -> int:
    cold = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as tmp:
            cold.append(one(tmp))
    with tempfile.TemporaryDirectory() as tmp:
        one(tmp)                                   # fills the cache
        warm = [one(tmp) for _ in range(3)]
    res = {"date": time.strftime("%F"), "cold": summary(cold), "warm": summary(warm)}
    print(json.dumps(res, indent=2))
    path = HERE / "results.json"
    old = json.loads(path.read_text()) if path.exists() else {}
    path.write_text(json.dumps({**old, "design": res}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
