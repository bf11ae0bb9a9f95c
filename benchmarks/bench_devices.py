"""An ensemble over devices: `run_ensemble(..., devices=D)` on 1, 2 and 4 forced host devices.

Each configuration runs in a fresh process whose environment is built explicitly
(`XLA_FLAGS=--xla_force_host_platform_device_count=D` plus the flag `configure_xla` adds;
`JAX_PLATFORMS=cpu`): XLA reads the device count once, when JAX starts its backend. In each
process the same noisy ensemble (the paper's two sensors, Case 2, 64 runs in 8 chunks of 8)
runs once cold (every device compiles its own copy of the program) and `REPEATS` times
warm; the configurations alternate over `ROUNDS` rounds (the machine is shared). Reported:
the cold time, the warm minimum and median, runs per second and per device, and a digest of
the ensemble's arrays (the same digest in every configuration: bit for bit the same runs).

Forced host devices share this machine's cores: D devices on 2 cores measure the overhead
and the correctness of the device path, not a speedup. The baseline is the single-device
path with one thread per core (`devices=1`, `workers=None`: the default on a CPU with
one device), timed in the same rounds.

GPU rows (issue 32: the line with a batch of 10^4-10^5 runs, the plane at 256² with a batch
of 64) are run only where a GPU is lent; otherwise they say "not run: no GPU".

Run: `python benchmarks/bench_devices.py` (writes benchmarks/results/devices.json).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROUNDS = 2
REPEATS = 3
RUNS, CHUNK = 64, 8
# (label, forced host devices, devices=, workers=)
CONFIGS = [
    ("1 device, 1 thread", 1, 1, 1),
    ("1 device, threads (baseline)", 1, 1, None),
    ("2 devices", 2, 2, None),
    ("4 devices", 4, 4, None),
]
BASELINE = "1 device, threads (baseline)"


def child(devices: int, workers: int | None) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import jaxsense as js
    from jaxsense.studies import paper

    scenario = paper.make_scenario([0.475, 0.525], "case2", paper.StudyConfig(), noisy=True)
    scenario = js.Scenario(
        scenario.sensors, mesh=js.Mesh(40), policy=scenario.policy, t_final=2.0,
        num_saves=21, noise=scenario.noise,
    )  # fmt: skip

    def once():
        start = time.perf_counter()
        ensemble = js.run_ensemble(
            scenario, runs=RUNS, seed=0, chunk_size=CHUNK, devices=devices, workers=workers
        )
        jax.block_until_ready(ensemble.error_norms)
        return time.perf_counter() - start, ensemble

    cold, ensemble = once()
    warm = [once()[0] for _ in range(REPEATS)]
    digest = hashlib.sha256()
    for name in ("error_norms", "sensor_positions", "integrated_squared_error", "result"):
        digest.update(np.asarray(getattr(ensemble, name)).tobytes())
    return {
        "jax_devices": jax.device_count(),
        "devices": devices,
        "workers": js.montecarlo.check_workers(workers, js.montecarlo.check_devices(devices)),
        "cold_s": cold,
        "warm_s": warm,
        "failures": int((np.asarray(ensemble.result) != 0).sum()),
        "digest": digest.hexdigest()[:16],
        "steps": scenario.steps,
        "elements": scenario.mesh.n_elements,
    }


def environment(forced: int) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={forced}"
    env["JAX_PLATFORMS"] = "cpu"
    env["JAXSENSE_CACHE"] = "0"
    return env


def run_child(forced: int, devices: int, workers: int | None) -> dict:
    done = subprocess.run(
        [sys.executable, __file__, "--child", str(devices), str(workers)],
        capture_output=True, text=True, env=environment(forced), check=True,
    )  # fmt: skip
    line = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line.removeprefix("RESULT "))


def main() -> None:
    import jax
    import numpy as np

    rounds: dict[str, list[dict]] = {label: [] for label, *_ in CONFIGS}
    loads = [os.getloadavg()]
    for r in range(ROUNDS):
        order = CONFIGS if r % 2 == 0 else CONFIGS[::-1]
        for label, forced, devices, workers in order:
            rounds[label].append(run_child(forced, devices, workers))
            loads.append(os.getloadavg())
    rows = {}
    for label, results in rounds.items():
        warm = [t for res in results for t in res["warm_s"]]
        best = min(warm)
        rows[label] = {
            "forced_host_devices": results[0]["jax_devices"],
            "devices": results[0]["devices"],
            "workers": results[0]["workers"],
            "cold_s": [res["cold_s"] for res in results],
            "warm_min_s": best,
            "warm_median_s": float(np.median(warm)),
            "runs_per_s": RUNS / best,
            "runs_per_s_per_device": RUNS / best / results[0]["devices"],
            "digests": sorted({res["digest"] for res in results}),
            "failures": results[0]["failures"],
        }
    base = rows[BASELINE]
    for row in rows.values():
        row["warm_min / baseline"] = row["warm_min_s"] / base["warm_min_s"]
        row["cold / baseline cold (min)"] = min(row["cold_s"]) / min(base["cold_s"])
    digests = {d for row in rows.values() for d in row["digests"]}
    first = rounds[BASELINE][0]
    report = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": len(os.sched_getaffinity(0)),
            "jax": jax.__version__,
        },
        "date": time.strftime("%Y-%m-%d"),
        "scenario": {
            "policy": "case2",
            "sensors": [0.475, 0.525],
            "elements": first["elements"],
            "t_final": 2.0,
            "steps": first["steps"],
            "runs": RUNS,
            "chunk_size": CHUNK,
        },  # fmt: skip
        "rounds": ROUNDS,
        "repeats": REPEATS,
        "load_average": loads,
        "note": (
            "forced host devices share this machine's cores: this measures the overhead and "
            "the correctness of the device path, not a speedup"
        ),
        "baseline": BASELINE,
        "devices": rows,
        "bit_identical_across_configs": len(digests) == 1,
        "gpu": {
            "line": {"batch": "1e4-1e5 runs", "status": "not run: no GPU"},
            "plane": {"grid": "256x256", "batch": 64, "status": "not run: no GPU"},
        },
    }
    out = Path(__file__).parent / "results" / "devices.json"
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        from jaxsense import configure_xla

        configure_xla()  # before JAX starts its backend (appends to the device count)
        workers = None if sys.argv[3] == "None" else int(sys.argv[3])
        print("RESULT " + json.dumps(child(int(sys.argv[2]), workers)))
    else:
        main()
