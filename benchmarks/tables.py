"""The tables of benchmarks/README.md, generated from the committed JSON in benchmarks/results/.

Each benchmark writes its JSON; this script reads them and writes one table per benchmark
between the `<!-- tables:NAME -->` and `<!-- /tables:NAME -->` markers of
benchmarks/README.md, with the machine, the load and the baseline of the same run, so that
the README never says more than the files do. Plain Python: no JAX, no benchmark is run.

    python benchmarks/tables.py          # rewrite the tables in benchmarks/README.md
    python benchmarks/tables.py --check  # exit 1 if the README's tables are out of date

A field a table needs that the JSON does not record is written as "not recorded".
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
README = HERE / "README.md"
MISSING = "not recorded"


def _load(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def _num(x, digits: int = 3) -> str:
    """A number to `digits` significant digits (a missing one says so)."""
    if x is None:
        return MISSING
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    x = float(x)
    if x == 0:
        return "0"
    if abs(x) < 1e-3 or abs(x) >= 1e6:
        return f"{x:.{digits - 1}e}"
    if abs(x) >= 10**digits:
        return f"{x:.0f}"
    return f"{x:.{digits}g}"


def _ms(seconds) -> str:
    return MISSING if seconds is None else _num(1e3 * float(seconds))


def _load_avg(value) -> str:
    """A load average: one number, or the 1-minute value of `os.getloadavg()`'s triple."""
    if value is None:
        return MISSING
    if isinstance(value, list | tuple):
        value = value[0]
    return f"{float(value):.2g}"


def _machine(data: dict, load=None) -> str:
    machine = data.get("machine", {})
    platform = machine.get("platform", MISSING)
    cpus = machine.get("cpu_count", machine.get("cpus"))
    parts = [f"platform `{platform}`"]
    if "cpus" in machine and "cpu_count" not in machine and machine.get("cpus") == 1:
        parts.append("CPUs not recorded (`cpus` is `jax.local_device_count()`)")
    else:
        parts.append(f"{_num(cpus)} CPUs")
    parts.append(f"jax {machine.get('jax', MISSING)}")
    parts.append(f"1-minute load {_load_avg(load)}")
    if "date" in data:
        parts.append(f"recorded {data['date']}")
    return "Run on " + ", ".join(parts) + "."


def _setting(setting: dict) -> str:
    return ", ".join(f"{k} {_num(v, 2) if isinstance(v, float) else v}" for k, v in setting.items())


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def work_precision() -> str:
    d = _load("work_precision.json")
    rows = []
    for p in d["points"]:
        setting = _setting(p.get("setting", {}))
        rows.append(
            [p["curve"], setting, _ms(p["seconds"]), _num(p["accuracy"], 2),
             _num(p.get("num_steps"))]
        )  # fmt: skip
    s = d["summary"]
    base = s["scipy_strongest_at_1e-6"]
    text = [
        _machine(d, d.get("load_average_start")),
        "",
        f"Accuracy: {d['accuracy_metric']}. Timing: {d['timing']}.",
        "",
        _table(["curve", "setting", "ms / simulation", "accuracy", "steps"], rows),
        "",
        f"Baseline of the same run: {base['curve']} at "
        f"{_setting(base['setting'])}, "
        f"{_ms(base['seconds'])} ms (accuracy {_num(base['accuracy'], 2)}). The default "
        f"(`{s['public_default']}`): {_ms(s['default_single_s'])} ms, "
        f"{_num(s['ratio_baseline_over_single'])}x faster than the baseline; per member of a "
        f"batch of 1024 {_ms(s['default_per_member_s_batch1024'])} ms, "
        f"{_num(s['ratio_baseline_over_per_member'])}x.",
    ]
    return "\n".join(text)


def engines() -> str:
    d = _load("engines.json")
    names = d["engines"]
    rows = []
    for policy, entry in d["policies"].items():
        for p in entry["points"]:
            rows.append(
                [policy, p["engine"], _num(p["dt"]), _num(p["accuracy"], 2),
                 _ms(p["seconds_min"]), _ms(p["seconds_median"]), _num(p["steps"])]
            )  # fmt: skip
    equal = []
    for policy, entry in d["policies"].items():
        for bar, best in entry["fastest_at_or_below_bar"].items():
            cells = [
                MISSING if best.get(e) is None
                else f"{_ms(best[e]['seconds_min'])} (dt {_num(best[e]['dt'])})"
                for e in names
            ]  # fmt: skip
            ratios = [_num(best.get(f"{e}_over_nodal")) for e in names[1:]]
            equal.append([policy, bar, *cells, *ratios])
    batch = [
        [b["engine"], _num(b["dt"]), _num(b["members"]), _ms(b["per_member_s"]),
         _num(b["accuracy_paper_member"], 2)]
        for b in d["batch"].values()
    ]  # fmt: skip
    gradient = [
        [e, _ms(g["forward_min_s"]), _ms(g["gradient_min_s"]), _num(g["ratio_of_minima"])]
        for e, g in d["gradient"].items()
    ]
    eigen = next(
        (p for entry in d["policies"].values() for p in entry["points"] if "cond_V" in p), None
    )
    facts = (
        ""
        if eigen is None
        else f" The eigenvectors' condition number: {_num(eigen['cond_V'], 2)} (largest "
        f"imaginary part of an eigenvalue: {_num(eigen['max_imaginary_eigenvalue'], 2)})."
    )
    return "\n".join(
        [
            _machine(d, d.get("load_average_start")),
            "",
            "Single runs, T = 10, the paper study's scenarios at the paper positions, exact "
            "sensor rule (minimum and median of interleaved rounds); accuracy as in the "
            "work-precision table, against Dopri8 at rtol 1e-12 of each scenario." + facts,
            "",
            _table(
                ["policy", "engine", "dt", "accuracy", "ms (min)", "ms (median)", "steps"], rows
            ),
            "",
            "Each engine's fastest point at or below each accuracy bar (ms, minimum times), "
            "and the ratio to the nodal engine's:",
            "",
            _table(
                ["policy", "bar", *names, *[f"{e} / nodal" for e in names[1:]]], equal
            ),  # fmt: skip
            "",
            "Per member of a `vmap` batch over the initial positions (the paper run; the "
            "minimum of two calls):",
            "",
            _table(["engine", "dt", "members", "ms / member", "accuracy (paper member)"], batch),
            "",
            "Reverse-mode gradient of `∫ ||e||^2 dt` over both initial positions at dt 0.025 "
            "(a checkpoint per step), against the forward run (minima of interleaved rounds):",
            "",
            _table(["engine", "forward ms", "gradient ms", "gradient / forward"], gradient),
        ]
    )


def scipy_baseline() -> str:
    d = _load("scipy_baseline.json")
    rows = []
    for name, m in d["methods"].items():
        rows.append(
            [name, _ms(m["seconds"]), _num(m.get("nfev")), _num(m.get("nlu")),
             _num(m["error_norms_max_relative"], 2),
             _num(m.get("vs_tight_jaxsense", {}).get("error_norms_max_relative"), 2),
             _num(m["meets_bar"])]
        )  # fmt: skip
    text = [
        _machine(d, d.get("load_average_start")),
        "",
        f"Scenario: {d['scenario']['policy']}, sensors {d['scenario']['sensors']}, "
        f"n = {d['scenario']['elements']}, T = {d['scenario']['t_final']}, "
        f"rtol {d['scenario']['rtol']}, atol {d['scenario']['atol']}. Bar: {d['agreement_bar']}.",
        "",
        _table(
            [
                "method",
                "ms",
                "nfev",
                "LUs",
                "vs jaxsense (max rel.)",
                "vs jaxsense Dopri8 1e-12",
                "meets bar",
            ],
            rows,
        ),  # fmt: skip
        "",
        f"Baseline picked (the fastest that meets the bar): `{d['baseline']['name']}`, "
        f"{_ms(d['baseline']['seconds'])} ms.",
    ]
    return "\n".join(text)


def batch() -> str:
    d = _load("batch.json")
    base = d["baseline"]
    single, grad = d["single"], d["gradient"]
    rows = []
    for key in d["batches"]["library"]:
        lib = d["batches"]["library"][key]
        leaf = d["batches"]["vmap_positions_leaf"].get(key, {})
        rows.append(
            [key, _ms(lib["per_simulation_s"]), _num(lib["speedup_vs_baseline"]),
             _ms(leaf.get("per_simulation_s")), _num(leaf.get("speedup_vs_baseline"))]
        )  # fmt: skip
    targets = [
        [name, t["target"], _num(t["measured"]), _num(t["met"]), t.get("limited_by", "")]
        if isinstance(t, dict)
        else [name, "none", _num(t), "–", ""]
        for name, t in d["targets"].items()
    ]
    wp = _load("work_precision.json")["summary"]
    horizon = (
        f"On the paper run's own horizon T = 10 (`work_precision.json`, its run): the default "
        f"single {_num(wp.get('ratio_baseline_over_single'))}x and per member of a batch of "
        f"1024 {_num(wp.get('ratio_baseline_over_per_member'))}x below the SciPy baseline of "
        f"that run."
    )
    text = [
        _machine(d, d.get("load_average_start")),
        "",
        f"Baseline of the same run: {base['t10']['method']} ({base['t10']['jacobian']} "
        f"Jacobian), {_ms(base['t10']['seconds'])} ms on [0, 10], "
        f"{_ms(base['t_batch']['seconds'])} ms on [0, {base['t_batch']['t_final']}] (the "
        f"batch horizon). Single run (T = 10, the solver of that run): compile "
        f"{_num(single['compile_s'])} s, warm median {_ms(single['run_median_s'])} ms, "
        f"{single['num_steps']} steps. Reverse-mode gradient / forward: {_num(grad['ratio'])}.",
        "",
        f"Batches: {d['batches']['scenario']}.",
        "",
        _table(
            [
                "members",
                "`sweep.run` ms / sim.",
                "speedup",
                "vmap of positions ms / sim.",
                "speedup",
            ],
            rows,
        ),  # fmt: skip
        "",
        _table(["target", "wanted", "measured", "met", "limited by"], targets),
        "",
        horizon,
    ]
    return "\n".join(text)


def batch_n_scaling() -> str:
    d = _load("batch.json")["n_scaling"]
    by_n: dict[int, dict[str, float]] = {}
    for r in d["rows"]:
        by_n.setdefault(r["n"], {})[r["path"]] = r["per_step_s"]
    rows = []
    for n, paths in sorted(by_n.items()):
        dense, banded = paths.get("dense"), paths.get("banded")
        ratio = _num(dense / banded) if dense and banded else "–"
        micro = [_num(1e6 * v) if v else "–" for v in (dense, banded)]
        rows.append([str(n), *micro, ratio])
    crossover = d.get("crossover_n (smallest measured n where banded is faster)")
    return "\n".join(
        [
            f"Scenario: {d['scenario']}; the adaptive solver of that run (Tsit5), per step = "
            "wall / steps.",
            "",
            _table(["n", "dense µs / step", "banded µs / step", "dense / banded"], rows),
            "",
            f"Smallest measured n where banded is faster: {_num(crossover)}.",
        ]
    )


def per_step() -> str:
    d = _load("per_step.json")
    rows = []
    for solver, entries in d["rows"].items():
        for r in entries:
            rows.append(
                [solver, str(r["n"]), _num(1e6 * r["per_step_s"]),
                 _load_avg(r.get("load_average"))]
            )  # fmt: skip
    slopes = ", ".join(f"{k} {v:.2f}" for k, v in d["slopes"].items())
    return "\n".join(
        [
            _machine(d, d["rows"][next(iter(d["rows"]))][0].get("load_average")),
            "",
            f"Scenario: {d['scenario']}.",
            "",
            _table(["solver", "n", "µs / step", "1-minute load"], rows),
            "",
            f"Log-log slopes: {slopes} (target: {d['target']}).",
        ]
    )


def covariance() -> str:
    d = _load("covariance.json")
    rows = []
    for n, m in d["meshes"].items():
        for kind in ("realised", "expected"):
            r = m[kind]
            rows.append(
                [n, kind, _num(r["value"], 4), _ms(r["time_s"]), _ms(r["grad_time_s"]),
                 _num(r["time_vs_realised"]), _num(r["grad_vs_own_forward"])]
            )  # fmt: skip
    diff = d["design_model_relative_difference"]
    load = next(iter(d["meshes"].values())).get("load_average_1min")
    return "\n".join(
        [
            _machine(d, load),
            "",
            _table(
                [
                    "n",
                    "objective",
                    "value",
                    "forward ms",
                    "gradient ms",
                    "forward / realised",
                    "gradient / forward",
                ],
                rows,
            ),  # fmt: skip
            "",
            f"The n = 40 design model's objectives differ from n = 80's by "
            f"{_num(diff['realised'], 2)} (realised) and {_num(diff['expected'], 2)} (expected), "
            "relative.",
            *_covariance_moving(d.get("moving")),
        ]
    )


def _covariance_moving(d: dict | None) -> list[str]:
    # The moving-sensor covariance (issue 30 item 3): every mode stepped (before) and the
    # quasi-static tail (now), against the `simulate` of the same scenario, same run.
    if d is None:
        return []
    rows = []
    for n, m in d["meshes"].items():
        t = m["times_s"]
        rows.append(
            [n, f"{m['modes']} / {m['unknowns']}", _ms(t["simulate_moving"]),
             _ms(t["expected_moving_all_modes"]), _num(m["moving_all_modes_over_simulate"]),
             _ms(t["expected_moving"]), _num(m["moving_over_simulate"]),
             _num(m["moving_relative_difference"], 2),
             _num(m.get("expected_moving_all_modes_grad_over_forward")),
             _num(m.get("expected_moving_grad_over_forward")), _num(m["fixed_over_simulate"]),
             _load_avg(m.get("load_average_1min"))]
        )  # fmt: skip
    header = [
        "n",
        "modes stepped",
        "simulate ms",
        "all modes ms",
        "all modes / simulate",
        "now ms",
        "now / simulate",
        "now vs all modes, relative",
        "gradient / forward, all modes",
        "gradient / forward, now",
        "fixed sensors / simulate",
        "load",
    ]
    return [
        "",
        "Moving sensors (an open-loop path of two sensors, T = 10, q = r = 1e-3): "
        "`expected_error` with every mode time-stepped (the previous default) and now "
        "(modes faster than the tail rate quasi-static), against the noise-free `simulate` "
        "of the same scenario in the same rounds; the fixed-sensor column is the exact "
        "save-to-save solve against the fixed-sensor `simulate`.",
        "",
        _table(header, rows),
        "",
        f"Target: {d['target']}.",
    ]


def cost_ratios() -> str:
    d = _load("cost_ratios.json")
    keys = [
        ("forward_s", "noise-free `simulate`, s"),
        ("gradient_over_forward", "reverse-mode gradient / forward"),
        ("expected_error_over_simulate", "`expected_error`, fixed sensors / `simulate`"),
        ("expected_error_gradient_over_forward", "its gradient / its forward"),
        ("expected_error_moving_path_over_simulate", "`expected_error`, moving / `simulate`"),
        ("expected_error_moving_path_gradient_over_forward", "its gradient / its forward"),
        ("expected_error_moving_path_tsit5_over_simulate", "the same path with Tsit5 / `simulate`"),
    ]
    rows = [[label, _num(d.get(key))] for key, label in keys]
    return "\n".join(
        [_machine(d, d.get("load_average_1min")), "", _table(["measure", "value"], rows)]
    )


def plane() -> str:
    d = _load("plane.json")
    single = d["single_128x128_4_vehicles_T10"]
    rows = [
        [policy, _num(r["seconds"]), _num(r["first_call_seconds"]), _num(r["steps"])]
        for policy, r in single.items()
    ]
    b = d["batch_64"]
    steps = [
        [str(r["n"]), _num(r["unknowns"]), _num(1e6 * r["seconds_per_step"])]
        for r in d["per_step"]["rows"]
    ]
    wp = [
        [r["policy"], _num(r["dt"]), _num(r["cfl"]), _num(r["seconds"]), _num(r["deviation"], 2)]
        for r in d["work_precision"]["rows"]
    ]
    return "\n".join(
        [
            _machine(d, None),
            "",
            "One run, 128 x 128 grid, 4 vehicles, T = 10:",
            "",
            _table(["policy", "s (warm)", "first call s", "steps"], rows),
            "",
            f"{b['members']} such scenarios in one call: {_num(b['per_member_seconds'])} s per "
            f"member under `vmap` ({_num(b['per_member_over_single'])}x a single run of "
            f"{_num(b['single_seconds'])} s), {_num(b['grouped_16_per_member_seconds'])} s "
            f"with `lax.map` over groups of 16 ({_num(b['grouped_per_member_over_single'])}x).",
            "",
            _table(["n", "unknowns", "µs / step"], steps),
            "",
            f"Log-log slope {d['per_step']['slope']:.2f} "
            f"({d['per_step']['slope_n_ge_128']:.2f} for n ≥ 128).",
            "",
            f"Work-precision of the step (deviation from dt = "
            f"{d['work_precision']['reference_dt']}):",
            "",
            _table(["policy", "dt", "CFL", "s", "deviation"], wp),
        ]
    )


def noise() -> str:
    d = _load("noise.json")
    sc = d["scenario"]
    rows = [
        [name, _ms(s), "1 (baseline)" if name == "ode" else _num(d["ratios"].get(f"{name}/ode"))]
        for name, s in d["seconds"].items()
    ]
    flag = d.get("xla_flag", {})
    text = [
        _machine(d, d.get("load_average")),
        "",
        f"Scenario: {sc['policy']}, sensors {sc['sensors']}, n = {sc['elements']}, "
        f"{sc['steps']} steps of {sc['dt']}. Baseline of the same run: `ode`, the noise-free "
        f"drift alone ({_ms(d['seconds']['ode'])} ms). Target: {d['target']}.",
        "",
        _table(["run", "ms", "ratio to `ode`"], rows),
        "",
    ]
    runs = flag.get("runs", {})
    without = runs.get("without_flag", [])
    inherited = [r for r in without if "ynn_fusion_type" in r.get("xla_flags", "")]
    if not flag:
        text.append("The XLA flag's effect: not recorded.")
    elif inherited:
        text.append(
            f"**The XLA flag's effect was not measured in this file**: its "
            f'{len(inherited)} of {len(without)} "without the flag" child processes record '
            "`XLA_FLAGS` with the flag set (they inherited it from the parent), so they "
            'timed the same configuration as the "with" runs, and their ratios '
            "(`xla_flag.without_over_with`) are not a result. `bench_noise.py` now builds "
            "each child's environment explicitly and refuses a child that ran with the wrong "
            "flags; a rerun will fill this table."
        )
    else:
        rows = [
            [key, _ms(flag["medians_s"]["with_flag"][key]),
             _ms(flag["medians_s"]["without_flag"][key]), _num(ratio)]
            for key, ratio in flag["without_over_with"].items()
        ]  # fmt: skip
        text.append(_table(["run", "with flag ms", "without flag ms", "without / with"], rows))
    return "\n".join(text)


def compare_wall_time() -> str:
    d = _load("compare_wall_time.json")
    sections = {"runs": d["runs"]} | {
        k: v for k, v in d.items() if isinstance(v, dict) and k not in ("machine", "runs")
    }
    rows = []
    for section, entries in sections.items():
        date = entries.get("date", d.get("date", MISSING) if section == "runs" else MISSING)
        platform = entries.get("machine", d["machine"] if section == "runs" else {})
        for name, r in entries.items():
            if not (isinstance(r, dict) and "command" in r):
                continue
            wall = r.get("process_wall_s (/usr/bin/time)", r.get("process_wall_s"))
            rows.append(
                [f"`{section}`", name, r.get("commit", MISSING), date,
                 f"`{platform.get('platform', MISSING)}`", f"`{r['command']}`", _num(wall),
                 _num(r.get("wall_time_s (comparison.json, after start-up)")),
                 _num(r.get("cpu_user_s"))]
            )  # fmt: skip
    return "\n".join(
        [
            "Every full `jaxsense compare` in the file, each alone on the machine but the "
            "section `exponential_default`'s run `loaded_23_59` (at a load of about 15: see "
            "its note). Compare "
            "runs only within one section: each section is one A/B on one host, its baseline "
            "named in the run's key, and the hosts' speed differed between sections.",
            "",
            _table(
                [
                    "section",
                    "run",
                    "commit",
                    "date",
                    "platform",
                    "command",
                    "process wall s",
                    "after start-up s",
                    "CPU user s",
                ],
                rows,
            ),  # fmt: skip
        ]
    )


def ci_times() -> str:
    d = _load("ci_times.json")
    rows = [
        [r["commit"], r.get("date", MISSING), _num(r["fast_tests"]), _num(r["fast_s"]),
         _num(r["slow_tests"]), _num(r["slow_s"]), _num(r["ci_total_s"]), r.get("load", MISSING)]
        for r in d["runs"]
    ]  # fmt: skip
    return "\n".join(
        [
            f"What: {d['what']}.",
            "",
            _table(
                ["commit", "date", "fast tests", "fast s", "slow tests", "slow s", "CI s", "load"],
                rows,
            ),  # fmt: skip
        ]
    )


def first_result() -> str:
    d = _load("first_result.json")
    targets = d.get("targets", {})
    rows = []
    for kind, key in (("python", "first_simulate_seconds"), ("cli", "end_to_end_seconds")):
        for cache in ("no cache", "cold cache", "warm cache"):
            name = f"{kind}, {cache}"
            runs = d["runs"][name]
            rows.append(
                [kind, cache, _num(d["medians"][name]), ", ".join(_num(r[key]) for r in runs)]
            )
    target_text = ", ".join(f"{name} <= {value:g} s" for name, value in targets.items())
    ratios = ", ".join(f"{kind} {_num(v)}" for kind, v in d["warm_over_no_cache"].items())
    machine = d["machine"]
    return "\n".join(
        [
            f"What: {d['what']}. Import: {_num(d['import_seconds_median'])} s (median).",
            "",
            _table(["who", "cache", "median s", "repeats s"], rows),
            "",
            f"Warm cache over no cache: {ratios}. Targets (issue 30): {target_text}; "
            "the warm-cache rows are what remains after the compilation is loaded, mostly "
            "the trace.",
            "",
            f"Run on platform `{machine['platform']}`, {machine['cpus']} CPUs, 1-minute load "
            f"{_load_avg(machine['load_average'])}, recorded {machine['date']}.",
        ]
    )


def design_convergence() -> str:
    d = _load("design_convergence.json")
    rows, load = [], None
    for n, by_m in d["meshes"].items():
        for m, e in by_m.items():
            load = e.get("load_average_1min", load)
            old, one, new = e["old"], e["lbfgs_one_start"], e["new"]
            rows.append(
                [n, m, _num(e["random_200"]["objective"], 6), _num(old["objective"], 6),
                 _num(old["time_s"]), _num(one["objective"], 6),
                 "/".join(str(k) for k in one["iterations"]), _num(one["time_s"]),
                 _num(new["objective"], 6), "/".join(str(k) for k in new["iterations"]),
                 _num(new["evaluations"]), _num(all(new["converged"])), _num(new["time_s"]),
                 _num(new["time_vs_old"]),
                 _num(new["objective_vs_old"], 2)]
            )  # fmt: skip
    defaults = d.get("defaults", {})
    return "\n".join(
        [
            _machine(d, load),
            "",
            f"New default: {_setting(defaults)}. Old: 40 projected Adam steps (41 "
            "evaluations), one start. Warm times in s, each the median of "
            + " and ".join(
                f"{e.get('repeats', MISSING)} run(s) at n = {n}"
                for n, e in ((n, next(iter(b.values()))) for n, b in d["meshes"].items())
            )
            + ".",
            "",
            _table(
                [
                    "n",
                    "m",
                    "best of 200 random",
                    "old J",
                    "old s",
                    "L-BFGS 1 start J",
                    "its iterations",
                    "its s",
                    "new J",
                    "iterations per start",
                    "evaluations",
                    "converged",
                    "new s",
                    "new s / old s",
                    "new J / old J - 1",
                ],
                rows,
            ),  # fmt: skip
        ]
    )


def variable_coefficients() -> str:
    d = _load("variable_coefficients.json")
    rows = []
    for entry, variants in d["rows"].items():
        for name, r in variants.items():
            rows.append(
                [entry, name, _ms(r["median_s"]), _ms(r["min_s"]), _num(r["over_constant"]),
                 _num(r["first_call_s"])]
            )  # fmt: skip
    return "\n".join(
        [
            _machine(d, d.get("load_average")),
            "",
            f"What: {d['what']}.",
            "",
            _table(
                ["call", "process", "median ms", "min ms", "median / constant", "first call s"],
                rows,
            ),
        ]
    )


def plane_variable() -> str:
    d = _load("plane_variable.json")
    cost = []
    for entry, variants in d["cost"].items():
        for name, r in variants.items():
            cost.append(
                [entry, name, _ms(r["median_s"]), _ms(r["min_s"]), _num(r["over_constant"]),
                 _num(r["first_call_s"])]
            )  # fmt: skip
    stability = [
        [r["a1"], _num(r["dt"]), _num(r["dt_over_default"]), _num(r["radius"], 4)]
        for r in d["stability"]
    ]
    order = d["time_order"]
    steps = ", ".join(_num(s) for s in order["steps"])
    orders = [
        [name, ", ".join(_num(e) for e in r["l2_differences"]), _num(r["order"]),
         _num(r["field_l2"])]
        for name, r in order.items()
        if isinstance(r, dict)
    ]  # fmt: skip
    return "\n".join(
        [
            _machine(d, d.get("load_average")),
            "",
            f"What: {d['what']}.",
            "",
            _table(
                ["call", "process", "median ms", "min ms", "median / constant", "first call s"],
                cost,
            ),
            "",
            "Stability: the spectral radius of the process's one-step map on 16 x 16 (every "
            "column of the identity through one step):",
            "",
            _table(["a1", "dt", "dt / default", "spectral radius"], stability),
            "",
            f"Time order (32 x 32, a wind field and a source, T = 1): L2 differences of the "
            f"final field at dt = {steps} from dt = {_num(order['reference_step'])}:",
            "",
            _table(["a1, a3", "L2 differences", "measured order", "field L2"], orders),
        ]
    )


def noise_exponential() -> str:
    d = _load("noise_exponential.json")
    sc, sec, ratios = d["scenario"], d["seconds"], d["ratios_of_min"]
    rows = [
        [name, _ms(t["min"]), _ms(t["q25"]), _ms(t["median"]), _num(t["repeats"]),
         _num(t["min"] / sec["noise_free"]["min"]) if "batch" not in name else "(per member)"]
        for name, t in sec.items()
    ]  # fmt: skip
    targets = ", ".join(
        f"`{name}` {_num(ratios[name])} (target <= {_num(limit)})"
        for name, limit in d["targets"].items()
    )
    shift = d["paper_shift"]
    shift_rows = []
    for layout, policies in shift["layouts"].items():
        for policy, r in policies.items():
            paired = r.get("paired_vs_fixed")
            shift_rows.append(
                [layout, policy, f"{r['committed_mean']:.5f} ± {r['committed_se']:.5f}",
                 f"{r['mean']:.5f} ± {r['se']:.5f}", _num(r["shift_se"], 2),
                 MISSING if paired is None else
                 f"{paired['committed_mean']:+.5f} ± {paired['committed_se']:.5f}",
                 MISSING if paired is None else f"{paired['mean']:+.5f} ± {paired['se']:.5f}",
                 MISSING if paired is None else _num(paired["shift_se"], 2)]
            )  # fmt: skip
    lyapunov = [
        f"{layout}: Lyapunov {policies['fixed']['lyapunov']:.5f}, z of the exponential "
        f"{_num(policies['fixed']['z_vs_lyapunov'], 2)}, of the committed default "
        f"{_num(policies['fixed']['committed_z_vs_lyapunov'], 2)}"
        for layout, policies in shift["layouts"].items()
    ]
    return "\n".join(
        [
            _machine(d, d.get("load_average_before_shift")),
            "",
            f"Scenario: {sc['policy']}, sensors {sc['sensors']}, n = {sc['elements']}, "
            f"sensor rule {sc['sensor_rule']}, T = {sc['t_final']}; steps: "
            + ", ".join(f"{name} {count}" for name, count in sc["steps"].items())
            + ". "
            "Interleaved rounds (every run once per round, the batches every third); ratios "
            f"of the minima. {targets}.",
            "",
            _table(["run", "min ms", "q25 ms", "median ms", "repeats", "min / noise_free"], rows),
            "",
            "The paper's noisy `∫ ||e||^2 dt` as committed with GeneralShARK (256 runs at "
            f"0.005, the default then) against {shift['runs']} runs of the exponential step "
            "at 0.025 "
            "(seed 1); shifts in standard errors of the difference:",
            "",
            _table(
                [
                    "layout",
                    "policy",
                    "committed",
                    "exponential",
                    "shift SE",
                    "paired vs fixed, committed",
                    "paired, exponential",
                    "shift SE",
                ],
                shift_rows,
            ),  # fmt: skip
            "",
            "Fixed sensors against the Lyapunov `∫ tr(M P) dt`: " + "; ".join(lyapunov) + ".",
            *_fixed_sensor_check(d.get("fixed_sensor_check")),
        ]
    )


def devices() -> str:
    d = _load("devices.json")
    sc = d["scenario"]
    rows = [
        [label, _num(r["forced_host_devices"]), _num(r["devices"]), _num(r["workers"]),
         ", ".join(_num(t) for t in r["cold_s"]), _num(r["warm_min_s"]), _num(r["warm_median_s"]),
         _num(r["runs_per_s"]), _num(r["runs_per_s_per_device"]), _num(r["warm_min / baseline"]),
         ", ".join(f"`{x}`" for x in r["digests"])]
        for label, r in d["devices"].items()
    ]  # fmt: skip
    gpu = [[name, ", ".join(f"{k} {v}" for k, v in r.items() if k != "status"), r["status"]]
           for name, r in d["gpu"].items()]  # fmt: skip
    loads = d.get("load_average", [])
    return "\n".join(
        [
            _machine(d, loads[0] if loads else None),
            "",
            f"`run_ensemble`, {sc['policy']} with sensors {sc['sensors']}, n = {sc['elements']}, "
            f"T = {sc['t_final']:g} ({sc['steps']} steps), {sc['runs']} runs in chunks of "
            f"{sc['chunk_size']}; each configuration in its own process, {d['rounds']} "
            f"interleaved rounds of one cold and {d['repeats']} warm ensembles; 1-minute load "
            f"{_load_avg(min(loads, key=lambda x: x[0]) if loads else None)}-"
            f"{_load_avg(max(loads, key=lambda x: x[0]) if loads else None)} during the run. "
            f"Baseline: {d['baseline']}. Note: {d['note']}. The same digest in every row: "
            f"the same ensemble bit for bit ({_num(d['bit_identical_across_configs'])}).",
            "",
            _table(
                [
                    "configuration",
                    "forced host devices",
                    "devices",
                    "workers",
                    "cold s",
                    "warm min s",
                    "warm median s",
                    "runs/s",
                    "runs/s per device",
                    "warm min / baseline",
                    "digest",
                ],
                rows,
            ),  # fmt: skip
            "",
            _table(["GPU row", "setting", "status"], gpu),
        ]
    )


def _fixed_sensor_check(check: dict | None) -> list[str]:
    if not check:
        return []
    parts = [
        f"{layout}: {r['mean']:.5f} ± {r['se']:.5f} against {r['lyapunov']:.5f}, "
        f"z = {_num(r['z'], 2)}"
        for layout, r in check.items()
    ]
    first = next(iter(check.values()))
    return [
        "",
        f"The default step ({first['method']}, {first['step']}) with fixed sensors over "
        f"{first['runs']} runs (seed {first['seed']}) against the Lyapunov `∫ tr(M P) dt`: "
        + "; ".join(parts)
        + ".",
    ]


def reproduce_wall_time() -> str:
    d = _load("reproduce_wall_time.json")
    return "\n".join(
        [
            f"{d['what']}: {_num(d['wall_s'])} s wall, {_num(d['cpu_user_s'])} s user CPU "
            f"(target <= {_num(d['target_s'])} s), commit {d['commit']}, {d['date']}, on "
            f"`{d['machine']['platform']}`, {d['machine']['cpus']} CPUs, 1-minute load "
            f"{_num(d['load_average_before'])} before the run.",
        ]
    )


# What limits each of issue 30's targets that a run missed: the analysis behind the number,
# from the benchmark that measured it (its JSON and the section of this README named).
TARGET_LIMITS = {
    "first_cold": "the trace of diffrax's loop and the imports (jax and diffrax about 1.5 s) "
    "before XLA compiles",
    "first_warm": "what the cache cannot save: the trace and the lowering that its key is "
    "computed from, and the imports",
    "cli_warm": "the Python warm-cache run plus the command line's imports and its outputs",
    "reproduce": "one compilation of each of the study's programs (the trace and XLA; "
    "reproduce_wall_time.json's CPU time)",
    "noisy_single": "the per-step measurement-noise inputs of the exponential step "
    "(noise_exponential.json; the stiff part and the nominal process cost nothing extra)",
    "covariance": "the sensor term is not low rank (about 17 modes per sensor for the "
    "distributed output), so each stage keeps two dense products; at n = 80 the quasi-static "
    "tail drops only 25 of 79 modes (at n = 160: 3.0x)",
    "placement_warm": "two starts of projected L-BFGS on a loaded machine (7-8 load); one "
    "start took about 0.6 of it",
    "batch": "T = 0.5, where the baseline's start-up is much of its time; per member the "
    "eleven dense n x n phi-matrix products of a step (batch.json's limited_by)",
    "single": "the 400 steps' own work (batch.json's limited_by); SolverSettings('eigen') "
    "takes 0.65-1.06 of its time (engines.json)",
    "gradient": "the checkpointed adjoint replays each step before its VJP: at least three "
    "forward runs (batch.json's limited_by)",
    "compare": "the six path designs' covariance solves and the noisy ensembles of the "
    "paper's laws (compare_wall_time.json's progress bars)",
}


def targets() -> str:
    first = _load("first_result.json")["medians"]
    noise = _load("noise_exponential.json")
    cov = _load("covariance.json")["moving"]["meshes"]["80"]
    designs = _load("design_convergence.json")["meshes"]
    batch = _load("batch.json")["targets"]
    quiet = _load("compare_wall_time.json")["exponential_default"]["quiet_00_44"]
    reproduce = _load("reproduce_wall_time.json")
    ratio = noise["ratios_of_min"]
    beats = all(
        designs[n][m]["new"]["objective_vs_random_200"] < 0 for n in designs for m in designs[n]
    )
    cases = [
        ("first `js.simulate`, no cache", "<= 4 s", first["python, no cache"], 4, "first_cold"),
        ("first `js.simulate`, warm cache", "<= 1.5 s", first["python, warm cache"], 1.5,
         "first_warm"),
        ("`jaxsense simulate`, warm cache", "<= 2.5 s", first["cli, warm cache"], 2.5,
         "cli_warm"),
        ("`jaxsense reproduce`, no cache, s", "<= 60", reproduce["wall_s"], 60, "reproduce"),
        ("noisy run / noise-free run", "<= 1.5", ratio["exponential/noise_free"], 1.5,
         "noisy_single"),
        ("noisy batch of 256, per member / single noisy run", "<= 0.3",
         ratio["exponential_batch256_per_member/exponential"], 0.3, None),
        ("moving-sensor `expected_error` / `simulate`, n = 80", "<= 3",
         cov["moving_over_simulate"], 3, "covariance"),
        ("... its relative error on the integral", "<= 1e-6", cov["moving_relative_difference"],
         1e-6, None),
        ("warm m = 2 placement, n = 80, s", "<= 5", designs["80"]["2"]["new"]["time_s"], 5,
         "placement_warm"),
        ("batch of 1024 per member vs SciPy (T = 0.5)", ">= 150",
         batch["batch1024_speedup_vs_baseline [vmap_positions_leaf]"]["measured"], -150,
         "batch"),
        ("single run vs SciPy (T = 10)", ">= 20",
         batch["single_run_speedup_vs_baseline_T10"]["measured"], -20, "single"),
        ("gradient / forward", "<= 3", batch["gradient_over_forward"]["measured"], 3,
         "gradient"),
        ("`jaxsense compare`, s", "<= 120", quiet["process_wall_s (/usr/bin/time)"], 120,
         "compare"),
    ]  # fmt: skip
    rows = []
    for what, wanted, measured, bound, limit in cases:
        met = measured <= bound if bound > 0 else measured >= -bound
        rows.append([what, wanted, _num(measured), _num(bool(met)),
                     "" if met else TARGET_LIMITS[limit]])  # fmt: skip
    rows.append(["default placement beats the best of 200 random ones, m = 1-4, n = 24 and 80",
                 "every case", _num(beats), _num(beats), ""])  # fmt: skip
    return "\n".join(
        [
            "Issue 30's targets, each from the table of its benchmark below (its run, machine "
            "and load there):",
            "",
            _table(["target", "wanted", "measured", "met", "limited by"], rows),
        ]
    )


TABLES = {
    "targets": targets,
    "reproduce_wall_time": reproduce_wall_time,
    "work_precision": work_precision,
    "engines": engines,
    "scipy_baseline": scipy_baseline,
    "batch": batch,
    "batch_n_scaling": batch_n_scaling,
    "per_step": per_step,
    "covariance": covariance,
    "cost_ratios": cost_ratios,
    "plane": plane,
    "noise": noise,
    "noise_exponential": noise_exponential,
    "compare_wall_time": compare_wall_time,
    "ci_times": ci_times,
    "first_result": first_result,
    "design_convergence": design_convergence,
    "devices": devices,
    "variable_coefficients": variable_coefficients,
    "plane_variable": plane_variable,
}


def render(text: str) -> str:
    """`text` with every marked block replaced by its generated table."""
    for name, build in TABLES.items():
        pattern = re.compile(rf"(<!-- tables:{name} -->\n).*?(<!-- /tables:{name} -->)", re.S)
        if not pattern.search(text):
            raise ValueError(f"{README.name} has no <!-- tables:{name} --> block")
        text = pattern.sub(lambda m, b=build: m.group(1) + b() + "\n" + m.group(2), text)
    return text


def main(argv: list[str]) -> int:
    current = README.read_text()
    generated = render(current)
    if "--check" in argv:
        if generated != current:
            print("benchmarks/README.md's tables are out of date: run python benchmarks/tables.py")
            return 1
        return 0
    README.write_text(generated)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
