"""The numbers of docs/identification.md's last section: which sensor motion identifies a2 best.

A small line model of known parameters: 8 elements, the paper's process (a1 = 5e-3,
a2 = 0.15, a3 = 3e-3) and initial field, known to the filter up to an honest
squared-exponential prior (variance 0.01, length 0.1), q = 1e-3, r = 1e-4, two sensors
starting at the paper's 0.475 and 0.525, sampled every 0.05 up to t = 2 (41 samples per
sensor), speed limit 0.2 for every moving policy. Four motions: fixed sensors; Case 2
reversed (the paper's guidance law with the sign reversed, saturated at the speed limit),
its path recorded from the noise-free paper run (C* observer, estimate starting at zero,
so that the law sees the field) and replayed open loop; the path designed on the Kalman
filter's integrated tr(M Pi) (`optimal_path`, objective "filter", the same prior); the path
designed on the expected Fisher information of a2 (`optimal_path` minimising
1 / `fisher_information`). Each replication draws one data set per motion with
`jaxsense.draw_data` from the same seed (seed = replication index: the same initial draw
and noise across motions, paired) and learns a2 alone with `jaxsense.identify` from
a2 = 0.05 and from 0.25 (the higher maximum kept), the other parameters known. Writes
docs/identification_loop.json, the table of docs/identification.md (between its
`identification-loop-table` markers) and the figure docs/figures/identification_loop.png.

Run: `python docs/identification_loop.py` (a few minutes on 2 cores); `--table-only`
rewrites the paired comparisons (from the recorded estimates), the table and the figure
from the JSON.
"""

import json
import math
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402

REPLICATIONS = 100
TRUTH = 0.15  # a2
STARTS = (0.05, 0.25)  # a2's starts: below and above the truth
STEP = 0.05
T_FINAL = 2.0
POSITIONS = (0.475, 0.525)
MAX_SPEED = 0.2
KNOTS = 11
ITERATIONS = 100
POLICIES = {
    "fixed": "fixed sensors",
    "case2-reversed": "Case 2 reversed (recorded, replayed)",
    "trace": "designed on tr(MΠ)",
    "fisher": "designed on Fisher information",
}
HERE = Path(__file__).parent
OUT = HERE / "identification_loop.json"
PAGE = HERE / "identification.md"
FIGURE = HERE / "figures" / "identification_loop.png"
BEGIN, END = "<!-- identification-loop-table -->", "<!-- /identification-loop-table -->"


def scenario(policy=None) -> js.Scenario:
    mesh = js.Mesh(8)
    process = js.Process(
        initial_condition=js.paper_initial_condition, initial_estimate=js.paper_initial_condition
    )
    return js.Scenario(
        js.Sensors(list(POSITIONS)), process=process, mesh=mesh, t_final=T_FINAL,
        noise=js.Noise(1e-3, 1e-4), policy=js.FixedGuidance() if policy is None else policy,
        observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh),
                                    initial_state="prior"),
    )  # fmt: skip


def predicted_variance(sc: js.Scenario):
    """`1 / I(a2)`: the Cramér–Rao variance, the Fisher design's objective."""
    return 1.0 / js.fisher_information(sc, STEP, ("advection",))[0, 0]


def case2_reversed() -> tuple[js.OpenLoopGuidance, dict]:
    """The reversed law's path in the paper's noise-free run, as an open-loop path: the knot
    velocities are the recorded positions' central differences at the sample times."""
    paper = js.Scenario(
        js.Sensors(list(POSITIONS)), mesh=js.Mesh(8), t_final=T_FINAL,
        num_saves=int(round(T_FINAL / STEP)) + 1,
        policy=js.LyapunovGuidance(reverse=True, max_speed=MAX_SPEED),
    )  # fmt: skip
    recorded = np.asarray(js.simulate(paper).sensor_positions)  # (k, m)
    velocities = np.clip(np.gradient(recorded, STEP, axis=0).T, -MAX_SPEED, MAX_SPEED)
    path = js.OpenLoopGuidance(velocities, STEP, max_speed=MAX_SPEED)
    replayed = np.asarray(draw(scenario(path), 0)[0].positions)
    return path, {"replay_max_deviation": float(np.max(np.abs(replayed - recorded)))}


def designed(objective, **options) -> tuple[js.OpenLoopGuidance, dict]:
    result = js.optimal_path(
        scenario(), max_speed=MAX_SPEED, knots=KNOTS, objective=objective,
        iterations=ITERATIONS, **options,
    )  # fmt: skip
    return result.policy, {
        "objective_at_rest": float(result.history[0]),
        "objective": float(result.objective),
        "design_converged": bool(result.converged),
        "design_iterations": int(result.iterations),
    }


def draw(sc, seed):
    return js.draw_data(sc, jax.random.key(seed), STEP)


def policies() -> dict:
    """Each motion's scenario and how it was built."""
    mesh = js.Mesh(8)
    built = {"fixed": (js.FixedGuidance(), {})}
    built["case2-reversed"] = case2_reversed()
    built["trace"] = designed("filter", prior=js.squared_exponential_prior(mesh))
    built["fisher"] = designed(predicted_variance)
    return {name: (scenario(policy), info) for name, (policy, info) in built.items()}


def replicate(scenarios: dict, count: int) -> dict:
    runs = {name: {"estimates": [], "standard_errors": [], "lower": [], "upper": [],
                   "converged": [], "two_maxima": []} for name in scenarios}  # fmt: skip
    for seed in range(count):
        for name, sc in scenarios.items():
            data, _ = draw(sc, seed)
            # The likelihood in a2 can have two maxima (seen with fixed sensors): two
            # starts, the higher maximum kept, and how often they disagree recorded.
            fits = [js.identify(sc, data, ("advection",), start={"advection": a})
                    for a in STARTS]  # fmt: skip
            fit = max(fits, key=lambda f: float(f.log_likelihood))
            run = runs[name]
            run["two_maxima"].append(
                abs(float(fits[0].estimates[0]) - float(fits[1].estimates[0])) > 1e-3
            )
            run["estimates"].append(float(fit.estimates[0]))
            run["standard_errors"].append(float(fit.standard_errors[0]))
            run["lower"].append(float(fit.lower[0]))
            run["upper"].append(float(fit.upper[0]))
            run["converged"].append(bool(fit.converged))
    return runs


def bootstrap_spread_error(est: np.ndarray, resamples: int = 4000) -> float:
    rng = np.random.default_rng(0)
    draws = rng.integers(0, est.size, size=(resamples, est.size))
    return float(est[draws].std(axis=1, ddof=1).std(ddof=1))


def summary(run: dict, predicted_se: float) -> dict:
    est = np.asarray(run["estimates"])
    count = est.size
    sd = float(est.std(ddof=1))
    inside = (np.asarray(run["lower"]) <= TRUTH) & (TRUTH <= np.asarray(run["upper"]))
    return {
        "converged": int(np.sum(run["converged"])),
        "two_maxima": int(np.sum(run["two_maxima"])),
        "mean": float(est.mean()),
        "bias": float(est.mean() - TRUTH),
        "standard_error_of_mean": sd / math.sqrt(count),
        "spread": sd,
        # the standard deviation's standard error: bootstrap over the replications (the
        # normal formula sd / sqrt(2 (R - 1)) understates it for heavy-tailed estimates)
        "spread_standard_error": bootstrap_spread_error(est),
        "spread_standard_error_normal": sd / math.sqrt(2 * (count - 1)),
        "root_mean_square_error": float(np.sqrt(np.mean((est - TRUTH) ** 2))),
        "mean_laplace_standard_error": float(np.mean(run["standard_errors"])),
        "coverage_95": float(inside.mean()),
        "predicted_standard_error": predicted_se,
    }


def paired(runs: dict) -> dict:
    """Per pair of motions, the mean difference of the squared errors `(a2_hat - a2)^2`
    over the shared seeds, its standard error and their ratio (a paired z statistic)."""
    out = {}
    names = list(runs)
    for a, first in enumerate(names):
        for second in names[a + 1 :]:
            d = (np.asarray(runs[first]["estimates"]) - TRUTH) ** 2 - (
                np.asarray(runs[second]["estimates"]) - TRUTH
            ) ** 2
            se = float(d.std(ddof=1) / math.sqrt(d.size))
            closer = int(np.sum(d < 0))  # seeds where the first motion's estimate is closer
            out[f"{first} - {second}"] = {
                "mean_squared_error_difference": float(d.mean()),
                "standard_error": se,
                "z": float(d.mean() / se),
                "first_closer": closer,
                "sign_test_p": sign_test(closer, d.size),
            }
    return out


def sign_test(successes: int, count: int) -> float:
    """The two-sided exact binomial (sign) test of `successes` out of `count` at 1/2: robust
    to the heavy tails that the z statistic of the squared errors assumes away."""
    tail = min(successes, count - successes)
    return min(1.0, 2 * sum(math.comb(count, k) for k in range(tail + 1)) / 2**count)


def render(numbers: dict) -> str:
    rows = numbers["policies"]
    lines = [
        f"{numbers['replications']} replications per motion (the same seeds).",
        "",
        "| motion | converged | two maxima | mean of the estimates | bias ± its standard error "
        "| spread of the estimates ± its standard error | root-mean-square error "
        "| mean Laplace standard error | Fisher-predicted standard error `1/√I` "
        "| 95 % coverage |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        lines.append(
            f"| {POLICIES[name]} | {row['converged']} | {row['two_maxima']} | {row['mean']:.4f} "
            f"| {row['bias']:+.4f} ± {row['standard_error_of_mean']:.4f} "
            f"| {row['spread']:.4f} ± {row['spread_standard_error']:.4f} "
            f"| {row['root_mean_square_error']:.4f} | {row['mean_laplace_standard_error']:.4f} "
            f"| {row['predicted_standard_error']:.4f} | {100 * row['coverage_95']:.0f} % |"
        )
    lines += ["", "Paired by seed, the mean difference of the squared errors "
              "`(â₂ − a₂)²` (negative: the first motion's estimates are closer), and on how many "
              "seeds the first motion's estimate is the closer one (with the two-sided sign "
              "test's p):", "",
              "| motions | difference | its standard error | z | first closer | p |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for pair, row in numbers["paired"].items():
        first, second = pair.split(" - ")
        lines.append(
            f"| {POLICIES[first]} − {POLICIES[second]} "
            f"| {row['mean_squared_error_difference']:.2e} | {row['standard_error']:.2e} "
            f"| {row['z']:+.1f} | {row['first_closer']} / {numbers['replications']} "
            f"| {row['sign_test_p']:.2g} |"
        )
    return "\n".join(lines)


def write_table(numbers: dict) -> None:
    text = PAGE.read_text()
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    PAGE.write_text(f"{head}{BEGIN}\n{render(numbers)}\n{END}{tail}")


def figure(numbers: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (paths, spread) = plt.subplots(1, 2, figsize=(10, 4), width_ratios=(3, 2))
    times = np.asarray(numbers["times"])
    colours = dict(zip(POLICIES, ("black", "tab:orange", "tab:blue", "tab:green"), strict=True))
    for name, row in numbers["policies"].items():
        s = np.asarray(row["positions"])
        for j in range(s.shape[1]):
            paths.plot(times, s[:, j], color=colours[name],
                       label=POLICIES[name] if j == 0 else None)  # fmt: skip
    paths.set(xlabel="t", ylabel="sensor position ξ", ylim=(0, 1),
              title="the sensors' paths (two sensors each)")  # fmt: skip
    paths.legend(fontsize=8)
    for i, (name, row) in enumerate(numbers["policies"].items()):
        est = np.asarray(numbers["estimates"][name])
        spread.plot(np.full(est.size, i) + np.linspace(-0.2, 0.2, est.size), est, ".",
                    color=colours[name], alpha=0.4)  # fmt: skip
        spread.errorbar(i + 0.3, TRUTH, yerr=1.96 * row["predicted_standard_error"],
                        color=colours[name], capsize=4)  # fmt: skip
    spread.axhline(TRUTH, color="grey", lw=0.8)
    spread.set_xticks(range(len(POLICIES)), [n.replace("-", "-\n") for n in POLICIES], fontsize=8)
    spread.set(ylabel="estimate of a₂",
               title="estimates (dots); truth ± 1.96/√I (bars)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=120)
    plt.close(fig)


def main() -> dict:
    if "--table-only" in sys.argv:
        numbers = json.loads(OUT.read_text())
        numbers["paired"] = paired({name: {"estimates": est}
                                    for name, est in numbers["estimates"].items()})  # fmt: skip
        OUT.write_text(json.dumps(numbers, indent=2) + "\n")
        write_table(numbers)
        figure(numbers)
        return numbers
    scenarios = {}
    designs = {}
    for name, (sc, info) in policies().items():
        scenarios[name], designs[name] = sc, info
    count = REPLICATIONS
    if "--replications" in sys.argv:  # a quick trial; the committed numbers use the default
        count = int(sys.argv[sys.argv.index("--replications") + 1])
    runs = replicate(scenarios, count)
    times = np.asarray(draw(scenarios["fixed"], 0)[0].times)
    rows = {}
    for name, sc in scenarios.items():
        predicted = float(jnp.sqrt(predicted_variance(sc)))
        rows[name] = (
            summary(runs[name], predicted)
            | designs[name]
            | {"positions": np.asarray(draw(sc, 0)[0].positions).tolist()}
        )
    best = min(rows, key=lambda name: rows[name]["root_mean_square_error"])
    out = {
        "setting": __doc__.split("\n\n")[1].replace("\n", " "),
        "replications": count,
        "truth": TRUTH,
        "times": times.tolist(),
        "policies": rows,
        "paired": paired(runs),
        "smallest_root_mean_square_error": best,
        "estimates": {name: runs[name]["estimates"] for name in runs},
        "fits": {
            name: {key: runs[name][key] for key in ("standard_errors", "lower", "upper")}
            for name in runs
        },
        "versions": {"jax": jax.__version__, "jaxsense": js.__version__},
    }
    OUT.write_text(json.dumps(out, indent=2) + "\n")
    write_table(out)
    figure(out)
    return out


if __name__ == "__main__":
    numbers = main()
    print(render(numbers))
    print({name: {k: v for k, v in row.items() if k != "positions"}
           for name, row in numbers["policies"].items()})  # fmt: skip
