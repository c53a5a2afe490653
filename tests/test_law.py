"""The law's recursion (12)-(18) by hand, and its grid evaluation against its instant one."""

import math

import numpy as np
import pytest

from bmppc_control import (
    ExponentialPerformance,
    ppc_law,
)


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
