"""The root conftest's ``slow`` mark for notebooks: read from the notebook's own metadata,
and a misspelt key stops the collection instead of leaving the notebook out of the group."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("root_conftest", ROOT / "conftest.py")
root_conftest = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(root_conftest)


def _notebook(tmp_path, metadata):
    path = tmp_path / "nb.ipynb"
    path.write_text(json.dumps({"cells": [], "metadata": metadata, "nbformat": 4,
                                "nbformat_minor": 5}))
    return path


@pytest.mark.parametrize("metadata, slow", [
    ({}, False),
    ({"kernelspec": {"name": "python3"}}, False),
    ({"bmppc_control": {"slow": True}}, True),
    ({"bmppc_control": {"slow": False}}, False),
])
def test_the_mark_is_read_from_the_notebooks_metadata(tmp_path, metadata, slow):
    assert root_conftest.notebook_is_slow(_notebook(tmp_path, metadata)) is slow


@pytest.mark.parametrize("metadata, match", [
    ({"bmppc_contrl": {"slow": True}}, "did you mean 'bmppc_control'"),
    ({"bmppc_control": {"slwo": True}}, "keys in"),
    ({"bmppc_control": {"slow": "yes"}}, "must be true or false"),
    ({"bmppc_control": True}, "must be a mapping"),
])
def test_a_misspelt_mark_stops_the_collection(tmp_path, metadata, match):
    with pytest.raises(pytest.UsageError, match=match):
        root_conftest.notebook_is_slow(_notebook(tmp_path, metadata))


def test_the_long_notebooks_carry_the_mark():
    slow = {p.name for p in (ROOT / "notebooks").glob("*.ipynb")
            if root_conftest.notebook_is_slow(p)}
    assert slow == {"03_vs_linear_controllers.ipynb", "04_parameter_tuning.ipynb",
                    "05_robustness.ipynb", "06_high_order_design.ipynb"}
