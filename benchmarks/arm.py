"""A two-link arm in a vertical plane, written as a user would write it in a script.

Point masses m1, m2 at the ends of links l1, l2; joint angles q = x1, rates
qdot = x2. M(q) qddot + C(q, qdot) qdot + G(q) = tau, so in strict-feedback
form f_2 = -M^-1 (C qdot + G) and g_2 = M^-1. The functions read the module's
globals (M1, M2, L1, L2, GRAV), as a plant defined in a notebook does.
:func:`hand_fused_rhs` is the same closed loop (BM-PPC, torque limits
TAU_MAX) written out by hand, independent of the package.
"""

from __future__ import annotations

import numpy as np

M1, M2, L1, L2, GRAV = 0.5, 0.5, 0.5, 0.5, 9.81
TAU_MAX = 10.0                     # torque limits, N m: active in the first second
K1, K2, C1, C2, MU, BETA, GAMMA, UHAT = 1.0, 5.0, 1.0, 1.0, 4.1, 10.0, 0.02, 20.0
RHO = dict(rho0=(0.5, 10.0), rho_inf=(0.02, 3.0), rate=1.0)
X0 = np.array([0.1, 0.4, 0.0, 0.0])


def inertia(q):
    c2 = np.cos(q[1])
    m11 = (M1 + M2) * L1**2 + M2 * L2**2 + 2 * M2 * L1 * L2 * c2
    m12 = M2 * L2**2 + M2 * L1 * L2 * c2
    return np.array([[m11, m12], [m12, M2 * L2**2]])


def bias(q, qd):
    h = M2 * L1 * L2 * np.sin(q[1])
    cqd = np.array([-h * (2 * qd[0] * qd[1] + qd[1] ** 2), h * qd[0] ** 2])
    g1 = (M1 + M2) * GRAV * L1 * np.cos(q[0]) + M2 * GRAV * L2 * np.cos(q[0] + q[1])
    g2 = M2 * GRAV * L2 * np.cos(q[0] + q[1])
    return cqd + np.array([g1, g2])


def f1(t, x):
    return np.zeros(2)


def g1(t, x):
    return np.eye(2)


def f2(t, x):
    return -np.linalg.solve(inertia(x[0:2]), bias(x[0:2], x[2:4]))


def g2(t, x):
    return np.linalg.inv(inertia(x[0:2]))


def yd(t):
    return np.array([0.5 * np.sin(t), 0.5 * np.cos(t)])


def blocks():
    """The package's blocks for this arm (imported here so that the module stays a plain
    user script for the hand-fused baseline)."""
    import bmppc_control as bm

    plant = bm.strict_feedback_plant([f1, f2], [g1, g2], m=2)
    rho = [bm.ExponentialPerformance(RHO["rho0"][i], RHO["rho_inf"][i], RHO["rate"])
           for i in range(2)]
    law = bm.ppc_law(k=[K1, K2], c=[C1, C2], mu=MU, rho=rho, m=2)
    sigma = bm.sigma_generator(2, beta=BETA, mu=MU, gamma=GAMMA, uhat=UHAT)
    loop = bm.closed_loop(plant, law, bm.saturation(TAU_MAX, m=2), sigma, reference=yd)
    return loop, law, sigma


def _rho(t, i):
    r0, ri = RHO["rho0"][i], RHO["rho_inf"][i]
    return (r0 - ri) * np.exp(-RHO["rate"] * t) + ri


def hand_fused_rhs(t, z):
    """The closed loop written out by hand: (12)-(18), (2), (8)."""
    x1, x2, s = z[0:2], z[2:4], z[4]
    eta1, eta2 = C1 / MU, C2 / MU
    xi1 = np.clip((x1 - yd(t)) / (_rho(t, 0) + eta1 * s), -1 + 1e-15, 1 - 1e-15)
    a1 = -K1 * np.log((1 + xi1) / (1 - xi1))
    xi2 = np.clip((x2 - a1) / (_rho(t, 1) + eta2 * s), -1 + 1e-15, 1 - 1e-15)
    u = -K2 * np.log((1 + xi2) / (1 - xi2))
    us = np.clip(u, -TAU_MAX, TAU_MAX)
    minv = np.linalg.inv(inertia(x1))
    dx2 = minv @ (us - bias(x1, x2))
    ds = -BETA * s + MU * np.sum(np.abs(us - u)) + GAMMA * min(np.sum(np.abs(u)) - UHAT, 0.0)
    return np.concatenate([x2, dx2, [ds]])
