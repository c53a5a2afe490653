"""Plants from the literature and a generic chain, for :func:`~bmppc_control.ppc_design`.

Each factory returns a :class:`~bmppc_control.StrictFeedbackPlant` (1) with its source;
the tests, notebook 06 and ``benchmarks/`` use these, so that one plant has one
definition.

- :func:`flexible_joint`: Spong (1987), n = 4, m = 1 (issue 27's plant);
- :func:`motor_arm`: Dawson, Carroll & Schneider (1994), n = 3, m = 1;
- :func:`two_link_arm`: Slotine & Li (1991), n = 2, m = 2, coupled g_2 = M(q)^-1;
- :func:`mass_spring_damper`: n = 2, m = 1;
- :func:`lag_chain`: an integrator then n - 1 fast lags, m channels, coupled g_i.
"""

from __future__ import annotations

import numpy as np

from ..blocks.plants import StrictFeedbackPlant, strict_feedback_plant


def flexible_joint() -> StrictFeedbackPlant:
    """Spong (1987) single-link flexible-joint arm, as issue 27 gives it: x1' = x2,
    x2' = -5 sin x1 - 40 (x1 - x3), x3' = x4, x4' = 40 (x1 - x3) + sat(u)."""
    f = [lambda t, x: np.zeros(1), lambda t, x: np.array([-5.0 * np.sin(x[0]) - 40.0 * x[0]]),
         lambda t, x: np.zeros(1), lambda t, x: np.array([40.0 * (x[0] - x[2])])]
    g = [lambda t, x: np.eye(1), lambda t, x: 40.0 * np.eye(1), lambda t, x: np.eye(1),
         lambda t, x: np.eye(1)]
    return strict_feedback_plant(f, g, 1)


def motor_arm() -> StrictFeedbackPlant:
    """Single-link arm driven by a brushed DC motor (Dawson, Carroll & Schneider 1994,
    n = 3): q' = w, M w' = -N sin q - B w + I, L I' = -K_B w - R I + u."""
    J, m0, L0, M0, R0, B0, Kt = 1.625e-3, 0.506, 0.305, 0.434, 0.023, 16.25e-3, 0.9
    Lm, Rm, KB, gr = 25e-3, 5.0, 0.9, 9.81
    M = J / Kt + m0 * L0 ** 2 / (3 * Kt) + M0 * L0 ** 2 / Kt + 2 * M0 * R0 ** 2 / (5 * Kt)
    N = m0 * L0 * gr / (2 * Kt) + M0 * L0 * gr / Kt
    B = B0 / Kt
    return strict_feedback_plant(
        [lambda t, x: np.zeros(1), lambda t, x: np.array([(-N * np.sin(x[0]) - B * x[1]) / M]),
         lambda t, x: np.array([(-KB * x[1] - Rm * x[2]) / Lm])],
        [lambda t, x: np.eye(1), lambda t, x: np.eye(1) / M, lambda t, x: np.eye(1) / Lm], 1)


def two_link_arm() -> StrictFeedbackPlant:
    """Slotine & Li (1991, Sec. 9.1) two-link planar arm, m = 2, viscous friction 1.0:
    q'' = M(q2)^-1 (sat(u) - C(q, q') q' - q'); g_2 = M(q2)^-1 couples the channels."""
    a1, a2, a3, a4 = 3.34, 0.97, 1.04, 0.6

    def Minv(q2):
        M11 = a1 + 2 * a3 * np.cos(q2) + 2 * a4 * np.sin(q2)
        M12 = a2 + a3 * np.cos(q2) + a4 * np.sin(q2)
        return np.linalg.inv(np.array([[M11, M12], [M12, a2]]))

    def f2(t, x):
        q, dq = x[:2], x[2:4]
        h = a3 * np.sin(q[1]) - a4 * np.cos(q[1])
        C = np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])
        return -Minv(q[1]) @ (C @ dq + dq)

    return strict_feedback_plant([lambda t, x: np.zeros(2), f2],
                                 [lambda t, x: np.eye(2), lambda t, x: Minv(x[1])], 2)


def mass_spring_damper() -> StrictFeedbackPlant:
    """A mass-spring-damper, x1' = x2, x2' = -x1 - x2 + sat(u) (BIBS, Assumption 1)."""
    return strict_feedback_plant(
        [lambda t, x: np.zeros(1), lambda t, x: np.array([-x[0] - x[1]])],
        [lambda t, x: np.eye(1), lambda t, x: np.eye(1)], 1)


def lag_chain(n: int, m: int = 1, rate: float = 20.0) -> StrictFeedbackPlant:
    """A generic coupled chain whose stages are fast enough to track: x_1' = g_1 x_2
    (an integrator), then n - 1 first-order lags x_i' = rate (-x_i + g~_i x_{i+1}) +
    0.2 sin(x_1 + ... + x_i), rate 20 rad/s against a reference at 1 rad/s; the input
    gains are identity plus 0.27 tanh couplings, seeded by (n, m). The growth table of
    ``benchmarks/run.py`` and the tests use it with y_d = 0.5 sin(t + j)."""
    rng = np.random.default_rng(10 * n + m)
    W = [rng.uniform(-1, 1, (m, m)) for _ in range(n)]

    def f(i):
        if i == 0:
            return lambda t, xb: np.zeros(m)
        return lambda t, xb: -rate * xb[-m:] + 0.2 * np.sin(np.sum(xb)) * np.ones(m)

    def g(Wi, s):  # closes over one array (numba compiles it), not the list W
        def gi(t, xb):
            cpl = np.tanh(Wi * (1.0 + xb[:m].sum()))
            return s * (np.eye(m) + 0.27 * (cpl - np.diag(np.diag(cpl))))
        return gi

    return strict_feedback_plant([f(i) for i in range(n)],
                                 [g(W[i], 1.5 if i == 0 else rate) for i in range(n)], m)


__all__ = ["flexible_joint", "lag_chain", "mass_spring_damper", "motor_arm", "two_link_arm"]
