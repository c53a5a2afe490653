"""The warnings of bmppc_control (one module below every layer that warns)."""

from __future__ import annotations


class BMPPCWarning(UserWarning):
    """Base class of the warnings of bmppc_control."""


class FunnelExitWarning(BMPPCWarning):
    """A trajectory reached ``|xi_{i,j}|`` = 1; the run stopped there."""


class FunnelMarginWarning(BMPPCWarning):
    """Every funnel held, but the margin 1 - max ``|xi_{i,j}|`` came closer to the
    boundary than the solver's tolerances resolve: a run at tighter rtol and atol
    says whether the loop rides the boundary (as BM-PPC does in deep saturation)
    or crosses it."""


class SolverWarning(BMPPCWarning):
    """The ODE solver failed before the final time."""


class SampledReferenceWarning(BMPPCWarning):
    """A loop input (e.g. ``yd[j]``) is given as samples and interpolated linearly.

    PPC funnels end narrow (rho_inf = 0.01 in Section V), so the error of a
    first-order hold between samples can use up the margin: with yd sampled
    every 10 ms the Section V design leaves its funnel, although its nominal
    max ``|xi_{2,j}|`` is 0.9993. Give the reference as a function
    (``closed_loop(..., reference=yd)``) or sample it finely.
    """


class CacheWarning(SolverWarning):
    """The compile cache was not used as it stands: a damaged entry was removed and
    rebuilt, or the cache directory is not private to this user (the loop is then
    compiled in memory). The run itself is not affected."""
