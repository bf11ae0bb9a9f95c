"""The study of docs/plane.md: a blob carried by the wind, watched by 1, 2 or 4 vehicles.

Every guidance law (fixed, Case 1, Case 2 as printed and reversed, the gradient-designed
open-loop path, the receding-horizon plan) with every observer (the paper's distributed
outputs with C*; one averaged output per vehicle with C* or the reduced-rank Kalman-Bucy
gain) on the same 64 noise samples, through `jaxsense plane compare` at its defaults
(64 x 64 would take hours here; the study uses a 32 x 32 grid, T = 10, q = r = 1e-3).
The designs see only the noise-free model: the noisy runs are out of sample.

Writes docs/plane_study/m{1,2,4}/ (the command's JSON, table and figure),
docs/plane_study.json (all rows), docs/figures/plane_study.png and, from
`jaxsense plane animate`, docs/figures/plane_animation.gif (Case 2 reversed, 2 vehicles,
noise-free, 48 x 48).

Run: `python docs/plane_study.py` (about 20 minutes on 2 cores; finished parts are kept,
and an interrupted study resumes).
"""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxsense._io import save_figure, write_text  # noqa: E402
from jaxsense.cli import main as jaxsense  # noqa: E402

HERE = Path(__file__).parent
LAYOUTS = {
    1: ["0.45,0.5"],
    2: ["0.45,0.4", "0.45,0.6"],
    4: ["0.3,0.3", "0.3,0.7", "0.7,0.3", "0.7,0.7"],
}
COMMON = ["--grid", "32", "--runs", "64", "--no-progress"]


def run_compare(m: int) -> dict:
    out = HERE / "plane_study" / f"m{m}"
    if not (out / "plane_compare.json").exists():
        code = jaxsense(
            ["plane", "compare", *COMMON, "--positions", *LAYOUTS[m], "--out", str(out)]
        )
        if code != 0:
            raise SystemExit(f"jaxsense plane compare failed for {m} vehicles (exit {code})")
    return json.loads((out / "plane_compare.json").read_text())


def figure(results: dict):
    observers = ("distributed", "adjoint", "kalman")
    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 4), sharey=True)
    for ax, (m, payload) in zip(np.atleast_1d(axes), results.items(), strict=True):
        policies = list(dict.fromkeys(row["policy"] for row in payload["rows"]))
        width = 0.8 / len(observers)
        for j, observer in enumerate(observers):
            rows = {r["policy"]: r for r in payload["rows"] if r["observer"] == observer}
            x = [i + (j - 1) * width for i, p in enumerate(policies) if p in rows]
            mean = [rows[p]["integrated_squared_error_mean"] for p in policies if p in rows]
            se = [rows[p]["integrated_squared_error_standard_error"] for p in policies if p in rows]
            ax.bar(x, mean, width, yerr=se, capsize=2, label=observer)
        ax.set_xticks(range(len(policies)), policies, rotation=30, ha="right")
        ax.set_title(f"{m} vehicle{'s' if m > 1 else ''}")
        low = min(r["integrated_squared_error_mean"] for r in payload["rows"])
        ax.set_ylim(0.9 * low, None)
    np.atleast_1d(axes)[0].set_ylabel("∫‖e‖² dt (mean ± s.e., 64 runs)")
    np.atleast_1d(axes)[0].legend(title="observer")
    fig.tight_layout()
    return fig


def main() -> None:
    results = {m: run_compare(m) for m in LAYOUTS}
    rows = [{"vehicles": m, **row} for m, payload in results.items() for row in payload["rows"]]
    summary = {
        "setting": __doc__.split("\n\n")[1].replace("\n", " "),
        "config": results[2]["config"],
        "rows": rows,
        "wall_time_s": {m: payload["wall_time_s"] for m, payload in results.items()},
    }
    write_text(HERE / "plane_study.json", json.dumps(summary, indent=1) + "\n")
    save_figure(HERE / "figures" / "plane_study.png", figure(results))
    animation = HERE / "figures" / "plane_animation"
    if not (animation / "plane_animation.gif").exists():
        code = jaxsense([
            "plane", "animate", "--grid", "48", "--saves", "51", "--policy", "case2-reversed",
            "--out", str(animation),
        ])  # fmt: skip
        if code != 0:
            raise SystemExit(f"jaxsense plane animate failed (exit {code})")


if __name__ == "__main__":
    main()
