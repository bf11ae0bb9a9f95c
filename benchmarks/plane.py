"""The plane's speed (issue 12, item 7): one run, a batch, and the per-step cost against n.

- **single**: a 128 x 128 grid, 4 vehicles, T = 10, each guidance law (fixed, Case 1,
  Case 2 reversed), through the public `jaxsense.plane.simulate` (compiled once, then the
  median of 5 runs; batches: of 2, per-step horizons: of 3). Target <= 5 s (aim <= 1 s) on 2 cores.
- **batch**: 64 scenarios (the 4 vehicles' starting points shifted member by member) in
  one `jax.vmap`ped call, Case 2 reversed. Target <= 60 s. `per member / single` says how
  well a batch amortises.
- **per step**: Case 2 reversed on n x n grids, n = 32 ... 512 (unknowns N = (n-1)^2), as
  the difference of two horizons over their step counts (set-up and the call's fixed
  cost cancel; the step is the default, so it shrinks like h); the log-log slope against
  N (target: O(N log N), a slope of 1 and a little).

Writes `results/plane.json`. Run: `python benchmarks/plane.py` (about 5 minutes here).
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsense import plane  # noqa: E402

RESULTS = Path(__file__).parent / "results"
START = ((0.35, 0.35), (0.35, 0.65), (0.65, 0.35), (0.65, 0.65))
POLICIES = {
    "fixed": plane.FixedVehicles(),
    "case1": plane.LargestError(),
    "case2-reversed": plane.ErrorGradient(reverse=True),
}
REPEATS = 5


def scenario(n=128, policy="case2-reversed", t_final=10.0, positions=START, saves=101):
    return plane.PlaneScenario(
        grid=plane.Grid(n, n),
        positions=positions,
        policy=POLICIES[policy],
        t_final=t_final,
        num_saves=saves,
    )


def median_wall(function, *args, repeats=REPEATS) -> float:
    jax.block_until_ready(function(*args))  # compile and warm up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(function(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def single() -> dict:
    out = {}
    for name in POLICIES:
        s = scenario(policy=name)
        start = time.perf_counter()
        jax.block_until_ready(plane.simulate(s).error_norms)
        compile_s = time.perf_counter() - start
        wall = median_wall(lambda sc: plane.simulate(sc).error_norms, s)
        out[name] = {"seconds": wall, "first_call_seconds": compile_s, "steps": s.steps()[0]}
        print(f"single {name}: {wall:.3f} s ({s.steps()[0]} steps; first call {compile_s:.1f} s)")
    return out


def batch(members=64) -> dict:
    base = scenario()
    shifts = 0.04 * jax.random.uniform(jax.random.key(0), (members, 1, 2), minval=-1, maxval=1)
    starts = jnp.asarray(START)[None] + shifts

    def run(p):
        s = plane.PlaneScenario(grid=base.grid, positions=p, policy=base.policy)
        return plane.simulate(s).error_norms

    batched = jax.jit(jax.vmap(run))
    wall = median_wall(batched, starts, repeats=2)
    one = median_wall(jax.jit(run), starts[0])
    print(
        f"batch of {members}: {wall:.2f} s, {wall / members:.3f} s per member; single {one:.3f} s"
    )
    return {
        "members": members,
        "seconds": wall,
        "per_member_seconds": wall / members,
        "single_seconds": one,
        "per_member_over_single": wall / members / one,
    }


def per_step(sizes=(32, 64, 128, 256, 512)) -> dict:
    rows = []
    for n in sizes:
        t1, t2 = 1.0, 3.0
        short, long = scenario(n, t_final=t1, saves=2), scenario(n, t_final=t2, saves=2)
        walls = [
            median_wall(lambda sc: plane.simulate(sc).error_norms, s, repeats=3)
            for s in (short, long)
        ]
        steps = long.steps()[0] - short.steps()[0]
        rows.append(
            {"n": n, "unknowns": (n - 1) ** 2, "seconds_per_step": (walls[1] - walls[0]) / steps}
        )
        print(f"n = {n}: {rows[-1]['seconds_per_step'] * 1e3:.3f} ms per step")
    x = np.log([r["unknowns"] for r in rows])
    y = np.log([r["seconds_per_step"] for r in rows])
    slope = float(np.polyfit(x, y, 1)[0])
    big = float(np.polyfit(x[-3:], y[-3:], 1)[0])
    print(f"slope {slope:.2f} (n >= {sizes[-3]}: {big:.2f})")
    return {"rows": rows, "slope": slope, f"slope_n_ge_{sizes[-3]}": big}


def main() -> None:
    results = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "device": str(jax.devices()[0]),
        },
        "single_128x128_4_vehicles_T10": single(),
        "batch_64": batch(),
        "per_step": per_step(),
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "plane.json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
