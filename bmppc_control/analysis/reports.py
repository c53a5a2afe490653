"""Reports after a run: funnel checks (PC), Theorem 2's bounds, steady-state figures."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from control import NonlinearIOSystem, TimeResponseData

from .._display import text_html
from ..blocks.law import (
    FunnelExit,
    FunnelLaw,
    PPCLaw,
    exit_at,
    signals_at,
    step_margins,
)
from ..blocks.modification import SigmaGenerator, input_norm, saturation_deficiency
from ..blocks.performance import rho_grid, steady_state_time
from ..simulation.status import CHECK_STATUSES, Status


@dataclass
class Theorem2Bounds:
    """Theorem 2's bounds on eta_{1,j} sigma(t).

    Attributes
    ----------
    lower : ndarray, shape (m,)
        -c_{1,j} gamma uhat / (mu beta), exact and time-invariant.
    upper : ndarray, shape (m, N) or None
        (c_{1,j}/beta) sup_{tau<=t} ||Delta u(tau)||, along a response.
    time : ndarray or None
        Time points of `upper`.
    """

    lower: np.ndarray
    upper: np.ndarray | None = None
    time: np.ndarray | None = None


def _signal(resp: TimeResponseData, name: str) -> np.ndarray:
    labels = list(resp.output_labels)
    if name not in labels:
        raise ValueError(f"the response has no output {name!r}; outputs are {labels}")
    return np.atleast_2d(resp.outputs)[labels.index(name)]


def vector_signal(resp: TimeResponseData, base: str, m: int) -> np.ndarray:
    """Stack the outputs ``base[0] .. base[m-1]`` of a response.

    Parameters
    ----------
    resp : TimeResponseData
    base : str
        Signal base name, e.g. ``"u"`` or ``"e"``.
    m : int
        Number of channels.

    Returns
    -------
    ndarray, shape (m, N)
    """
    return np.array([_signal(resp, f"{base}[{j}]") for j in range(m)])


def output_band(resp: TimeResponseData, m: int, window: tuple[float, float]) -> float | None:
    """max_j max ``|e_j(t)|`` over the response's times t in `window` = (t0, t1).

    Returns None when no time of the response lies in the window.
    """
    e, t = vector_signal(resp, "e", m), np.asarray(resp.time)
    inside = (t >= window[0]) & (t <= window[1])
    return float(np.max(np.abs(e[:, inside]))) if inside.any() else None


def theorem2_bounds(law: PPCLaw, sigma: SigmaGenerator, resp: TimeResponseData | None = None,
                    params: dict | None = None) -> Theorem2Bounds:
    """Theorem 2: -c1 gamma uhat/(mu beta) <= eta_1 sigma <= (c1/beta) sup ||Delta u||.

    Parameters
    ----------
    law : PPCLaw
    sigma : SigmaGenerator
    resp : TimeResponseData, optional
        A closed-loop response with outputs ``u[j]`` and ``usat[j]``; gives
        the trajectory-dependent upper bound.
    params : dict, optional
        Parameter overrides; defaults to ``resp.params`` when a response is given.

    Returns
    -------
    Theorem2Bounds

    Examples
    --------
    >>> from bmppc_control import paper_example, theorem2_bounds
    >>> sc = paper_example()
    >>> theorem2_bounds(sc.law, sc.sigma).lower.round(5)   # -0.8*0.02*20/(4.1*10)
    array([-0.0078, -0.0078])
    """
    if params is None and resp is not None:
        params = resp.params
    g, s = law.gains(params), sigma.values(params)
    c1 = g["c"][0]
    lower = -c1 * s["gamma"] * s["uhat"] / (s["mu"] * s["beta"])
    if resp is None:
        return Theorem2Bounds(lower)
    du = saturation_deficiency(vector_signal(resp, "u", law.m),
                               vector_signal(resp, "usat", law.m))
    norms = np.array([input_norm(du[:, k], sigma.norm) for k in range(du.shape[1])])
    upper = np.outer(c1 / s["beta"], np.maximum.accumulate(norms))
    return Theorem2Bounds(lower, upper, np.asarray(resp.time))


#: The statuses of :class:`ResponseCheck` (:data:`~bmppc_control.simulation.status.
#: CHECK_STATUSES`), by value, with their meaning.
STATUS = {s.value: s.meaning for s in CHECK_STATUSES}


@dataclass(frozen=True)
class ResponseCheck:
    """Whether a response kept every funnel of a law, over which span, and why not.

    Attributes
    ----------
    status : Status
        Status.HELD, EXIT, STALLED or STOPPED (a ``str`` equal to "held", "exit",
        "stalled" or "stopped"); see :data:`STATUS`.
    t_start, t_end : float
        The span of the response (s).
    exit : FunnelExit or None
        The first violation: from :func:`~bmppc_control.simulate`'s event
        (the exit instant itself), or the first point of the output grid with
        ``|xi_{i,j}|`` >= 1, a non-positive funnel or a non-finite xi.
    valid_until : float
        The last instant the run is known valid: `t_end` without an exit,
        the exit instant from an event, else the grid point before the first
        violation (the crossing lies between it and ``exit.time``).
    message : str
        One line saying all of the above.
    """

    status: Status
    t_start: float
    t_end: float
    exit: FunnelExit | None
    valid_until: float
    message: str

    @property
    def held(self) -> bool:
        """True only for a run that reached its final time with every funnel kept."""
        return self.status is Status.HELD

    def __str__(self) -> str:
        return self.message


def _grid_signals(resp: TimeResponseData, law: FunnelLaw, params: dict | None):
    t = np.asarray(resp.time, dtype=float)
    U = law_inputs(resp, law)
    return t, law.prepare_grid(params)(t, U)  # parameters checked once, not at every point


def _check(resp, law, t, sig, final_time) -> ResponseCheck:
    t0, t1 = float(t[0]), float(t[-1])
    span = f"run on [{t0:.6g}, {t1:.6g}] s"
    exit_ = getattr(resp, "funnel_exit", None)   # simulate's event: the exit instant itself
    if exit_ is not None:
        return ResponseCheck(Status.EXIT, t0, t1, exit_, exit_.time,
                             f"{span}: {exit_}; the run is invalid from there")
    if getattr(resp, "status", None) == Status.STALLED:     # simulate's own verdict
        return ResponseCheck(Status.STALLED, t0, t1, None, t1, f"{span}: {resp.message}")
    # not (margin > 0): an exit, and a NaN xi too; the grid's instants are folded into
    # the channels, each column counted on its own (step_margins)
    n = sig.xi.shape[0]
    margins = step_margins(sig.xi.reshape(n, -1), sig.funnel.reshape(n, -1))
    bad = ~(margins.reshape(sig.xi.shape) > 0).all(axis=(0, 1))
    kk = int(np.argmax(bad)) if bad.any() else None
    if kk is not None:
        ex = exit_at(t[kk], law, signals_at(sig, kk))
        before = float(t[kk - 1]) if kk else t0
        return ResponseCheck(
            Status.EXIT, t0, t1, ex, before,
            f"{span}: funnel of law {law.name!r} left between t = {before:.6g} s and "
            f"t = {ex.time:.6g} s (first violation on the output grid: step i={ex.step}, "
            f"channel j={ex.channel}, |xi| = {abs(ex.xi):.6g}); the run is invalid from "
            f"t = {before:.6g} s on")
    reached = bool(resp.success) and (final_time is None or t1 >= final_time - 1e-9 *
                                      max(1.0, abs(final_time)))
    if not reached:
        why = resp.message or ("the response ends before the final time "
                               f"{final_time:.6g} s" if final_time is not None else "")
        return ResponseCheck(Status.STOPPED, t0, t1, None, t1,
                             f"{span}: stopped before its final time ({why}); every funnel "
                             "held up to there")
    return ResponseCheck(Status.HELD, t0, t1, None, t1, f"{span}: every funnel held to the end")


def check_response(resp: TimeResponseData, law: FunnelLaw, *, params: dict | None = None,
                   final_time: float | None = None) -> ResponseCheck:
    """Find the first funnel violation of any response, e.g. from `control.input_output_response`.

    The law's blocks evaluate a guarded mapping that continues T past
    ``|xi|`` = 1 (solvers probe there), so a plain python-control run carries
    on through an exit and may still report ``success=True``. This check
    recomputes every xi_{i,j} of (12)/(15) on the response's grid and
    says where the run stopped being valid. A response from
    :func:`~bmppc_control.simulate` is judged by its exit event instead.

    Parameters
    ----------
    resp : TimeResponseData
        A closed-loop response whose outputs include the law's inputs
        (``x{i}[j]``, ``sigma``, and ``yd[j]`` or ``e[j]``): from
        :func:`~bmppc_control.simulate`, :func:`~bmppc_control.simulate_sampled` or
        plain python-control.
    law : FunnelLaw
        The loop's funnel law.
    params : dict, optional
        Parameter overrides of the run (default ``resp.params``).
    final_time : float, optional
        The horizon the run was meant to reach; a run that ends earlier is
        "stopped". Without it, a successful response counts as complete.

    Returns
    -------
    ResponseCheck

    Raises
    ------
    TypeError
        For a `resp` that is not a TimeResponseData or a `law` that is not a FunnelLaw.
    ValueError
        For a response lacking the law's inputs.

    Examples
    --------
    >>> import control as ct, numpy as np
    >>> from bmppc_control import paper_example, check_response
    >>> sc = paper_example("standard_ppc")      # sigma = 0: leaves its funnel at 0.33 s
    >>> resp = ct.input_output_response(sc.closed_loop, np.linspace(0, 0.5, 51), 0,
    ...                                 np.r_[sc.X0])
    >>> resp.success
    True
    >>> chk = check_response(resp, sc.law)
    >>> chk.status, chk.exit.step, chk.exit.channel, round(chk.valid_until, 2)
    (<Status.EXIT: 'exit'>, 2, 1, 0.32)
    """
    t, sig = _grid_signals(_response(resp), _funnel_law(law),
                           resp.params if params is None else params)
    return _check(resp, law, t, sig, final_time)


def _response(resp) -> TimeResponseData:
    if not isinstance(resp, TimeResponseData):
        raise TypeError(f"resp must be a control.TimeResponseData (from simulate or "
                        f"control.input_output_response), got {type(resp).__name__}")
    return resp


def _funnel_law(law) -> FunnelLaw:
    if not isinstance(law, FunnelLaw):
        raise TypeError(f"law must be a funnel law (ppc_law, standard_ppc_law, refmod_ppc_law), "
                        f"got {type(law).__name__}")
    return law


@dataclass
class ConstraintReport:
    """What :func:`constraint_report` measured on a response.

    Attributes
    ----------
    held : bool
        True only for a run that reached its final time with every
        ``|xi_{i,j}|`` < 1 and every funnel positive (``check.status == "held"``).
    check : ResponseCheck
        Status, span, first violation and the instant the run is valid up to.
    margin : ndarray, shape (m,)
        min_t (rho_{1,j} + eta_{1,j} sigma - ``|e_j|``), the margin of (PC)
        (for a shifted funnel, half width minus the distance to its center).
    max_abs_xi : ndarray, shape (n, m)
        max_t ``|xi_{i,j}|`` per step and channel.
    t_star : ndarray, shape (m,)
        Start of the steady-state phase, rho_{1,j} <= 1.02 rho_{1,j,inf} (Remark 2).
    steady_max_abs_e : ndarray, shape (m,)
        max ``|e_j|`` on [t_star, check.valid_until]; NaN where the valid run
        ends before t_star (the steady-state figures cover the valid run only).
    steady_eta_sigma : ndarray, shape (m, 2)
        [min, max] of eta_{1,j} sigma on [t_star, end].
    steady_bound : ndarray, shape (m,)
        max of the modified bound rho_{1,j} + eta_{1,j} sigma on [t_star, end].
    theorem2_held : bool or None
        Whether Theorem 2's bounds held on the grid (None without a generator).
    time, e, funnel : ndarray
        The grid, e_j(t) (m, N) and rho_{1,j} + eta_{1,j} sigma (m, N).
    xi, funnels, centers : ndarray, shape (n, m, N)
        Normalized errors, funnel half widths and funnel centers of every
        step along the grid: x_{i,j} - alpha_{i-1,j} lies in center +- funnel.
    eta_sigma : ndarray, shape (m, N)
        eta_{1,j} sigma(t).
    """

    held: bool
    check: ResponseCheck
    margin: np.ndarray
    max_abs_xi: np.ndarray
    t_star: np.ndarray
    steady_max_abs_e: np.ndarray
    steady_eta_sigma: np.ndarray
    steady_bound: np.ndarray
    theorem2_held: bool | None
    time: np.ndarray = field(repr=False)
    e: np.ndarray = field(repr=False)
    funnel: np.ndarray = field(repr=False)
    xi: np.ndarray = field(repr=False)
    funnels: np.ndarray = field(repr=False)
    centers: np.ndarray = field(repr=False)
    eta_sigma: np.ndarray = field(repr=False)

    def __str__(self) -> str:
        def fmt(a):
            return "[" + ", ".join(f"{v:.4g}" for v in np.ravel(a)) + "]"

        chk = self.check
        lines = [
            ("HELD: " if chk.status is Status.HELD else "FUNNEL EXIT: " if chk.status is Status.EXIT
             else "STOPPED EARLY: ") + chk.message,
            f"modified constraints (PC) held: {self.held}",
            f"  margin min_t(rho1 + eta1*sigma - |e|) per channel: {fmt(self.margin)}",
        ]
        for i, row in enumerate(self.max_abs_xi, start=1):
            lines.append(f"  max |xi_{i},j| per channel: {fmt(row)}")
        if np.all(np.isnan(self.steady_max_abs_e)):
            lines.append(f"steady state from t* = {fmt(self.t_star)} s: not reached (the valid "
                         f"run ends at t = {chk.valid_until:.6g} s)")
        else:
            lines += [
                f"steady state from t* = {fmt(self.t_star)} s to "
                f"{chk.valid_until:.6g} s:",
                f"  max |e_j|: {fmt(self.steady_max_abs_e)}",
                "  eta1*sigma range: " + ", ".join(fmt(r) for r in self.steady_eta_sigma),
                f"  modified bound max(rho1 + eta1*sigma): {fmt(self.steady_bound)}",
            ]
        if self.theorem2_held is not None:
            lines.append(f"Theorem 2 bounds held: {self.theorem2_held}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"<ConstraintReport {self.check.status}: {self.check.message}>"

    def _repr_html_(self) -> str:
        return text_html(str(self))


def law_inputs(resp: TimeResponseData, law: NonlinearIOSystem) -> np.ndarray:
    """Rebuild a block's input vector at every time point of a response.

    Parameters
    ----------
    resp : TimeResponseData
        A closed-loop response whose outputs include the law's inputs;
        ``yd[j]`` may instead be recovered as ``x1[j] - e[j]``.
    law : FunnelLaw

    Returns
    -------
    ndarray, shape (law.ninputs, N)
    """
    rows = []
    for name in law.input_labels:
        if name in resp.output_labels:
            rows.append(_signal(resp, name))
        elif name.startswith("yd["):
            j = name[3:-1]
            rows.append(_signal(resp, f"x1[{j}]") - _signal(resp, f"e[{j}]"))
        else:
            raise ValueError(f"the response lacks {name!r}, an input of the law {law.name!r}")
    return np.array(rows)


def constraint_report(resp: TimeResponseData, law: FunnelLaw,
                      sigma: SigmaGenerator | None = None, band: float = 1.02, *,
                      final_time: float | None = None) -> ConstraintReport:
    """Margins of the modified constraints (PC) and the steady-state figures of a run.

    Parameters
    ----------
    resp : TimeResponseData
        A closed-loop response (e.g. from :func:`simulate`) with outputs
        ``x{i}[j]``, ``e[j]`` and ``sigma``.
    law : FunnelLaw
        The law of that loop (gains are read from ``resp.params`` first).
    sigma : SigmaGenerator, optional
        Its sigma-generator; enables the Theorem 2 check.
    band : float, optional
        Steady-state band of Remark 2 (default 1.02).
    final_time : float, optional
        The horizon the run was meant to reach (see :func:`check_response`).

    Returns
    -------
    ConstraintReport
        ``held`` only for a run that reached its final time with every
        funnel kept; its first printed line says which of :data:`STATUS`
        applies, over which span.

    Examples
    --------
    >>> from bmppc_control import paper_example, simulate, constraint_report
    >>> sc = paper_example()
    >>> resp = simulate(sc.closed_loop, [0.0, 0.5, 1.0], sc.X0)
    >>> constraint_report(resp, sc.law).held
    True
    """
    t, sig = _grid_signals(_response(resp), _funnel_law(law), resp.params)
    chk = _check(resp, law, t, sig, final_time)
    xi, funnel = sig.xi, sig.funnel                      # (n, m, N)
    center = np.zeros_like(funnel) if sig.center is None else sig.center
    e = vector_signal(resp, "e", law.m)
    margin = np.min(funnel[0] - np.abs(e - center[0]), axis=1)
    rho1 = law.rho[0]
    t_star = np.broadcast_to(steady_state_time(rho1, t, band), (law.m,))
    eta1_sigma = funnel[0] - rho_grid(rho1, t, law.m).T
    ss_e, ss_es, ss_b = (np.full(law.m, np.nan), np.full((law.m, 2), np.nan),
                         np.full(law.m, np.nan))
    for j in range(law.m):
        ss = (t >= t_star[j]) & (t <= chk.valid_until)
        if np.any(ss):
            ss_e[j] = np.max(np.abs(e[j, ss]))
            ss_es[j] = [np.min(eta1_sigma[j, ss]), np.max(eta1_sigma[j, ss])]
            ss_b[j] = np.max(funnel[0, j, ss])
    thm2 = None
    if sigma is not None and isinstance(law, PPCLaw):
        b = theorem2_bounds(law, sigma, resp)
        tol = 1e-9
        thm2 = bool(np.all(eta1_sigma >= b.lower[:, None] - tol)
                    and np.all(eta1_sigma <= b.upper + tol))
    return ConstraintReport(
        held=chk.held, check=chk, margin=margin, max_abs_xi=np.max(np.abs(xi), axis=-1),
        t_star=t_star,
        steady_max_abs_e=ss_e, steady_eta_sigma=ss_es, steady_bound=ss_b,
        theorem2_held=thm2, time=t, e=e, funnel=funnel[0], xi=xi, funnels=funnel,
        centers=center, eta_sigma=eta1_sigma,
    )


__all__ = [
    "STATUS", "ConstraintReport", "ResponseCheck", "Theorem2Bounds", "check_response",
    "constraint_report", "law_inputs", "output_band", "theorem2_bounds", "vector_signal",
]
