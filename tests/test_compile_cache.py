"""The compile cache cannot be fooled or hijacked (see the security section of docs/solvers.md).

Each compiled run is checked against the numpy path of the same loop, which
shares no code with the generated wiring. New processes are real subprocesses,
so that the disk cache, not the in-process one, is what is tested.
"""

import json
import os
import subprocess
import sys
import textwrap
import types
import warnings
from pathlib import Path

import numpy as np
import pytest
from user_loop import LOOP

import bmppc_control as bm
from bmppc_control import CacheWarning
from bmppc_control.simulation import compiled
from bmppc_control.simulation.compiled import _cache as disk_cache
from bmppc_control.simulation.compiled._user import stable

pytest.importorskip("numba")
# the module compiles loops, many in fresh interpreters
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
T = np.linspace(0.0, 1.0, 11)

# A one-channel, one-step loop (tests/user_loop.py): the cheapest thing to compile.


def process_env(cache: Path, extra_env: dict | None = None) -> dict:
    """The environment of a test's new interpreter: `cache` as the package's cache. numba
    keeps its index beside the entry unless NUMBA_CACHE_DIR says otherwise, and the tests
    read it there, so a NUMBA_CACHE_DIR of the caller's is not passed on."""
    return {**{k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"},
            "BMPPC_CACHE_DIR": str(cache), **(extra_env or {})}


def run_in_new_process(cache: Path, gain: float = 1.0, extra_env: dict | None = None,
                       compiled: bool | None = None) -> dict:
    """Simulate the small loop in a fresh interpreter; returns its path, warnings and states.

    With ``compiled=None`` (simulate's default) a loop found in the disk cache
    runs compiled and any other runs on numpy; True builds it and waits."""
    code = LOOP.format(gain=gain) + textwrap.dedent(f"""
        import json, warnings
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            resp = bm.simulate(loop(), np.linspace(0.0, 1.0, 11), [0.2], compiled={compiled})
        print(json.dumps({{"path": resp.solver_stats.path, "note": resp.solver_stats.note,
                          "x": resp.x.tolist(),
                          "warnings": [f"{{w.category.__name__}}: {{w.message}}"
                                       for w in caught]}}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=process_env(cache, extra_env),
                         cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def numpy_reference(gain: float) -> np.ndarray:
    ns: dict = {}
    exec(LOOP.format(gain=gain), ns)  # noqa: S102 - this file's own test loop
    return bm.simulate(ns["loop"](), T, [0.2], compiled=False).x


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A private cache directory holding the small loop, compiled once."""
    directory = tmp_path_factory.mktemp("cache") / "bmppc"
    first = run_in_new_process(directory, compiled=True)
    assert first["path"] == "compiled", first
    return directory


def test_a_first_run_never_waits_on_a_compiler(tmp_path):
    """An empty cache: the run takes the numpy path and says so; compiled=True builds it,
    and later runs, in this process or a new one, take it."""
    cold = run_in_new_process(tmp_path / "empty")
    # (the suite turns background builds off: the note then says so after NOT_BUILT)
    assert cold["path"] == "ordered" and cold["note"].startswith(compiled.NOT_BUILT), cold
    np.testing.assert_allclose(cold["x"], numpy_reference(1.0), atol=1e-5)
    code = LOOP.format(gain=1.0) + textwrap.dedent("""
        import json
        t = np.linspace(0.0, 1.0, 11)
        first = bm.simulate(loop(), t, [0.2])
        built = bm.simulate(loop(), t, [0.2], compiled=True)
        later = bm.simulate(loop(), t, [0.2])
        print(json.dumps([r.solver_stats.path for r in (first, built, later)]))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=process_env(tmp_path / "session"),
                         cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == ["ordered", "compiled", "compiled"]
    # the build reached the disk: a new process finds it and does not wait
    assert run_in_new_process(tmp_path / "session")["path"] == "compiled"


def entry(directory: Path) -> Path:
    (path,) = directory.glob("bmppc_core_*.py")
    return path


# --- 1. the key covers everything compiled code depends on --------------------------------

def test_defaults_and_module_attributes_are_part_of_the_key():
    def plant_loop(g):
        rho = bm.ExponentialPerformance(1.0, 0.05, 1.0)
        return bm.closed_loop(
            bm.strict_feedback_plant([lambda t, x: -x[:1]], [g], 1),
            bm.ppc_law(1.0, 0.5, 2.0, [rho], m=1), bm.saturation(2.0, m=1),
            bm.sigma_generator(1, 5.0, 2.0, 0.0, 1.0), reference=lambda t: np.array([0.5]))

    def with_default(c):
        def g(t, x, c=c):
            return c * np.eye(1)
        return g

    cfg = types.ModuleType("cfg")
    cfg.c = 1.0

    def from_module(t, x):
        return cfg.c * np.eye(1)

    keys = {stable(with_default(1.0)), stable(with_default(0.3))}
    assert len(keys) == 2 and None not in keys
    before = stable(from_module)
    cfg.c = 0.3
    assert stable(from_module) not in (before, None)
    # and the runs differ as the numpy path says they must
    for g in (with_default(1.0), with_default(0.3)):
        fast = bm.simulate(plant_loop(g), T, [0.2], compiled=True)
        slow = bm.simulate(plant_loop(g), T, [0.2], compiled=False)
        np.testing.assert_allclose(fast.x, slow.x, atol=1e-5)


def test_key_is_the_same_under_every_hash_seed():
    code = textwrap.dedent("""
        import numpy as np
        from bmppc_control.simulation.compiled._user import stable
        a, b, c = 1.0, 2.0, 3.0
        def f(t, x):
            return np.array([a * x[0], b * x[1], c * x[0]])
        print(stable(f))
    """)
    keys = set()
    for seed in ("1", "2"):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env={**os.environ, "PYTHONHASHSEED": seed}, cwd=ROOT, timeout=300)
        assert out.returncode == 0, out.stderr
        keys.add(out.stdout.strip())
    assert len(keys) == 1 and "None" != keys.pop()


def test_a_new_process_reuses_the_entry_and_a_changed_global_does_not(cache):
    again = run_in_new_process(cache)
    assert again["path"] == "compiled" and not again["warnings"]
    np.testing.assert_allclose(again["x"], numpy_reference(1.0), atol=1e-5)
    other = run_in_new_process(cache, gain=0.3, compiled=True)
    np.testing.assert_allclose(other["x"], numpy_reference(0.3), atol=1e-5)
    assert len(list(cache.glob("bmppc_core_*.py"))) == 2


# --- 2, 4, 5. the content is verified before it is imported; damage heals ---------------

def test_an_appended_line_never_runs(cache, tmp_path):
    marker = tmp_path / "ran"
    for path in cache.glob("bmppc_core_*.py"):
        with open(path, "a") as fh:
            fh.write(f"\nopen({str(marker)!r}, 'w').write('pwned')\n")
    out = run_in_new_process(cache)
    assert not marker.exists()
    assert any("CacheWarning" in w and "did not hold what it must" in w for w in out["warnings"])
    np.testing.assert_allclose(out["x"], numpy_reference(1.0), atol=1e-5)


@pytest.mark.parametrize("damage", ["edit", "cut"])
def test_an_edited_or_cut_file_is_rebuilt(cache, damage):
    for path in cache.glob("bmppc_core_*.py"):
        text = path.read_text()
        if damage == "edit":       # scale the saturated command by 1.05
            assert " = _sat(" in text
            text = text.replace(" = _sat(", " = 1.05 * _sat(")
        else:                      # cut at a line boundary
            lines = text.splitlines(keepends=True)
            text = "".join(lines[: len(lines) // 2])
        path.write_text(text)
    out = run_in_new_process(cache)
    assert out["path"] == "compiled"
    assert any("CacheWarning" in w for w in out["warnings"]), out
    np.testing.assert_allclose(out["x"], numpy_reference(1.0), atol=1e-5)
    healed = run_in_new_process(cache)
    assert healed["path"] == "compiled" and not healed["warnings"]


def test_a_cut_numba_index_is_rebuilt(cache):
    index = sorted((cache / "__pycache__").glob("bmppc_core_*.nbi"))
    assert index
    for path in index:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 3])
    out = run_in_new_process(cache)
    assert out["path"] == "compiled", out
    np.testing.assert_allclose(out["x"], numpy_reference(1.0), atol=1e-5)
    again = run_in_new_process(cache)
    assert again["path"] == "compiled" and not again["warnings"]


# --- 3. no followed links; 2. a private directory ----------------------------------------

def test_a_link_at_the_entry_is_replaced_not_followed(tmp_path, monkeypatch):
    directory = tmp_path / "cache"
    monkeypatch.setenv("BMPPC_CACHE_DIR", str(directory))
    src = "def core(t, z, P):\n    return z, z, 1.0\n"
    digest = disk_cache.cache_key(src, {}, "x")
    directory.mkdir(mode=0o700)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (directory / f"bmppc_core_{digest}.py").symlink_to(victim)
    (directory / f"bmppc_core_{digest}.{os.getpid()}.tmp").symlink_to(victim)  # old tmp name
    with pytest.warns(CacheWarning, match="did not hold what it must"):
        module = disk_cache.cached_module(src, {}, "x")
    assert module is not None and callable(module.core)
    assert victim.read_text() == "precious"
    path = directory / f"bmppc_core_{digest}.py"
    assert path.is_file() and not path.is_symlink()


@pytest.mark.parametrize("setup", ["world-writable", "a file", "foreign owner"])
def test_an_untrusted_directory_is_refused(tmp_path, monkeypatch, setup):
    directory = tmp_path / "cache"
    if setup == "world-writable":
        directory.mkdir()
        directory.chmod(0o777)
        text = "others can write"
    elif setup == "a file":
        directory.write_text("")
        text = "cannot be created or read"
    else:
        if os.geteuid() != 0:
            pytest.skip("needs root to hand a directory to another user")
        directory.mkdir()
        os.chown(directory, 65534, 65534)
        text = "belongs to uid 65534"
    monkeypatch.setenv("BMPPC_CACHE_DIR", str(directory))
    with pytest.warns(CacheWarning, match=text):
        assert disk_cache.private_dir() is None


def test_the_directory_is_created_private(tmp_path, monkeypatch):
    directory = tmp_path / "new" / "cache"
    monkeypatch.setenv("BMPPC_CACHE_DIR", str(directory))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert disk_cache.private_dir() == directory
    assert directory.stat().st_mode & 0o777 == 0o700


# --- 6. a user with no writable home -----------------------------------------------------

@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                    reason="needs root to run a process as the nobody user")
def test_nobody_without_a_home_runs_compiled(tmp_path):
    cache = tmp_path / "nobody-cache"
    cache.mkdir()
    os.chown(cache, 65534, 65534)
    tmp_path.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k not in ("HOME", "NUMBA_CACHE_DIR")}
    env["BMPPC_CACHE_DIR"] = str(cache)
    code = LOOP.format(gain=1.0) + textwrap.dedent("""
        import json
        resp = bm.simulate(loop(), np.linspace(0.0, 1.0, 11), [0.2], compiled=True)
        print(json.dumps({"path": resp.solver_stats.path, "x": resp.x.tolist()}))
    """)
    out = subprocess.run(["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
                          sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd="/", timeout=600)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["path"] == "compiled"
    np.testing.assert_allclose(res["x"], numpy_reference(1.0), atol=1e-5)


def test_an_entry_built_with_numbas_index_elsewhere_is_not_waited_for(tmp_path, monkeypatch):
    """numba keeps an entry's index in $NUMBA_CACHE_DIR (or beside the entry): built under
    one location, the entry is compiled again under another, so a run that does not wait
    for a compile (compiled=None) must not count it as built."""
    import importlib.metadata

    monkeypatch.setenv("BMPPC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    src, names = "def core(t, z, P):\n    return z, z, 1.0\n", {}
    directory = disk_cache.private_dir()
    name = f"bmppc_core_{disk_cache.cache_key(src, names, importlib.metadata.version('numba'))}"
    (directory / f"{name}.py").write_text(src)
    assert not disk_cache.on_disk(src, names)            # not built yet
    disk_cache.mark_built(directory, name)
    assert disk_cache.on_disk(src, names)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    assert not disk_cache.on_disk(src, names)
    disk_cache.mark_built(directory, name)               # built again, for that location
    assert disk_cache.on_disk(src, names)


def test_removing_an_entry_removes_its_files_and_its_build_log(tmp_path):
    from bmppc_control.simulation.compiled._cache import remove_entry

    name = "bmppc_core_0123456789abcdef01234567"
    (tmp_path / "__pycache__").mkdir()
    files = [tmp_path / f"{name}{ext}" for ext in (".py", ".built", ".log")]
    files.append(tmp_path / "__pycache__" / f"{name}.core-1.py311.nbi")
    other = tmp_path / "bmppc_core_ffffffffffffffffffffffff.py"
    for f in [*files, other]:
        f.write_text("x")
    remove_entry(tmp_path, name)
    assert not any(f.exists() for f in files) and other.exists()


def test_numbas_files_are_removed_where_numba_keeps_them(tmp_path, monkeypatch):
    """Beside the entry, or under $NUMBA_CACHE_DIR (one folder per directory, named by
    numba); forget_compiled keeps the module itself."""
    from bmppc_control.simulation.compiled._cache import forget_compiled, remove_entry

    name = "bmppc_kernels_0123456789abcdef01234567"
    (tmp_path / "entry" / "__pycache__").mkdir(parents=True)
    (tmp_path / "numba" / "entry_3f2a").mkdir(parents=True)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    module = tmp_path / "entry" / f"{name}.py"
    beside = tmp_path / "entry" / "__pycache__" / f"{name}._sat-15.py311.nbi"
    elsewhere = [tmp_path / "numba" / "entry_3f2a" / f"{name}._sat-15.py311.{ext}"
                 for ext in ("nbi", "0.nbc")]
    other = tmp_path / "numba" / "entry_3f2a" / "bmppc_kernels_ffff._sat-15.py311.nbi"
    for f in [module, beside, *elsewhere, other]:
        f.write_text("x")
    forget_compiled(tmp_path / "entry", name)
    assert module.exists() and other.exists()
    assert not beside.exists() and not any(f.exists() for f in elsewhere)
    beside.write_text("x")
    remove_entry(tmp_path / "entry", name)
    assert not module.exists() and not beside.exists() and other.exists()


def test_a_cut_index_of_the_kernels_or_the_integrator_is_rebuilt(tmp_path):
    """numba's files of the block kernels and of the integrator are healed as a loop's
    are: the next process builds them again (a CacheWarning says so) and runs compiled,
    the one after it loads them without a warning."""
    directory = tmp_path / "bmppc"
    assert run_in_new_process(directory, compiled=True)["path"] == "compiled"
    index = [p for prefix in ("bmppc_kernels_", "bmppc_integrator_")
             for p in (directory / "__pycache__").glob(f"{prefix}*.nbi")]
    assert {p.name.split("_")[1] for p in index} == {"kernels", "integrator"}
    for path in index:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 3])
    out = run_in_new_process(directory)
    assert out["path"] == "compiled", out
    assert any("CacheWarning" in w and "kernels" in w for w in out["warnings"]), out
    np.testing.assert_allclose(out["x"], numpy_reference(1.0), atol=1e-5)
    again = run_in_new_process(directory)
    assert again["path"] == "compiled" and not again["warnings"], again
