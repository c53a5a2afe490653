"""Wiring the blocks with `control.interconnect` (signals matched by name)."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

import control as ct
import numpy as np
from control import InterconnectedSystem, NonlinearIOSystem

from .._signals import vector
from .reference import reference_signal

_DEFAULT_NAME = re.compile(r"^[uyx]\[\d+\]$")


def as_iosystem(sys, role: str) -> NonlinearIOSystem:
    """`sys` as a `control.NonlinearIOSystem`: a transfer function is converted to state
    space with its signal names, as `control.interconnect` converts it."""
    if isinstance(sys, ct.TransferFunction):
        return ct.tf2ss(sys, inputs=sys.input_labels, outputs=sys.output_labels,
                        name=sys.name)
    if not isinstance(sys, NonlinearIOSystem):
        raise TypeError(f"{role} must be a python-control system (NonlinearIOSystem, "
                        f"StateSpace or TransferFunction), got {type(sys).__name__}")
    return sys


def _default_name_captures(blk, role: str, owners: dict[str, str]) -> None:
    """Refuse an extra block whose default-named signal is also a loop signal: plain
    `control.interconnect` would connect it there without a word."""
    hits = [(kind, s) for kind, labels in (("input", blk.input_labels),
                                           ("output", blk.output_labels))
            for s in labels if _DEFAULT_NAME.match(s) and s in owners]
    if hits:
        what = "; ".join(f"its {kind} {s!r} is {owners[s]}" for kind, s in hits)
        raise ValueError(
            f"{role} ({blk.name!r}) carries python-control's default signal names, and they "
            f"collide with the loop's: {what}, so interconnect would wire it there. Name its "
            "signals for where it belongs, e.g. ct.tf2ss(G, inputs=['usat[0]'], "
            "outputs=['ua[0]']) or blk.update_names(inputs=[...], outputs=[...])")


def loop_signal_writers(plant, law, sat, sigma, m: int, has_reference: bool) -> dict[str, str]:
    """What writes each signal of the loop :func:`closed_loop` builds, said for a message:
    the plant's outputs, the saturation's, the law's, the modification block's, the
    reference ``yd[j]`` (a block, or the loop's inputs) and the error ``e[j]``."""
    out = {s: f"a state output of the plant {plant.name!r}" for s in plant.output_labels}
    out.update({s: f"the output of the saturation {sat.name!r}" for s in sat.output_labels})
    out.update({s: f"the output of the law {law.name!r} (the command before saturation)"
                for s in law.output_labels})
    if sigma is not None:
        out.update({s: f"the output of the modification block {sigma.name!r}"
                    for s in sigma.output_labels})
    ref = "the reference" if has_reference else \
        "the reference (an input of the loop, since no reference= was given)"
    out.update({s: ref for s in vector("yd", m)})
    out.update({s: "the tracking error e = x1 - yd (closed_loop's error junction)"
                for s in vector("e", m)})
    return out


def _written_twice(blk, role: str, writers: dict[str, str]) -> None:
    """Refuse an extra block with an output some other block already writes: `control.interconnect`
    would add the two into the signal without a word. Records `blk`'s outputs in `writers`."""
    for s in blk.output_labels:
        if s in writers:
            raise ValueError(
                f"{role} ({blk.name!r}) outputs {s!r}, which is already {writers[s]}, so "
                "interconnect would add the two. Give the block an output of its own (e.g. "
                "blk.update_names(outputs=[...])) and build the block that should read it to "
                "read that name, as strict_feedback_plant(..., input='ua') reads an actuator "
                "block's 'ua[j]'")
    writers.update({s: f"the output of {role} ({blk.name!r})" for s in blk.output_labels})


def distinct_params(blocks: Sequence[NonlinearIOSystem]) -> None:
    """Refuse two blocks with a parameter of the same name: `control.interconnect` merges
    every block's ``params`` into one dict, so one block's value would replace the
    other's (every block's keys carry its name, ``"sat.ubar"``, ``"plant.mass"``: two
    blocks of one name collide)."""
    owner: dict[str, NonlinearIOSystem] = {}
    for blk in blocks:
        for key in getattr(blk, "params", None) or {}:
            other = owner.setdefault(key, blk)
            if other is not blk:
                raise ValueError(
                    f"the parameter {key!r} belongs to both {other.name!r} and {blk.name!r}, "
                    "and control.interconnect merges every block's params into one dict, so "
                    "one value would replace the other. Give one of the blocks another "
                    "name= (every block keys its parameters '<name>.<parameter>')")


def subsystems(sys: NonlinearIOSystem) -> list[NonlinearIOSystem]:
    """The blocks of `sys`: its ``syslist`` when it is an interconnection, else `sys`
    itself (a loop or a controller may be either)."""
    return list(sys.syslist) if isinstance(sys, InterconnectedSystem) else [sys]


def require_signals(sys, role: str, inputs=(), outputs=()) -> None:
    """Raise TypeError unless `sys` is a python-control system, ValueError unless it has
    the named `inputs` and `outputs` (the message names the `role` and what to change)."""
    if not isinstance(sys, NonlinearIOSystem):
        raise TypeError(f"{role} must be a python-control system (NonlinearIOSystem, "
                        f"StateSpace or TransferFunction), got {type(sys).__name__}")
    for kind, want, have in (("inputs", inputs, sys.input_labels),
                             ("outputs", outputs, sys.output_labels)):
        missing = [s for s in want if s not in have]
        if missing:
            raise ValueError(
                f"{role} {sys.name!r} lacks the {kind} {missing}; its {kind} are {have}. "
                "Rename its signals (e.g. with sys.update_names) to match."
            )


def closed_loop(
    plant: NonlinearIOSystem, law: NonlinearIOSystem, sat: NonlinearIOSystem,
    sigma: NonlinearIOSystem | None, reference: Callable[[float], np.ndarray] | None = None,
    *, blocks: Sequence[NonlinearIOSystem] = (), name: str = "bmppc",
) -> InterconnectedSystem:
    """Interconnect plant, saturation, sigma-generator and law (Fig. of Section IV).

    Parameters
    ----------
    plant : NonlinearIOSystem
        Inputs ``usat[j]``, outputs ``x{i}[j]`` (e.g. :func:`strict_feedback_plant`).
        Every block may also be a python-control LTI system: a transfer
        function is converted to state space with its signal names, as
        `control.interconnect` does.
    law : NonlinearIOSystem
        Inputs ``x{i}[j]``, ``yd[j]`` (and ``sigma``), outputs ``u[j]``
        (e.g. :func:`ppc_law`, or any python-control controller with these names).
    sat : NonlinearIOSystem
        Inputs ``u[j]``, outputs ``usat[j]`` (e.g. :func:`saturation`).
    sigma : NonlinearIOSystem or None
        The modification block: inputs ``u[j]``, ``usat[j]`` and the outputs
        the law reads (``sigma`` for :func:`sigma_generator`, ``sigma{i}[j]``
        for :func:`~bmppc_control.blocks.baselines.reference_modification`); None
        for a law without modification.
    reference : callable, optional
        ``yd(t) -> (m,)``. If given, a :func:`reference_signal` block is added
        and the loop has no inputs; otherwise ``yd[j]`` are the loop's inputs.
    blocks : sequence of NonlinearIOSystem, optional
        Further blocks wired in by signal name, e.g. the scenario blocks of
        :mod:`bmppc_control.blocks.faults` (an actuator fault between ``usat``
        and a plant built with ``input="ua"``, a disturbance feeding
        ``d{i}[j]``, sensor noise between a plant built with
        ``output="xp"`` and the law). Their outputs are loop outputs too.
    name : str, optional
        Name of the interconnected system (default ``"bmppc"``).

    Returns
    -------
    control.InterconnectedSystem
        Outputs ``x{i}[j]``, ``u[j]``, ``usat[j]``, the modification block's
        outputs (``sigma`` for BM-PPC) and ``e[j] = x1[j] - yd[j]``; states
        are those of the blocks (plant first).

    Raises
    ------
    TypeError, ValueError
        For a missing or misnamed signal, a default-named extra block that
        would capture a loop signal, an extra block output that some other
        block already writes (interconnect would sum the two: the plant's,
        saturation's, law's, modification block's outputs, ``yd[j]``,
        ``e[j]`` or another extra block's), a dimension mismatch between blocks, a
        law and generator with different ``mu``, or a violation of
        condition (c1).

    Examples
    --------
    >>> from bmppc_control import paper_example
    >>> sc = paper_example()
    >>> sc.closed_loop.nstates, sc.closed_loop.ninputs
    (5, 0)
    """
    from .conditions import check_conditions
    from .law import PPCLaw
    from .modification import SigmaGenerator
    from .plants import StrictFeedbackPlant

    plant, law, sat = (as_iosystem(plant, "plant"), as_iosystem(law, "law"),
                       as_iosystem(sat, "sat"))
    sigma = None if sigma is None else as_iosystem(sigma, "sigma")
    if isinstance(blocks, NonlinearIOSystem) or not isinstance(blocks, Sequence):
        raise TypeError("blocks must be a list of python-control systems")
    extras = [as_iosystem(blk, f"blocks[{k}]") for k, blk in enumerate(blocks)]
    m = plant.m if isinstance(plant, StrictFeedbackPlant) else plant.ninputs
    usat, u, yd = vector("usat", m), vector("u", m), vector("yd", m)
    writers = loop_signal_writers(plant, law, sat, sigma, m, reference is not None)
    # what each loop signal is, for the messages (the more precise owner written last)
    owners = {s: f"an input of the plant {plant.name!r}" for s in plant.input_labels}
    owners.update(writers)
    for k, blk in enumerate(extras):
        _default_name_captures(blk, f"blocks[{k}]", owners)
    for k, blk in enumerate(extras):
        _written_twice(blk, f"blocks[{k}]", writers)
    extra_outputs = [s for blk in extras for s in blk.output_labels]
    if not extras:
        require_signals(plant, "plant", inputs=usat, outputs=vector("x1", m))
    else:
        missing = [s for s in plant.input_labels if s not in usat + extra_outputs]
        if missing:
            raise ValueError(f"plant {plant.name!r} reads {missing}, which neither the "
                             "saturation nor the extra blocks output")
    require_signals(sat, "sat", inputs=u, outputs=usat)
    if sat.ninputs != m:
        raise ValueError(f"sat has {sat.ninputs} channels but the plant has {m}")
    require_signals(law, "law", inputs=vector("x1", m) + yd, outputs=u)
    if law.noutputs != m:
        raise ValueError(f"law has {law.noutputs} outputs but the plant has {m} inputs")
    mod_outputs = [] if sigma is None else list(sigma.output_labels)
    available = set(plant.output_labels) | set(yd) | set(usat) | set(mod_outputs) \
        | set(extra_outputs)
    missing = [s for s in law.input_labels if s not in available]
    if missing and sigma is None and any(s.startswith("sigma") for s in missing):
        raise ValueError(f"law reads {missing}: pass its modification block "
                         "(sigma_generator for 'sigma')")
    if missing:
        raise ValueError(f"law reads {missing}, which no block outputs (plant "
                         f"{plant.name!r} outputs {plant.output_labels})")
    signals = available | set(u)
    for k, blk in enumerate(extras):
        missing = [s for s in blk.input_labels if s not in signals]
        if missing:
            raise ValueError(f"blocks[{k}] ({blk.name!r}) reads {missing}, which no block "
                             "outputs")
    readers = set(plant.input_labels) | set(law.input_labels) | set(sat.input_labels) \
        | {s for blk in extras for s in blk.input_labels} \
        | (set() if sigma is None else set(sigma.input_labels))
    for k, blk in enumerate(extras):
        if blk.noutputs and not set(blk.output_labels) & readers:
            raise ValueError(
                f"blocks[{k}] ({blk.name!r}) outputs {blk.output_labels}, which no block reads. "
                "Build the plant to read them (e.g. strict_feedback_plant(..., "
                "disturbance=True) for d{i}[j], input='ua' behind an actuator block, "
                "output='xp' in front of sensor noise)")
    syslist = [plant, sat] + extras
    if sigma is not None:
        require_signals(sigma, "sigma", inputs=u + usat)
        if sigma.ninputs != 2 * m:
            raise ValueError(f"modification block {sigma.name!r} has {sigma.ninputs // 2} "
                             f"channels, plant has {m}")
        syslist.append(sigma)
    syslist.append(law)
    if isinstance(law, PPCLaw) and isinstance(sigma, SigmaGenerator):
        check_conditions(law, sigma)
    syslist.append(ct.summing_junction(inputs=["x1", "-yd"], output="e", dimension=m,
                                       name="error"))
    inplist = yd
    if reference is not None:
        syslist.append(reference_signal(reference, m))
        inplist = []
    outlist = list(plant.output_labels) + u + usat
    outlist += mod_outputs
    outlist += vector("e", m)
    outlist += [s for s in extra_outputs if s not in outlist]
    distinct_params(syslist)
    return ct.interconnect(syslist, inplist=inplist, outlist=outlist, inputs=inplist or None,
                           outputs=outlist, name=name)


__all__ = [
    "as_iosystem", "closed_loop", "distinct_params", "require_signals", "subsystems",
]
