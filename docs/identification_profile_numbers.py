"""The profile numbers of docs/identification.md: a varying a2 learnt on knots, replicated.

The model of docs/identification_numbers.py (8 elements, the paper's a1 = 5e-3 and
a3 = 3e-3 and initial field, known to the filter up to an honest squared-exponential prior
of variance 0.01 and length 0.1, q = 1e-3, r = 1e-4, four fixed sensors at 0.2, 0.4, 0.6,
0.8, sampled every 0.05, here up to t = 4), with a transport speed that varies along the line:
a2 = PiecewiseLinear([0.05, 0.25, 0.10]) (knots 0, 0.5, 1). Each replication draws a data
set with `jaxsense.draw_data` (seed = replication index) and learns the three knot values
of a2 and r with `jaxsense.identify` (the scenario holds the profile, so `parameters=
("advection", "measurement_intensity")` learns its knots) from a flat start a2 = 0.15 at
every knot, r = 3e-4. Writes docs/identification_profile.json and the table of
docs/identification.md (between its `identification-profile-table` markers).

Run: `python docs/identification_profile_numbers.py` (two minutes on 2 cores);
`--table-only` rewrites the table from the JSON.
"""

import json
import math
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402

REPLICATIONS = 200
NAMES = ("advection", "measurement_intensity")
PROFILE = (0.05, 0.25, 0.10)  # the true a2 at the knots 0, 0.5, 1
TRUTH = {"advection": PROFILE, "measurement_intensity": 1e-4}
START = {"advection": 0.15, "measurement_intensity": 3e-4}
STEP = 0.05
T_FINAL = 4.0
OUT = Path(__file__).parent / "identification_profile.json"
PAGE = Path(__file__).parent / "identification.md"
BEGIN, END = "<!-- identification-profile-table -->", "<!-- /identification-profile-table -->"


def scenario(t_final: float = T_FINAL) -> js.Scenario:
    mesh = js.Mesh(8)
    process = js.Process(
        advection=js.PiecewiseLinear(PROFILE),
        initial_condition=js.paper_initial_condition,
        initial_estimate=js.paper_initial_condition,
    )
    return js.Scenario(
        js.Sensors([0.2, 0.4, 0.6, 0.8]), process=process, mesh=mesh, t_final=t_final,
        noise=js.Noise(1e-3, TRUTH["measurement_intensity"]),
        observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh),
                                    initial_state="prior"),
    )  # fmt: skip


def truths() -> np.ndarray:
    """The true value of every unknown, in the fit's order (the knots, then r)."""
    return np.array([*PROFILE, TRUTH["measurement_intensity"]])


def replicate(count: int, t_final: float = T_FINAL) -> dict:
    """`count` draws and fits: per unknown the estimates, standard errors, intervals."""
    sc = scenario(t_final)
    fits = []
    for seed in range(count):
        data, _ = js.draw_data(sc, jax.random.key(seed), STEP)
        fits.append(js.identify(sc, data, NAMES, start=START))
    return {
        "names": fits[0].names,
        "knots": fits[0].knots,
        "estimates": np.array([f.estimates for f in fits]),
        "standard_errors": np.array([f.standard_errors for f in fits]),
        "lower": np.array([f.lower for f in fits]),
        "upper": np.array([f.upper for f in fits]),
        "identifiable": np.array([f.identifiable for f in fits]),
        "converged": np.array([bool(f.converged) for f in fits]),
        "flattest": np.array([np.abs(f.flattest_direction) for f in fits]),
    }


def table(runs: dict) -> dict:
    count = runs["estimates"].shape[0]
    rows = {}
    for j, (name, truth) in enumerate(zip(runs["names"], truths(), strict=True)):
        est = runs["estimates"][:, j]
        inside = (runs["lower"][:, j] <= truth) & (truth <= runs["upper"][:, j])
        rows[name] = {
            "knot": runs["knots"][j],
            "truth": float(truth),
            "mean": float(est.mean()),
            "median": float(np.median(est)),
            "bias": float(est.mean() - truth),
            "standard_error_of_mean": float(est.std(ddof=1) / math.sqrt(count)),
            "spread": float(est.std(ddof=1)),
            "median_laplace_standard_error": float(np.median(runs["standard_errors"][:, j])),
            "coverage_95": float(inside.mean()),
            "identifiable_fraction": float(runs["identifiable"][:, j].mean()),
            # the unknown's share of the Hessian's flattest direction (|component|, median)
            "flattest_direction_weight": float(np.median(runs["flattest"][:, j])),
        }
    return rows


def render(numbers: dict) -> str:
    """The markdown table of `numbers` (the JSON this script writes)."""
    lines = [
        f"{numbers['replications']} replications, {numbers['converged']} converged.",
        "",
        "| unknown | knot | truth | mean of the estimates | bias | its standard error "
        "| median of the estimates | spread of the estimates | median Laplace standard error "
        "| 95 % coverage | flagged identifiable |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in numbers["parameters"].items():
        knot = "" if row["knot"] is None else f"{row['knot']:g}"
        lines.append(
            f"| `{name}` | {knot} | {row['truth']:.3g} | {row['mean']:.4g} | {row['bias']:.2g} "
            f"| {row['standard_error_of_mean']:.2g} | {row['median']:.4g} | {row['spread']:.3g} "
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
    count = int(sys.argv[sys.argv.index("--replications") + 1]) if "--replications" in sys.argv \
        else REPLICATIONS  # fmt: skip
    runs = replicate(count)
    out = {
        "setting": __doc__.split("\n\n")[1].replace("\n", " "),
        "replications": count,
        "converged": int(runs["converged"].sum()),
        "parameters": table(runs),
        "versions": {"jax": jax.__version__, "jaxsense": js.__version__},
    }
    OUT.write_text(json.dumps(out, indent=2) + "\n")
    if BEGIN in PAGE.read_text():
        write_table(out)
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2), file=sys.stdout)
