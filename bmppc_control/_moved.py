"""The module paths of release 0.1's flat layout, kept for one release.

``import bmppc_control.law`` (or ``from bmppc_control.examples import
paper_example``) still works and gives the module's new home, with a
:class:`DeprecationWarning` that names it. One table, :data:`MOVED`, and one
import hook serve every old path; no file is left at the old place.

Three old modules have no alias: ``closed_loop``, ``saturation`` and
``sweep`` share their names with the package's functions, and importing a
module under such a name would put the module in the function's place
(``bmppc_control.saturation`` is the function, as it always was).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings

#: Old module (under ``bmppc_control.``) -> its new module(s), in the layer subpackages.
MOVED: dict[str, tuple[str, ...]] = {
    "adapters": ("blocks.adapters",),
    "baselines": ("blocks.baselines",),
    "law": ("blocks.law",),
    "mappings": ("blocks.mappings",),
    "modification": ("blocks.modification",),
    "performance": ("blocks.performance",),
    "plants": ("blocks.plants",),
    "scenarios": ("blocks.faults",),
    "comparison": ("analysis.comparison",),
    "plotting": ("analysis.plotting",),
    "compiled": ("simulation.compiled",),
    "diagram": ("simulation.diagram",),
    "sampled_data": ("blocks.sampled", "simulation.sampled", "design.sampling"),
    "tuning": ("design.tune",),
    "examples": ("paper.example",),
    "studies": ("paper.studies",),
    "cli": ("paper.cli",),
}

_ROOT = __name__.rsplit(".", 1)[0]
_HERE = __file__.rsplit("_moved.py", 1)[0]     # the package's directory


def warn_moved(old: str, new: tuple[str, ...]) -> None:
    """The DeprecationWarning of an old path (``old`` under the package, e.g. ``"law"`` or
    ``"analysis.check_conditions"``), attributed to the first line outside the package."""
    where = " and ".join(f"{_ROOT}.{n}" for n in new)
    # warnings skips importlib's frames when it counts; count this package's own
    frame, level = sys._getframe(1), 2
    while frame is not None and (frame.f_code.co_filename.startswith("<frozen importlib")
                                 or frame.f_code.co_filename.startswith(_HERE)):
        if not frame.f_code.co_filename.startswith("<frozen importlib"):
            level += 1
        frame = frame.f_back
    warnings.warn(f"{_ROOT}.{old} moved to {where}; the old path goes in the next release",
                  DeprecationWarning, stacklevel=level)


def resolve(old: str) -> types.ModuleType:
    """The module an old path stands for (the public names of several, for a split one)."""
    new = MOVED[old]
    if len(new) == 1:
        return importlib.import_module(f"{_ROOT}.{new[0]}")
    if f"{_ROOT}.{old}" in sys.modules:       # merged once, by an import or a read
        return sys.modules[f"{_ROOT}.{old}"]
    merged = types.ModuleType(f"{_ROOT}.{old}", f"Moved to {', '.join(new)}.")
    for name in new:
        mod = importlib.import_module(f"{_ROOT}.{name}")
        for key in getattr(mod, "__all__", ()):
            setattr(merged, key, getattr(mod, key))
    sys.modules[merged.__name__] = merged
    return merged


class _Loader(importlib.abc.Loader):
    def __init__(self, old: str) -> None:
        self.old = old

    def create_module(self, spec):
        warn_moved(self.old, MOVED[self.old])
        return resolve(self.old)

    def exec_module(self, module) -> None:
        pass


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        head, _, old = fullname.rpartition(".")
        if head != _ROOT or old not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Loader(old))


def install() -> None:
    """Let the old module paths import (once per interpreter)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())   # before any finder that could see a stale file
