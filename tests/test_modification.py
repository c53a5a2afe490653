"""The sigma-generator's rate (8)-(10) written out by hand."""


import numpy as np
import pytest

from bmppc_control import (
    sigma_generator,
)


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
