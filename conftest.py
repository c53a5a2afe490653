"""Suite-wide test configuration: the ``slow`` marker.

The README's test command runs every test but the few long ones
(``pytest -m "not slow" -n auto``), so that a contributor has it back in minutes;
CI (``.ci/run``) runs those too, with ``pytest -m slow``. A long test carries
the mark where it is defined (``@pytest.mark.slow``, or ``pytestmark`` for a
whole module). A notebook, which nbmake runs as one item and which cannot carry
a decorator, says so in its own metadata::

    "metadata": {"bmppc_control": {"slow": true}, ...}

so that the mark goes with the file however it is renamed. A misspelt key
(``bmppc_contrl``, or another key under ``bmppc_control``) or a value other than
``true``/``false`` stops the collection rather than leaving the notebook unmarked.
"""

import json
from pathlib import Path

import pytest

#: The keys a notebook's ``metadata["bmppc_control"]`` may hold.
NOTEBOOK_KEYS = frozenset({"slow"})


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: a long test; CI runs it with pytest -m slow")


def notebook_is_slow(path: Path) -> bool:
    """Whether the notebook at ``path`` asks for the ``slow`` mark in its metadata."""
    meta = json.loads(path.read_text(encoding="utf-8")).get("metadata", {})
    near = [k for k in meta if k.lower().startswith("bmppc") and k != "bmppc_control"]
    if near:
        raise pytest.UsageError(f"{path}: metadata key {near[0]!r}: did you mean 'bmppc_control'?")
    ours = meta.get("bmppc_control", {})
    if not isinstance(ours, dict) or not set(ours) <= NOTEBOOK_KEYS:
        raise pytest.UsageError(
            f"{path}: metadata['bmppc_control'] must be a mapping with keys in "
            f"{sorted(NOTEBOOK_KEYS)}, not {ours!r}")
    slow = ours.get("slow", False)
    if not isinstance(slow, bool):
        raise pytest.UsageError(
            f"{path}: metadata['bmppc_control']['slow'] must be true or false, not {slow!r}")
    return slow


def pytest_collection_modifyitems(config, items):
    for item in items:
        path = Path(str(item.path))
        if path.suffix == ".ipynb" and notebook_is_slow(path):
            item.add_marker(pytest.mark.slow)
    # the notebooks first: each is one long item (up to a minute and more), and with
    # -n auto a long item taken last keeps one worker busy while the others idle (the
    # rest keep their order, so a module's tests stay together)
    items.sort(key=lambda item: Path(str(item.path)).suffix != ".ipynb")
