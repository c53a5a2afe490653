"""The adapter over numba's private and internal names: the releases pyproject declares
are the adapter's and hold the installed one, a numba that lacks a name the adapter reads
leaves the loop without a compiled form (saying which name), the adapter's functions
work on the installed numba, and no module but the two adapters reads numba's or
python-control's private names."""

import ast
import re
from pathlib import Path

import pytest

import bmppc_control
from bmppc_control.simulation.compiled import _numba_api as api

PACKAGE = Path(bmppc_control.__file__).parent
ADAPTERS = {PACKAGE / "simulation" / "_control_api.py",
            PACKAGE / "simulation" / "compiled" / "_numba_api.py"}
PYPROJECT = Path(__file__).parents[1] / "pyproject.toml"


@pytest.fixture
def fresh():
    """The adapter's verdict decided again in the test (it is kept per process)."""
    api.unusable.cache_clear()
    yield
    api.unusable.cache_clear()


def declared() -> list[str]:
    """Every numba requirement of pyproject.toml (the ``compiled``, ``test`` and ``docs``
    extras), as its version specifier."""
    if not PYPROJECT.is_file():
        pytest.skip("no pyproject.toml beside the tests (an installed package)")
    return re.findall(r'"numba\s*([^";\]]*)', PYPROJECT.read_text())


def test_the_declared_range_is_the_adapters_and_holds_the_installed_release():
    lo, hi = api.SUPPORTED
    want = f">={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]}"
    assert lo[2] == hi[2] == 0
    assert declared() == [want] * 3
    pytest.importorskip("numba")
    assert api.check() == []
    assert api.unusable() == ""


def test_a_numba_without_a_name_has_no_compiled_loop_and_the_name_is_said(
        monkeypatch, fresh):
    pytest.importorskip("numba")
    from numba.experimental import function_type

    from bmppc_control.simulation.compiled import _kernels

    monkeypatch.delattr(function_type, "_get_jit_address")
    assert "numba.experimental.function_type._get_jit_address" in api.unusable()
    assert any("_get_jit_address" in p for p in api.check())
    with pytest.raises(_kernels.NotCompilable, match=r"lacks .*_get_jit_address.*"
                                                     r"pip install \"numba>=0\.61,<"):
        _kernels.numba_module()


def test_a_release_outside_the_range_is_named_but_used_when_it_has_the_names(
        monkeypatch, fresh):
    pytest.importorskip("numba")
    monkeypatch.setattr(api, "_version", lambda: "0.69.0")
    assert api.check() == ["numba 0.69.0 is outside the tested range >=0.61,<0.69"]
    assert api.unusable() == ""


def test_the_compiler_lock_is_numbas_and_the_cache_record_is_read():
    numba = pytest.importorskip("numba")
    from numba.core import compiler_lock

    lock = api.compiler_lock()
    assert lock is not None and lock.acquire(timeout=60)    # a loading thread may hold it
    try:
        assert compiler_lock.global_compiler_lock.is_locked()
    finally:
        lock.release()
    assert api.cache_missed(object()) is False
    assert api.cache_missed(numba.njit(lambda x: x)) is False


def test_a_function_is_called_at_its_address_and_its_exception_reaches_the_caller():
    """What the compiled integrator relies on (``_integrator.core_at``): a first-class
    function made from a dispatcher's address is called, and an exception raised in it
    reaches the caller."""
    numba = pytest.importorskip("numba")
    from numba import types
    from numba.extending import intrinsic

    sig = types.float64(types.float64)
    fntype = types.FunctionType(sig)

    @numba.njit(sig)
    def half(x):
        if x < 0.0:
            raise ValueError("negative")
        return 0.5 * x

    @intrinsic
    def at(typingctx, address):
        def codegen(context, builder, signature, args):
            return api.function_at(context, builder, fntype, args[0])
        return fntype(types.int64), codegen

    @numba.njit(types.float64(types.int64, types.float64))
    def call(address, x):
        return at(address)(x)

    address = api.jit_address(half, sig)
    assert isinstance(address, int) and address > 0
    assert call(address, 3.0) == 1.5
    with pytest.raises(ValueError, match="negative"):
        call(address, -1.0)


def _adapters_names() -> set[str]:
    """The private and internal attribute names the two adapters read: python-control's
    (every ``._name`` in its adapter) and numba's (:data:`USED`, but ``stats``, which is
    also the package's own name for an MPC controller's statistics)."""
    tree = ast.parse((PACKAGE / "simulation" / "_control_api.py").read_text())
    control = {n.attr for n in ast.walk(tree)
               if isinstance(n, ast.Attribute) and _private(n.attr)}
    numba = {name for names in api.USED.values() for name in names} - {"stats"}
    return control | numba


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _theirs(module: str | None) -> bool:
    return module is not None and module.split(".")[0] in ("numba", "control")


def _reads(path: Path, names: set[str], text: str | None = None) -> list[str]:
    """Where `path` reads a private name of numba or python-control: one imported
    (``from numba.x import _y``, ``import numba._x``), an attribute reached from a name
    bound to them (``numba.core._x``, ``ct._x``, ``types._x`` after ``from numba import
    types``), a dotted path in a string (``"numba.core._x"``), or an attribute the
    adapters read (`names`) on anything but ``self`` and ``cls``. `text` is the module's
    text when it is not `path`'s."""
    tree = ast.parse(path.read_text() if text is None else text, str(path))
    bound = {"numba"}           # the package hands numba around as an argument of that name
    found = []

    def where(node, what):
        found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}: {what}")

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if _theirs(alias.name):
                    bound.add(alias.asname or alias.name.split(".")[0])
                    if any(_private(p) for p in alias.name.split(".")):
                        where(node, f"import {alias.name}")
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and _theirs(node.module):
            for alias in node.names:
                bound.add(alias.asname or alias.name)
                if _private(alias.name) or any(_private(p) for p in node.module.split(".")):
                    where(node, f"from {node.module} import {alias.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            chain, root = [node.attr], node.value
            while isinstance(root, ast.Attribute):
                chain.append(root.attr)
                root = root.value
            mine = isinstance(root, ast.Name) and root.id in ("self", "cls")
            if isinstance(root, ast.Name) and root.id in bound and any(map(_private, chain)):
                where(node, ".".join([root.id, *reversed(chain)]))
            elif node.attr in names and not mine:
                where(node, f".{node.attr}")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if re.fullmatch(r"(numba|control)(\.\w+)*\._(?!_)\w*(\.\w+)*", node.value):
                where(node, repr(node.value))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
              and node.func.id in ("getattr", "hasattr", "setattr", "delattr")
              and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant)
              and node.args[1].value in names):
            where(node, f"{node.func.id}(..., {node.args[1].value!r})")
    return found


def test_no_module_but_the_adapters_reads_numbas_or_python_controls_private_names():
    names = _adapters_names()
    assert {"_rhs", "_compute_static_io", "_get_jit_address", "_lock", "jit_addr"} <= names
    files = sorted(p for p in PACKAGE.rglob("*.py") if p not in ADAPTERS)
    assert len(files) > 20
    assert [hit for path in files for hit in _reads(path, names)] == []


def test_the_scan_finds_each_kind_of_read():
    """The check above would see each way a module could read a private name."""
    names = _adapters_names()
    text = ("import control as ct\n"
            "import numba._helperlib\n"
            "from numba.core import types\n"
            "from numba.experimental.function_type import _get_jit_address\n"
            "def f(numba, sys, lock, fn):\n"
            "    numba.core.compiler_lock.global_compiler_lock._lock.acquire()\n"
            "    ct._private()\n"
            "    types._x\n"
            "    sys._update_params({})\n"
            "    getattr(lock, '_lock')\n"
            "    fn.jit_addr = 0\n"
            "    self._rhs = 1\n"
            "    return 'numba.core._private'\n")
    hits = _reads(PACKAGE / "probe.py", names, text)
    kinds = ["import numba._helperlib", "import _get_jit_address", "._lock.acquire",
             "ct._private", "types._x", "._update_params", "'_lock'", ".jit_addr",
             "'numba.core._private'"]
    for kind in kinds:
        assert any(kind in hit for hit in hits), kind
    assert not any("_rhs" in hit for hit in hits)       # a module's own attribute on self
