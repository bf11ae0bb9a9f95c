"""Write a data file of the documented format with plain NumPy (no jaxsense): the check
that the format is usable from outside the package (docs/guide/data.md).

A made-up field x(xi, t) = sin(pi xi) exp(-t) + 0.5 sin(2 pi xi) sin(t), seen by one
sensor sweeping back and forth, its output the smoothed box's average of the field
(y = ∫ c(xi; s) x dxi, by the trapezoidal rule) plus Gaussian noise, every 0.05 time units.
One sample is left out on purpose (a sensor may skip a time). With `--plane`, a plane file:
a made-up field x(xi, eta, t) on the unit square seen by two vehicles circling, each output
the radial smoothed box's average (y = ∫ c(|xi - s| / dxi) x dxi deta, by the trapezoidal
rule on a 401 x 401 grid) plus noise. Run from the repository root:

    python examples/numpy_data.py [FILE]           # default examples/data/numpy_example.csv
    python examples/numpy_data.py --plane [FILE]   # default examples/data/numpy_plane_example.csv
"""

import sys
from pathlib import Path

import numpy as np

HALF_WIDTH, FLAT, LENGTH = 0.1, 0.6, 1.0


def box(xi, s):
    """The smoothed box c(xi; s): 1 on |xi - s| <= FLAT dxi, a C1 cubic ramp to 0 at dxi."""
    u = np.clip((np.abs(xi - s) / HALF_WIDTH - FLAT) / (1 - FLAT), 0.0, 1.0)
    return 1 - 3 * u**2 + 2 * u**3


def plane_main(path: Path) -> None:
    rng = np.random.default_rng(11)
    grid = np.linspace(0.0, LENGTH, 401)
    xi, eta = np.meshgrid(grid, grid, indexing="ij")
    lines = [
        "# jaxsense data 1", "# space: plane", f"# length: {LENGTH}", "# shape: smoothed_box",
        f"# half_width: {HALF_WIDTH}", f"# flat_fraction: {FLAT}", "# output_model: averaged",
        "# sensors: north south", "# generator: examples/numpy_data.py --plane (plain NumPy)",
        "time,sensor,position_1,position_2,output",
    ]  # fmt: skip
    for t in np.arange(0, 41) * 0.05:
        x = np.sin(np.pi * xi) * np.sin(np.pi * eta) * np.exp(-t) + 0.3 * np.sin(
            2 * np.pi * xi) * np.sin(np.pi * eta) * np.sin(t)  # fmt: skip
        for name, phase in (("north", 0.0), ("south", np.pi)):
            s = (0.5 + 0.25 * np.cos(t + phase), 0.5 + 0.25 * np.sin(t + phase))
            c = box(np.hypot(xi - s[0], eta - s[1]), 0.0)  # the radial box
            y = np.trapezoid(np.trapezoid(c * x, grid, axis=1), grid) + 0.01 * rng.standard_normal()
            lines.append(f"{t:.4f},{name},{s[0]:.6f},{s[1]:.6f},{y:.8f}")
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {len(lines) - 10} rows to {path}")


def main() -> None:
    args = sys.argv[1:]
    if args[:1] == ["--plane"]:
        default = Path(__file__).parent / "data" / "numpy_plane_example.csv"
        plane_main(Path(args[1]) if len(args) > 1 else default)
        return
    default = Path(__file__).parent / "data" / "numpy_example.csv"
    path = Path(args[0]) if args else default
    rng = np.random.default_rng(7)
    xi = np.linspace(0.0, LENGTH, 2001)
    lines = [
        "# jaxsense data 1", "# space: line", f"# length: {LENGTH}", "# shape: smoothed_box",
        f"# half_width: {HALF_WIDTH}", f"# flat_fraction: {FLAT}", "# output_model: averaged",
        "# sensors: probe", "# generator: examples/numpy_data.py (plain NumPy)",
        "time,sensor,position,output",
    ]  # fmt: skip
    for i, t in enumerate(np.arange(0, 41) * 0.05):
        if i == 17:
            continue  # a skipped sample
        s = 0.5 + 0.3 * np.sin(1.5 * t)
        x = np.sin(np.pi * xi) * np.exp(-t) + 0.5 * np.sin(2 * np.pi * xi) * np.sin(t)
        y = np.trapezoid(box(xi, s) * x, xi) + 0.01 * rng.standard_normal()
        lines.append(f"{t:.4f},probe,{s:.6f},{y:.8f}")
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {len(lines) - 10} rows to {path}")


if __name__ == "__main__":
    main()
