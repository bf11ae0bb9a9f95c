"""Collection for the whole repository (tests/ and notebooks/)."""

import pytest


def pytest_collection_modifyitems(config, items):
    # Notebooks run end to end (minutes): they belong to the slow tier, which CI runs
    # after the README's test command (`python -m pytest -m slow`).
    for item in items:
        if item.path.suffix == ".ipynb":
            item.add_marker(pytest.mark.slow)
