"""The public API: every name the docs and notebooks use comes from `jaxsense`, the old
module path of `simulate` still imports, result codes are a public enum, and every
package the library imports is declared in pyproject.toml."""

import ast
import json
import re
import sys
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import pytest

import jaxsense
from jaxsense import Result
from jaxsense.results import result_code

ROOT = Path(__file__).resolve().parents[1]
PUBLIC_MODULES = {
    "plot", "paper", "sweep", "montecarlo", "design", "comparison", "filter_comparison",
}


def test_every_name_in_all_is_importable_and_simulate_is_the_function():
    for name in jaxsense.__all__:
        assert hasattr(jaxsense, name), name
    assert callable(jaxsense.simulate) and jaxsense.simulate.__name__ == "simulate"


def test_the_old_module_paths_still_import():
    # Users' scripts wrote `from jaxsense.simulate import expected_error` and
    # `from jaxsense.problem import Noise` before the modules became private (README).
    import importlib

    from jaxsense.problem import Noise
    from jaxsense.simulate import Trajectory, expected_error

    assert expected_error is jaxsense.expected_error and Trajectory is jaxsense.Trajectory
    assert Noise is jaxsense.Noise
    for name in ("brownian", "covariance", "fem", "guidance", "integrators", "observer",
                 "problem", "receding", "sensors", "simulate"):  # fmt: skip
        old = importlib.import_module(f"jaxsense.{name}")
        assert old is importlib.import_module(f"jaxsense._{name}"), name
    assert jaxsense.problem is importlib.import_module("jaxsense._problem")
    assert callable(jaxsense.simulate)  # still the function, not the module


def _notebook_code():
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        for cell in json.loads(path.read_text())["cells"]:
            if cell["cell_type"] == "code":
                yield path.name, "".join(cell["source"])


def test_notebooks_import_only_from_jaxsense_and_its_public_modules():
    checked = 0
    for name, source in _notebook_code():
        for node in ast.walk(ast.parse(source)):
            modules = []
            if isinstance(node, ast.ImportFrom) and node.module:
                modules = [node.module]
            elif isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            for module in modules:
                parts = module.split(".")
                if parts[0] == "jaxsense":
                    checked += 1
                    assert len(parts) == 1 or parts[1] in PUBLIC_MODULES, (name, module)
    assert checked >= 4  # every notebook imports jaxsense


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        (diffrax.RESULTS.successful, Result.SUCCESSFUL),
        (diffrax.RESULTS.max_steps_reached, Result.MAX_STEPS_REACHED),
        (diffrax.RESULTS.dt_min_reached, Result.DT_MIN_REACHED),
        (diffrax.RESULTS.nonfinite, Result.NONFINITE),
    ],
)
def test_result_codes_map_diffrax_outcomes(item, expected):
    assert int(result_code(item)) == expected
    assert Result(int(expected)).message  # every code says what it means


def test_result_code_is_traceable_under_vmap():
    def code(failed):
        outcome = diffrax.RESULTS.where(
            failed, diffrax.RESULTS.max_steps_reached, diffrax.RESULTS.successful
        )
        return result_code(outcome)

    codes = jax.jit(jax.vmap(code))(jnp.asarray([False, True]))
    assert codes.tolist() == [0, 1]


def test_every_imported_package_is_declared():
    # (tomllib is Python >= 3.11; the block is simple enough to read with a pattern)
    text = (ROOT / "pyproject.toml").read_text()
    block = re.search(r"^dependencies = \[(.*?)^\]", text, re.S | re.M).group(1)
    declared = {name.lower() for name in re.findall(r'^\s*"([A-Za-z0-9_.-]+)', block, re.M)}
    imported = set()
    for path in (ROOT / "jaxsense").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                imported.add(node.module.split(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - {"jaxsense"}
    assert {"jax", "diffrax", "lineax", "optax"} <= third_party  # the scan sees imports
    assert third_party <= declared, third_party - declared


def test_help_and_argument_errors_do_not_import_jax():
    # `import jaxsense` loads names on first use, and the CLI parses its arguments before
    # importing JAX: --help and argument errors answer at once (measured 0.06 s).
    import subprocess

    script = (
        "import sys\n"
        "import jaxsense\n"
        "from jaxsense.cli import main\n"
        "assert 'jax' not in sys.modules, 'import jaxsense imported jax'\n"
        "for argv in (['--help'], ['simulate', '--elements', '1']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "assert 'jax' not in sys.modules, 'the parser imported jax'\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
