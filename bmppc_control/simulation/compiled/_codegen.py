"""The generated wiring of one closed loop: which slice of the signal vector feeds
which block, in the order of :class:`~bmppc_control.simulation.model.LoopModel`.

:class:`Builder` collects the lines, constants and run-time parameters; each block's
lines are written by its compiled form (:mod:`._forms`, dispatched by
:func:`._kernels.emit`) at its :class:`Site`; :func:`source` is the text numba compiles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._kernels import USER_FAULT
from ._user import UserFunction


def const(M) -> np.ndarray:
    """`M` as the generated code's constants are: a C-contiguous float array."""
    return np.ascontiguousarray(np.asarray(M, dtype=float))


@dataclass
class Builder:
    """Collects the generated lines, the constants they name and the parameter layout."""

    out: list = field(default_factory=list)
    rhs: list = field(default_factory=list)
    margin: list = field(default_factory=list)
    names: dict = field(default_factory=dict)
    keys: list = field(default_factory=list)
    chunks: list = field(default_factory=list)
    ints: list = field(default_factory=list)
    #: (block, function label, python function, state slice or None, shape) per checked call
    calls: list = field(default_factory=list)
    size: int = 0
    #: (index in P, array): arrays appended after every block's values, their start
    #: written at that index (a noise table, whose length depends on the horizon)
    tails: list = field(default_factory=list)
    #: The comment that heads each block's lines, by the block's index (:meth:`head`).
    heads: dict = field(default_factory=dict)

    def mark(self) -> tuple[int, int, int]:
        """Where the out, rhs and margin lines end now (for :meth:`head`)."""
        return len(self.out), len(self.rhs), len(self.margin)

    def head(self, marks: tuple[int, int, int], comment: str, k: int | None = None) -> None:
        """Put `comment` before the lines each section got since :meth:`mark` gave
        `marks` (in the sections that got any); it heads block `k`'s other lines too."""
        if k is not None:
            self.heads[k] = comment
        for lines, at in zip((self.out, self.rhs, self.margin), marks, strict=True):
            if len(lines) > at:
                lines.insert(at, comment)

    def vector(self) -> np.ndarray:
        """The run-time parameter vector P: the blocks' values, then the tails."""
        P = np.concatenate(self.chunks + [np.zeros(0)])
        for where, arr in self.tails:
            P[where] = P.size
            P = np.concatenate([P, arr.reshape(-1)])
        return P

    def checked(self, target: str, call: str, nrows: int, square: bool, origin) -> list[str]:
        """Lines that evaluate a user function into `target` and raise the code of
        ``origin`` (see :data:`USER_FAULT`) when it is of the wrong shape or not finite."""
        self.calls.append(origin)
        bad = f"{target}.shape[0] != {nrows}"
        if square:
            bad += f" or {target}.shape[1] != {nrows}"
        return [f"{target} = {call}",
                f"if {bad} or not np.all(np.isfinite({target})): "
                f"raise ValueError('{USER_FAULT}{len(self.calls) - 1}')"]

    def name(self, prefix: str, value) -> str:
        label = f"{prefix}{len(self.names)}"
        self.names[label] = value
        return label

    def call(self, prefix: str, user: UserFunction, args: str) -> str:
        """A call of a user function: its lifted closure values (if any) are passed as
        a slice of the run-time parameter vector, so they are not compiled in."""
        extra = "" if user.closure is None else f", {self.param(user.closure)}"
        return f"{self.name(prefix, user.fn)}({args}{extra})"

    def offset(self, value: int) -> str:
        """An int passed as a run-time value (literals would make numba specialize)."""
        self.ints.append(int(value))
        return f"O[{len(self.ints) - 1}]"

    def steps(self, t_step: float, before, after) -> int:
        """Append a step change (its instant, the values before it, those after it) to P;
        return where it starts (the kernels read it with ``_schedule``)."""
        o = self.size
        self.param([t_step])
        self.param(before)
        self.param(after)
        return o

    def param(self, values) -> str:
        """Append `values` to the run-time parameter vector; return its slice."""
        arr = np.asarray(values, dtype=float).reshape(-1)
        start = self.size
        self.chunks.append(arr)
        self.size += arr.size
        return f"P[{start}:{self.size}]"


def span(s: slice) -> str:
    """A slice as the generated code writes it: ``start:stop``."""
    return f"{s.start}:{s.stop}"


@dataclass(frozen=True)
class Site:
    """Where one block sits in the loop: its index k (names u{k}, al{k}, ...), its state
    and output slices, the name of its input vector, the run's parameters and
    horizon, and the expression its input vector is gathered by before its outputs
    (None: its outputs read no input, or it has none)."""

    k: int
    xs: slice
    ys: slice
    u: str
    params: dict | None
    horizon: float
    gather: str | None = None


def source(b: Builder, rhs_gather: list, nx: int, ny: int) -> str:
    """The generated module's text: ``core(t, z, P) -> (dz/dt, y, margin)`` from the
    builder's lines (the outputs in evaluation order, the inputs the rates read
    (`rhs_gather`), the rates, the margin). The integrator is not in it: it takes the
    compiled core as an argument (:func:`._loop.integrator`).

    The signal vector starts at zeros, as the numpy pass's does
    (:class:`~bmppc_control.simulation.diagram.OrderedDiagram`): a block's outputs may
    read, with a zero coefficient, a signal evaluated after it (an LTI block's D has a
    zero column for every input it has no feedthrough from), and 0 * garbage is NaN
    where the memory np.empty returns holds one."""
    body = "\n    ".join([f"y = np.zeros({ny})"] + b.out + rhs_gather + [f"dz = np.empty({nx})"]
                           + b.rhs + ["mg = np.inf"] + b.margin)
    return f"def core(t, z, P):\n    {body}\n    return dz, y, mg\n"


__all__ = [
    "Builder", "const", "Site", "source", "span",
]
