"""Every block kind's compiled form agrees with the numpy pass whichever way it was made:
compiled in the process that runs it, loaded from the disk cache by a later process, or
not compiled at all.

A compiled core evaluates the blocks in dependency order into one signal vector. A
block may read, with a zero coefficient, a signal evaluated after it (an LTI block's D
has a zero column for each input it has no feedthrough from); when that vector started
as np.empty, 0 * (a NaN left in reused memory) made the LQI loop with sensor noise fail
at t = 0 in the process that compiled it, while a process that loaded it from the cache
ran. What the memory holds depends on the process's allocation history, so the fast
test below fills numba's freed memory with NaN before every call; the slow one runs
every block kind over 20 s, alone and with sensor noise, in fresh processes with empty
caches.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.analysis.robustness import plant_factory_of
from bmppc_control.blocks.faults import (
    actuator_effectiveness,
    actuator_lag,
    disturbance,
    sensor_noise,
    step_change,
)
from bmppc_control.blocks.linear import loop_initial_state
from bmppc_control.paper.example import paper_plant, paper_reference
from bmppc_control.simulation import compiled
from bmppc_control.simulation.diagram import OrderedDiagram

numba = pytest.importorskip("numba")

HERE = Path(__file__).resolve().parent
#: The paper's loop with each controller of the comparison (the MPC is a sampled loop,
#: tested in test_sampled_compiled.py) and with each fault block: around BM-PPC, the
#: lag around the LQI (BM-PPC's own lag tolerance is 0.44 ms, where its saturated
#: command switches too fast for two integrators to agree on a 0.2 ms lag's state).
CONTROLLERS = ("bmppc", "standard_ppc", "refmod_ppc", "lqr", "lqi", "pid")
FAULTS = ("effectiveness", "disturbance", "level", "lag")
#: Sensor noise as the robustness study builds it (held 10 ms, seeded).
NOISE_STD, NOISE_DT = 1e-3, 0.01


def case(kind: str, noisy: bool):
    """``(loop, X0)``: a controller of the comparison (`kind` in CONTROLLERS) or BM-PPC
    with a fault block (`kind` in FAULTS), with seeded sensor noise on every measured
    state when `noisy`."""
    name = kind if kind in CONTROLLERS else "lqi" if kind == "lag" else "bmppc"
    sc = bm.paper_example(name)
    blocks, sat = [*sc.blocks], sc.saturation
    plant_options = {"output": "xp"} if noisy else {}
    if kind == "effectiveness":
        blocks.append(actuator_effectiveness(step_change(5.0, 1.0, 0.6), 2))
        plant_options["input"] = "ua"
    elif kind == "lag":
        blocks.append(actuator_lag(2e-3, 2))     # below what the LQI survives (13 ms)
        plant_options["input"] = "ua"
    elif kind == "disturbance":
        d = step_change(1.0, np.zeros((2, 2)), np.array([[0.0, 0.0], [0.2, -0.1]]))
        blocks.append(disturbance(d, 2, 2))
        plant_options["disturbance"] = True
    elif kind == "level":
        sat = bm.saturation(step_change(5.0, 5.0, 4.0), m=2)
    if noisy:
        blocks.append(sensor_noise(NOISE_STD, 2, 2, dt=NOISE_DT, seed=0))
    plant = (plant_factory_of(sc.plant)(**plant_options) if "disturbance" not in plant_options
             else paper_plant(**plant_options))
    loop = bm.closed_loop(plant, sc.law, sat, sc.sigma, reference=paper_reference,
                          blocks=blocks)
    return loop, loop_initial_state(loop, paper_reference(0.0), np.asarray(sc.X0)[:4])


def _poisoner():
    """A compiled function that leaves n NaNs in memory numba has just freed: the next
    array of that size numba allocates (a core's signal vector) gets that block back."""
    @numba.njit(cache=False)
    def poison(n):
        a = np.full(n, np.nan)
        return a[0]
    return poison


def test_signals_evaluated_later_read_as_zero_not_as_freed_memory():
    """The LQI loop with sensor noise: the controller's output line reads the whole input
    vector, the integrator's error among it, evaluated after it with a zero D column. At
    every time the compiled right-hand side is the numpy pass's, though the memory its
    signal vector is made from held NaNs."""
    loop, x0 = case("lqi", True)
    fast = compiled.compile_loop(loop, horizon=2.0)
    diagram, poison = OrderedDiagram(loop), _poisoner()
    rng = np.random.default_rng(5)
    for t in np.linspace(0.0, 2.0, 21):
        z = x0 + 0.1 * rng.normal(size=x0.size)
        poison(fast.ny)
        got = fast.rhs(t, z)
        assert np.all(np.isfinite(got)), t
        np.testing.assert_allclose(got, diagram.dynamics(t, z, np.zeros(0)), rtol=1e-12,
                                   atol=1e-12)


# --- every kind over 20 s: compiled here, loaded from the cache, and the numpy pass -------

T_END = 20.0
#: Tight enough that the two Radau implementations (numba's and the numpy path's scipy
#: based one) differ by their own error, about 1e-7 of each state's size over 20 s
#: (measured on the LQI with noise: 9.4e-8), well inside the 1e-6 compared.
RTOL, ATOL = 1e-9, 1e-11
KINDS = [(k, noisy) for k in CONTROLLERS + FAULTS for noisy in (False, True)]

RUN_ALL = textwrap.dedent(f"""
    import json, sys
    import numpy as np
    sys.path.insert(0, {str(HERE)!r})
    import bmppc_control as bm
    from test_compiled_block_kinds import KINDS, case, RTOL, ATOL, T_END
    out = {{}}
    t = np.linspace(0.0, T_END, 401)
    for kind, noisy in KINDS:
        loop, x0 = case(kind, noisy)
        resp = bm.simulate(loop, t, x0, compiled=True, rtol=RTOL, atol=ATOL, on_exit="quiet")
        out[f"{{kind}} {{noisy}}"] = {{"path": resp.solver_stats.path, "t": resp.t.tolist(),
                                      "x": resp.x.tolist(), "message": resp.message}}
    json.dump(out, sys.stdout)
""")


def _run_in_new_process(cache: Path) -> dict:
    env = {**os.environ, "BMPPC_CACHE_DIR": str(cache / "bmppc"),
           "NUMBA_CACHE_DIR": str(cache / "numba"), "BMPPC_BACKGROUND_BUILD": "0"}
    done = subprocess.run([sys.executable, "-c", RUN_ALL], env=env, capture_output=True,
                          text=True, timeout=1800, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


@pytest.mark.slow
def test_every_block_kind_compiled_here_loaded_and_numpy_agree(tmp_path):
    compiled_here = _run_in_new_process(tmp_path)     # empty caches: each loop built here
    loaded = _run_in_new_process(tmp_path)            # the same caches: each loop loaded
    t = np.linspace(0.0, T_END, 401)
    errors, medians, worst = {}, {}, {}
    for kind, noisy in KINDS:
        label = f"{kind} {noisy}"
        loop, x0 = case(kind, noisy)
        want = bm.simulate(loop, t, x0, compiled=False, rtol=RTOL, atol=ATOL, on_exit="quiet")
        assert want.solver_stats.path == "ordered"
        scale = 1 + np.max(np.abs(want.x), axis=1, keepdims=True)
        for got in (compiled_here[label], loaded[label]):
            assert got["path"] == "compiled", label
            assert len(got["t"]) == want.t.size, (label, got["message"], want.message)
        # the largest relative state difference at each output time
        d = np.max(np.abs(np.array(compiled_here[label]["x"]) - want.x) / scale, axis=0)
        errors[label] = float(np.percentile(d, 99))
        medians[label], worst[label] = float(np.median(d)), float(np.max(d))
        # the same machine code from the same source: the same numbers
        np.testing.assert_array_equal(compiled_here[label]["x"], loaded[label]["x"],
                                      err_msg=label)
    # within 1e-6 at 99 % of the output times, and within 1e-8 at half of them; the rest
    # are the few output times just after BM-PPC's saturated command switches (18.85-18.9 s
    # on the paper loop), where each integrator's own error is larger: against an rtol
    # 1e-12 oracle (tests/independent.py) the compiled Radau is off by 2.2e-6 there and
    # scipy's by 8e-7; measured 2026-12-25, at most 4 of 401 output times above 1e-6 and
    # 3.8e-5 at the worst (the stepped disturbance), medians 1e-14 to 4e-11
    assert max(errors.values()) < 1e-6, errors
    assert max(medians.values()) < 1e-8, medians
    assert max(worst.values()) < 1e-4, worst
