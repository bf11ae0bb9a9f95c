"""The README's Python example runs as written and its gradient is finite and non-zero."""

import re
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.slow
def test_readme_python_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert blocks, "README has no Python example"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    trajectory = namespace["trajectory"]
    assert bool(trajectory.succeeded)
    assert float(trajectory.error_norms[-1]) < 0.01 * float(trajectory.error_norms[0])
    for grad in (namespace["d_gamma"], namespace["d_positions"]):
        assert np.all(np.isfinite(grad)) and np.any(np.asarray(grad) != 0)
