"""Property-based tests (hypothesis): random plants of the paper's class, random (c1) designs.

Each example draws a BIBS strict-feedback plant (n, m in {1, 2}; a damped,
cubic-stiffened mass-spring chain with coupled positive-definite gains and a
bounded time-varying drift), a random reference, a saturation level, random
parameters satisfying (c1) and a random initial state inside the funnels. The
property: every run either holds its modified constraints to the end, checked
here from the states by hand, or reports an exit at the instant it happens;
never a NaN, never a silent pass, never a run that outlives its time budget.
"""


import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import bmppc_control as bm

BUDGET = 8.0    # s of integration wall time per run
T = np.linspace(0.0, 4.0, 401)


def gain_matrix(m, diag, off):
    """A positive-definite m x m gain: diag entries with a symmetric coupling below them."""
    G = np.diag(diag[:m])
    if m == 2:
        c = off * min(diag[0], diag[1])     # |off| < 1 keeps G positive definite
        G[0, 1] = G[1, 0] = c
    return G


@st.composite
def designs(draw):
    n = draw(st.integers(1, 2))
    m = draw(st.integers(1, 2))
    num = st.floats
    stiff = draw(num(0.5, 3.0))
    cubic = draw(num(0.0, 1.5))
    damp = draw(num(0.5, 2.0))
    drift = draw(num(0.0, 3.0))
    diag = [draw(num(0.5, 2.0)) for _ in range(2)]
    off = draw(num(-0.5, 0.5))
    amp = draw(num(0.0, 3.0))
    omega = draw(num(0.2, 2.0))
    ubar = draw(num(0.1, 10.0))   # low levels force exits
    k = draw(num(0.5, 3.0))
    c = [draw(num(0.2, 2.0)) for _ in range(n)]
    beta = draw(num(2.0, 20.0))
    mu = draw(num(1.0, 5.0))
    rho_inf = [draw(num(0.01, 0.2)) for _ in range(n)]
    frac = draw(num(0.0, 0.9))                  # gamma uhat as a fraction of its (c1) bound
    rate = draw(num(0.5, 2.0))
    x0 = [draw(num(-1.5, 1.5)) for _ in range(n * m)]
    return dict(n=n, m=m, stiff=stiff, cubic=cubic, damp=damp, drift=drift, diag=diag,
                off=off, amp=amp, omega=omega, ubar=ubar, k=k, c=c, beta=beta, mu=mu,
                rho_inf=rho_inf, frac=frac, rate=rate, x0=x0)


def build(d):
    n, m = d["n"], d["m"]
    G = gain_matrix(m, d["diag"], d["off"])

    def restoring(t, x1, xn):
        return (-d["damp"] * xn - d["stiff"] * x1 - d["cubic"] * x1**3
                + d["drift"] * np.sin(t + np.arange(m)))

    if n == 1:
        f = [lambda t, x: restoring(t, x[:m], x[:m])]
        g = [lambda t, x: G]
    else:
        f = [lambda t, x: np.zeros(m), lambda t, x: restoring(t, x[:m], x[m:2 * m])]
        g = [lambda t, x: np.eye(m), lambda t, x: G]
    plant = bm.strict_feedback_plant(f=f, g=g, m=m)

    def yd(t):
        return d["amp"] * np.sin(d["omega"] * t + np.arange(m))

    x0 = np.array(d["x0"])
    rho0 = bm.feasible_rho0(x0, yd(0.0), d["k"], np.array(d["rho_inf"])[:, None] * np.ones(m),
                            xi0=0.8)
    rho = [bm.ExponentialPerformance(rho0[i], d["rho_inf"][i], d["rate"]) for i in range(n)]
    law = bm.ppc_law(k=d["k"], c=d["c"], mu=d["mu"], rho=rho, m=m)
    uhat = 2.0 * m * d["ubar"]
    bound = d["mu"] * d["beta"] * min(r / c for r, c in zip(d["rho_inf"], d["c"], strict=True))
    gen = bm.sigma_generator(m, beta=d["beta"], mu=d["mu"], gamma=d["frac"] * bound / uhat,
                             uhat=uhat)
    loop = bm.closed_loop(plant, law, bm.saturation(d["ubar"], m=m), gen, reference=yd)
    return loop, law, yd, x0


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(designs())
def test_every_run_holds_or_reports_its_exit(d):
    loop, law, yd, x0 = build(d)
    n, m = d["n"], d["m"]
    resp = bm.simulate(loop, T, x0, on_exit="quiet", compiled=False, max_wall_time=BUDGET)
    # no run grinds on: each ends at T, at its exit, or stopped and saying why
    assert resp.status in ("finished", "exit", "stalled", "failed", "budget"), resp.status
    if resp.status == "budget":
        assert f"max_wall_time={BUDGET:g} s used up" in resp.message
    assert np.all(np.isfinite(resp.outputs)) and np.all(np.isfinite(resp.states))
    lab = resp.output_labels
    sigma = resp.outputs[lab.index("sigma")]
    x = resp.states[: n * m]
    e = x[:m] - np.array([yd(t) for t in resp.t]).T
    eta1 = np.array(d["c"][0]) / d["mu"]
    rho1 = law.rho[0]
    bound1 = np.array([np.broadcast_to(rho1(t), (m,)) for t in resp.t]).T + eta1 * sigma
    xi_all = np.array([np.max(np.abs(law.signals(t, np.concatenate([x[:, q], yd(t),
                                                                    [sigma[q]]])).xi))
                       for q, t in enumerate(resp.t)])
    event("holds" if resp.success else "exit" if resp.funnel_exit else "budget or solver stop")
    if resp.funnel_exit is None and resp.success:
        assert resp.t[-1] == T[-1]
        assert np.all(np.abs(e) < bound1)                        # step 1, by hand (PC)
        assert np.all(xi_all < 1.0)                                 # every step
    elif resp.funnel_exit is not None:
        ex = resp.funnel_exit
        assert not resp.success and "funnel exit" in resp.message
        assert resp.t[-1] == ex.time                                # reported where it happens
        assert abs(xi_all[-1] - 1.0) < 1e-3 or xi_all[-1] >= 1.0
        assert np.all(xi_all[:-1] < 1.0 + 1e-6)                     # not later than the exit
    else:                                                           # a budget or solver stop
        assert not resp.success and resp.message
