"""Test configuration: float64 everywhere, before any array is created."""

import jax
import pytest

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    # XLA's CPU backend maps the code of every compiled program into memory and keeps it
    # while the program is cached. One test module compiles thousands of kernels (measured
    # ~22 000 memory maps after two modules), and a whole suite in one process exceeded
    # Linux's default vm.max_map_count (65 530): the next compilation segfaulted. Modules
    # share no compiled programs, so the cache is dropped after each.
    yield
    jax.clear_caches()
