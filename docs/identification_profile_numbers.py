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

The approach to the asymptotic regime (`--sequence`): the same study over experiments of
growing information, chosen before any was run: fixed sensors at every multiple of a
spacing h = 0.2, 0.1, 0.05, 0.025 inside [0.1, 0.9] (where the centre of a sensor of
half-width 0.1 may lie): m = 4, 9, 17, 33 sensors; each design holds the previous one's
sensors, so its data hold the previous design's and its Fisher information is at least as
large. Everything else as above, 200 replications each (seed = replication index; the
h = 0.2 design is the study above). Writes the `sequence` entry of the JSON and the table
between the `identification-sequence-table` markers.

Profile-likelihood intervals (`--profile-likelihood`): the study above (m = 4, seeds
0-199) with `identify(..., profile_likelihood=("advection[2]",))`, the weakest knot's 95 %
profile-likelihood interval beside its Laplace interval, on the same fits. Writes the
`profile_likelihood` entry of the JSON and the table between the
`identification-profile-likelihood-table` markers.

Run: `python docs/identification_profile_numbers.py` (two minutes on 2 cores);
`--sequence` and `--profile-likelihood` (several times longer each); `--table-only`
rewrites the tables and the figure from the JSON.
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
SEQUENCE_BEGIN = "<!-- identification-sequence-table -->"
SEQUENCE_END = "<!-- /identification-sequence-table -->"
SEQUENCE = (0.2, 0.1, 0.05, 0.025)  # sensor spacings: nested designs of growing information
SEQUENCE_REPLICATIONS = 200
LIKELIHOOD_BEGIN = "<!-- identification-profile-likelihood-table -->"
LIKELIHOOD_END = "<!-- /identification-profile-likelihood-table -->"
FIGURE = Path(__file__).parent / "figures" / "identification_sequence.png"
WEAKEST = "advection[2]"  # the outflow knot: the flattest direction of the study above


def positions(spacing: float = 0.2) -> list[float]:
    """Fixed sensors at every multiple of `spacing` (`1 / spacing` an integer) inside
    [0.1, 0.9], where the centre of a sensor of half-width 0.1 may lie."""
    n = round(1 / spacing)
    return [k / n for k in range(math.ceil(n / 10), math.floor(9 * n / 10) + 1)]


def scenario(t_final: float = T_FINAL, spacing: float = 0.2) -> js.Scenario:
    mesh = js.Mesh(8)
    process = js.Process(
        advection=js.PiecewiseLinear(PROFILE),
        initial_condition=js.paper_initial_condition,
        initial_estimate=js.paper_initial_condition,
    )
    return js.Scenario(
        js.Sensors(positions(spacing)), process=process, mesh=mesh, t_final=t_final,
        noise=js.Noise(1e-3, TRUTH["measurement_intensity"]),
        observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh),
                                    initial_state="prior"),
    )  # fmt: skip


def truths() -> np.ndarray:
    """The true value of every unknown, in the fit's order (the knots, then r)."""
    return np.array([*PROFILE, TRUTH["measurement_intensity"]])


def replicate(count: int, t_final: float = T_FINAL, spacing: float = 0.2) -> dict:
    """`count` draws and fits: per unknown the estimates, standard errors, intervals."""
    sc = scenario(t_final, spacing)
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


def binomial_range(count: int, level: float = 0.95, mass: float = 0.95) -> tuple[int, int]:
    """The central `mass` range of Binomial(count, level): where the number of intervals
    that cover lies with probability `mass` (at least) when they are calibrated."""
    cdf = np.cumsum([math.comb(count, k) * level**k * (1 - level) ** (count - k)
                     for k in range(count + 1)])  # fmt: skip
    tail = (1 - mass) / 2
    return int(np.searchsorted(cdf, tail)), int(np.searchsorted(cdf, 1 - tail))


def sequence(designs=SEQUENCE, count: int = SEQUENCE_REPLICATIONS) -> list[dict]:
    """The study over the designs of growing information: per design (its sensor spacing,
    count and positions) the rows of `table`, each with its bias in standard errors, its spread
    over the median Laplace standard error, and whether its coverage lies in the
    binomial range."""
    low, high = binomial_range(count)
    entries = []
    for spacing in designs:
        runs = replicate(count, spacing=spacing)
        rows = table(runs)
        for row in rows.values():
            row["bias_in_standard_errors"] = row["bias"] / row["standard_error_of_mean"]
            row["spread_over_laplace"] = row["spread"] / row["median_laplace_standard_error"]
            row["coverage_in_binomial_range"] = bool(
                low <= round(row["coverage_95"] * count) <= high
            )
        entries.append({
            "spacing": spacing,
            "sensors": len(positions(spacing)),
            "positions": positions(spacing),
            "replications": count,
            "converged": int(runs["converged"].sum()),
            "binomial_range": [low / count, high / count],
            "parameters": rows,
        })  # fmt: skip
        print(f"spacing {spacing} done", file=sys.stderr, flush=True)
    return entries


def profile_likelihood(count: int = REPLICATIONS, unknown: str = WEAKEST) -> dict:
    """The study above with the profile-likelihood interval of `unknown` beside its
    Laplace interval on every fit: per kind, the coverage, the misses below and above
    the truth, the median length and the open ends."""
    sc = scenario()
    low, high = binomial_range(count)
    kinds = {"laplace": ([], []), "profile_likelihood": ([], [])}
    converged = 0
    for seed in range(count):
        data, _ = js.draw_data(sc, jax.random.key(seed), STEP)
        fit = js.identify(sc, data, NAMES, start=START, profile_likelihood=(unknown,))
        j = fit.names.index(unknown)
        converged += bool(fit.converged)
        kinds["laplace"][0].append(float(fit.lower[j]))
        kinds["laplace"][1].append(float(fit.upper[j]))
        kinds["profile_likelihood"][0].append(float(fit.profile_likelihood_lower[j]))
        kinds["profile_likelihood"][1].append(float(fit.profile_likelihood_upper[j]))
    truth = float(truths()[list(fit.names).index(unknown)])
    rows = {}
    for kind, (lower, upper) in kinds.items():
        lower, upper = np.array(lower), np.array(upper)
        inside = (lower <= truth) & (truth <= upper)
        open_ends = ~np.isfinite(lower) | ~np.isfinite(upper)
        rows[kind] = {
            "coverage_95": float(inside.mean()),
            "coverage_in_binomial_range": bool(low <= inside.sum() <= high),
            "truth_below_interval": int((truth < lower).sum()),
            "truth_above_interval": int((truth > upper).sum()),
            "median_length": float(np.median(upper - lower)),
            "open_ends": int(open_ends.sum()),
        }
    return {
        "unknown": unknown, "truth": truth, "replications": count, "converged": converged,
        "binomial_range": [low / count, high / count], "intervals": rows,
    }  # fmt: skip


def render_likelihood(numbers: dict) -> str:
    """The markdown table of the JSON's `profile_likelihood` entry."""
    entry = numbers["profile_likelihood"]
    low, high = entry["binomial_range"]
    lines = [
        f"`{entry['unknown']}` (truth {entry['truth']:g}), {entry['replications']} replications "
        f"({entry['converged']} converged), the two intervals on the same fits; a calibrated "
        f"95 % interval covers {100 * low:.1f} %–{100 * high:.1f} % of the time with 95 % "
        "probability (marked ✓).",
        "",
        "| interval | 95 % coverage | truth below it | truth above it | median length "
        "| open ends |",
        "|---|---|---|---|---|---|",
    ]
    for kind, label in (("laplace", "Laplace"), ("profile_likelihood", "profile likelihood")):
        row = entry["intervals"][kind]
        mark = " ✓" if row["coverage_in_binomial_range"] else ""
        lines.append(
            f"| {label} | {100 * row['coverage_95']:.1f} %{mark} | {row['truth_below_interval']} "
            f"| {row['truth_above_interval']} | {row['median_length']:.3g} | {row['open_ends']} |"
        )
    return "\n".join(lines)


def render_sequence(numbers: dict) -> str:
    """The markdown table of the JSON's `sequence` entry."""
    entries = numbers["sequence"]
    low, high = entries[0]["binomial_range"]
    count = entries[0]["replications"]
    converged = ", ".join(f"{e['converged']}" for e in entries)
    lines = [
        f"{count} replications per design (converged: {converged}); a calibrated 95 % "
        f"interval covers {100 * low:.1f} %–{100 * high:.1f} % of the time with 95 % "
        "probability (marked ✓).",
        "",
        "| sensors | unknown | truth | bias ± its standard error | bias / standard error "
        "| spread of the estimates | median Laplace standard error | spread / Laplace "
        "| bias / Laplace variance | 95 % coverage | flagged identifiable |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def ratio(row):  # the constant of bias ~ c / I, for the knots (r's units make it noise)
        return (
            ""
            if row["knot"] is None
            else f"{row['bias'] / row['median_laplace_standard_error'] ** 2:.2g}"
        )

    for entry in entries:
        for name, row in entry["parameters"].items():
            mark = " ✓" if row["coverage_in_binomial_range"] else ""
            lines.append(
                f"| {entry['sensors']} | `{name}` | {row['truth']:.3g} "
                f"| {row['bias']:.2g} ± {row['standard_error_of_mean']:.2g} "
                f"| {row['bias_in_standard_errors']:.1f} | {row['spread']:.3g} "
                f"| {row['median_laplace_standard_error']:.3g} "
                f"| {row['spread_over_laplace']:.2f} "
                f"| {ratio(row)} "
                f"| {100 * row['coverage_95']:.1f} %{mark} "
                f"| {100 * row['identifiable_fraction']:.0f} % |"
            )
    return "\n".join(lines)


def sequence_figure(numbers: dict):
    """The sequence's four numbers per unknown against the sensor count: the bias in its
    standard errors, the spread over the median Laplace standard error, the coverage (the
    binomial range shaded) and the median Laplace standard error (the information)."""
    import matplotlib.pyplot as plt

    entries = numbers["sequence"]
    sensors = [e["sensors"] for e in entries]
    fig, axes = plt.subplots(2, 2, figsize=(9, 6.2), sharex=True, layout="constrained")
    low, high = entries[0]["binomial_range"]
    axes[0, 0].axhspan(-1, 1, color="0.9")
    axes[0, 1].axhline(1, color="0.6", lw=0.8)
    axes[1, 0].axhspan(100 * low, 100 * high, color="0.9")
    axes[1, 0].axhline(95, color="0.6", lw=0.8)
    for name in entries[0]["parameters"]:
        rows = [e["parameters"][name] for e in entries]
        label = "r" if name == "measurement_intensity" else f"a2 at {rows[0]['knot']:g}"
        # the bias in standard errors has itself a standard error of about 1
        axes[0, 0].errorbar(sensors, [r["bias_in_standard_errors"] for r in rows], yerr=1,
                            marker="o", capsize=3, label=label)  # fmt: skip
        axes[0, 1].plot(sensors, [r["spread_over_laplace"] for r in rows], marker="o")
        axes[1, 0].plot(sensors, [100 * r["coverage_95"] for r in rows], marker="o")
        axes[1, 1].plot(sensors, [r["median_laplace_standard_error"] / rows[0]["truth"]
                                  if name == "measurement_intensity"
                                  else r["median_laplace_standard_error"] for r in rows],
                        marker="o")  # fmt: skip
    axes[0, 0].set_ylabel("bias / its standard error")
    axes[0, 1].set_ylabel("spread / median Laplace s.e.")
    axes[1, 0].set_ylabel("95 % interval coverage (%)")
    axes[1, 1].set_ylabel("median Laplace s.e. (r: relative)")
    # information proportional to m would make the standard errors fall like m^-1/2
    first = entries[0]["parameters"]["advection[2]"]["median_laplace_standard_error"]
    axes[1, 1].plot(sensors, [first * math.sqrt(sensors[0] / m) for m in sensors], "k--",
                    lw=0.8, label="∝ m^-1/2")  # fmt: skip
    axes[1, 1].legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("fixed sensors m")
    for ax in axes.flat:
        ax.set_xscale("log")
        ax.set_xticks(sensors, [str(m) for m in sensors])
        ax.minorticks_off()
    axes[1, 1].set_yscale("log")
    ticks = [0.02, 0.03, 0.05, 0.1, 0.2]
    axes[1, 1].set_yticks(ticks, [f"{t:g}" for t in ticks])
    axes[1, 1].minorticks_off()
    axes[0, 1].legend(*axes[0, 0].get_legend_handles_labels(), fontsize=8)
    fig.suptitle(f"Profile study over nested designs, {entries[0]['replications']} "
                 "replications each (shaded: the calibrated range)", fontsize=10)  # fmt: skip
    return fig


def _replace(text: str, begin: str, end: str, body: str) -> str:
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    return f"{head}{begin}\n{body}\n{end}{tail}"


def write_table(numbers: dict) -> None:
    text = _replace(PAGE.read_text(), BEGIN, END, render(numbers))
    if "sequence" in numbers and SEQUENCE_BEGIN in text:
        text = _replace(text, SEQUENCE_BEGIN, SEQUENCE_END, render_sequence(numbers))
        import matplotlib

        matplotlib.use("Agg")
        from jaxsense._io import save_figure

        save_figure(FIGURE, sequence_figure(numbers))
    if "profile_likelihood" in numbers and LIKELIHOOD_BEGIN in text:
        text = _replace(text, LIKELIHOOD_BEGIN, LIKELIHOOD_END, render_likelihood(numbers))
    PAGE.write_text(text)


def main() -> dict:
    if "--table-only" in sys.argv:
        numbers = json.loads(OUT.read_text())
        write_table(numbers)
        return numbers
    if "--sequence" in sys.argv:  # the designs of growing information, into the JSON
        numbers = json.loads(OUT.read_text())
        numbers["sequence_setting"] = __doc__.split("\n\n")[2].replace("\n", " ")
        numbers["sequence"] = sequence()
        OUT.write_text(json.dumps(numbers, indent=2) + "\n")
        write_table(numbers)
        return numbers
    if "--profile-likelihood" in sys.argv:  # the weakest knot's two intervals, into the JSON
        numbers = json.loads(OUT.read_text())
        numbers["profile_likelihood_setting"] = __doc__.split("\n\n")[3].replace("\n", " ")
        numbers["profile_likelihood"] = profile_likelihood()
        OUT.write_text(json.dumps(numbers, indent=2) + "\n")
        write_table(numbers)
        return numbers
    count = int(sys.argv[sys.argv.index("--replications") + 1]) if "--replications" in sys.argv \
        else REPLICATIONS  # fmt: skip
    runs = replicate(count)
    previous = json.loads(OUT.read_text()) if OUT.exists() else {}
    out = {
        "setting": __doc__.split("\n\n")[1].replace("\n", " "),
        "replications": count,
        "converged": int(runs["converged"].sum()),
        "parameters": table(runs),
        "versions": {"jax": jax.__version__, "jaxsense": js.__version__},
    }
    for key in (
        "sequence_setting",
        "sequence",
        "profile_likelihood_setting",
        "profile_likelihood",
    ):  # the --sequence and --profile-likelihood studies stay
        if key in previous:
            out[key] = previous[key]
    OUT.write_text(json.dumps(out, indent=2) + "\n")
    if BEGIN in PAGE.read_text():
        write_table(out)
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2), file=sys.stdout)
