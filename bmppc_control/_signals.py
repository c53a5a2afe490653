"""Signal names shared by every block (j from 0 as python-control, i from 1 as the paper)."""

from __future__ import annotations


def vector(base: str, m: int) -> list[str]:
    """``[base[0], ..., base[m-1]]``."""
    return [f"{base}[{j}]" for j in range(m)]


def state_names(n: int, m: int, prefix: str = "x") -> list[str]:
    """Plant state names ``x1[0] ... xn[m-1]``, step-major as in tilde x_n."""
    return [name for i in range(1, n + 1) for name in vector(f"{prefix}{i}", m)]


def param_key(block: str, name: str) -> str:
    """Parameter key of a block: ``"<block>.<name>"``.

    `control.interconnect` merges all blocks' ``params`` into one dict, so
    each key carries its block's name to keep blocks from colliding.
    """
    return f"{block}.{name}"
