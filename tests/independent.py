"""Independent closed-loop right-hand sides, written out by hand for the tests.

Nothing here imports bmppc_control: these are the paper's equations
(1), (2), (8), (9), (10), (12)-(18) transcribed directly
with scalar loops, used to check the package's block diagram.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

EDGE = 1e-15


def _T(s: float) -> float:
    s = min(max(s, -1 + EDGE), 1 - EDGE)
    return math.log((1 + s) / (1 - s))


def paper_rhs(t, z, modified=True):
    """Section V closed loop; modified=False gives standard PPC (sigma = 0)."""
    x11, x12, x21, x22, s = z
    if not modified:
        s = 0.0
    yd = (math.sin(t), math.cos(t))
    rho = 2.0 * math.exp(-t) + 0.01
    u = []
    for j, (x1, x2) in enumerate(((x11, x21), (x12, x22))):
        xi1 = (x1 - yd[j]) / (rho + 0.8 / 4.1 * s)
        a1 = -_T(xi1)
        xi2 = (x2 - a1) / (rho + 1.0 / 4.1 * s)
        u.append(-_T(xi2))
    us = [max(-5.0, min(5.0, v)) for v in u]
    dx21 = -x21 - (2 * x11 - x12 + x11**3 + math.sin(t)) + us[0]
    dx22 = -x22 - (2 * x12 - x11 + x12**3 + math.cos(t)) + us[1]
    ds = (-10.0 * s + 4.1 * (abs(us[0] - u[0]) + abs(us[1] - u[1]))
          + 0.02 * min(abs(u[0]) + abs(u[1]) - 20.0, 0.0))
    return [x21, x22, dx21, dx22, ds if modified else 0.0]


def paper_signals(t, z):
    """(e, funnel_1, xi_1, xi_2, u) of the Section V loop at one instant, per channel."""
    x11, x12, x21, x22, s = z
    yd = (math.sin(t), math.cos(t))
    rho = 2.0 * math.exp(-t) + 0.01
    out = []
    for j, (x1, x2) in enumerate(((x11, x21), (x12, x22))):
        f1 = rho + 0.8 / 4.1 * s
        xi1 = (x1 - yd[j]) / f1
        f2 = rho + 1.0 / 4.1 * s
        xi2 = (x2 + _T(xi1)) / f2
        out.append((x1 - yd[j], f1, xi1, xi2, -_T(xi2)))
    return out


def solve_paper(t_eval, rtol=1e-10, atol=1e-12, modified=True):
    z0 = [-1.0, 1.6, 0.0, 0.0, 0.0]

    def exit_event(t, z):
        sig = paper_signals(t, z) if modified else paper_signals(t, [*z[:4], 0.0])
        return 1.0 - max(max(abs(a[2]), abs(a[3])) for a in sig)

    exit_event.terminal = True
    return solve_ivp(lambda t, z: paper_rhs(t, z, modified), (t_eval[0], t_eval[-1]), z0,
                     method="Radau", t_eval=t_eval, rtol=rtol, atol=atol, events=exit_event)


class GenericLoop:
    """BM-PPC on an n-step, m-channel strict-feedback plant, with scalar loops."""

    def __init__(self, n, m, f, g, yd, rho0, rho_inf, rate, k, c, mu, beta, gamma, uhat, ubar):
        self.__dict__.update(locals())

    def laws(self, t, z):
        n, m = self.n, self.m
        s = z[n * m]
        prev = list(self.yd(t))
        xis = []
        for i in range(n):
            alpha = []
            for j in range(m):
                rho = (self.rho0[i][j] - self.rho_inf[i][j]) * math.exp(-self.rate * t) \
                    + self.rho_inf[i][j]
                xi = (z[i * m + j] - prev[j]) / (rho + self.c[i][j] / self.mu * s)
                xis.append(xi)
                alpha.append(-self.k[i] * _T(xi))
            prev = alpha
        return prev, xis

    def rhs(self, t, z):
        n, m = self.n, self.m
        u, _ = self.laws(t, z)
        ubar = np.broadcast_to(self.ubar, (m,)).tolist()   # a level, or one per channel
        us = [max(-ub, min(ub, v)) for v, ub in zip(u, ubar, strict=True)]
        dz = []
        for i in range(n):
            xbar = np.array(z[: m * (i + 1)])
            fi = self.f[i](t, xbar)
            gi = self.g[i](t, xbar)
            drive = z[m * (i + 1): m * (i + 2)] if i < n - 1 else us
            for j in range(m):
                dz.append(fi[j] + sum(gi[j][lq] * drive[lq] for lq in range(m)))
        s = z[n * m]
        du = sum(abs(a - b) for a, b in zip(us, u, strict=True))
        ds = -self.beta * s + self.mu * du + self.gamma * min(sum(abs(v) for v in u) - self.uhat,
                                                              0.0)
        return dz + [ds]

    def solve(self, z0, t_eval, rtol=1e-10, atol=1e-12):
        def exit_event(t, z):
            return 1.0 - max(abs(v) for v in self.laws(t, z)[1])

        exit_event.terminal = True
        return solve_ivp(self.rhs, (t_eval[0], t_eval[-1]), list(z0), method="Radau",
                         t_eval=t_eval, rtol=rtol, atol=atol, events=exit_event)


def paper_loop(c=((0.8, 0.8), (1.0, 1.0)), k=(1.0, 1.0), mu=4.1, beta=10.0, gamma=0.02,
               uhat=20.0, ubar=5.0):
    """Section V as a :class:`GenericLoop`, its design values as arguments; ``c[i][j]`` is
    c_{i+1,j} written out in full (step i, channel j)."""
    def f2(t, x):
        x11, x12, x21, x22 = x
        return [-x21 - (2 * x11 - x12 + x11**3 + math.sin(t)),
                -x22 - (2 * x12 - x11 + x12**3 + math.cos(t))]

    def eye(t, x):
        return [[1.0, 0.0], [0.0, 1.0]]

    rho0, rho_inf = [[2.01, 2.01]] * 2, [[0.01, 0.01]] * 2
    return GenericLoop(2, 2, [lambda t, x: [0.0, 0.0], f2], [eye, eye],
                       lambda t: (math.sin(t), math.cos(t)), rho0, rho_inf, 1.0, list(k),
                       [list(row) for row in c], mu, beta, gamma, uhat, ubar)


def _paper_plant(t, x11, x12, x21, x22, us):
    return [x21, x22, -x21 - (2 * x11 - x12 + x11**3 + math.sin(t)) + us[0],
            -x22 - (2 * x12 - x11 + x12**3 + math.cos(t)) + us[1]]


def refmod_xi(t, z):
    """[xi_1,0, xi_2,0, xi_1,1, xi_2,1] of the reconstructed reference modification."""
    x11, x12, x21, x22, s10, s11, s20, s21 = z
    yd = (math.sin(t), math.cos(t))
    rho = 2.0 * math.exp(-t) + 0.01
    out = []
    for j, (x1, x2, s1, s2) in enumerate(((x11, x21, s10, s20), (x12, x22, s11, s21))):
        xi1 = (x1 - yd[j] - s1) / rho
        out += [xi1, (x2 + _T(xi1) - s2) / rho]
    return out


def refmod_rhs(t, z):
    """Reconstructed reference modification on Section V, state [x11 x12 x21 x22 s1 s1' s2 s2']."""
    x11, x12, x21, x22, s10, s11, s20, s21 = z
    xi = refmod_xi(t, z)
    u = [-_T(xi[1]), -_T(xi[3])]
    us = [max(-5.0, min(5.0, v)) for v in u]
    return _paper_plant(t, x11, x12, x21, x22, us) + [
        -10 * s10 + s20, -10 * s11 + s21, -10 * s20 + us[0] - u[0], -10 * s21 + us[1] - u[1]]


def linear_rhs(K, N):
    """Section V with u = -K x + N yd (static state feedback), saturated at 5."""
    def rhs(t, x):
        yd = np.array([math.sin(t), math.cos(t)])
        u = -K @ np.asarray(x) + N @ yd
        us = np.clip(u, -5.0, 5.0)
        return _paper_plant(t, *x, us)
    return rhs


def _filter(yd, w, tau):
    """One hand-written differentiator s / (tau s + 1) per channel: (output, w')."""
    d = [(yd[j] - w[j]) / tau for j in range(2)]
    return d, d


def lqr2dof_rhs(K, tau, Ki=None, tt=None):
    """Section V with the two-degree-of-freedom LQR (LQI when Ki is given), written out:
    yd' and yd'' from two chained filters s / (tau s + 1) started at rest on yd(0);
    x_r = [yd, yd'], u_r = yd'' + yd' + [2 yd0 - yd1, 2 yd1 - yd0] (the linearization at 0
    inverted by hand), u = u_r - K (x - x_r) (- Ki z), usat = clip(u, 5);
    z' = (x1 - yd) + Ki^-1 (u - usat) / tt. State [x (4), w1 (2), w2 (2), (z (2))]."""
    def rhs(t, s):
        x, w1, w2 = np.asarray(s[:4]), s[4:6], s[6:8]
        yd = [math.sin(t), math.cos(t)]
        d1, dw1 = _filter(yd, w1, tau)
        d2, dw2 = _filter(d1, w2, tau)
        xr = np.array([yd[0], yd[1], d1[0], d1[1]])
        ur = np.array([d2[0] + d1[0] + 2 * yd[0] - yd[1], d2[1] + d1[1] + 2 * yd[1] - yd[0]])
        u = ur - K @ (x - xr)
        if Ki is not None:
            u = u - Ki @ np.asarray(s[8:10])
        us = np.clip(u, -5.0, 5.0)
        out = _paper_plant(t, *x, list(us)) + list(dw1) + list(dw2)
        if Ki is not None:
            out += list(x[:2] - yd + np.linalg.solve(Ki, u - us) / tt)
        return out
    return rhs


def pid_error_rhs(kp, ki, kd, tt, tau):
    """Section V with per-channel PID, derivative on the error kd (yd' - x2) with yd' from
    a hand-written s / (tau s + 1) at rest on yd(0), back-calculation; state [x, w, z]."""
    def rhs(t, s):
        x11, x12, x21, x22, w0, w1, z0, z1 = s
        yd = (math.sin(t), math.cos(t))
        d, dw = _filter(yd, (w0, w1), tau)
        e = (yd[0] - x11, yd[1] - x12)
        u = (kp * e[0] + z0 + kd * (d[0] - x21), kp * e[1] + z1 + kd * (d[1] - x22))
        us = [max(-5.0, min(5.0, v)) for v in u]
        return _paper_plant(t, x11, x12, x21, x22, us) + list(dw) + [
            ki * e[0] + (us[0] - u[0]) / tt, ki * e[1] + (us[1] - u[1]) / tt]
    return rhs


def pid_rhs(kp, ki, kd, tt):
    """Section V with per-channel PID (derivative on x2) and back-calculation; state [x, z]."""
    def rhs(t, z):
        x11, x12, x21, x22, z0, z1 = z
        yd = (math.sin(t), math.cos(t))
        e = (yd[0] - x11, yd[1] - x12)
        u = (kp * e[0] + z0 - kd * x21, kp * e[1] + z1 - kd * x22)
        us = [max(-5.0, min(5.0, v)) for v in u]
        return _paper_plant(t, x11, x12, x21, x22, us) + [
            ki * e[0] + (us[0] - u[0]) / tt, ki * e[1] + (us[1] - u[1]) / tt]
    return rhs
