"""The package's layers, read from its source: imports run down the layers, never up, and
form no cycle; every module declares its public names."""

import ast
import importlib
import sys
import warnings
from pathlib import Path

import pytest

import bmppc_control

PKG = Path(bmppc_control.__file__).parent
#: Each layer imports only from those before it (private helpers first, the top level last).
LAYERS = ("_private", "blocks", "simulation", "analysis", "design", "paper", "_top")


def _module(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1 or parts[1] == "__main__":
        return "_top"
    return parts[1] if parts[1] in LAYERS else "_private"


def _imports() -> dict[str, set[str]]:
    """module -> the package's modules it imports (at module level or inside functions)."""
    out = {}
    for path in PKG.rglob("*.py"):
        mod = _module(path)
        package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.split(".")[0] != "bmppc_control":
                    continue
                found.add(target)
                for alias in node.names:        # from pkg import submodule
                    if (PKG.parent / (target.replace(".", "/") + f"/{alias.name}.py")).exists():
                        found.add(f"{target}.{alias.name}")
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.startswith("bmppc_control.")}
        out[mod] = found - {mod}
    return out


def test_imports_run_down_the_layers():
    up = [(mod, target) for mod, targets in _imports().items() for target in targets
          if LAYERS.index(_layer(target)) > LAYERS.index(_layer(mod))]
    assert up == []


def test_the_modules_import_no_cycle():
    imports = _imports()
    graph = {m: {t for t in ts if t in imports} for m, ts in imports.items()}
    # a package imports its own modules (its __init__ re-exports them): not a cycle
    graph = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}
    state: dict[str, int] = {}
    cycles = []

    def visit(m, path):
        state[m] = 1
        for t in graph[m]:
            if state.get(t) == 1:
                cycles.append(path[path.index(t):] + [t])
            elif t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])
    assert cycles == []


def test_every_module_declares_its_public_names():
    missing = []
    for path in PKG.rglob("*.py"):
        if path.name.startswith("_") and path.name != "__init__.py":
            continue
        tree = ast.parse(path.read_text())
        if not any(isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "__all__"
                                                     for t in n.targets) for n in tree.body):
            if path.name != "__init__.py" or _module(path) != "bmppc_control":
                missing.append(_module(path))
    assert missing == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in bmppc_control.__all__:
            assert getattr(bmppc_control, name) is not None


def test_importing_the_package_installs_no_import_hook():
    ours = [f for f in sys.meta_path if type(f).__module__.startswith("bmppc_control")]
    assert ours == []
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("bmppc_control.law")   # a path of the unreleased flat layout
