"""Draw the committed example data set `examples/data/line_example.csv` with jaxsense.

Two sensors on the paper's process (its coefficients, its initial field, which the filter
does not know: its estimate starts at zero), moving along an open-loop path, sampled every
0.02 time units up to t = 2 with the noise intensities q = r = 1e-3. The draw is the sampled
model of `jaxsense.estimate` (`jaxsense.draw_data`); its seed and true parameters are in the
file's header. Run from the repository root:

    python examples/make_data.py            # refuses to overwrite; --force to replace
"""

import argparse
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jaxsense as js  # noqa: E402

SEED = 0
ELEMENTS = 40
SAMPLE_STEP = 0.02
T_FINAL = 2.0
OUT = Path(__file__).parent / "data" / "line_example.csv"


def scenario() -> js.Scenario:
    process = js.Process()  # the paper's a1, a2, a3 and initial field
    path = js.OpenLoopGuidance([[0.1, 0.1, -0.05], [-0.05, 0.1, 0.1]], knot_spacing=1.0)
    mesh = js.Mesh(ELEMENTS)
    return js.Scenario(
        js.Sensors([0.3, 0.6]), process=process, mesh=mesh, policy=path, t_final=T_FINAL,
        noise=js.Noise(1e-3, 1e-3),
        observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh)),
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--force", action="store_true")
    args = parser.parse_args()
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
