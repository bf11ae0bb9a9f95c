"""Draw the committed example data sets `examples/data/line_example.csv` and
`examples/data/plane_example.csv` with jaxsense.

Line: two sensors on the paper's process (its coefficients, its initial field, which the
filter does not know: its estimate starts at zero), moving along an open-loop path, sampled
every 0.02 time units up to t = 2 with the noise intensities q = r = 1e-3.

Plane: two vehicles on the plane's default process (a1 = 5e-3, a3 = 3e-3, the wind
(0.15, 0.05), the Gaussian blob at (0.3, 0.4) as the initial field, which the filter does
not know), on an open-loop path, sampled every 0.05 up to t = 2, q = 1e-3 (length scale
0.1) and r = 1e-5 (an output noise of standard deviation sqrt(r / 0.05) = 0.014, about the
blob's averaged output; at r = 1e-3 the outputs would be mostly noise); the truth drawn on
every mode of a 24 x 24 grid.

The draws are the sampled model of `jaxsense.estimate` (`jaxsense.draw_data`); the seed and
the true parameters are in each file's header. Run from the repository root:

    python examples/make_data.py [--space line|plane]   # refuses to overwrite; --force
"""

import argparse
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402
from jaxsense import plane  # noqa: E402

SEED = 0
ELEMENTS = 40
SAMPLE_STEP = 0.02
T_FINAL = 2.0
OUT = Path(__file__).parent / "data" / "line_example.csv"
PLANE_GRID, PLANE_STEP = 24, 0.05
PLANE_OUT = Path(__file__).parent / "data" / "plane_example.csv"


def scenario() -> js.Scenario:
    process = js.Process()  # the paper's a1, a2, a3 and initial field
    path = js.OpenLoopGuidance([[0.1, 0.1, -0.05], [-0.05, 0.1, 0.1]], knot_spacing=1.0)
    mesh = js.Mesh(ELEMENTS)
    return js.Scenario(
        js.Sensors([0.3, 0.6]), process=process, mesh=mesh, policy=path, t_final=T_FINAL,
        noise=js.Noise(1e-3, 1e-3),
        observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh)),
    )  # fmt: skip


def plane_scenario() -> js.Scenario:
    knots = np.array([[[0.1, 0.05], [-0.05, 0.1]], [[0.05, -0.1], [-0.1, -0.05]],
                      [[-0.1, 0.0], [0.1, 0.0]]])  # (knots, vehicles, 2)  # fmt: skip
    return js.Scenario(
        plane.Sensors([(0.3, 0.4), (0.6, 0.6)]), mesh=plane.Grid(PLANE_GRID, PLANE_GRID),
        policy=plane.OpenLoopGuidance(knots, t_final=T_FINAL), t_final=T_FINAL,
        noise=plane.PlaneNoise(1e-3, 1e-5, 0.1), observer=js.AveragedOutputs(js.KALMAN, 1e-2),
    )  # fmt: skip


def write_plane(out: Path, force: bool) -> None:
    s = plane_scenario()
    wind = s.process.wind
    truth = {
        "seed": SEED, "generator": "examples/make_data.py --space plane (jaxsense.draw_data)",
        "true_diffusion": float(s.process.diffusion), "true_decay": float(s.process.decay),
        "true_wind": [float(wind.vx), float(wind.vy)], "true_process_noise": 1e-3,
        "true_measurement_noise": 1e-5, "true_length_scale": 0.1,
        "true_initial_field": "plane.Blob() (centre (0.3, 0.4), width 0.1)",
        "grid": PLANE_GRID, "units": "nondimensional (time, length; output = field x area)",
    }  # fmt: skip
    data, _ = js.draw_data(s, jax.random.key(SEED), PLANE_STEP, metadata=truth)
    js.write_data(out, data, force=force)
    print(f"wrote {data.num_rows} rows to {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--space", choices=("line", "plane"), default="line")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--force", action="store_true")
    args = parser.parse_args()
    if args.space == "plane":
        write_plane(args.out or PLANE_OUT, args.force)
        return
    args.out = args.out or OUT
    s = scenario()
    truth = {
        "seed": SEED, "generator": "examples/make_data.py (jaxsense.draw_data)",
        "true_diffusion": float(s.process.diffusion), "true_advection": float(s.process.advection),
        "true_decay": float(s.process.decay), "true_process_noise": 1e-3,
        "true_measurement_noise": 1e-3, "true_initial_field": "paper (sin(pi xi) exp(-7 xi^2))",
        "elements": ELEMENTS, "units": "nondimensional (time, length; output = field x length)",
    }  # fmt: skip
    data, _ = js.draw_data(s, jax.random.key(SEED), SAMPLE_STEP, metadata=truth)
    js.write_data(args.out, data, force=args.force)
    print(f"wrote {data.num_rows} rows to {args.out}")


if __name__ == "__main__":
    main()
