"""The default a notebook user gets: in a real Jupyter kernel, with background builds on
(the suite turns them off elsewhere, tests/conftest.py), a new loop's first run takes
the numpy path while a forked child builds its compiled form, and a later run of the
same session takes the compiled one; the kernel lives on through it."""

import json
import os
import sys

import nbformat
import pytest
from nbclient import NotebookClient
from user_loop import LOOP

from bmppc_control.simulation.compiled import _background

pytest.importorskip("numba")
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux") or not hasattr(os, "fork"),
                                reason="background builds fork: Linux only")

#: The session's cells: a user's loop (tests/user_loop.py), its first run, then runs of
#: it a second apart until one is compiled (bounded), as a user would rerun a cell.
CELLS = [
    LOOP.format(gain=1.25),
    "first = bm.simulate(loop(), np.linspace(0.0, 2.0, 21), [0.2])\n"
    "first.solver_stats.path, first.solver_stats.note",
    "import time\n"
    "later, deadline = [], time.monotonic() + 600\n"
    "while time.monotonic() < deadline:\n"
    "    resp = bm.simulate(loop(), np.linspace(0.0, 2.0, 21), [0.2])\n"
    "    later.append(resp.solver_stats.path)\n"
    "    if later[-1] == 'compiled':\n"
    "        break\n"
    "    time.sleep(1.0)\n",
    "import json\n"
    "print(json.dumps({'first': [first.solver_stats.path, first.solver_stats.note],\n"
    "                  'later': later, 'note': resp.solver_stats.note,\n"
    "                  'gap': float(abs(resp.x - first.x).max()),\n"
    "                  'background': os.environ.get('BMPPC_BACKGROUND_BUILD')}))",
]


def test_a_notebook_session_runs_a_new_loop_compiled_once_its_background_build_is_done(
        tmp_path, monkeypatch):
    # the kernel inherits this environment: the package's default (no switch set), and a
    # cache of its own, so that the loop is new to it; numba's cache is the suite's
    monkeypatch.delenv(_background.ENV, raising=False)
    monkeypatch.setenv("BMPPC_CACHE_DIR", str(tmp_path / "bmppc"))
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("import os\n" + CELLS[0]),
                *(nbformat.v4.new_code_cell(src) for src in CELLS[1:])]
    NotebookClient(nb, timeout=900, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    out = json.loads(nb.cells[-1].outputs[0]["text"])
    assert out["background"] is None
    path, note = out["first"]
    assert path == "ordered" and "being built in the background (process" in note, note
    assert out["later"][-1] == "compiled", out["later"]
    assert out["note"].startswith("built in the background (process"), out["note"]
    # the same trajectory either way (the two Radau implementations at rtol 1e-6)
    assert out["gap"] < 1e-5
