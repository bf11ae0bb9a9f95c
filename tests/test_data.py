"""The data format of recorded measurements (`jaxsense.data`) and the refusals of
`jaxsense estimate --data FILE`: every bad file gets one line naming the row (or column, or
header key) and the problem, before any compute, and nothing is written.

All fast: the checks are NumPy, and the command line answers before it runs a filter.
"""

import json
from pathlib import Path

import numpy as np
import pytest

import jaxsense as js
from jaxsense.cli import main
from jaxsense.data import DataError, SensorData

ROOT = Path(__file__).resolve().parents[1]

HEADER = [
    "# jaxsense data 1",
    "# space: line",
    "# length: 1.0",
    "# shape: smoothed_box",
    "# half_width: 0.1",
    "# output_model: averaged",
    "# sensors: a b",
]
COLUMNS = "time,sensor,position,output"
ROWS = [
    "0.0,a,0.3,0.010",
    "0.0,b,0.7,0.020",
    "0.1,a,0.31,0.011",
    "0.1,b,0.69,0.021",
    "0.2,a,0.32,0.012",
    "0.2,b,0.68,0.022",
]


def csv_text(header=HEADER, columns=COLUMNS, rows=ROWS) -> str:
    return "\n".join([*header, columns, *rows]) + "\n"


def replaced(rows, index, row):
    rows = list(rows)
    rows[index] = row
    return rows


def header_without(key):
    return [line for line in HEADER if not line.startswith(f"# {key}:")]


def header_with(key, value):
    return [*header_without(key), f"# {key}: {value}"]


# (name, file text, the pattern its one line must match): each names the row, column or
# header key, and the problem.
BAD_CSV = [
    ("nan output", csv_text(rows=replaced(ROWS, 2, "0.1,a,0.31,nan")),
     r"row 3: output nan is not finite"),
    ("inf position", csv_text(rows=replaced(ROWS, 1, "0.0,b,inf,0.02")),
     r"row 2: position inf is not finite"),
    ("text time", csv_text(rows=replaced(ROWS, 4, "soon,a,0.32,0.012")),
     r"row 5: time 'soon' is not a number"),
    ("times decrease", csv_text(rows=[*ROWS[:2], ROWS[4], ROWS[3], ROWS[2], ROWS[5]]),
     r"row 4: time 0\.1 is before row 3's 0\.2: the rows must be in time order"),
    ("a sample twice", csv_text(rows=replaced(ROWS, 3, "0.1,a,0.3,0.02")),
     r"row 4: sensor 'a' has a second sample at time 0\.1 \(row 3\)"),
    ("outside the domain", csv_text(rows=replaced(ROWS, 5, "0.2,b,1.2,0.022")),
     r"row 6: position 1\.2 is outside the domain \[0, 1\]"),
    ("support outside", csv_text(rows=replaced(ROWS, 0, "0.0,a,0.05,0.01")),
     r"row 1: position 0\.05 puts sensor 'a''s support \[-0\.05, 0\.15\] outside the "
     r"domain \[0, 1\]: need 0\.1 <= position <= 0\.9"),
    ("unknown sensor", csv_text(rows=replaced(ROWS, 3, "0.1,c,0.69,0.021")),
     r"row 4: sensor 'c' is unknown: the header's sensors are a, b"),
    ("off the grid", csv_text(rows=[*ROWS[:4], "0.25,a,0.32,0.012", "0.25,b,0.68,0.022"]),
     r"row 5: time 0\.25 is off the uniform sampling grid t0 \+ i\*0\.1"),
    ("a step the model cannot represent", csv_text(rows=[*ROWS[:2], "0.001,a,0.3,0.01",
                                                         "1.0,a,0.3,0.01"]),
     r"row 3: the sampling step 0\.001 .* would make a grid of 1001 times for 3 sampled"),
    ("missing column", csv_text(columns="time,sensor,position",
                                rows=[r.rsplit(",", 1)[0] for r in ROWS]),
     r"missing column 'output' \(the line's columns are time, sensor, position, output\)"),
    ("unknown column", csv_text(columns=COLUMNS + ",speed", rows=[r + ",0" for r in ROWS]),
     r"unknown column 'speed'"),
    ("short row", csv_text(rows=replaced(ROWS, 1, "0.0,b,0.7")),
     r"row 2: 3 fields, need 4"),
    ("header without half_width", csv_text(header=header_without("half_width")),
     r"header: missing 'half_width'"),
    ("distributed outputs", csv_text(header=header_with("output_model", "distributed")),
     r"header: output_model='distributed' is invalid: choose one of \('averaged',\)"),
    ("too wide", csv_text(header=header_with("half_width", "0.6")),
     r"header: half_width=0.6 is invalid: need < length / 2 = 0\.5"),
    ("silent sensor", csv_text(header=header_with("sensors", "a b z")),
     r"sensor 'z' of the header has no rows"),
    ("one time", csv_text(rows=ROWS[:2]), r"one sample time \(0\): need at least two"),
    ("no rows", csv_text(rows=[]), r"no rows"),
    ("unknown shape", csv_text(header=header_with("shape", "gaussian")),
     r"header: shape='gaussian' is invalid"),
]  # fmt: skip


def run_estimate(path: Path, out: Path, capsys, *extra) -> tuple[int, str]:
    code = main(["estimate", "--data", str(path), "--out", str(out), "--no-progress", *extra])
    return code, capsys.readouterr().err


def assert_refused(code, err, pattern, out):
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("jaxsense estimate: error: "), err
    assert __import__("re").search(pattern, err), err
    assert not out.exists()  # nothing written


@pytest.mark.parametrize("name, text, pattern", BAD_CSV, ids=[case[0] for case in BAD_CSV])
def test_a_bad_csv_file_is_refused_with_its_row_and_problem(tmp_path, capsys, name, text, pattern):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    out = tmp_path / "out"
    code, err = run_estimate(path, out, capsys)
    assert_refused(code, err, pattern, out)
    assert str(path) in err  # the file is named


def _npz(path, **arrays):
    np.savez(path, **arrays)
    return path


GOOD = {
    "time": np.array([0.0, 0.0, 0.1, 0.1]),
    "sensor": np.array(["a", "b", "a", "b"]),
    "position": np.array([0.3, 0.7, 0.3, 0.7]),
    "output": np.array([0.1, 0.2, 0.1, 0.2]),
}
HEADER_JSON = json.dumps({
    "space": "line", "length": 1.0, "shape": "smoothed_box", "half_width": 0.1,
    "output_model": "averaged", "sensors": ["a", "b"],
})  # fmt: skip
BAD_NPZ = [
    ("no header", {**GOOD}, r"no 'header' array"),
    ("header not JSON", {**GOOD, "header": np.asarray("space: line")}, r"header: not JSON"),
    ("nan output", {**GOOD, "output": np.array([0.1, np.nan, 0.1, 0.2]),
                    "header": np.asarray(HEADER_JSON)}, r"row 2: output nan is not finite"),
    ("2-D position on the line", {**GOOD, "position": np.ones((4, 2)),
                                  "header": np.asarray(HEADER_JSON)},
     r"the columns need one entry per row each"),
]  # fmt: skip


@pytest.mark.parametrize("name, arrays, pattern", BAD_NPZ, ids=[case[0] for case in BAD_NPZ])
def test_a_bad_npz_file_is_refused_with_its_problem(tmp_path, capsys, name, arrays, pattern):
    path = _npz(tmp_path / "bad.npz", **arrays)
    out = tmp_path / "out"
    code, err = run_estimate(path, out, capsys)
    assert_refused(code, err, pattern, out)


def test_a_missing_file_and_an_unknown_suffix_are_refused(tmp_path, capsys):
    out = tmp_path / "out"
    assert_refused(*run_estimate(tmp_path / "none.csv", out, capsys), r"none\.csv: no such file",
                   out)  # fmt: skip
    text = tmp_path / "data.txt"
    text.write_text(csv_text())
    assert_refused(*run_estimate(text, out, capsys), r"unknown suffix '\.txt'", out)


def test_a_sampling_step_too_long_for_the_fixed_gain_is_refused_before_the_filter(tmp_path, capsys):
    # kappa C* updates xhat += step kappa C*(y - C xhat): at step 0.1 and kappa 1000 the
    # update is not guaranteed stable (2 / (kappa m ∫c^2) ~ 6.7e-3); the Kalman gain is.
    path = tmp_path / "data.csv"
    path.write_text(csv_text())
    out = tmp_path / "out"
    code, err = run_estimate(path, out, capsys, "--gain", "scaled", "--gain-scale", "1000")
    pattern = (
        r"sampling step 0\.1 is too long for the scaled gain \(kappa=1000, 2 sensors\).*"
        r"step < 2/\(kappa m ∫c\^2\) = 0\.00[0-9]+"
    )
    assert_refused(code, err, pattern, out)


def test_the_box_energy_is_the_smoothed_boxs_integral_of_c_squared():
    shape = js.SmoothedBox(0.1, 0.6)
    xi = np.linspace(0.3, 0.7, 40001)
    c = np.asarray(shape(xi, 0.5))
    assert js.data.box_energy(0.1, 0.6) == pytest.approx(np.trapezoid(c**2, xi), rel=1e-8)


def test_a_file_reads_onto_its_sampling_grid_and_a_skipped_sample_is_interpolated(tmp_path):
    # Sensor b skips t = 0.1: it is not observed there, its position is the mean of its
    # neighbours', and its output there is 0 (it does not enter the filter).
    path = tmp_path / "data.csv"
    path.write_text(csv_text(rows=[r for i, r in enumerate(ROWS) if i != 3]))
    data = js.read_data(path)
    assert data.sensors == ("a", "b") and data.num_rows == 5
    np.testing.assert_allclose(data.times, [0.0, 0.1, 0.2], rtol=0, atol=1e-15)
    assert data.step == pytest.approx(0.1, rel=1e-12)
    assert data.observed.tolist() == [[True, True], [True, False], [True, True]]
    np.testing.assert_allclose(data.positions[:, 1], [0.7, 0.69, 0.68], rtol=1e-12)
    assert data.outputs[1, 1] == 0.0
    # A time no sensor sampled is a grid time without outputs.
    later = ["0.3,a,0.33,0.013", "0.3,b,0.67,0.023"]
    path.write_text(csv_text(rows=[*(r for i, r in enumerate(ROWS) if i not in (2, 3)), *later]))
    gap = js.read_data(path)
    assert gap.times.size == 4 and not gap.observed[1].any() and gap.observed[2:].all()


def test_csv_and_npz_round_trips_keep_every_value_and_the_header(tmp_path):
    path = tmp_path / "data.csv"
    path.write_text(csv_text(header=[*HEADER, "# seed: 3", "# units: seconds, metres"]))
    data = js.read_data(path)
    for suffix in (".csv", ".npz"):
        copy = tmp_path / f"copy{suffix}"
        js.write_data(copy, data)
        again = js.read_data(copy)
        for name in ("times", "positions", "outputs", "observed"):
            np.testing.assert_array_equal(getattr(again, name), getattr(data, name))
        assert again.sensors == data.sensors and again.half_width == data.half_width
        assert again.metadata["units"] == "seconds, metres"
        with pytest.raises(FileExistsError, match="pass force=True"):
            js.write_data(copy, data)
    js.write_data(copy, data, force=True)


def test_a_plane_file_reads_with_two_coordinates_and_its_gain_step_is_checked(tmp_path, capsys):
    header = [line.replace("line", "plane") for line in HEADER]
    rows = ["0.0,a,0.3,0.4,0.1", "0.0,b,0.7,0.6,0.2", "0.1,a,0.31,0.4,0.1", "0.1,b,0.7,0.6,0.2"]
    path = tmp_path / "plane.csv"
    path.write_text(csv_text(header, "time,sensor,position_1,position_2,output", rows))
    data = js.read_data(path)
    assert data.positions.shape == (2, 2, 2) and data.positions[1, 0].tolist() == [0.31, 0.4]
    path.write_text(csv_text(header, "time,sensor,position_1,position_2,output",
                             [*rows[:3], "0.1,b,0.7,0.95,0.2"]))  # fmt: skip
    with pytest.raises(DataError, match=r"row 4: position_2 0\.95 puts sensor 'b''s support"):
        js.read_data(path)
    path.write_text(csv_text(header, "time,sensor,position_1,position_2,output", rows))
    out = tmp_path / "out"
    # kappa C* in the plane: the disc's ∫c² bounds the step (2 / (1000 * 2 * 0.01777) = 0.0563)
    assert_refused(
        *run_estimate(path, out, capsys, "--gain", "scaled", "--gain-scale", "1000"),
        r"sampling step 0\.1 is too long for the scaled gain .* = 0\.0562669",
        out,
    )


def test_from_rows_checks_like_a_file():
    with pytest.raises(DataError, match=r"rows: row 2: time 0 is before row 1's 0\.1"):
        SensorData.from_rows(time=[0.1, 0.0], sensor=[0, 0], position=[0.5, 0.5],
                             output=[0.0, 0.0], length=1.0, half_width=0.1)  # fmt: skip


def test_the_committed_example_files_are_valid_data():
    drawn = js.read_data(ROOT / "examples" / "data" / "line_example.csv")
    assert drawn.sensors == ("0", "1") and drawn.num_rows == 202
    assert drawn.metadata["seed"] == "0" and drawn.metadata["true_diffusion"] == "0.005"
    plain = js.read_data(ROOT / "examples" / "data" / "numpy_example.csv")
    assert plain.sensors == ("probe",) and plain.num_rows == 40 and not plain.observed.all()
