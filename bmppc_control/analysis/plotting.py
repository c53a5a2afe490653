"""Figures in the layout of the paper's comparative figure: (a) and (b) side by side.

:func:`plot_comparison` draws one column per run; :func:`plot_response` is
its single-column case (the paper's Fig. (b) for BM-PPC).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from control import NonlinearIOSystem, TimeResponseData

from ..blocks.law import FunnelLaw, PPCLaw
from ..blocks.modification import SigmaGenerator
from ..blocks.performance import PerformanceFunction, steady_state_time
from .reports import constraint_report, theorem2_bounds, vector_signal


@dataclass
class _Column:
    """What one column of the figure shows, computed once per run."""

    title: str
    t: np.ndarray
    e: np.ndarray
    center: np.ndarray | None       # (n, m, N) funnel centers, None without a funnel law
    width: np.ndarray | None        # (n, m, N) funnel half widths
    xi: np.ndarray | None
    nominal: np.ndarray | None      # (m, N) nominal rho_1
    mod_full: list                  # [(label, series)] modification signals
    mod_steady: list                # [(label, series)] step-1 modification terms
    lower: float | None             # Theorem 2 lower bound on eta_1 sigma
    u: np.ndarray
    usat: np.ndarray
    t_ss: float
    exit_time: float | None


def _column(title, resp, law, mod, nominal_rho, band=1.02) -> _Column:
    t = np.asarray(resp.time, dtype=float)
    m = int(sum(1 for s in resp.output_labels if s.startswith("e[")))
    e = vector_signal(resp, "e", m)
    center = width = xi = None
    mod_full, mod_steady, lower = [], [], None
    if isinstance(law, FunnelLaw):
        rep = constraint_report(resp, law, mod if isinstance(mod, SigmaGenerator) else None, band)
        center, width, xi = rep.centers, rep.funnels, rep.xi
        if nominal_rho is None:
            nominal_rho = law.rho[0]
        if isinstance(law, PPCLaw):
            mod_steady = [(f"eta1[{j}]*sigma", rep.eta_sigma[j]) for j in range(m)]
            if isinstance(mod, SigmaGenerator):
                lower = float(np.min(theorem2_bounds(law, mod, params=resp.params).lower))
        elif np.any(center[0] != 0):
            mod_steady = [(f"sigma1[{j}]", center[0, j]) for j in range(m)]
    if mod is not None:
        mod_full = [(s, np.atleast_2d(resp.outputs)[list(resp.output_labels).index(s)])
                    for s in mod.output_labels if s in resp.output_labels]
    nominal = None
    t_ss = np.inf
    if nominal_rho is not None:
        nominal = np.array([np.broadcast_to(nominal_rho(tk), (m,)) for tk in t]).T
        t_ss = float(np.min(steady_state_time(nominal_rho, t, band)))
    ex = getattr(resp, "funnel_exit", None)
    return _Column(title, t, e, center, width, xi, nominal, mod_full, mod_steady, lower,
                   vector_signal(resp, "u", m), vector_signal(resp, "usat", m), t_ss,
                   None if ex is None else ex.time)


def _colors():
    import matplotlib.pyplot as plt

    return plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _funnel_panel(ax, t, err, center, width, nominal, label, window=None):
    colors = _colors()
    m = err.shape[0]
    for j in range(m):
        c = colors[j % len(colors)]
        ax.plot(t, err[j], color=c, label=f"{label}[{j}]")
        if width is not None:
            ax.plot(t, center[j] + width[j], color=c, lw=0.8, alpha=0.6)
            ax.plot(t, center[j] - width[j], color=c, lw=0.8, alpha=0.6)
        if nominal is not None:
            ax.plot(t, nominal[j], color=c, ls="--", lw=0.8, alpha=0.6)
            ax.plot(t, -nominal[j], color=c, ls="--", lw=0.8, alpha=0.6)
    if window is not None and np.any(t >= window):
        mask = t >= window
        edges = [np.abs(err[:, mask])]
        if width is not None:
            edges += [np.abs(center[:, mask] + width[:, mask]),
                      np.abs(center[:, mask] - width[:, mask])]
        if nominal is not None:
            edges.append(nominal[:, mask])
        lim = 1.15 * float(max(np.max(a) for a in edges))
        ax.set_xlim(window, t[-1])
        ax.set_ylim(-lim, lim)
    ax.legend(loc="upper right", fontsize="small", ncol=m)
    ax.grid(True, alpha=0.3)


def _draw_column(axes, col: _Column, n_rows_steps: int) -> None:
    colors = _colors()
    m = col.e.shape[0]
    ctr0 = None if col.center is None else col.center[0]
    wid0 = None if col.width is None else col.width[0]
    axes[0].set_title(col.title + ("" if col.exit_time is None
                                   else f" (funnel exit at t = {col.exit_time:.3g} s)"))
    _funnel_panel(axes[0], col.t, col.e, ctr0, wid0, col.nominal, "e")
    window = col.t_ss if np.isfinite(col.t_ss) else None
    _funnel_panel(axes[1], col.t, col.e, ctr0, wid0, col.nominal, "e", window=window)
    if window is None or not np.any(col.t >= window):
        axes[1].text(0.5, 0.5, "run ended before the steady-state phase",
                     transform=axes[1].transAxes, ha="center", va="center")
    for i in range(1, n_rows_steps + 1):
        ax = axes[1 + i]
        if col.xi is not None and i < col.xi.shape[0]:
            z = col.xi[i] * col.width[i] + col.center[i]
            _funnel_panel(ax, col.t, z, col.center[i], col.width[i], None, f"x{i + 1}-a{i}")
        else:
            ax.text(0.5, 0.5, "no intermediate funnels", transform=ax.transAxes,
                    ha="center", va="center")
            ax.grid(True, alpha=0.3)
    ax_mod, ax_ss, ax_u = axes[n_rows_steps + 2], axes[n_rows_steps + 3], axes[n_rows_steps + 4]
    for k, (label, series) in enumerate(col.mod_full):
        ax_mod.plot(col.t, series, color=colors[k % len(colors)], label=label)
    if col.mod_full:
        ax_mod.legend(loc="upper right", fontsize="small", ncol=2)
    else:
        ax_mod.text(0.5, 0.5, "no modification signal", transform=ax_mod.transAxes,
                    ha="center", va="center")
    ax_mod.grid(True, alpha=0.3)
    for k, (label, series) in enumerate(col.mod_steady):
        ax_ss.plot(col.t, series, color=colors[k % len(colors)], label=label)
    if col.lower is not None:
        ax_ss.axhline(col.lower, color="grey", ls=":", lw=1, label="Theorem 2 lower bound")
    if col.mod_steady and window is not None and np.any(col.t >= window):
        mask = col.t >= window
        vals = np.concatenate([s[mask] for _, s in col.mod_steady]
                              + ([np.array([col.lower])] if col.lower is not None else []))
        pad = 0.15 * max(float(np.ptp(vals)), 1e-4)
        ax_ss.set_xlim(window, col.t[-1])
        ax_ss.set_ylim(float(np.min(vals)) - pad, float(np.max(vals)) + pad)
    if col.mod_steady:
        ax_ss.legend(loc="upper right", fontsize="small", ncol=m + 1)
    ax_ss.grid(True, alpha=0.3)
    for j in range(m):
        c = colors[j % len(colors)]
        ax_u.plot(col.t, col.u[j], color=c, lw=0.8, alpha=0.6, label=f"u[{j}]")
        ax_u.plot(col.t, col.usat[j], color=c, label=f"usat[{j}]")
    ax_u.set_xlabel("time (s)")
    ax_u.legend(loc="upper right", fontsize="small", ncol=2 * m)
    ax_u.grid(True, alpha=0.3)


_ROW_LABELS = ["output errors", "steady state", "modification", "step-1 modification\n(steady)",
               "inputs"]


def plot_error_overlay(
    results: Mapping[str, TimeResponseData] | Sequence[TimeResponseData], *,
    nominal_rho: PerformanceFunction | None = None, zoom: tuple[float, float] = (0.0, 3.0),
    axes=None,
):
    """Every run's max_j ``|e_j(t)|`` on one log axis, and the transient on a linear zoom.

    The two panels put all controllers on the same scale (the side-by-side
    panels of :func:`plot_comparison` each keep their own): the log axis shows
    the steady-state bands against each other and the nominal funnel rho_1
    (dashed), the zoom over `zoom` who leaves the initial error fastest.

    Parameters
    ----------
    results : mapping of name to TimeResponseData, or a sequence
        Responses with outputs ``e[j]``.
    nominal_rho : PerformanceFunction, optional
        Drawn dashed when given.
    zoom : (float, float), optional
        Time window of the transient panel (default 0-3 s).
    axes : pair of matplotlib Axes, optional
        Where to draw (default a new figure with two).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    named = named_results(results)
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), layout="constrained")
    ax_log, ax_zoom = axes
    for name, resp in named.items():
        m = sum(1 for s in resp.output_labels if s.startswith("e["))
        if m == 0:
            raise ValueError(f"results[{name!r}] has no outputs e[j]")
        t = np.asarray(resp.time, dtype=float)
        emax = np.max(np.abs(vector_signal(resp, "e", m)), axis=0)
        ended = getattr(resp, "funnel_exit", None) is not None
        label = name + (f" (exit at {t[-1]:.3g} s)" if ended else "")
        line, = ax_log.semilogy(t, np.maximum(emax, 1e-12), lw=1.0, label=label)
        keep = (t >= zoom[0]) & (t <= zoom[1])
        ax_zoom.plot(t[keep], emax[keep], lw=1.2, color=line.get_color(), label=label)
    if nominal_rho is not None:
        t_all = np.concatenate([np.asarray(r.time, dtype=float) for r in named.values()])
        tt = np.linspace(float(t_all.min()), float(t_all.max()), 2000)
        rho = np.array([np.min(np.broadcast_to(nominal_rho(tk), (1,))) for tk in tt])
        ax_log.semilogy(tt, rho, "k--", lw=0.9, label="nominal rho_1")
        keep = (tt >= zoom[0]) & (tt <= zoom[1])
        ax_zoom.plot(tt[keep], rho[keep], "k--", lw=0.9, label="nominal rho_1")
    ax_log.set_title("max_j |e_j| (log)")
    ax_zoom.set_title(f"transient, {zoom[0]:g}-{zoom[1]:g} s")
    for ax in axes:
        ax.set_xlabel("time (s)")
        ax.grid(True, which="both", alpha=0.3)
    ax_log.legend(fontsize="small", ncol=2)
    return ax_log.figure


def plot_comparison(
    results: Mapping[str, TimeResponseData] | Sequence[TimeResponseData],
    scenarios: Mapping[str, object] | None = None, *,
    nominal_rho: PerformanceFunction | None = None, fig=None, title: str | None = None,
    overlay: bool = False,
):
    """Side-by-side panels of several runs, as in the paper's comparative figure.

    One column per run. Each panel is scaled to its own data, so that a
    steady-state band of about 0.005 (BM-PPC on the paper example) stays
    readable beside a baseline whose steady error is 0.3; compare the bands
    by their tick labels. Rows: output errors inside each
    controller's own constraint (solid, center +- width) and the nominal
    funnel +-rho_1 (dashed); the same in the steady-state phase; the
    intermediate errors x_i - alpha_{i-1} with their funnels; the
    modification signals; the step-1 modification term in the steady state
    (eta_1 sigma for BM-PPC, the center shift sigma_1 for a reference
    modification); u and usat. Runs that ended at a funnel exit are drawn
    up to the exit and say so in their title.

    Parameters
    ----------
    results : mapping of name to TimeResponseData, or a sequence
        Closed-loop responses with outputs ``x{i}[j]``, ``u[j]``, ``usat[j]``, ``e[j]``.
    scenarios : mapping of name to Scenario, optional
        The blocks of each run (``law`` and ``sigma`` attributes); without
        one, a column shows errors, nominal funnel and inputs only.
    nominal_rho : PerformanceFunction, optional
        Nominal rho_1 (default: the first funnel law's rho_1).
    fig : matplotlib.figure.Figure, optional
    title : str, optional
        Figure title.
    overlay : bool, optional
        Add, above the columns, :func:`plot_error_overlay`'s two panels: every
        run's ``|e|`` on one log axis and the transient zoomed (default False).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    named = named_results(results)
    scenarios = dict(scenarios or {})
    if nominal_rho is None:
        nominal_rho = first_funnel_rho(scenarios)
    cols = []
    for name, resp in named.items():
        cols.append(_column(name, resp, *controller_blocks(scenarios.get(name), name),
                            nominal_rho))
    steps = max([0] + [c.xi.shape[0] - 1 for c in cols if c.xi is not None])
    rows = 5 + steps
    if fig is None:
        fig = plt.figure(figsize=(5.5 * len(cols) + 1.5, 2.3 * rows + (3.6 if overlay else 0)),
                         layout="constrained")
    grid_fig = fig
    if overlay:
        top, grid_fig = fig.subfigures(2, 1, height_ratios=[3.6, 2.3 * rows])
        plot_error_overlay(named, nominal_rho=nominal_rho, axes=top.subplots(1, 2))
    axes = grid_fig.subplots(rows, len(cols), squeeze=False)
    # every panel keeps the range of its own data: a shared row range would let a
    # baseline's large steady error, or a run that ended before the steady state,
    # flatten BM-PPC's 0.005-wide band and its eta1*sigma trace
    for c, col in enumerate(cols):
        _draw_column(axes[:, c], col, steps)
    labels = _ROW_LABELS[:2] + [f"step {i + 1} errors" for i in range(1, steps + 1)] \
        + _ROW_LABELS[2:]
    for r, label in enumerate(labels):
        axes[r, 0].set_ylabel(label)
    if title:
        fig.suptitle(title)
    return fig


def plot_response(resp: TimeResponseData, law: NonlinearIOSystem,
                  sigma: NonlinearIOSystem | None = None, fig=None, title: str | None = None):
    """Plot one closed-loop response with its funnels, as in the paper's Fig. (b).

    The single-column case of :func:`plot_comparison`.

    Parameters
    ----------
    resp : TimeResponseData
        From :func:`~bmppc_control.simulate`.
    law : NonlinearIOSystem
        The loop's law (funnels are drawn for a FunnelLaw).
    sigma : NonlinearIOSystem, optional
        The loop's modification block (its Theorem 2 lower bound is drawn
        for a sigma-generator).
    fig : matplotlib.figure.Figure, optional
    title : str, optional
        Column title (default the response's system name).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if not isinstance(resp, TimeResponseData):
        raise TypeError(f"resp must be a control.TimeResponseData (from simulate), "
                        f"got {type(resp).__name__}")
    name = title or resp.sysname or "response"
    return plot_comparison({name: resp}, {name: (law, sigma)}, fig=fig)


def controller_blocks(entry, name: str) -> tuple[NonlinearIOSystem | None,
                                                 NonlinearIOSystem | None]:
    """``(law, modification block)`` of one `scenarios` entry of :func:`plot_comparison`
    and :func:`~bmppc_control.compare`.

    An entry is an object with ``law`` (and optionally ``sigma``) attributes,
    such as a :class:`~bmppc_control.Scenario`; a law block alone; or a
    ``(law, sigma)`` pair (sigma may be None).
    """
    if entry is None:
        return None, None
    if isinstance(entry, NonlinearIOSystem):
        return entry, None
    if isinstance(entry, tuple) and len(entry) == 2 and \
            all(b is None or isinstance(b, NonlinearIOSystem) for b in entry):
        return entry
    law = getattr(entry, "law", None)
    if isinstance(law, NonlinearIOSystem):
        sigma = getattr(entry, "sigma", None)
        return law, sigma if isinstance(sigma, NonlinearIOSystem) else None
    raise TypeError(
        f"scenarios[{name!r}] must be a Scenario (or any object with .law and .sigma), a law "
        f"block, or a (law, sigma) pair of python-control systems; got {type(entry).__name__}")


def first_funnel_rho(scenarios: dict):
    """rho_1 of the first funnel law among `scenarios` (the default nominal funnel), or None."""
    for name, entry in scenarios.items():
        law, _ = controller_blocks(entry, name)
        if isinstance(law, FunnelLaw):
            return law.rho[0]
    return None


def named_results(results) -> dict[str, TimeResponseData]:
    if isinstance(results, Mapping):
        named = dict(results)
    elif isinstance(results, Sequence) and not isinstance(results, (str, bytes)):
        named = {}
        for k, r in enumerate(results):
            key = getattr(r, "sysname", None) or f"run {k}"
            named[key if key not in named else f"{key} ({k})"] = r
    else:
        raise TypeError("results must be a mapping name -> TimeResponseData or a list of them")
    for name, r in named.items():
        if not isinstance(r, TimeResponseData):
            raise TypeError(f"results[{name!r}] must be a control.TimeResponseData, "
                            f"got {type(r).__name__}")
    if not named:
        raise ValueError("results is empty: pass at least one response")
    return named


def plot_monte_carlo(table, fig=None, title: str | None = None):
    """Bar chart of the fraction of runs holding every funnel, per group and design.

    Parameters
    ----------
    table : MonteCarloTable
        From :func:`bmppc_control.paper.studies.monte_carlo`.
    fig : matplotlib.figure.Figure, optional
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    rows = getattr(table, "rows", None)
    if not rows:
        raise TypeError("table must be a MonteCarloTable with rows (see studies.monte_carlo)")
    designs = list(dict.fromkeys(r["design"] for r in rows))
    groups = list(dict.fromkeys(r["group"] for r in rows))
    fig = fig or plt.figure(figsize=(7.5, 3.6))
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / len(designs)
    x = np.arange(len(groups))
    for d, design in enumerate(designs):
        vals = [next(r for r in rows if r["design"] == design and r["group"] == g)
                for g in groups]
        frac = [v["fraction"] for v in vals]
        bars = ax.bar(x + (d - (len(designs) - 1) / 2) * width, frac, width, label=design)
        for b, v in zip(bars, vals, strict=True):
            ax.annotate(f"{v['held']}/{v['runs']}", (b.get_x() + b.get_width() / 2,
                        b.get_height()), ha="center", va="bottom", fontsize="small")
    ax.set_xticks(x, groups)
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("fraction holding every funnel")
    ax.legend(loc="upper right", fontsize="small")
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title(title or "Monte Carlo robustness on Section V (20 s runs)")
    fig.tight_layout()
    return fig


__all__ = [
    "controller_blocks", "first_funnel_rho", "named_results", "plot_comparison",
    "plot_error_overlay", "plot_monte_carlo", "plot_response",
]
