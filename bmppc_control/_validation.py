"""Boundary checks shared by every factory: clear errors that name the fix."""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any

import numpy as np
from control import InputOutputSystem


def not_a_system(value: Any, name: str, hint: str = "", expected: str = "a function") -> None:
    """A TypeError when `value`, asked for as a function, is a python-control system: a
    system is callable, but called with t it evaluates its output at the input t, so that
    it would run silently as another function. `hint` says what to pass instead."""
    if isinstance(value, InputOutputSystem):
        raise TypeError(f"{name} must be {expected}, not the python-control system "
                        f"{value.name!r}: called with t, a system evaluates its output at the "
                        f"input t. Pass the function itself{hint}")


def check_int(value: Any, name: str, minimum: int = 1) -> int:
    """Return `value` as an int >= `minimum`, or raise a TypeError/ValueError."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def float_array(value: Any, name: str) -> np.ndarray:
    """`value` as a float array, or a TypeError naming `name` for non-numeric input (no
    finiteness check: :func:`finite_array` adds it)."""
    if callable(value) or isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be a number or an array of numbers, got {value!r}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(
            f"{name} must be a number or an array of numbers, got {value!r}"
        ) from None


def finite_array(value: Any, name: str) -> np.ndarray:
    """Convert to a float array and reject NaN/inf and non-numeric input."""
    arr = float_array(value, name)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {value!r}")
    return arr


def real_scalar(value: Any, name: str) -> float:
    """A real scalar (a Python or numpy number, not a bool or an array) as a float, else a
    TypeError: the one form of a scalar parameter, for :func:`positive_scalar` and for the
    blocks' python-control callbacks alike."""
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a real scalar, got {type(value).__name__}")
    return float(value)


def positive_scalar(value: Any, name: str, allow_zero: bool = False) -> float:
    """Return a finite scalar > 0 (or >= 0 with `allow_zero`)."""
    val = real_scalar(value, name)
    if not np.isfinite(val):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if val < 0 or (val == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    return val


def channel_form(value: Any, name: str, m: int | None) -> np.ndarray:
    """The (m,) float array a per-channel value stands for: a scalar is every channel's, a
    length-m vector is itself; any other shape is a ValueError (with m None, a 1-D vector
    of any length, and a scalar is refused for want of m).

    The one reading of these forms: :func:`positive_vector` checks its result, and the
    blocks' python-control callbacks shape their parameters with it unchecked.
    """
    arr = float_array(value, name)
    if arr.ndim == 1 and (m is None or arr.shape[0] == m):
        return arr
    if arr.ndim == 0:
        if m is None:
            raise ValueError(
                f"{name} is a scalar, so the number of channels is unknown; pass m=..."
            )
        return np.full(m, float(arr))
    want = f"shape ({m},)" if m is not None else "a 1-D array"
    raise ValueError(f"{name} must be a scalar or {want} (one per channel), got shape "
                     f"{arr.shape}")


def positive_vector(value: Any, name: str, m: int | None) -> np.ndarray:
    """Broadcast a scalar or length-m value to a positive finite vector."""
    arr = channel_form(finite_array(value, name), name, m)
    if np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0 in every channel, got {arr.tolist()}")
    return np.array(arr, dtype=float)


def step_form(value: Any, name: str, n: int) -> np.ndarray:
    """The (n,) float array a per-step value stands for (a gain k_i): a scalar is every
    step's, shape (n,) is itself; any other shape is a ValueError. The one reading of
    these forms, checked or not (see :func:`channel_form`)."""
    arr = float_array(value, name)
    if arr.shape == (n,):
        return arr
    if arr.ndim == 0:
        return np.full(n, float(arr))
    raise ValueError(f"{name} must be a scalar or shape ({n},) (one gain per step), "
                     f"got {arr.shape}")


def step_channel_form(value: Any, name: str, n: int, m: int) -> np.ndarray:
    """The (n, m) float array a step-by-channel value stands for: a scalar is every
    (i, j)'s, shape (n,) is one value per step i (the same in every channel j), shape
    (n, m) is itself; any other shape is a ValueError. The one reading of these forms,
    checked (:func:`step_channel_array`) or not (see :func:`channel_form`); for n = m a
    vector is per step, never per channel."""
    arr = float_array(value, name)
    if arr.shape == (n, m):
        return arr
    if arr.ndim == 0:
        return np.full((n, m), float(arr))
    if arr.shape == (n,):
        return np.repeat(arr[:, None], m, axis=1)
    raise ValueError(
        f"{name} must be a scalar, shape ({n},) (one per step) or ({n}, {m}) "
        f"(step x channel), got shape {arr.shape}"
    )


def step_channel_array(value: Any, name: str, n: int, m: int) -> np.ndarray:
    """Broadcast a scalar, (n,), or (n, m) positive value to shape (n, m)."""
    arr = step_channel_form(finite_array(value, name), name, n, m)
    if np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0 everywhere, got {arr.tolist()}")
    return np.array(arr, dtype=float)
