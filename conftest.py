"""Suite-wide test configuration: the ``slow`` marker.

The README's test command runs every test but the few long ones
(``pytest -m "not slow" -n auto``), so that a contributor has it back in minutes;
CI (``.ci/run``) runs those too, with ``pytest -m slow``. The long ones are
listed here, in one place: the two study notebooks, the study command, the
tuning searches, the compile-cache tests, which compile in fresh
interpreters, and a test that compiles a loop of its own.
"""

import pytest

SLOW = (
    "notebooks/04_parameter_tuning.ipynb",
    "notebooks/05_robustness.ipynb",
    "tests/test_studies.py::test_study_command_writes_consistent_outputs",
    "tests/test_tune.py::",
    "tests/test_compile_cache.py::",
    "tests/test_simulation_paths.py::test_fault_and_noise_blocks_run_compiled_as_on_the_numpy_path",
    "tests/test_ppc_design.py::test_flexible_joint",
    "tests/test_ppc_design.py::test_the_floor_is",
    "tests/test_ppc_design.py::test_an_actuator_below",
    "tests/test_ppc_design.py::test_motor_arm",
)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: a long test; CI runs it with pytest -m slow")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid.startswith(SLOW):
            item.add_marker(pytest.mark.slow)
