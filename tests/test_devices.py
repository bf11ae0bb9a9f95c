"""Ensembles over several devices and processes: the same ensemble bit for bit.

Chunk `j` of an ensemble runs on device `j mod D` as the one-device program, so a seed's
run is the same computation whatever the device count (jaxsense/_ensemble.py). The checks
that need several devices run in subprocesses: XLA's forced host devices
(`--xla_force_host_platform_device_count`) and `jax.distributed` must be set up before JAX
starts its backend. Every device compiles its own copy of the program (about 5 CPU-seconds
for the tiny scenario here), so the scenario is the smallest noisy one.
"""

import json
import os
import re
import socket
import subprocess
import sys
import textwrap

import jax
import pytest

from jaxsense import Mesh, Noise, Scenario, Sensors, optimal_placement, plane, run_ensemble
from jaxsense.montecarlo import check_devices, default_workers

TINY = """
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import jaxsense as js
from jaxsense import montecarlo
TINY = js.Scenario(js.Sensors(jnp.asarray([0.4, 0.6])), mesh=js.Mesh(8), t_final=0.2,
                   num_saves=3, noise=js.Noise(0.1, 0.1, time_step=0.02, sample_window=0.04))
RUNS, SEED, CHUNK = 7, 3, 2  # four chunks, the last padded
FIELDS = ("error_norms", "sensor_positions", "integrated_squared_error", "result")

def same(a, b):
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS)
"""

FORCED_SCRIPT = TINY + textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    from jaxsense._ensemble import run_chunks

    parts = Path(sys.argv[1])
    ens = {k: montecarlo.run_ensemble(TINY, runs=RUNS, seed=SEED, chunk_size=CHUNK, devices=k)
           for k in (1, 2, 4)}
    default = montecarlo.check_devices(None)  # on the CPU: one device per process
    placed, called = [], []

    def batch(keys):  # the ensemble's batch, recording where each chunk runs
        placed.append(next(iter(keys.devices())).id)
        return montecarlo._batch(TINY, keys, None)

    run_chunks(batch, TINY, runs=RUNS, seed=SEED, chunk_size=CHUNK, progress=iter,
               parts=None, workers=1, devices=jax.devices())
    # resume across device counts: kept on 4 devices, one chunk lost, finished on 2
    kept = montecarlo.run_ensemble(TINY, runs=RUNS, seed=SEED, chunk_size=CHUNK, parts=parts,
                                   devices=4)
    files = sorted(parts.rglob("*.npz"))
    files[1].unlink()

    def counted(keys):
        called.append(1)
        return montecarlo._batch(TINY, keys, None)

    columns = run_chunks(counted, TINY, runs=RUNS, seed=SEED, chunk_size=CHUNK, progress=iter,
                         parts=parts, workers=1, devices=jax.devices()[:2])
    # a design's three starts: one after another on one device, side by side on two
    design = js.Scenario(js.Sensors([0.3]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
    designs = {k: js.optimal_placement(design, iterations=3, tolerance=0, devices=k)
              for k in (1, 2)}
    # the filter comparison's out-of-sample draws: chunk j on device j mod D
    from jaxsense.studies import filter_comparison as fc
    prior = js.squared_exponential_prior(TINY.mesh, 0.01, 0.2)
    draws = fc._draws(TINY, prior, 6, 0)
    filtered = {k: fc._monte_carlo(TINY, js.KALMAN, prior, draws, 2, devices=k) for k in (1, 2)}
    print("RESULT " + json.dumps({
        "devices": jax.device_count(),
        "default": [d.id for d in default],
        "same": {k: same(e, ens[1]) for k, e in ens.items()},
        "distinct": len(np.unique(np.asarray(ens[1].error_norms[:, -1]))),
        "placed": placed,
        "files": len(files),
        "kept": same(kept, ens[1]),
        "rerun": len(called),
        "resumed": all(np.array_equal(c, getattr(ens[1], f)) for c, f in zip(columns, FIELDS)),
        "design": all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(designs[1]),
                                                            jax.tree.leaves(designs[2]))),
        "starts_moved": bool((designs[1].final_positions != designs[1].starts).all()),
        "filtered": bool(np.array_equal(filtered[1], filtered[2])),
        "filtered_distinct": len(np.unique(filtered[1])),
    }))
    """
)


@pytest.mark.slow
def test_ensemble_is_the_same_on_1_2_and_4_devices(tmp_path):
    """Also a design's multi-start and the filter comparison's draws on one and on two
    devices."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    env["JAX_PLATFORMS"] = "cpu"
    done = subprocess.run(
        [sys.executable, "-c", FORCED_SCRIPT, str(tmp_path)],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert len(lines) == 1, done.stdout
    out = json.loads(lines[0].removeprefix("RESULT "))
    assert out["devices"] == 4 and out["default"] == [0]
    assert out["same"] == {"1": True, "2": True, "4": True}  # bit for bit
    assert out["distinct"] == 7  # the runs differ, so the equalities compare something
    assert out["placed"] == [0, 1, 2, 3]  # chunk j on device j mod 4
    assert out["files"] == 4 and out["kept"]
    assert out["rerun"] == 1 and out["resumed"]  # only the lost chunk ran again
    assert out["design"] and out["starts_moved"]  # the same descents, bit for bit
    assert out["filtered"] and out["filtered_distinct"] == 6  # the filter comparison's draws


# jax.distributed first: before anything (a scenario's arrays) starts JAX's backend
PROCESS_SCRIPT = (
    textwrap.dedent(
        """
    import json, sys
    from pathlib import Path
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU collectives
    process, port, parts = int(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
    jax.distributed.initialize(f"localhost:{port}", num_processes=2, process_id=process)
    """
    )
    + TINY
    + textwrap.dedent(
        """
    ran = []

    def progress(starts):
        for start in starts:
            ran.append(start)
            yield start

    both = montecarlo.run_ensemble(TINY, runs=RUNS, seed=SEED, chunk_size=CHUNK, parts=parts,
                                   progress=progress)
    alone = montecarlo.run_ensemble(TINY, runs=RUNS, seed=SEED, chunk_size=CHUNK,
                                    devices=jax.local_devices())
    print("RESULT " + json.dumps({
        "processes": jax.process_count(),
        "devices": jax.device_count(),
        "ran": ran,
        "same": same(both, alone),
        "final": np.asarray(both.error_norms[:, -1]).tolist(),
        "distinct": len(np.unique(np.asarray(both.error_norms[:, -1]))),
    }))
    """
    )
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_give_the_single_process_ensemble(tmp_path):
    """Two CPU processes under `jax.distributed.initialize` (coordinator on localhost):
    each runs the chunks of its device and keeps them under the shared `parts`; both
    return the whole ensemble, equal bit for bit to one process's run of all chunks."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)  # one device per process
    port = str(_free_port())
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", PROCESS_SCRIPT, str(i), port, str(tmp_path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )  # fmt: skip
        for i in range(2)
    ]
    outs = []
    try:
        for proc in procs:
            stdout, stderr = proc.communicate(timeout=300)
            assert proc.returncode == 0, stderr[-3000:]
            lines = [line for line in stdout.splitlines() if line.startswith("RESULT ")]
            assert len(lines) == 1, stdout
            outs.append(json.loads(lines[0].removeprefix("RESULT ")))
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    assert [o["processes"] for o in outs] == [2, 2] and [o["devices"] for o in outs] == [2, 2]
    # by default (devices=None) on the CPU: the first device of each process, here both
    # chunk j on device j mod 2, i.e. on process j mod 2: each chunk run (and written) once
    assert outs[0]["ran"] == [0, 4] and outs[1]["ran"] == [2, 6]
    assert len(list(tmp_path.rglob("*.npz"))) == 4
    assert all(o["same"] for o in outs)  # bit for bit
    assert outs[0]["final"] == outs[1]["final"] and outs[0]["distinct"] == 7


# --- argument checks (fast) -------------------------------------------------------------

CHEAP = Scenario(Sensors([0.5]), mesh=Mesh(8), t_final=0.5, num_saves=3, noise=Noise())


@pytest.mark.parametrize("devices", [0, -1, 10**6, True, 1.5, "cpu", [], ["cpu:0"], "all"])
def test_bad_devices_are_refused_before_any_run(devices):
    with pytest.raises(ValueError, match=re.escape(f"devices={devices!r} is invalid: need")):
        check_devices(devices)
    with pytest.raises(ValueError, match=r"devices=.* is invalid"):
        run_ensemble(CHEAP, runs=2, devices=devices)
    planar = Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), noise=plane.PlaneNoise())
    with pytest.raises(ValueError, match=r"devices=.* is invalid"):
        plane.run_ensemble(planar, runs=2, devices=devices)


def test_a_design_refuses_bad_devices_before_compiling():
    with pytest.raises(ValueError, match=re.escape("devices='gpu' is invalid: need")):
        optimal_placement(CHEAP, devices="gpu")
    with pytest.raises(ValueError, match="devices is invalid for a plane scenario"):
        planar = Scenario(plane.Sensors(), mesh=plane.Grid(8, 8))
        optimal_placement(planar, devices=2)


def test_devices_default_to_every_device_on_the_cpu_one_per_process():
    # this process: one CPU device (the forced-device subprocess checks the rule with 4)
    assert check_devices(None) == jax.devices()[:1]
    assert check_devices(1) == jax.devices()[:1]
    assert check_devices(tuple(jax.devices())) == jax.devices()
    with pytest.raises(ValueError, match="distinct"):
        check_devices(jax.devices() * 2)
    # at least one chunk in flight per device, and the CPU's one per core
    assert default_workers(jax.devices()) >= max(len(jax.devices()), default_workers())


def test_cli_devices_beyond_the_machine_are_refused(cli, tmp_path):
    import inspect

    from jaxsense.cli import build_parser

    library = inspect.signature(run_ensemble).parameters["devices"].default
    assert build_parser().parse_args(["montecarlo"]).devices == library  # every device
    asked = str(len(jax.devices()) + 1)
    done = cli("montecarlo", "--runs", "2", "--devices", asked, "--out", str(tmp_path / "mc"))
    assert done.returncode == 2
    assert f"devices={asked} is invalid: need an integer in [1, {len(jax.devices())}]" in (
        done.stderr
    )
    assert not (tmp_path / "mc" / "montecarlo.json").exists()
