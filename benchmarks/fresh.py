"""One first call in this (fresh) process: ``python benchmarks/fresh.py paper|arm
[--session SECONDS] [--wait]``.

Prints JSON: the hand-fused numpy right-hand side on scipy Radau (rtol 1e-6,
atol 1e-8), timed in this process first (it touches neither numba nor the
package's cache), then the package's first ``simulate`` call of the same loop
with the default options, with the import of the package (and of
python-control, which it imports) and everything it loads or compiles
included; ``import_s`` is that import alone, ``control_import_s`` the part of
it that imports python-control. ``after_control_ratio`` leaves only that part
out; ``after_import_ratio`` leaves the whole import out (python-control and
the package imported first, not timed: the issue's figure).

``--session SECONDS`` then goes on as a user would, calling the same
``simulate`` back to back for SECONDS after the first call, and longer (up to
10 minutes) until a call runs compiled (the background build, with the
defaults), then three calls more: ``session`` lists each call (its start
after the first call's, its time and ratio, its path), ``compiled_after_s``
is when the first compiled call started, ``compiled_ratio`` the median ratio
of the compiled calls. ``--wait`` instead builds the compiled form in this
process (``compiled=True``), as a session that asked for it would. Either
way a later process finds the form in the cache.
Run by benchmarks/run.py with
empty or shared cache directories (BMPPC_CACHE_DIR, NUMBA_CACHE_DIR).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).parent))
import arm  # noqa: E402  (a plant written as a user script, with module globals)
from solvers import monolithic_rhs  # noqa: E402  (hand-written, independent of the package)

T = np.linspace(0.0, 20.0, 2001)


def main() -> None:
    case, wait = sys.argv[1], "--wait" in sys.argv
    rhs, z0 = (monolithic_rhs, np.array([-1.0, 1.6, 0.0, 0.0, 0.0])) if case == "paper" else \
        (arm.hand_fused_rhs, np.append(arm.X0, 0.0))
    start = time.perf_counter()
    solve_ivp(rhs, (0, 20), z0, method="Radau", t_eval=T, rtol=1e-6, atol=1e-8)
    anchor = time.perf_counter() - start
    assert "bmppc_control" not in sys.modules and "control" not in sys.modules
    start = time.perf_counter()
    import control  # noqa: F401  (timed on its own: any python-control session pays it)
    control_s = time.perf_counter() - start
    import bmppc_control as bm
    imported = time.perf_counter() - start
    if case == "paper":
        sc = bm.paper_example()
        loop, x0 = sc.closed_loop, sc.X0
    else:
        loop, _, _ = arm.blocks()
        x0 = arm.X0
    called = time.perf_counter()
    resp = bm.simulate(loop, T, x0, on_exit="quiet")
    first = time.perf_counter() - start
    out = {"case": case, "hand_fused_radau_s": anchor, "first_call_s": first,
           "ratio": first / anchor, "import_s": imported, "control_import_s": control_s,
           "after_control_ratio": (first - control_s) / anchor,
           "after_import_ratio": (first - imported) / anchor,
           "path": resp.solver_stats.path, "note": resp.solver_stats.note,
           "success": bool(resp.success), "end": float(resp.t[-1])}
    if wait:       # a session that goes on to build the compiled form for later runs
        bm.simulate(loop, T, x0, on_exit="quiet", compiled=True)
    if "--session" in sys.argv:
        out.update(session(loop, x0, called, anchor,
                           float(sys.argv[sys.argv.index("--session") + 1])))
    print(json.dumps(out))


def session(loop, x0, called: float, anchor: float, seconds: float) -> dict:
    """The calls a user makes after the first one, back to back (see the module's text)."""
    import bmppc_control as bm

    calls, extra = [], None
    while True:
        at = time.perf_counter()
        resp = bm.simulate(loop, T, x0, on_exit="quiet")
        s = time.perf_counter() - at
        calls.append({"at_s": at - called, "s": s, "ratio": s / anchor,
                      "path": resp.solver_stats.path, "note": resp.solver_stats.note})
        if resp.solver_stats.path == "compiled" and extra is None:
            extra = 3
        if extra is not None:
            extra -= 1
        if (extra is not None and extra < 0 and at - called >= seconds) or \
                at - called > 600:
            break
    fast = [c for c in calls if c["path"] == "compiled"]
    return {"session": calls,
            "compiled_after_s": fast[0]["at_s"] if fast else None,
            "compiled_ratio": float(np.median([c["ratio"] for c in fast])) if fast else None,
            "compiled_ratio_max": max(c["ratio"] for c in fast) if fast else None}


if __name__ == "__main__":
    main()
