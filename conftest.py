"""Collection for the whole repository (tests/ and notebooks/)."""

import os

import pytest

# The tests are compile-bound: hundreds of small programs, each run a few times, where
# LLVM's optimisation passes cost more time than they save (measured on two slow tests:
# 76 s -> 62 s). The level changes the compiled code's speed and its rounding, not the
# algorithms: measured on the paper's Case 2 run, the error norms moved by 4e-9 relative
# (an adaptive Tsit5 solve, whose step sequence follows the rounding), far below every
# tolerance here. Set before JAX starts (here, in each pytest-xdist worker, and inherited
# by the CLI subprocesses and notebook kernels); benchmarks and users keep XLA's default.
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
).strip()


def pytest_collection_modifyitems(config, items):
    # Notebooks run end to end (minutes): they belong to the slow tier, which CI runs
    # after the README's test command (`python -m pytest -m slow`).
    for item in items:
        if item.path.suffix == ".ipynb":
            item.add_marker(pytest.mark.slow)
