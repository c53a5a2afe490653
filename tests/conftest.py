"""Test-suite setup: the helper modules beside the tests import as top-level modules.

``tests/independent.py`` (the independent oracle) and the test modules that
share a test problem (``from test_compiled import compilable_problem``) are
imported by name; this makes that hold however pytest is started (the root
``conftest.py`` holds the ``slow`` marker).
"""

import os
import sys
from pathlib import Path

HERE = str(Path(__file__).parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)

# Background builds (bmppc_control.simulation.compiled._background) fork a compiler for
# every new loop a default simulate() runs: the suite's many loops would keep both cores
# busy. They are off here; tests/test_background_build.py turns them on where it tests them.
os.environ.setdefault("BMPPC_BACKGROUND_BUILD", "0")
