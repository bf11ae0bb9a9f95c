"""`jaxsense sweep` end to end: the files, the JSON members, overwrite refusal, bad input."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from jaxsense import paper, simulate
from jaxsense.cli import SWEEP_FILES

MAX_SENSORS = 3
GAMMAS = [0.5, 1.0]
PERIODS = [0.25, 0.5]
ARGS = [
    "sweep",
    "--max-sensors",
    str(MAX_SENSORS),
    "--t-final",
    "1",
    "--saves",
    "11",
    "--elements",
    "20",
    "--gammas",
    *map(str, GAMMAS),
    "--switch-periods",
    *map(str, PERIODS),
]
SUMMARY_KEYS = {"final_error_l2", "integrated_squared_error", "result", "num_steps"}
# A batch member against a single run with one slot fewer or more (test_sweep.py's
# module docstring): the step sequence may differ by a step, so the solver's rtol.
RESTEPPED = 1e-10


def run_cli(*args):
    """`python -m jaxsense` in a subprocess, as a user would run it."""
    return subprocess.run(
        [sys.executable, "-m", "jaxsense", *args], capture_output=True, text=True, timeout=600
    )


# every test that reads the sweep's output waits for it: 25-30 s, once per module
needs_sweep = pytest.mark.slow


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "out"
    done = run_cli(*ARGS, "--out", str(out))
    assert done.returncode == 0, done.stderr
    return out, done


@needs_sweep
def test_sweep_writes_the_four_files(swept):
    out, done = swept
    assert sorted(p.name for p in out.iterdir()) == sorted(SWEEP_FILES)
    for name in SWEEP_FILES:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "swept 15 members (fixed: 3, case1: 6, case2: 6) in one compiled call" in done.stdout
    assert done.stderr == ""  # no member failed


@needs_sweep
def test_sweep_json_members(swept):
    out, _ = swept
    payload = json.loads((out / "sweep.json").read_text())
    assert payload["compiled_calls"] == 1
    config = payload["config"]
    assert config["policies"] == ["fixed", "case1", "case2"]
    assert config["max_sensors"] == MAX_SENSORS
    assert config["gammas"] == GAMMAS and config["switch_periods"] == PERIODS
    assert config["elements"] == 20 and config["t_final"] == 1.0 and config["saves"] == 11
    members = payload["members"]
    assert {p: len(m) for p, m in members.items()} == {"fixed": 3, "case1": 6, "case2": 6}
    assert all(set(m) == {"sensors"} | SUMMARY_KEYS for m in members["fixed"])
    assert all(set(m) == {"sensors", "switch_period"} | SUMMARY_KEYS for m in members["case1"])
    assert all(set(m) == {"sensors", "gamma"} | SUMMARY_KEYS for m in members["case2"])
    assert [m["sensors"] for m in members["fixed"]] == [1, 2, 3]
    # sensors slowest, the gain fastest
    assert [m["sensors"] for m in members["case2"]] == [1, 1, 2, 2, 3, 3]
    assert [m["gamma"] for m in members["case2"]] == GAMMAS * 3
    assert [m["switch_period"] for m in members["case1"]] == PERIODS * 3
    for policy_members in members.values():
        for m in policy_members:
            assert m["result"] == 0 and m["num_steps"] > 0
            assert 0 < m["final_error_l2"] and 0 < m["integrated_squared_error"]
    # the sensor-count table takes the gain nearest the default (gamma 1, period 0.5)
    table = payload["sensor_count_table"]
    assert table["fixed"]["sensors"] == [1, 2, 3]
    case2 = [m["integrated_squared_error"] for m in members["case2"] if m["gamma"] == 1.0]
    assert table["case2"]["integrated_squared_error"] == case2
    case1 = [m["integrated_squared_error"] for m in members["case1"] if m["switch_period"] == 0.5]
    assert table["case1"]["integrated_squared_error"] == case1


@needs_sweep
def test_sweep_npz_matches_json(swept):
    out, _ = swept
    members = json.loads((out / "sweep.json").read_text())["members"]
    with np.load(out / "sweep.npz") as arrays:
        for policy, rows in members.items():
            size = len(rows)
            assert arrays[f"{policy}/error_l2"].shape == (size, 11)
            assert arrays[f"{policy}/sensor_positions"].shape == (size, 11, MAX_SENSORS)
            np.testing.assert_array_equal(arrays[f"{policy}/times"], np.linspace(0, 1, 11))
            np.testing.assert_array_equal(
                arrays[f"{policy}/integrated_squared_error"],
                [m["integrated_squared_error"] for m in rows],
            )
            np.testing.assert_array_equal(
                arrays[f"{policy}/final_error_l2"], arrays[f"{policy}/error_l2"][:, -1]
            )
            np.testing.assert_array_equal(
                arrays[f"{policy}/coord_sensors"], [m["sensors"] for m in rows]
            )
        np.testing.assert_array_equal(arrays["case2/coord_gamma"], GAMMAS * 3)


@needs_sweep
def test_sweep_member_equals_simulate(swept):
    """The CLI's one-sensor fixed member is the library's run with the same options."""
    out, _ = swept
    member = json.loads((out / "sweep.json").read_text())["members"]["fixed"][0]
    config = dataclasses.replace(paper.StudyConfig(), elements=20, t_final=1.0, saves=11)
    single = simulate(paper.make_scenario([0.5], "fixed", config))
    np.testing.assert_allclose(
        member["integrated_squared_error"], single.integrated_squared_error, rtol=RESTEPPED
    )
    np.testing.assert_allclose(member["final_error_l2"], single.error_norms[-1], rtol=RESTEPPED)


@needs_sweep
def test_sweep_refuses_to_overwrite(swept):
    out, _ = swept
    before = {name: (out / name).read_bytes() for name in SWEEP_FILES}
    done = run_cli(*ARGS, "--out", str(out))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("jaxsense sweep: error: refusing to overwrite ")
    assert lines[0].endswith("pass --force to replace")
    assert done.stdout == ""
    assert {name: (out / name).read_bytes() for name in SWEEP_FILES} == before


def test_sweep_rejects_unknown_policy(tmp_path):
    done = run_cli("sweep", "--policy", "nope", "--out", str(tmp_path / "x"))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "argument --policy: invalid choice: 'nope'" in lines[0]
    assert not (tmp_path / "x").exists()
