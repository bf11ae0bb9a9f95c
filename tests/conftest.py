"""Test configuration: float64 everywhere, before any array is created, and compiled
programs kept between runs."""

import os
import subprocess
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
# Compilation dominates the suite's time. XLA's programs persist on disk (JAX's persistent
# compilation cache), so a second run, and CI's slow tier after its fast one, reuse those
# of every shape compiled before. JAX_COMPILATION_CACHE_DIR moves the cache.
_CACHE = Path(__file__).resolve().parents[1] / ".jax_cache"
jax.config.update(
    "jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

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


@pytest.fixture
def cli(capsys):
    """`jaxsense.cli.main` in-process, answered like `subprocess.run`: a
    `CompletedProcess` with the exit code and the captured stdout and stderr (the CLI's
    errors are checked without paying a new interpreter's JAX import each time)."""
    from jaxsense.cli import main

    def run(*args):
        capsys.readouterr()  # drop what earlier calls printed
        try:
            code = main(list(args))
        except SystemExit as exit_:  # argparse's own refusals
            code = exit_.code
        captured = capsys.readouterr()
        return subprocess.CompletedProcess(list(args), code, captured.out, captured.err)

    return run
