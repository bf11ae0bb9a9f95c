"""The README's Python example runs as written and its gradient is finite and non-zero."""

import re
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.slow
def test_readme_python_example_runs():
    """The first Python block: the 1D engine."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert blocks, "README has no Python example"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    trajectory = namespace["trajectory"]
    assert bool(trajectory.succeeded)
    assert float(trajectory.error_norms[-1]) < 0.01 * float(trajectory.error_norms[0])
    for grad in (namespace["d_gamma"], namespace["d_positions"]):
        assert np.all(np.isfinite(grad)) and np.any(np.asarray(grad) != 0)


@pytest.mark.slow
def test_readme_plane_example_runs():
    """The plane section's Python block."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    plane = [b for b in blocks if "from jaxsense import plane" in b]
    assert len(plane) == 1, "README has no plane example"
    namespace: dict = {}
    exec(compile(plane[0], "README.md", "exec"), namespace)
    run = namespace["run"]
    assert int(run.result) == 0 and float(run.contacts) == 0
    norms = np.asarray(run.error_norms)
    assert np.all(np.isfinite(norms)) and norms[-1] < norms[0]
    assert np.shape(run.sensor_positions) == (101, 2, 2)
