"""Recorded measurements: the data format of `jaxsense estimate` (read, checked, written).

One row per sample: the time, the sensor's label, its position (one coordinate on the line,
two in the plane) and its output, with a small header that names the domain, the sensor
shape and the output model (docs/guide/data.md is the specification):

    # jaxsense data 1
    # space: line
    # length: 1.0
    # shape: smoothed_box
    # half_width: 0.1
    # output_model: averaged
    # sensors: 0 1
    time,sensor,position,output
    0.0,0,0.475,0.0123
    ...

In an `.npz` file the columns are arrays of those names and the header is the JSON string
`header` (the same keys; `sensors` a list). NumPy only, no JAX: the command line checks a
file before it imports JAX, and a bad file gets one line naming the row and the problem
(`DataError`) before any compute.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np

from ._io import save_npz, write_text

FORMAT = "jaxsense data 1"
SPACES = ("line", "plane")
SHAPES = ("smoothed_box",)
OUTPUT_MODELS = ("averaged",)
REQUIRED = ("space", "length", "shape", "half_width", "output_model", "sensors")
# The sampling grid: every distinct time within this fraction of the step of `t0 + i step`.
GRID_TOLERANCE = 1e-6
# The grid of the smallest gap may hold times without samples, up to this factor.
MOST_EMPTY = 4


class DataError(ValueError):
    """A data file that cannot be used: one line naming the file, the row (or header key or
    column) and the problem. A `ValueError`, so the command line reports it as one line.

    Examples:
        >>> import jaxsense as js
        >>> try:
        ...     js.SensorData.from_rows(time=[0.0, float("nan")], sensor=[0, 0],
        ...                             position=[0.5, 0.5], output=[0.0, 0.0],
        ...                             length=1.0, half_width=0.1)
        ... except js.DataError as err:
        ...     print(err)
        rows: row 2: time nan is not finite
    """


def box_energy(half_width: float, flat_fraction: float) -> float:
    """`∫ c(xi; s)^2 dxi` of the smoothed box with its support inside the domain: the flat
    part and the two cubic ramps `1 - 3u^2 + 2u^3`, whose square integrates to `13/35`."""
    return 2.0 * half_width * (flat_fraction + (1.0 - flat_fraction) * 13.0 / 35.0)


def disc_energy(half_width: float, flat_fraction: float) -> float:
    """`∫ c(ξ; s)² dξ` of the plane's radial smoothed box with its disc inside the domain:
    `2π r² (f²/2 + (1 - f)(13 f + 3 (1 - f)) / 35)`, from `∫ p² = 13/35` and
    `∫ t p² = 3/35` of the ramp `p(t) = 1 - 3t² + 2t³`."""
    f = flat_fraction
    return 2.0 * math.pi * half_width**2 * (f**2 / 2 + (1 - f) * (13 * f + 3 * (1 - f)) / 35)


def check_sampled_gain(data: SensorData, gain: str, scale: float) -> None:
    """Refuse a sampling step too long for the sampled update of a fixed gain.

    `C*` and `kappa C*` update `xhat += step kappa M^-1 C^T (y - C xhat)` at each sample,
    whose error map `I - step kappa M^-1 C^T C` is a contraction when `step kappa
    lambda_max(C M^-1 C^T) < 2`; the eigenvalues lie in `(0, sum_k ||c_k||^2]`, so
    `step < 2 / (kappa m ∫c^2)` guarantees it (in the plane `C` is the block's `H_r`, whose
    `H_r M_r^-1 H_r^T` is bounded the same way, with the disc's `∫c^2`). The Kalman gain is
    stable at any step.
    """
    if gain == "kalman":
        return
    m = len(data.sensors)
    energy = box_energy if data.space == "line" else disc_energy
    limit = 2.0 / (scale * m * energy(data.half_width, data.flat_fraction))
    if not data.step < limit:
        raise DataError(
            f"{data.source}: sampling step {data.step:g} is too long for the {gain} gain "
            f"(kappa={scale:g}, {m} sensors): the sampled update xhat += step*kappa*C*(y - C "
            "xhat) is stable only for step*kappa*lambda_max(C M^-1 C*) < 2, guaranteed for "
            f"step < 2/(kappa m ∫c^2) = {limit:g}; sample faster, lower kappa or use the "
            "Kalman gain"
        )


def columns_of(space: str) -> tuple[str, ...]:
    """The columns of a data file in `space` (`"line"` or `"plane"`), in order."""
    position = ("position",) if space == "line" else ("position_1", "position_2")
    return ("time", "sensor", *position, "output")


@dataclasses.dataclass(frozen=True, eq=False)
class SensorData:
    """Recorded outputs of moving sensors on a uniform sampling grid, checked.

    Build it with `read_data` (a file), `SensorData.from_rows` (arrays) or
    `jaxsense.draw_data` (drawn from a scenario). The rows are also kept on the grid
    of the distinct times `t_i = t_0 + i step` (all sensors' samples at `t_i`): a sensor
    without a row at `t_i` is not `observed` there (its output does not enter the filter), and
    its position there is interpolated linearly between its own samples (held before its
    first and after its last one).

    Attributes:
        times: the distinct sample times, shape `(k,)`, uniform with step `step`.
        positions: the sensors' positions there, shape `(k, m)` (line) or `(k, m, 2)`.
        outputs: the outputs there, shape `(k, m)` (0 where not observed).
        observed: whether sensor `j` has a row at `t_i`, shape `(k, m)`, bool.
        sensors: the sensor labels, in the header's order (`m` of them).
        space: `"line"` or `"plane"`.
        length: the domain `[0, length]` (or its square in the plane).
        half_width: the sensors' half-width `dxi` (smoothed box).
        flat_fraction: the flat part of the smoothed box, a fraction of `dxi`.
        output_model: `"averaged"`: `y_k = ∫ c(xi; s_k) x dxi + v_k`.
        metadata: the header's other keys (units, seed, true parameters, ...), as strings
            or JSON values.
        source: where the data came from, for messages.

    Returns:
        (SensorData): the checked data, for `jaxsense.estimate`.

    Raises:
        DataError: (from `from_rows`) with the row and the problem.

    Examples:
        >>> import jaxsense as js
        >>> data = js.SensorData.from_rows(
        ...     time=[0.0, 0.0, 0.1, 0.1], sensor=["a", "b", "a", "b"],
        ...     position=[0.3, 0.7, 0.31, 0.7], output=[0.01, 0.02, 0.012, 0.019],
        ...     length=1.0, half_width=0.1)
        >>> data.sensors, data.times.tolist(), data.step
        (('a', 'b'), [0.0, 0.1], 0.1)
        >>> js.SensorData.from_rows(time=[0.0, 0.1], sensor=["a", "c"], position=[0.3, 0.3],
        ...                         output=[0.0, 0.0], length=1.0, half_width=0.1,
        ...                         sensors=["a"])
        Traceback (most recent call last):
        ...
        jaxsense.data.DataError: rows: row 2: sensor 'c' is unknown: the header's sensors are a
    """

    times: np.ndarray
    positions: np.ndarray
    outputs: np.ndarray
    observed: np.ndarray
    sensors: tuple[str, ...]
    space: str = "line"
    length: float = 1.0
    half_width: float = 0.1
    flat_fraction: float = 0.6
    output_model: str = "averaged"
    metadata: dict = dataclasses.field(default_factory=dict)
    source: str = "rows"

    @property
    def step(self) -> float:
        """The sampling step `t_{i+1} - t_i`."""
        return float((self.times[-1] - self.times[0]) / (len(self.times) - 1))

    @property
    def num_rows(self) -> int:
        """The number of samples (rows)."""
        return int(self.observed.sum())

    def header(self) -> dict:
        """The header's keys and values, as a file writes them."""
        return {
            "space": self.space, "length": self.length, "shape": "smoothed_box",
            "half_width": self.half_width, "flat_fraction": self.flat_fraction,
            "output_model": self.output_model, "sensors": list(self.sensors), **self.metadata,
        }  # fmt: skip

    def rows(self) -> dict[str, np.ndarray]:
        """The samples as columns, one entry per row, in time order then sensor order."""
        i, j = np.nonzero(self.observed)
        position = self.positions[i, j]
        columns = {"time": self.times[i], "sensor": np.asarray(self.sensors)[j]}
        if self.space == "line":
            columns["position"] = position
        else:
            columns["position_1"], columns["position_2"] = position[:, 0], position[:, 1]
        return columns | {"output": self.outputs[i, j]}

    @classmethod
    def from_rows(
        cls,
        *,
        time,
        sensor,
        position,
        output,
        length: float,
        half_width: float,
        sensors=None,
        space: str = "line",
        flat_fraction: float = 0.6,
        output_model: str = "averaged",
        metadata: dict | None = None,
        source: str = "rows",
    ) -> SensorData:
        """Checked data from one entry per row (see the class; `sensors`: the labels in
        order, `None`: those of the rows, sorted). `position` has shape `(rows,)` on the
        line and `(rows, 2)` in the plane."""
        header = {
            "space": space, "length": length, "shape": "smoothed_box",
            "half_width": half_width, "flat_fraction": flat_fraction,
            "output_model": output_model,
            "sensors": sorted({str(s) for s in sensor}) if sensors is None else list(sensors),
            **(metadata or {}),
        }  # fmt: skip
        position = np.asarray(position, dtype=float)
        columns = {"time": time, "sensor": sensor, "output": output}
        if space == "plane" and position.ndim == 2 and position.shape[1] == 2:
            columns |= {"position_1": position[:, 0], "position_2": position[:, 1]}
        else:
            columns["position"] = position
        return _checked(header, columns, source)


def read_data(path) -> SensorData:
    """Read and check a data file (`.csv` or `.npz`, the format of this module).

    Arguments:
        path (str | Path): the file.

    Returns:
        (SensorData): the checked data.

    Raises:
        DataError: one line naming the file, the row or column or header key, and the
            problem: a missing file or column, a bad header, a non-numeric or non-finite
            value, times out of order, a repeated sample, an unknown sensor, a position
            outside the domain, or times off one uniform sampling grid.

    Examples:
        >>> import tempfile, pathlib
        >>> import jaxsense as js
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "two.csv"
        >>> _ = path.write_text("# space: line\\n# length: 1\\n# shape: smoothed_box\\n"
        ...     "# half_width: 0.1\\n# output_model: averaged\\n# sensors: 0\\n"
        ...     "time,sensor,position,output\\n0.0,0,0.5,0.1\\n0.1,0,0.5,0.09\\n")
        >>> js.read_data(path).outputs.tolist()
        [[0.1], [0.09]]
        >>> _ = path.write_text(path.read_text() + "0.1,0,0.5,0.08\\n")
        >>> js.read_data(path)
        Traceback (most recent call last):
        ...
        jaxsense.data.DataError: ...two.csv: row 3: sensor '0' has a second sample at time 0.1...
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    if path.suffix == ".csv":
        header, columns = _read_csv(path)
    elif path.suffix == ".npz":
        header, columns = _read_npz(path)
    else:
        raise DataError(f"{path}: unknown suffix {path.suffix!r}: need .csv or .npz")
    return _checked(header, columns, str(path))


def write_data(path, data: SensorData, *, force: bool = False) -> None:
    """Write `data` to a `.csv` or `.npz` file of this format, atomically.

    Arguments:
        path (str | Path): the file (its suffix chooses the encoding).
        data: the `SensorData`.
        force: replace an existing file (default `False`: refuse).

    Returns:
        None.

    Raises:
        FileExistsError: if `path` exists and `force` is not set.
        DataError: if the suffix is not `.csv` or `.npz`.

    Examples:
        >>> import tempfile, pathlib
        >>> import jaxsense as js
        >>> data = js.SensorData.from_rows(time=[0.0, 0.1], sensor=[0, 0],
        ...     position=[0.5, 0.5], output=[0.1, 0.09], length=1.0, half_width=0.1)
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "copy.npz"
        >>> js.write_data(path, data)
        >>> js.read_data(path).outputs.tolist() == data.outputs.tolist()
        True
    """
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"refusing to overwrite {path}; pass force=True to replace")
    rows = data.rows()
    if path.suffix == ".csv":
        text = io.StringIO()
        text.write(f"# {FORMAT}\n")
        for key, value in data.header().items():
            if key == "sensors":
                value = " ".join(value)
            elif not isinstance(value, str):
                value = json.dumps(value)
            text.write(f"# {key}: {value}\n")
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(list(rows))
        for values in zip(*rows.values(), strict=True):
            writer.writerow([v if isinstance(v, str) else repr(float(v)) for v in values])
        write_text(path, text.getvalue())
    elif path.suffix == ".npz":
        save_npz(path, {**rows, "header": np.asarray(json.dumps(data.header()))})
    else:
        raise DataError(f"{path}: unknown suffix {path.suffix!r}: need .csv or .npz")


# --- reading ------------------------------------------------------------------------------


def _read_csv(path: Path) -> tuple[dict, dict]:
    header: dict = {}
    lines = path.read_text().splitlines()
    start = 0
    for start, line in enumerate(lines):  # noqa: B007 (the first data line is used below)
        if not line.startswith("#"):
            break
        text = line[1:].strip()
        if not text or text == FORMAT:
            continue
        key, sep, value = text.partition(":")
        if not sep:
            raise DataError(f"{path}: header line {start + 1}: {text!r} is not 'key: value'")
        header[key.strip()] = value.strip()
    else:
        start = len(lines)
    body = [line for line in lines[start:] if line.strip()]
    if not body:
        raise DataError(f"{path}: no column names: need a line {','.join(columns_of('line'))}")
    reader = list(csv.reader(body))
    names = [name.strip() for name in reader[0]]
    columns: dict = {name: [] for name in names}
    for row, fields in enumerate(reader[1:], start=1):
        if len(fields) != len(names):
            raise DataError(
                f"{path}: row {row}: {len(fields)} fields, need {len(names)} ({','.join(names)})"
            )
        for name, field in zip(names, fields, strict=True):
            columns[name].append(field.strip())
    return header, columns


def _read_npz(path: Path) -> tuple[dict, dict]:
    try:
        with np.load(path, allow_pickle=False) as file:
            arrays = {name: file[name] for name in file.files}
    except (OSError, ValueError) as err:
        raise DataError(f"{path}: not a readable .npz file ({err})") from None
    if "header" not in arrays:
        raise DataError(f"{path}: no 'header' array (the JSON header of the format)")
    try:
        header = json.loads(str(arrays.pop("header")))
    except json.JSONDecodeError as err:
        raise DataError(f"{path}: header: not JSON ({err.msg})") from None
    if not isinstance(header, dict):
        raise DataError(f"{path}: header: need a JSON object of keys and values")
    return header, arrays


# --- checking -----------------------------------------------------------------------------


def _number(source: str, key: str, value, *, positive: bool = True) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise DataError(f"{source}: header: {key}={value!r} is not a number") from None
    if not math.isfinite(number) or (positive and not number > 0):
        raise DataError(f"{source}: header: {key}={value!r} is invalid: need a finite value > 0")
    return number


def _header(header: dict, source: str) -> dict:
    missing = [key for key in REQUIRED if key not in header]
    if missing:
        raise DataError(
            f"{source}: header: missing {', '.join(map(repr, missing))} (the header needs "
            f"{', '.join(REQUIRED)})"
        )
    space, shape, model = (str(header[k]) for k in ("space", "shape", "output_model"))
    if space not in SPACES:
        raise DataError(f"{source}: header: space={space!r} is invalid: choose one of {SPACES}")
    if shape not in SHAPES:
        raise DataError(f"{source}: header: shape={shape!r} is invalid: choose one of {SHAPES}")
    if model not in OUTPUT_MODELS:
        raise DataError(
            f"{source}: header: output_model={model!r} is invalid: choose one of "
            f"{OUTPUT_MODELS} (one number per row: y_k = ∫ c(xi; s_k) x dxi + v_k; the paper's "
            "distributed output is a function of position, not a row)"
        )
    length = _number(source, "length", header["length"])
    half_width = _number(source, "half_width", header["half_width"])
    if not half_width < length / 2:
        raise DataError(
            f"{source}: header: half_width={half_width:g} is invalid: need < length / 2 = "
            f"{length / 2:g} (a support inside the domain)"
        )
    flat = _number(source, "flat_fraction", header.get("flat_fraction", 0.6))
    if not flat < 1:
        raise DataError(f"{source}: header: flat_fraction={flat:g} is invalid: need 0 < f < 1")
    sensors = header["sensors"]
    sensors = sensors.split() if isinstance(sensors, str) else [str(s) for s in sensors]
    if not sensors:
        raise DataError(f"{source}: header: sensors is empty: list the sensors' labels")
    repeated = sorted({s for s in sensors if sensors.count(s) > 1})
    if repeated:
        raise DataError(f"{source}: header: sensors lists {repeated[0]!r} twice")
    metadata = {k: v for k, v in header.items() if k not in (*REQUIRED, "flat_fraction")}
    return dict(space=space, length=length, half_width=half_width, flat_fraction=flat,
                output_model=model, sensors=tuple(sensors), metadata=metadata)  # fmt: skip


def _floats(source: str, name: str, values) -> np.ndarray:
    values = np.asarray(values)
    if values.dtype.kind in "fiub":
        numbers = values.astype(float)
    else:
        numbers = np.empty(values.shape)
        for row, value in enumerate(values, start=1):
            try:
                numbers[row - 1] = float(value)
            except (TypeError, ValueError):
                text = str(value)
                raise DataError(f"{source}: row {row}: {name} {text!r} is not a number") from None
    bad = np.flatnonzero(~np.isfinite(numbers))
    if bad.size:
        row = bad[0] + 1
        raise DataError(f"{source}: row {row}: {name} {float(numbers[row - 1])!r} is not finite")
    return numbers


def _checked(header: dict, columns: dict, source: str) -> SensorData:
    h = _header(header, source)
    names = columns_of(h["space"])
    missing = [name for name in names if name not in columns]
    if missing:
        raise DataError(
            f"{source}: missing column {missing[0]!r} (the {h['space']}'s columns are "
            f"{', '.join(names)})"
        )
    extra = [name for name in columns if name not in names]
    if extra:
        raise DataError(
            f"{source}: unknown column {extra[0]!r} (the {h['space']}'s columns are "
            f"{', '.join(names)})"
        )
    sizes = {name: np.shape(columns[name]) for name in names}
    if any(len(size) != 1 for size in sizes.values()) or len({*sizes.values()}) != 1:
        raise DataError(f"{source}: the columns need one entry per row each: shapes {sizes}")
    n_rows = sizes["time"][0]
    if n_rows == 0:
        raise DataError(f"{source}: no rows")
    time = _floats(source, "time", columns["time"])
    coordinates = [_floats(source, name, columns[name]) for name in names[2:-1]]
    output = _floats(source, "output", columns["output"])
    label = [str(s) for s in np.asarray(columns["sensor"]).tolist()]
    index = {s: j for j, s in enumerate(h["sensors"])}
    sensors_text = ", ".join(h["sensors"])

    low, high = h["half_width"], h["length"] - h["half_width"]
    for row in range(n_rows):
        where = f"{source}: row {row + 1}"
        if label[row] not in index:
            raise DataError(
                f"{where}: sensor {label[row]!r} is unknown: the header's sensors are "
                f"{sensors_text}"
            )
        if row and time[row] < time[row - 1]:
            raise DataError(
                f"{where}: time {time[row]:g} is before row {row}'s {time[row - 1]:g}: the "
                "rows must be in time order"
            )
        for name, values in zip(names[2:-1], coordinates, strict=True):
            s = values[row]
            if not 0.0 <= s <= h["length"]:
                raise DataError(f"{where}: {name} {s:g} is outside the domain [0, {h['length']:g}]")
            if not low <= s <= high:
                raise DataError(
                    f"{where}: {name} {s:g} puts sensor {label[row]!r}'s support "
                    f"[{s - low:g}, {s + low:g}] outside the domain [0, {h['length']:g}]: "
                    f"need {low:g} <= {name} <= {high:g}"
                )

    # The grid of distinct times (in order, so `np.unique` keeps the rows' order of times).
    times, slot = np.unique(time, return_inverse=True)
    if times.size < 2:
        raise DataError(f"{source}: one sample time ({times[0]:g}): need at least two")
    first = {}
    for row in range(n_rows):
        key = (slot[row], label[row])
        if key in first:
            raise DataError(
                f"{source}: row {row + 1}: sensor {label[row]!r} has a second sample at time "
                f"{time[row]:g} (row {first[key] + 1}): one row per sensor and time"
            )
        first[key] = row
    # The sampling step is the smallest gap; a time that no sensor sampled is a grid time
    # without outputs (the filter predicts through it).
    gaps = np.diff(times)
    step = float(gaps.min())
    grid_index = np.rint((times - times[0]) / step).astype(np.int64)
    grid_times = times[0] + step * grid_index
    off = np.flatnonzero(np.abs(times - grid_times) > GRID_TOLERANCE * step)
    if off.size:
        i = off[0]
        row = int(np.flatnonzero(slot == i)[0]) + 1
        raise DataError(
            f"{source}: row {row}: time {times[i]:g} is off the uniform sampling grid "
            f"t0 + i*{step:g} (t0 = {times[0]:g}, the step the smallest gap between times; "
            f"nearest {grid_times[i]:g}): the sampled model has one step"
        )
    size = int(grid_index[-1]) + 1
    if size > MOST_EMPTY * times.size:
        i = int(np.argmin(gaps)) + 1
        row = int(np.flatnonzero(slot == i)[0]) + 1
        raise DataError(
            f"{source}: row {row}: the sampling step {step:g} (the gap to the time before) "
            f"would make a grid of {size} times for {times.size} sampled ones: the sampled "
            f"model steps at the smallest gap, and at most {MOST_EMPTY}x as many grid times "
            "as sampled times are allowed"
        )
    grid = times[0] + step * np.arange(size)
    slot = grid_index[slot]
    times = grid
    m = len(h["sensors"])
    observed = np.zeros((times.size, m), bool)
    outputs = np.zeros((times.size, m))
    positions = np.full((times.size, m, len(coordinates)), np.nan)
    j = np.array([index[s] for s in label])
    observed[slot, j] = True
    outputs[slot, j] = output
    positions[slot, j] = np.stack(coordinates, axis=-1)
    silent = [s for k, s in enumerate(h["sensors"]) if not observed[:, k].any()]
    if silent:
        raise DataError(f"{source}: sensor {silent[0]!r} of the header has no rows")
    for k in range(m):  # a skipped sample's position: linear between the sensor's own
        seen = observed[:, k]
        for d in range(positions.shape[-1]):
            positions[:, k, d] = np.interp(times, times[seen], positions[seen, k, d])
    if h["space"] == "line":
        positions = positions[..., 0]
    return SensorData(
        times=times, positions=positions, outputs=outputs, observed=observed,
        sensors=h["sensors"], space=h["space"], length=h["length"],
        half_width=h["half_width"], flat_fraction=h["flat_fraction"],
        output_model=h["output_model"], metadata=h["metadata"], source=source,
    )  # fmt: skip
