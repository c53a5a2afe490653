"""The options every run takes, checked once at the boundary: time grid, initial state,
loop inputs, tolerances, budgets and python-control's keyword aliases."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..blocks.plants import StrictFeedbackPlant

#: Most points a scalar T (a final time) may turn into: 100 per second up to 10,000 s.
#: Beyond it the grid alone would take over 8 MB of times and a loop's outputs ten
#: times that; give T as the array of times you need instead.
MAX_GRID_POINTS = 1_000_001

#: Default solver and tolerances, chosen by measurement on the paper example
#: (benchmarks/run.py; docs/solvers.md): Radau IIA, which CVODE, BDF and LSODA
#: do not match in accuracy on these loops at any tolerance.
DEFAULT_METHOD = "Radau"
DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-8


def time_grid(T) -> np.ndarray:
    try:
        t = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        raise TypeError("T must be an array of time points") from None
    if t.ndim == 0:
        if not np.isfinite(t) or t <= 0:
            raise ValueError(f"a scalar T is the final time and must be finite and > 0, got {T}")
        points = int(max(101, 100 * float(t) + 1))
        if points > MAX_GRID_POINTS:
            raise ValueError(
                f"a scalar T = {float(t):g} s would make a grid of {points:,} points (100 per "
                f"second; {points * 8 / 2**20:,.0f} MiB of times alone, and as much again per "
                f"signal); the limit is {MAX_GRID_POINTS:,} points (T <= 10,000 s). Give T "
                "as an array of the times you need, e.g. np.linspace(0, T, 1001)")
        t = np.linspace(0.0, float(t), points)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("T must be a 1-D array of at least 2 time points (or a final time)")
    if not np.all(np.isfinite(t)):
        raise ValueError("T must be finite (no NaN or inf)")
    if np.any(np.diff(t) <= 0):
        raise ValueError("T must be strictly increasing")
    return t


def initial_state(sys, blocks, X0) -> np.ndarray:
    bad = TypeError(f"X0 must be real numbers (a scalar 0 or one value per state), got {X0!r}")
    if X0 is None or isinstance(X0, (str, bytes)):
        raise bad
    try:
        raw = np.asarray(X0)
        if np.iscomplexobj(raw):
            raise bad
        x0 = raw.astype(float).reshape(-1)
    except (TypeError, ValueError):
        raise bad from None
    if not np.all(np.isfinite(x0)):
        raise ValueError(f"X0 must be finite (no NaN or inf), got {x0.tolist()}")
    if x0.size == sys.nstates:
        return x0.copy()
    if x0.size == 1 and x0[0] == 0:
        return np.zeros(sys.nstates)
    plants = [b for b in blocks if isinstance(b.sys, StrictFeedbackPlant)]
    if len(plants) == 1 and x0.size == plants[0].sys.nstates:
        full = np.zeros(sys.nstates)  # sigma(0) = 0 (8), other blocks at rest
        full[plants[0].states] = x0
        return full
    sizes = f"{sys.nstates} (all states {sys.state_labels})"
    if plants:
        sizes += f" or {plants[0].sys.nstates} (the plant's states only)"
    raise ValueError(f"X0 has {x0.size} values but the system needs {sizes}")


def input_array(sys, inputs, t: np.ndarray) -> np.ndarray:
    if sys.ninputs == 0:
        if inputs is not None:
            raise ValueError(f"system {sys.name!r} has no inputs (its reference is a block); "
                             "drop the inputs argument")
        return np.zeros((0, t.size))
    if inputs is None:
        inputs = 0.0
    try:
        u = np.asarray(inputs, dtype=float)
    except (TypeError, ValueError):
        raise TypeError("inputs must be numbers: a scalar or an array") from None
    if u.ndim == 0:
        u = np.full((sys.ninputs, t.size), float(u))
    elif u.shape == (sys.ninputs,):
        u = np.repeat(u[:, None], t.size, axis=1)
    elif u.shape == (t.size,) and sys.ninputs == 1:
        u = u[None, :]
    elif u.shape != (sys.ninputs, t.size):
        raise ValueError(
            f"inputs must be a scalar, shape ({sys.ninputs},) or ({sys.ninputs}, {t.size}) "
            f"for inputs {sys.input_labels}; got {u.shape}. A closed loop built with "
            "reference=... has no inputs")
    if not np.all(np.isfinite(u)):
        raise ValueError("inputs must be finite (no NaN or inf)")
    return u


def interpolated_inputs(tt: float, t: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The loop inputs at `tt`: each row of `U` (over the times `t`) interpolated linearly,
    held at its end values outside them. Written for numpy and numba alike (the compiled
    loop calls it too)."""
    out = np.empty(U.shape[0])
    for r in range(U.shape[0]):
        out[r] = np.interp(tt, t, U[r])
    return out


def inputs_vary(U: np.ndarray) -> bool:
    """Whether some loop input (a row of `U`, over the time grid) is not constant."""
    return bool(U.size) and bool(np.any(np.ptp(U, axis=1) > 0))


def input_function(t: np.ndarray, U: np.ndarray) -> Callable[[float], np.ndarray]:
    """The loop inputs as a function of time, :func:`interpolated_inputs` over `U` (one
    column per point of `t`): one read-only column when no row of `U` varies (a loop
    with no inputs, or constant ones), which the right-hand side then reads without
    interpolating at every call."""
    if not inputs_vary(U):
        held = np.array(U[:, 0], dtype=float)
        held.setflags(write=False)
        return lambda tt: held
    return lambda tt: interpolated_inputs(tt, t, U)


#: python-control's names (`control.input_output_response`) for simulate's keywords.
ALIASES = {"U": "inputs", "solve_ivp_method": "method", "return_states": "return_x"}
#: The `solve_ivp_kwargs` keys simulate honours.
SOLVE_IVP_KEYS = ("method", "rtol", "atol", "max_step", "first_step")


def run_options(given: dict, kwargs: dict, solve_ivp_kwargs: dict | None,
                honoured: list[str]) -> dict:
    """simulate's options with python-control's aliases and `solve_ivp_kwargs` folded in.

    `given` holds the keywords simulate names (None where not given). Every
    other keyword must be an alias in :data:`ALIASES`, and every key of
    `solve_ivp_kwargs` one of :data:`SOLVE_IVP_KEYS`: anything else is a
    TypeError naming it, so that no option reaches the solver unchecked or is
    dropped (the error lists `honoured`, simulate's keywords). Returns the options
    with the defaults filled in.
    """
    opts = dict(given)

    def put(name, value, source):
        if opts.get(name) is not None:
            raise TypeError(f"{source} and {name}= both set {name!r}; give it once")
        opts[name] = value

    for key, value in kwargs.items():
        if key not in ALIASES:
            raise TypeError(
                f"simulate() got the keyword {key!r}, which it does not honour. It takes "
                f"{', '.join(honoured)}; T is the evaluation grid")
        put(ALIASES[key], value, f"{key}=")
    if solve_ivp_kwargs is not None:
        if not isinstance(solve_ivp_kwargs, dict):
            raise TypeError("solve_ivp_kwargs must be a dict of solver options")
        for key, value in solve_ivp_kwargs.items():
            if key not in SOLVE_IVP_KEYS:
                raise TypeError(
                    f"solve_ivp_kwargs[{key!r}] is not honoured by simulate; it takes the keys "
                    f"{list(SOLVE_IVP_KEYS)} (T is the evaluation grid and the funnel event "
                    "is simulate's own)")
            put(key, value, f"solve_ivp_kwargs[{key!r}]")
    defaults = {"method": DEFAULT_METHOD, "rtol": DEFAULT_RTOL, "atol": DEFAULT_ATOL}
    return {**opts, **{k: v for k, v in defaults.items() if opts.get(k) is None}}


def check_run_options(on_exit, rtol, atol, max_wall_time, max_steps=None, max_step=None,
                      first_step=None) -> None:
    """The checks of the options :func:`simulate` and ``simulate_sampled`` share (their
    ``params`` are checked by :func:`~bmppc_control.blocks.conditions.merge_params`)."""
    for key, val in (("max_step", max_step), ("first_step", first_step)):
        if val is not None and not (np.isscalar(val) and np.isfinite(val) and val > 0):
            raise ValueError(f"{key} must be a finite number of seconds > 0, got {val!r}")
    if on_exit not in ("warn", "raise", "quiet"):
        raise ValueError(f"on_exit must be 'warn', 'raise' or 'quiet', got {on_exit!r}")
    for tol, label in ((rtol, "rtol"), (atol, "atol")):
        if not (np.isscalar(tol) and np.isfinite(tol) and tol > 0):
            raise ValueError(f"{label} must be a finite number > 0, got {tol!r}")
    if max_wall_time is not None and not (np.isscalar(max_wall_time)
                                          and np.isfinite(max_wall_time) and max_wall_time > 0):
        raise ValueError(f"max_wall_time must be a number of seconds > 0, got {max_wall_time!r}")
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int)
                                  or max_steps < 1):
        raise ValueError(f"max_steps must be a positive int or None, got {max_steps!r}")


def breakpoint_cuts(systems, eff: dict, t0: float, t1: float, user) -> np.ndarray:
    """Instants in (t0, t1) where a block's output jumps: those the `systems` and the
    callable values of `eff` declare (a ``breakpoints(t0, t1)`` method), and `user`'s
    (the ``breakpoints=`` option), sorted and each once."""
    found = [np.zeros(0)]
    for src in list(systems) + [v for v in eff.values() if callable(v)]:
        bp = getattr(src, "breakpoints", None)
        if callable(bp):
            found.append(np.asarray(bp(t0, t1), dtype=float).reshape(-1))
    if user is not None:
        try:
            arr = np.asarray(user, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise TypeError(f"breakpoints must be an array of times (s), got {user!r}") from None
        if not np.all(np.isfinite(arr)):
            raise ValueError("breakpoints must be finite times (s)")
        found.append(arr)
    cuts = np.unique(np.concatenate(found))
    return cuts[(cuts > t0) & (cuts < t1)]


__all__ = [
    "ALIASES", "breakpoint_cuts", "check_run_options", "DEFAULT_ATOL", "DEFAULT_METHOD",
    "DEFAULT_RTOL", "input_function", "inputs_vary", "interpolated_inputs",
    "initial_state", "input_array", "MAX_GRID_POINTS", "run_options",
    "SOLVE_IVP_KEYS", "time_grid",
]
