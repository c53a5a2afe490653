"""The small loop the compile-cache and background-build tests run in fresh
interpreters, as the source of a user's module: one channel, one step, the cheapest
thing to compile. Its g reads a module global `gain`, filled in by ``LOOP.format``;
``loop(g2)`` builds it with another g."""

LOOP = """
import numpy as np
import bmppc_control as bm

gain = {gain}

def f(t, x):
    return -x[:1] + 0.1 * np.sin(t) * np.ones(1)

def g(t, x):
    return gain * np.eye(1)

def yd(t):
    return np.array([0.5 * np.sin(t)])

def loop(g2=g):                 # another g_1: the background-build tests' failing loop
    rho = bm.ExponentialPerformance(1.0, 0.05, 1.0)
    return bm.closed_loop(bm.strict_feedback_plant([f], [g2], 1),
                          bm.ppc_law(1.0, 0.5, 2.0, [rho], m=1),
                          bm.saturation(2.0, m=1), bm.sigma_generator(1, 5.0, 2.0, 0.0, 1.0),
                          reference=yd)
"""
