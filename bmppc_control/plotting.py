"""Figures in the layout of the paper's Fig. (b)."""

from __future__ import annotations

import numpy as np
from control import TimeResponseData

from .analysis import constraint_report, theorem2_bounds, vector_signal
from .law import FunnelLaw
from .modification import SigmaGenerator


def plot_response(resp: TimeResponseData, law: FunnelLaw, sigma: SigmaGenerator | None = None,
                  fig=None, title: str | None = None):
    """Plot a closed-loop response with its funnels, as in the paper's Fig. (b).

    Panels: output errors e_j inside their modified funnels
    +-(rho_{1,j} + eta_{1,j} sigma) with the nominal +-rho_{1,j} dashed; the
    same in the steady-state phase; the intermediate errors
    x_{i,j} - alpha_{i-1,j} with their funnels (i >= 2); sigma and
    eta_{1,j} sigma; u and usat.

    Parameters
    ----------
    resp : TimeResponseData
        From :func:`~bmppc_control.simulate`.
    law : FunnelLaw
        The loop's law.
    sigma : SigmaGenerator, optional
        The loop's generator (its Theorem 2 lower bound is drawn).
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (a new one by default).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    rep = constraint_report(resp, law, sigma)
    t, m, n = rep.time, law.m, law.n
    has_sigma = "sigma" in resp.output_labels
    rows = 3 + (n - 1) + (2 if has_sigma else 0)
    if fig is None:
        fig = plt.figure(figsize=(11, 2.4 * rows), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=False, squeeze=False)[:, 0]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    rho1 = np.array([np.broadcast_to(law.rho[0](tk), (m,)) for tk in t]).T

    def funnel_panel(ax, err, bound, nominal, label, window=None, center=None):
        center = np.zeros_like(bound) if center is None else center
        for j in range(m):
            c = colors[j % len(colors)]
            ax.plot(t, err[j], color=c, label=f"{label}[{j}]")
            ax.plot(t, center[j] + bound[j], color=c, ls="-", lw=0.8, alpha=0.6)
            ax.plot(t, center[j] - bound[j], color=c, ls="-", lw=0.8, alpha=0.6)
            if nominal is not None:
                ax.plot(t, nominal[j], color=c, ls="--", lw=0.8, alpha=0.6)
                ax.plot(t, -nominal[j], color=c, ls="--", lw=0.8, alpha=0.6)
        if window is not None:
            mask = t >= window
            if np.any(mask):
                ax.set_xlim(window, t[-1])
                lim = 1.15 * float(np.max(np.abs(np.concatenate(
                    [center[:, mask] + bound[:, mask], center[:, mask] - bound[:, mask],
                     nominal[:, mask] if nominal is not None else bound[:, mask]], axis=1))))
                ax.set_ylim(-lim, lim)
        ax.legend(loc="upper right", fontsize="small", ncol=m)
        ax.grid(True, alpha=0.3)

    funnel_panel(axes[0], rep.e, rep.funnel, rho1, "e", center=rep.centers[0])
    axes[0].set_ylabel("output errors")
    axes[0].set_title(title or "output errors in modified funnels "
                      "(solid: rho1 + eta1*sigma, dashed: nominal rho1)")
    t_ss = float(np.min(rep.t_star))
    funnel_panel(axes[1], rep.e, rep.funnel, rho1, "e", center=rep.centers[0],
                 window=t_ss if np.isfinite(t_ss) else None)
    axes[1].set_ylabel("steady state")
    for i in range(1, n):
        z = rep.xi[i] * rep.funnels[i] + rep.centers[i]
        funnel_panel(axes[1 + i], z, rep.funnels[i], None, f"x{i + 1}-a{i}", center=rep.centers[i])
        axes[1 + i].set_ylabel(f"step {i + 1} errors")
    if has_sigma:
        ax, ax_ss = axes[n + 1], axes[n + 2]
        s = np.atleast_2d(resp.outputs)[list(resp.output_labels).index("sigma")]
        ax.plot(t, s, color="k", label="sigma")
        ax.set_ylabel("sigma")
        ax.legend(loc="upper right", fontsize="small")
        ax.grid(True, alpha=0.3)
        for j in range(m):
            ax_ss.plot(t, rep.eta_sigma[j], color=colors[j % len(colors)],
                       label=f"eta1[{j}]*sigma")
        if sigma is not None and rep.theorem2_held is not None:
            low = theorem2_bounds(law, sigma, params=resp.params).lower
            ax_ss.axhline(float(np.min(low)), color="grey", ls=":", lw=1,
                          label="Theorem 2 lower bound")
        if np.isfinite(t_ss) and np.any(t >= t_ss):
            mask = t >= t_ss
            lo = min(float(np.min(rep.eta_sigma[:, mask])), float(np.min(low))
                     if sigma is not None and rep.theorem2_held is not None else np.inf)
            hi = float(np.max(rep.eta_sigma[:, mask]))
            pad = 0.15 * max(hi - lo, 1e-12)
            ax_ss.set_xlim(t_ss, t[-1])
            ax_ss.set_ylim(lo - pad, max(hi + pad, 0.0))
        ax_ss.set_ylabel("eta1*sigma (steady)")
        ax_ss.legend(loc="upper right", fontsize="small", ncol=m + 1)
        ax_ss.grid(True, alpha=0.3)
    ax = axes[rows - 1]
    u, usat = vector_signal(resp, "u", m), vector_signal(resp, "usat", m)
    for j in range(m):
        c = colors[j % len(colors)]
        ax.plot(t, u[j], color=c, lw=0.8, alpha=0.6, label=f"u[{j}]")
        ax.plot(t, usat[j], color=c, label=f"usat[{j}]")
    lim = max(1.2 * float(np.max(np.abs(usat))), 1e-9)
    ax.set_ylim(-2 * lim, 2 * lim)
    ax.set_ylabel("inputs")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize="small", ncol=2 * m)
    ax.grid(True, alpha=0.3)
    return fig
