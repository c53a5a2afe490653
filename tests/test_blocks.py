"""Each block and helper against hand-written formulas of the paper."""

import math

import numpy as np
import pytest

from bmppc_control import (
    ExponentialPerformance,
    feasible_rho0,
    get_mapping,
    ppc_law,
    saturation,
    sigma_generator,
    strict_feedback_plant,
)
from bmppc_control.mappings import DEFAULT_EDGE


@pytest.mark.parametrize("s", [-0.99, -0.5, 0.0, 0.3, 0.9, 0.999999])
def test_mappings_match_closed_forms(s):
    log, tan = get_mapping("log"), get_mapping("tan")
    assert float(log(s)) == pytest.approx(math.log((1 + s) / (1 - s)), rel=1e-12, abs=1e-15)
    assert float(tan(s)) == pytest.approx(math.tan(math.pi * s / 2), rel=1e-9, abs=1e-15)
    h = 1e-4 * (1 - abs(s))
    for T in (log, tan):
        num = (float(T(s + h)) - float(T(s - h))) / (2 * h)
        assert float(T.derivative(np.float64(s))) == pytest.approx(num, rel=1e-5)


@pytest.mark.parametrize("name", ["log", "tan"])
def test_guarded_mapping_is_finite_odd_increasing_and_continuous(name):
    T = get_mapping(name)
    s = np.concatenate([np.linspace(-3, 3, 2001), [-1.0, 1.0, 1 - DEFAULT_EDGE, 1e300]])
    v = T(s)
    assert np.all(np.isfinite(v))
    order = np.argsort(s)
    assert np.all(np.diff(v[order]) >= 0)
    np.testing.assert_allclose(T(-s), -v)
    edge = 1 - DEFAULT_EDGE
    inner = float(T.value(np.float64(edge)))
    assert float(T(edge)) == inner
    assert float(T(edge + 1e-13)) == pytest.approx(inner, rel=1e-3)
    assert float(T.guarded_derivative(2.0)) == pytest.approx(float(T.derivative(np.float64(edge))))


def test_exponential_performance_values_and_t_star():
    rho = ExponentialPerformance([2.01, 3.0], 0.01, [1.0, 2.0])
    np.testing.assert_allclose(rho(0.5), [2 * math.exp(-0.5) + 0.01, 2.99 * math.exp(-1) + 0.01])
    np.testing.assert_allclose(rho.derivative(0.0), [-2.0, -5.98])
    ts = rho.t_star()
    np.testing.assert_allclose(ts, [math.log(2 / 2e-4), math.log(2.99 / 2e-4) / 2])
    np.testing.assert_allclose(rho(ts), 1.02 * 0.01)
    assert "rho0=[2.01, 3.0]" in repr(rho)


def test_saturation_block():
    sat = saturation([1.0, 2.0, 3.0])
    assert sat.input_labels == ["u[0]", "u[1]", "u[2]"]
    assert sat.output_labels == ["usat[0]", "usat[1]", "usat[2]"]
    assert sat.output(0.0, [], [5.0, -5.0, 0.5]).tolist() == [1.0, -2.0, 0.5]
    assert sat.params == {"sat.ubar": pytest.approx(np.array([1.0, 2.0, 3.0]))}


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_sigma_generator_rate_by_hand(norm):
    gen = sigma_generator(3, beta=2.0, mu=3.0, gamma=0.5, uhat=10.0, norm=norm, name="s")
    assert gen.state_labels == ["sigma"] and gen.output_labels == ["sigma"]
    assert set(gen.params) == {"s.beta", "s.mu", "s.gamma", "s.uhat"}
    rng = np.random.default_rng(1)
    for _ in range(20):
        sigma = rng.normal()
        u = rng.normal(scale=4, size=3)
        usat = np.clip(u, -2, 2)
        p = 1 if norm == "l1" else 2
        du = sum(abs(a - b) ** p for a, b in zip(usat, u, strict=True)) ** (1 / p)
        un = sum(abs(a) ** p for a in u) ** (1 / p)
        want = -2 * sigma + 3 * du + 0.5 * (un - 10 if un < 10 else 0.0)
        got = gen.dynamics(0.0, [sigma], np.concatenate([u, usat]))[0]
        assert got == pytest.approx(want, rel=1e-12, abs=1e-12)
        assert gen.output(0.0, [sigma], np.concatenate([u, usat]))[0] == sigma


def test_plant_dynamics_with_coupled_state_dependent_g():
    m = 2
    f = [lambda t, x: np.array([x[0] * x[1], t]), lambda t, x: np.array([-x[2], np.sin(x[3])]),
         lambda t, x: np.array([x[5] ** 2, x[0] - x[4]])]
    g = [lambda t, x: np.array([[1.0, x[0]], [x[1], 2.0]]),
         lambda t, x: np.array([[np.cos(t), 1.0], [x[2], 3.0]]),
         lambda t, x: np.array([[2.0, x[5]], [0.5, 1.0 + x[4] ** 2]])]
    plant = strict_feedback_plant(f, g, m)
    assert plant.state_labels == ["x1[0]", "x1[1]", "x2[0]", "x2[1]", "x3[0]", "x3[1]"]
    assert plant.input_labels == ["usat[0]", "usat[1]"]
    x = np.array([0.3, -0.7, 1.1, 0.4, -0.2, 0.9])
    u = np.array([0.5, -1.5])
    t = 0.8
    x11, x12, x21, x22, x31, x32 = x
    want = [
        x11 * x12 + 1.0 * x21 + x11 * x22, t + x12 * x21 + 2.0 * x22,
        -x21 + np.cos(t) * x31 + 1.0 * x32, np.sin(x22) + x21 * x31 + 3.0 * x32,
        x32**2 + 2.0 * u[0] + x32 * u[1], x11 - x31 + 0.5 * u[0] + (1 + x31**2) * u[1],
    ]
    np.testing.assert_allclose(plant.dynamics(t, x, u), want, rtol=1e-14)
    np.testing.assert_allclose(plant.output(t, x, u), x)


def test_ppc_law_by_hand_three_steps():
    rho = [ExponentialPerformance(3.0, 0.1, 1.0), ExponentialPerformance([4.0, 5.0], 0.2, 2.0),
           ExponentialPerformance(6.0, [0.3, 0.4], 0.5)]
    k, c, mu = [1.0, 2.0, 0.5], np.array([[0.5, 0.6], [0.7, 0.8], [0.9, 1.0]]), 2.5
    law = ppc_law(k, c, mu, rho, mapping="tan", name="L")
    assert (law.n, law.m) == (3, 2)
    assert set(law.params) == {"L.k", "L.c", "L.mu"}
    t, sigma = 0.4, 0.3
    x = np.array([[0.2, -0.1], [0.5, 0.3], [-0.4, 0.6]])
    yd = np.array([0.1, 0.05])
    alpha = yd
    for i in range(3):
        r = [rho[i](t)[j] if np.ndim(rho[i](t)) else float(rho[i](t)) for j in range(2)]
        xi = [(x[i, j] - alpha[j]) / (r[j] + c[i, j] / mu * sigma) for j in range(2)]
        alpha = np.array([-k[i] * math.tan(math.pi * v / 2) for v in xi])
    u_in = np.concatenate([x.ravel(), yd, [sigma]])
    np.testing.assert_allclose(law.output(t, [], u_in), alpha, rtol=1e-12)
    sig = law.signals(t, u_in)
    np.testing.assert_allclose(sig.alpha[-1], alpha, rtol=1e-12)


def test_feasible_rho0_by_hand():
    x0, yd0 = [-1.0, 1.6, 0.0, 0.0], [0.0, 1.0]
    rho0 = feasible_rho0(x0, yd0, k=1.0, rho_inf=0.01, xi0=0.5)
    # step 1: |x1 - yd| / 0.5
    np.testing.assert_allclose(rho0[0], [2.0, 1.2])
    # step 2: alpha1 = -ln((1 + xi1)/(1 - xi1)) with xi1 = d1 / rho0_1 = (-0.5, 0.5)
    a1 = -math.log(0.5 / 1.5), -math.log(1.5 / 0.5)
    np.testing.assert_allclose(rho0[1], [abs(0 - a1[0]) / 0.5, abs(0 - a1[1]) / 0.5])
    # a state on the reference gets the floor 1.01 rho_inf
    np.testing.assert_allclose(feasible_rho0([0.0], [0.0], 1.0, 0.2), [[0.202]])


class _Callable:
    """A performance function that is not an ExponentialPerformance (called per instant)."""

    rho_inf = np.array([0.2, 0.3])

    def __call__(self, t):
        return np.array([0.2 + 1.0 / (1.0 + t), 0.3 + 2.0 / (1.0 + t * t)])


@pytest.mark.parametrize("kind", ["bmppc", "standard", "refmod"])
def test_grid_evaluation_is_the_instant_evaluation_at_every_instant(kind):
    from bmppc_control import refmod_ppc_law, standard_ppc_law

    rho = [ExponentialPerformance([3.0, 2.5], 0.1, 1.0), _Callable()]
    if kind == "bmppc":
        law = ppc_law([1.0, 2.0], [[0.5, 0.6], [0.7, 0.8]], 2.5, rho, name="L")
    else:
        law = (standard_ppc_law if kind == "standard" else refmod_ppc_law)([1.0, 2.0], rho,
                                                                          name="L")
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 4.0, 9)
    U = rng.uniform(-0.4, 0.4, (law.ninputs, t.size))
    grid = law.prepare_grid()(t, U)
    assert grid.xi.shape == grid.alpha.shape == grid.funnel.shape == (2, 2, t.size)
    for kk, tk in enumerate(t):
        one = law.signals(tk, U[:, kk])
        for name in ("xi", "alpha", "funnel"):
            np.testing.assert_allclose(getattr(grid, name)[..., kk], getattr(one, name),
                                       rtol=1e-14, atol=1e-15)
        if one.center is None:
            assert grid.center is None
        else:
            np.testing.assert_allclose(grid.center[..., kk], one.center, rtol=0, atol=0)
