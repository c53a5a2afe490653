"""Generic n-step, m-channel plants with coupled, state-dependent g vs an independent loop."""

import numpy as np
import pytest
from independent import GenericLoop

from bmppc_control import (
    ExponentialPerformance,
    FunnelExitWarning,
    closed_loop,
    ppc_law,
    saturation,
    sigma_generator,
    simulate,
    strict_feedback_plant,
)


def make_problem(n, m, ubar=0.3):
    """A BIBS-like coupled plant: damped f_i, full g_i = 1.5 I + 0.4 coupling(x, t)."""
    rng = np.random.default_rng(100 * n + m)
    W = [rng.uniform(-1, 1, (m, m)) for _ in range(n)]

    def f_i(i):
        def f(t, xb):
            xi = xb[-m:]
            return -0.5 * xi + 0.2 * np.sin(t + np.sum(xb)) * np.ones(m)
        return f

    def g_i(i):
        def g(t, xb):
            coupling = np.tanh(W[i] * (1.0 + xb[:m].sum() + 0.3 * np.cos(t)))
            return 1.5 * np.eye(m) + 0.4 * (coupling - np.diag(np.diag(coupling)))
        return g

    f = [f_i(i) for i in range(n)]
    g = [g_i(i) for i in range(n)]

    def yd(t):
        return 0.5 * np.sin(t + np.arange(m))

    x0 = np.zeros(n * m)
    x0[:m] = yd(0.0) + 0.3 * (-1.0) ** np.arange(m)
    design = dict(rho0=np.full((n, m), 3.0), rho_inf=np.full((n, m), 0.05), rate=1.0,
                  k=[1.0] * n, c=np.full((n, m), 0.5), mu=2.0, beta=5.0, gamma=0.05,
                  uhat=10.0, ubar=ubar)
    return f, g, yd, x0, design


def package_loop(n, m, ubar=0.3):
    f, g, yd, x0, d = make_problem(n, m, ubar)
    rho = [ExponentialPerformance(d["rho0"][i], d["rho_inf"][i], d["rate"]) for i in range(n)]
    plant = strict_feedback_plant(f, g, m)
    law = ppc_law(d["k"], d["c"], d["mu"], rho)
    sat = saturation(d["ubar"], m=m)
    gen = sigma_generator(m, d["beta"], d["mu"], d["gamma"], d["uhat"])
    return closed_loop(plant, law, sat, gen, reference=yd), x0


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("m", [1, 2, 3])
def test_generic_plant_matches_independent_loop(n, m):
    gl, x0 = independent(n, m, 0.3)
    d = make_problem(n, m)[4]
    t = np.linspace(0.0, 3.0, 151)
    ref = gl.solve(np.append(x0, 0.0), t)
    assert ref.status == 0, "the independent loop should hold its funnels on this problem"
    loop, x0 = package_loop(n, m)
    resp = simulate(loop, t, x0, rtol=1e-9, atol=1e-11)
    assert resp.success
    assert loop.nstates == n * m + 1
    scale = 1.0 + np.abs(ref.y)
    assert np.max(np.abs(resp.x - ref.y) / scale) < 1e-5
    # the saturation was active and sigma moved, so the whole mechanism is exercised
    usat = resp.outputs[[resp.output_labels.index(f"usat[{j}]") for j in range(m)]]
    u = resp.outputs[[resp.output_labels.index(f"u[{j}]") for j in range(m)]]
    assert np.isclose(np.max(np.abs(usat)), d["ubar"])
    assert np.max(np.abs(u - usat)) > 1e-3
    assert np.ptp(resp.outputs[resp.output_labels.index("sigma")]) > 1e-3


def independent(n, m, ubar):
    f, g, yd, x0, d = make_problem(n, m, ubar)
    return GenericLoop(n, m, f, g, yd, d["rho0"], d["rho_inf"], d["rate"], d["k"], d["c"],
                       d["mu"], d["beta"], d["gamma"], d["uhat"], d["ubar"]), x0


@pytest.mark.parametrize(("m", "ubar"), [(1, 1.0), (2, 2.0)])
def test_exit_time_matches_independent_loop(m, ubar):
    """With c_3 too small for (c2) the third step leaves its funnel in both implementations."""
    n = 3
    gl, x0 = independent(n, m, ubar)
    t = np.linspace(0.0, 3.0, 151)
    ref = gl.solve(np.append(x0, 0.0), t)
    assert ref.status == 1
    t_exit = ref.t_events[0][0]
    loop, _ = package_loop(n, m, ubar)
    with pytest.warns(FunnelExitWarning, match=r"step i=3"):
        resp = simulate(loop, t, x0, rtol=1e-9, atol=1e-11)
    assert not resp.success
    assert resp.funnel_exit.step == 3
    assert resp.funnel_exit.time == pytest.approx(t_exit, abs=1e-6)
    assert resp.t[-1] == pytest.approx(t_exit, abs=1e-6)
    assert resp.t[-1] < 3.0
    assert np.all(np.isfinite(resp.outputs))
