"""Boundary checks shared by every factory: clear errors that name the fix."""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any

import numpy as np


def check_int(value: Any, name: str, minimum: int = 1) -> int:
    """Return `value` as an int >= `minimum`, or raise a TypeError/ValueError."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def finite_array(value: Any, name: str) -> np.ndarray:
    """Convert to a float array and reject NaN/inf and non-numeric input."""
    if callable(value) or isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be a number or an array of numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(
            f"{name} must be a number or an array of numbers, got {value!r}"
        ) from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {value!r}")
    return arr


def positive_scalar(value: Any, name: str, allow_zero: bool = False) -> float:
    """Return a finite scalar > 0 (or >= 0 with `allow_zero`)."""
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a real scalar, got {type(value).__name__}")
    val = float(value)
    if not np.isfinite(val):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if val < 0 or (val == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    return val


def positive_vector(value: Any, name: str, m: int | None) -> np.ndarray:
    """Broadcast a scalar or length-m value to a positive finite vector."""
    arr = finite_array(value, name)
    if arr.ndim == 0:
        if m is None:
            raise ValueError(
                f"{name} is a scalar, so the number of channels is unknown; pass m=..."
            )
        arr = np.full(m, float(arr))
    elif arr.ndim != 1 or (m is not None and arr.shape[0] != m):
        want = f"shape ({m},)" if m is not None else "a 1-D array"
        raise ValueError(f"{name} must be a scalar or {want}, got shape {arr.shape}")
    if np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0 in every channel, got {arr.tolist()}")
    return arr


def step_channel_array(value: Any, name: str, n: int, m: int) -> np.ndarray:
    """Broadcast a scalar, (n,), or (n, m) positive value to shape (n, m)."""
    arr = finite_array(value, name)
    if arr.ndim == 0:
        arr = np.full((n, m), float(arr))
    elif arr.ndim == 1 and arr.shape[0] == n:
        arr = np.repeat(arr[:, None], m, axis=1)
    elif arr.shape != (n, m):
        raise ValueError(
            f"{name} must be a scalar, shape ({n},) (one per step) or ({n}, {m}) "
            f"(step x channel), got shape {arr.shape}"
        )
    if np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0 everywhere, got {arr.tolist()}")
    return np.array(arr, dtype=float)
