"""What the plane's reduced-rank sampled-data filter neglects, measured (docs/guide/data.md,
"In the plane"): writes docs/plane_estimate.json.

The truth is drawn by `js.draw_data` on every mode of a 12 x 12 grid (121 modes; two
vehicles at rest, an honest prior, q = r = 1e-3, sampled every 0.05 up to t = 1); the
filter keeps the K x K lowest modes, K = 3, 5, 8, 11 (11 x 11 is every mode: the filter's
model is then the truth's). Over R draws per block: the filter's own bound tr(M_r P_r)
against its realised mean squared error ||x - xhat||^2 (whole field) and against the error
on its own block only, with standard errors; the standardised innovations' mean and
variance; and how far each block's estimate is from the full filter's on the same data.
Second, `js.identify` in the plane through the same likelihood: over R draws of an
informative variant (every mode kept, prior p0 = 1, r = 1e-6, up to t = 2), the estimates
of (diffusion, decay, measurement_intensity) from a start away from the truth: their mean
against the truth in standard errors of the mean, the 95 % intervals' coverage, and how
often each was reported identifiable; and the same with the decay known (fixed at its true
value), which the data do not identify.
Run from the repository root: `python docs/plane_estimate_numbers.py [--runs R]`.
"""

import argparse
import json
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402
from jaxsense import plane  # noqa: E402

GRID, BLOCKS, TIMES = 12, (3, 5, 8, 11), (0.25, 0.5, 1.0)
OUT = Path(__file__).parent / "plane_estimate.json"


def scenario(k: int) -> js.Scenario:
    return js.Scenario(
        plane.Sensors([(0.3, 0.4), (0.65, 0.6)]), mesh=plane.Grid(GRID, GRID), t_final=1.0,
        noise=plane.PlaneNoise(1e-3, 1e-3),
        observer=js.AveragedOutputs(js.KALMAN, 1e-2, initial_state="prior"),
        solver=plane.SolverSettings(modes=(k, k)),
    )  # fmt: skip


def modal(field):
    return np.asarray(plane._grid.to_modal(field))


IDENTIFIED = ("diffusion", "decay", "measurement_intensity")
TRUTH = {"diffusion": 5e-3, "decay": 3e-3, "measurement_intensity": 1e-6}
START = {"diffusion": 1e-2, "decay": 0.0, "measurement_intensity": 3e-6}


def replications(runs: int, names=IDENTIFIED) -> dict:
    truth = js.Scenario(
        plane.Sensors([(0.3, 0.4), (0.65, 0.6)]), mesh=plane.Grid(8, 8), t_final=2.0,
        noise=plane.PlaneNoise(1e-3, TRUTH["measurement_intensity"]),
        observer=js.AveragedOutputs(js.KALMAN, 1.0, initial_state="prior"),
        solver=plane.SolverSettings(modes=(7, 7)),
    )  # fmt: skip
    estimates, lower, upper, learnt, converged = [], [], [], [], []
    for r in range(runs):
        data, _ = js.draw_data(truth, jax.random.key(5000 + r), 0.05)
        fit = js.identify(truth, data, names, start={name: START[name] for name in names})
        estimates.append(np.asarray(fit.estimates))
        lower.append(np.asarray(fit.lower))
        upper.append(np.asarray(fit.upper))
        learnt.append(np.asarray(fit.identifiable))
        converged.append(bool(fit.converged))
    estimates, lower, upper = np.array(estimates), np.array(lower), np.array(upper)
    true = np.array([TRUTH[name] for name in names])
    mean, se = estimates.mean(axis=0), estimates.std(axis=0, ddof=1) / np.sqrt(runs)
    return {
        "grid": [8, 8], "modes": [7, 7], "prior_variance": 1.0, "t_final": 2.0,
        "sample_step": 0.05, "runs": runs, "parameters_learnt": list(names),
        "start": {n: START[n] for n in names}, "truth": TRUTH,
        "converged": int(np.sum(converged)),
        "parameters": {
            name: {
                "mean": float(mean[j]), "standard_error_of_mean": float(se[j]),
                "bias_in_standard_errors": float((mean[j] - true[j]) / se[j]),
                "spread": float(estimates[:, j].std(ddof=1)),
                "median": float(np.median(estimates[:, j])),
                # for a log-parameter: exp of the mean log estimate, and its standard error
                # in log (the optimiser's unknown, in which the Laplace errors are stated)
                **({"geometric_mean": float(np.exp(np.log(estimates[:, j]).mean())),
                    "log_bias_in_standard_errors": float(
                        (np.log(estimates[:, j]).mean() - np.log(true[j]))
                        / (np.log(estimates[:, j]).std(ddof=1) / np.sqrt(runs)))}
                   if name != "decay" else {}),
                "coverage_95": float(np.mean((lower[:, j] <= true[j]) & (true[j] <= upper[:, j]))),
                "identifiable_fraction": float(np.mean(np.array(learnt)[:, j])),
            }
            for j, name in enumerate(names)
        },
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    args = parser.parse_args()
    start = time.perf_counter()
    grid = plane.Grid(GRID, GRID)
    mass = np.asarray(grid.mass())
    full = scenario(GRID - 1)
    step = 0.05
    index = [round(t / step) for t in TIMES]
    rows = {k: {"total": [], "block": [], "z": [], "change": []} for k in BLOCKS}
    bounds = {}
    for r in range(args.runs):
        data, truth = js.draw_data(full, jax.random.key(1000 + r), step)
        z_truth = modal(np.asarray(truth))[index]
        reference = modal(np.asarray(js.estimate(full, data).estimates))[index]
        for k in BLOCKS:
            run = js.estimate(scenario(k), data)
            z_hat = modal(np.asarray(run.estimates))[index]
            error = z_truth - z_hat
            rows[k]["total"].append(np.sum(mass * error**2, axis=(1, 2)))
            rows[k]["block"].append(np.sum((mass * error**2)[:, :k, :k], axis=(1, 2)))
            rows[k]["z"].append(np.asarray(run.standardized_innovations))
            change = np.sum(mass * (z_hat - reference) ** 2, axis=(1, 2))
            rows[k]["change"].append(np.sqrt(change / np.sum(mass * reference**2, axis=(1, 2))))
            bounds[k] = np.asarray(run.error_bounds)[index] ** 2
    summary = []
    for k in BLOCKS:
        total, block = np.array(rows[k]["total"]), np.array(rows[k]["block"])
        z = np.array(rows[k]["z"])
        se = lambda a: a.std(axis=0, ddof=1) / np.sqrt(a.shape[0])  # noqa: E731
        summary.append({
            "modes": [k, k], "times": list(TIMES), "bound_tr_MP": bounds[k].tolist(),
            "mean_squared_error": total.mean(axis=0).tolist(),
            "mean_squared_error_standard_error": se(total).tolist(),
            "block_mean_squared_error": block.mean(axis=0).tolist(),
            "block_mean_squared_error_standard_error": se(block).tolist(),
            "standardized_innovations_mean": float(z.mean()),
            "standardized_innovations_variance": float(z.var()),
            "relative_change_from_every_mode_mean": np.array(rows[k]["change"]).mean(0).tolist(),
        })  # fmt: skip
    identification = {
        "all_three": replications(args.runs),
        "decay_known": replications(args.runs, ("diffusion", "measurement_intensity")),
    }
    OUT.write_text(json.dumps({
        "what": __doc__.splitlines()[0], "grid": [GRID, GRID], "runs": args.runs,
        "sample_step": step, "rows": summary, "identification": identification,
        "wall_time_s": time.perf_counter() - start,
        "machine": platform.machine(), "python": platform.python_version(),
        "versions": {"jax": jax.__version__, "jaxsense": js.__version__},
    }, indent=2) + "\n")  # fmt: skip
    for case in identification.values():
        print(json.dumps(case["parameters"], indent=1), case["converged"])
    for row in summary:
        print(
            row["modes"],
            "bound",
            np.round(row["bound_tr_MP"], 5),
            "mse",
            np.round(row["mean_squared_error"], 5),
            "+-",
            np.round(row["mean_squared_error_standard_error"], 5),
            "block",
            np.round(row["block_mean_squared_error"], 5),
            "z",
            round(row["standardized_innovations_mean"], 3),
            round(row["standardized_innovations_variance"], 3),
            "change",
            np.round(row["relative_change_from_every_mode_mean"], 4),
        )


if __name__ == "__main__":
    main()
