"""The numbers of docs/identification.md: learning the process from data, replicated.

A small line model of known parameters: 8 elements, the paper's process (a1 = 5e-3,
a2 = 0.15, a3 = 3e-3) and initial field, known to the filter up to an honest
squared-exponential prior (variance 0.01, length 0.1), q = 1e-3, r = 1e-4, four fixed
sensors at 0.2, 0.4, 0.6, 0.8, sampled every 0.05 up to t = 2 (41 samples). Each
replication draws a data set with `jaxsense.draw_data` (seed = replication index) and
learns (advection, decay, measurement_intensity) with `jaxsense.identify` from a start
away from the truth (a2 = 0.05, a3 = 0, r = 3e-4). Also checks the Hessian of the standard
errors against `jax.hessian`. Writes docs/identification.json and
the table of docs/identification.md (between its `identification-table` markers).

Run: `python docs/identification_numbers.py` (about a minute on 2 cores);
`--table-only` rewrites the table from the JSON.
"""

import json
import math
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402
from jaxsense._estimate import likelihood_inputs  # noqa: E402
from jaxsense._identify import _hessian, _Objective  # noqa: E402

REPLICATIONS = 200
NAMES = ("advection", "decay", "measurement_intensity")
TRUTH = {"advection": 0.15, "decay": 3e-3, "measurement_intensity": 1e-4}
START = {"advection": 0.05, "decay": 0.0, "measurement_intensity": 3e-4}
STEP = 0.05
OUT = Path(__file__).parent / "identification.json"
PAGE = Path(__file__).parent / "identification.md"
BEGIN, END = "<!-- identification-table -->", "<!-- /identification-table -->"


def scenario() -> js.Scenario:
    mesh = js.Mesh(8)
    process = js.Process(
        initial_condition=js.paper_initial_condition, initial_estimate=js.paper_initial_condition
    )
    return js.Scenario(
        js.Sensors([0.2, 0.4, 0.6, 0.8]), process=process, mesh=mesh, t_final=2.0,
        noise=js.Noise(1e-3, TRUTH["measurement_intensity"]),
        observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh),
                                    initial_state="prior"),
    )  # fmt: skip


def replicate(count: int) -> dict:
    """`count` draws and fits: per parameter the estimates, standard errors, intervals."""
    sc = scenario()
    fits = []
    for seed in range(count):
        data, _ = js.draw_data(sc, jax.random.key(seed), STEP)
        fits.append(js.identify(sc, data, NAMES, start=START))
    return {
        "estimates": np.array([f.estimates for f in fits]),
        "standard_errors": np.array([f.standard_errors for f in fits]),
        "lower": np.array([f.lower for f in fits]),
        "upper": np.array([f.upper for f in fits]),
        "identifiable": np.array([f.identifiable for f in fits]),
        "converged": np.array([bool(f.converged) for f in fits]),
    }


def hessian_check() -> float:
    """The largest relative difference between identify's Hessian (central differences of
    the exact gradient) and `jax.hessian` (forward over reverse; too slow to compile for
    the tests), at the truth on the first replication's data."""
    sc = scenario()
    data, _ = js.draw_data(sc, jax.random.key(0), STEP)
    cost = _Objective(sc, likelihood_inputs(sc, data), jnp.array([0.01, 0.1]), NAMES)
    u = jnp.array([TRUTH["advection"], TRUTH["decay"], math.log(TRUTH["measurement_intensity"])])
    differences, _ = _hessian(cost, u)
    exact = np.asarray(eqx.filter_jit(lambda c, x: jax.hessian(c)(x))(cost, u))
    return float(np.max(np.abs(differences - exact) / np.abs(exact)))


def table(runs: dict) -> dict:
    count = runs["estimates"].shape[0]
    rows = {}
    for j, name in enumerate(NAMES):
        est, truth = runs["estimates"][:, j], TRUTH[name]
        inside = (runs["lower"][:, j] <= truth) & (truth <= runs["upper"][:, j])
        rows[name] = {
            "truth": truth,
            "mean": float(est.mean()),
            "bias": float(est.mean() - truth),
            "standard_error_of_mean": float(est.std(ddof=1) / math.sqrt(count)),
            "spread": float(est.std(ddof=1)),
            "median_laplace_standard_error": float(np.median(runs["standard_errors"][:, j])),
            "coverage_95": float(inside.mean()),
            "identifiable_fraction": float(runs["identifiable"][:, j].mean()),
        }
    return rows


def render(numbers: dict) -> str:
    """The markdown table of `numbers` (the JSON this script writes)."""
    lines = [
        f"{numbers['replications']} replications, {numbers['converged']} converged.",
        "",
        "| parameter | truth | mean of the estimates | bias | its standard error "
        "| spread of the estimates | median Laplace standard error | 95 % coverage "
        "| flagged identifiable |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in numbers["parameters"].items():
        lines.append(
            f"| `{name}` | {row['truth']:.3g} | {row['mean']:.4g} | {row['bias']:.2g} "
            f"| {row['standard_error_of_mean']:.2g} | {row['spread']:.3g} "
            f"| {row['median_laplace_standard_error']:.3g} | {100 * row['coverage_95']:.1f} % "
            f"| {100 * row['identifiable_fraction']:.0f} % |"
        )
    return "\n".join(lines)


def write_table(numbers: dict) -> None:
    text = PAGE.read_text()
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    PAGE.write_text(f"{head}{BEGIN}\n{render(numbers)}\n{END}{tail}")


def main() -> dict:
    if "--table-only" in sys.argv:
        numbers = json.loads(OUT.read_text())
        write_table(numbers)
        return numbers
    runs = replicate(REPLICATIONS)
    out = {
        "setting": __doc__.split("\n\n")[1].replace("\n", " "),
        "replications": REPLICATIONS,
        "converged": int(runs["converged"].sum()),
        "parameters": table(runs),
        "hessian_relative_difference_to_jax_hessian": hessian_check(),
        "versions": {"jax": jax.__version__, "jaxsense": js.__version__},
    }
    OUT.write_text(json.dumps(out, indent=2) + "\n")
    write_table(out)
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2), file=sys.stdout)
