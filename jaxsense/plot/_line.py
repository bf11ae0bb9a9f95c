"""The line's figures: the array-level `plot_*` functions and the figures of the studies.

Each `plot_*` function draws on `ax` (a new figure when `ax is None`) and returns the
artists it drew. The array-level ones (`plot_field`, `plot_curves`, `plot_tracks`,
`plot_space_time`, `plot_band`, `plot_grouped_bars`, `plot_against_speed`) take plain
arrays keyed by policy name (a policy name gets its style and label, any other name is
its own label), for users' own results; `plot_error_norms` and `plot_sensor_paths` read
`run_study`'s results. Each `figure_*` function builds one whole figure of the
reproduction or the comparison from their results and returns the `Figure`.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm

from ..report import paired_difference
from ..studies.paper import POLICY_LABELS, SENSOR_LAYOUTS, profiles

STYLES = {
    "fixed": {"color": "k", "linestyle": "-"},
    "case1": {"color": "tab:blue", "linestyle": "--"},
    "case1-window": {"color": "tab:cyan", "linestyle": "--"},
    "case2": {"color": "tab:red", "linestyle": ":"},
    "case2-reversed": {"color": "tab:gray", "linestyle": "-."},
    "case2-reversed-tuned": {"color": "tab:olive", "linestyle": "-."},
    "fixed-optimal": {"color": "tab:green", "linestyle": "-"},
    "open-loop": {"color": "tab:purple", "linestyle": "-"},
    "open-loop-placed": {"color": "tab:brown", "linestyle": "-."},
    "rhc": {"color": "tab:orange", "linestyle": "--"},
}


# Two-sided 95 % normal quantile: the confidence bands of Monte Carlo means.
Z95 = 1.959963984540054
# Said once on every figure: the model has no physical units (the paper's section 4 values).
NONDIMENSIONAL = "nondimensional units"


def _axes(ax):
    if ax is None:
        _, ax = plt.subplots()
    return ax


def _legend_below(fig, axes, ncol: int = 3) -> None:
    """One legend for the whole figure, under its axes, so that it covers no data; then
    lay the figure out around it."""
    entries: dict = {}
    for ax in np.ravel(axes):
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if not label.startswith("_"):
                entries.setdefault(label, handle)
    ncol = max(1, min(ncol, len(entries)))
    rows = -(-len(entries) // ncol)
    fig.legend(
        list(entries.values()),
        list(entries),
        loc="lower center",
        ncol=ncol,
        frameon=False,
        fontsize="small",
    )
    fig.tight_layout(rect=(0.0, (0.1 + 0.24 * rows) / fig.get_figheight(), 1.0, 1.0))


def plot_field(points, values, ax=None, **kwargs):
    """A field `f(xi)` on `[0, l]`.

    Arguments:
        points (ArrayLike): the positions `xi`, shape `(p,)`, in units of length.
        values (ArrayLike): `f` at `points`, shape `(p,)`.
        ax (matplotlib.axes.Axes | None): the `matplotlib` axes to draw on; `None` (default): a new
            figure's.
        **kwargs (Any): passed to `ax.plot` (colour, line style, label, ...).

    Returns:
        (matplotlib.lines.Line2D): the `Line2D` drawn.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> points = np.linspace(0.0, 1.0, 51)
        >>> line = plot.plot_field(points, js.paper_initial_condition(points), color="k")
        >>> line.get_xdata().shape, line.get_color()
        ((51,), 'k')
        >>> plt.close(line.figure)
    """
    ax = _axes(ax)
    (line,) = ax.plot(points, values, **kwargs)
    ax.set_xlabel(r"$\xi$")
    return line


def _style(name: str) -> dict:
    # A policy's style and label; any other name gets matplotlib's next colour.
    return {"label": POLICY_LABELS.get(name, name), **STYLES.get(name, {})}


def plot_curves(times, values: dict, ax=None, *, log: bool = False, legend: bool = True):
    """One curve `values[name]` against `times` per name (a policy name gets its style and
    label); `log`: semilog axes. Arrays in, the lines out.

    Arguments:
        times (ArrayLike): the times, shape `(k,)`, in units of time.
        values: `{name: curve}`, each curve of shape `(k,)`.
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.
        log: a logarithmic `y` axis (default `False`).
        legend: draw a legend (default `True`).

    Returns:
        (list[matplotlib.lines.Line2D]): the `Line2D`s, one per name, in the order of `values`.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> times = np.linspace(0.0, 1.0, 5)
        >>> lines = plot.plot_curves(times, {"fixed": np.exp(-times), "my law": np.exp(-2 * times)},
        ...                          log=True)
        >>> [line.get_label() for line in lines], lines[0].axes.get_yscale()
        (['fixed', 'my law'], 'log')
        >>> plt.close(lines[0].figure)
    """
    ax = _axes(ax)
    lines = [ax.plot(times, np.asarray(v), **_style(name))[0] for name, v in values.items()]
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t")
    if legend:
        ax.legend()
    return lines


def plot_tracks(times, positions: dict, ax=None, *, legend: bool = True):
    """Sensor tracks: `positions[name]` is `[k, m]` (one column per sensor) at `times`
    (a policy name gets its style and label). Case 1 (a name starting with "case1") is
    drawn as steps: its sensors jump, and a saved position is the one after the jump.

    Arguments:
        times (ArrayLike): the save times, shape `(k,)`, in units of time.
        positions: `{name: tracks}`, each of shape `(k, m)` (or `(k,)` for one sensor), in
            units of length.
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.
        legend: draw a legend (default `True`).

    Returns:
        (list[matplotlib.lines.Line2D]): the `Line2D`s, one per sensor of each name, in order.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> times = np.linspace(0.0, 1.0, 5)
        >>> two = np.stack([0.4 + 0.1 * times, 0.6 - 0.1 * times], axis=1)  # [k, m]
        >>> lines = plot.plot_tracks(times, {"case1": two, "case2": two[:, :1]})
        >>> len(lines), lines[0].get_drawstyle(), lines[0].get_label()
        (3, 'steps-post', 'Case 1 (3.5)')
        >>> plt.close(lines[0].figure)
    """
    ax = _axes(ax)
    lines = []
    for name, paths in positions.items():
        paths = np.asarray(paths).reshape(len(times), -1)
        style = _style(name)
        drawstyle = "steps-post" if name.startswith("case1") else "default"
        for k in range(paths.shape[1]):
            label = style["label"] if k == 0 else None
            (line,) = ax.plot(times, paths[:, k], drawstyle=drawstyle, **{**style, "label": label})
            lines.append(line)
    ax.set_xlabel("t")
    ax.set_ylabel(r"sensor position $\xi^s(t)$")
    if legend:
        ax.legend()
    return lines


def plot_space_time(points, times, field, ax=None, *, norm=None, tracks=None, jumps=False):
    """`|field|` (`[k, points]` at `times`) as an image, `xi` across and `t` up, with the
    sensor tracks `tracks` (`[k, m]`) drawn over it in white (`jumps`: as steps, for
    Case 1). Returns the image (for a colour bar).

    Arguments:
        points (ArrayLike): the positions `xi`, shape `(p,)`, in units of length.
        times (ArrayLike): the times, shape `(k,)`, in units of time.
        field (ArrayLike): the field's values, shape `(k, p)`; `|field|` is drawn.
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.
        norm (matplotlib.colors.Normalize | None): a `matplotlib.colors.Normalize` (e.g. `LogNorm`)
            for the colours; `None` (default): linear over the data.
        tracks (ArrayLike | None): sensor tracks, shape `(k, m)`, in units of length; `None`
            (default): none.
        jumps (bool): draw the tracks as steps (Case 1), default `False`.

    Returns:
        (matplotlib.collections.QuadMesh): the `QuadMesh` image (for `fig.colorbar`).

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> times, points = np.linspace(0.0, 1.0, 4), np.linspace(0.0, 1.0, 6)
        >>> field = -np.outer(times + 1, points)  # [k, points]: the image shows |field|
        >>> image = plot.plot_space_time(points, times, field, tracks=np.full((4, 1), 0.5))
        >>> float(np.min(image.get_array())), len(image.axes.lines)
        (0.0, 1)
        >>> plt.close(image.figure)
    """
    ax = _axes(ax)
    image = ax.pcolormesh(
        points, times, np.abs(np.asarray(field)), cmap="viridis", norm=norm, shading="auto"
    )
    if tracks is not None:
        paths = np.asarray(tracks).reshape(len(times), -1)
        # Time runs up: a jump at t_j is the horizontal segment at t_j ("steps-pre").
        drawstyle = "steps-pre" if jumps else "default"
        for k in range(paths.shape[1]):
            ax.plot(paths[:, k], times, color="w", linewidth=1.4, drawstyle=drawstyle)
    ax.set_xlabel(r"$\xi$")
    ax.set_ylabel("t")
    return image


def plot_error_norms(by_policy: dict, ax=None, *, log: bool = False, legend: bool = True):
    """`||e(t)||` for each policy of one sensor layout (Figure 4.2), from `run_study`'s
    `{policy: {"trajectory": ...}}`; `log`: semilog axes (see `plot_curves` for arrays).

    Arguments:
        by_policy: `{policy: {"trajectory": Trajectory, ...}}` of one layout (`run_study`).
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.
        log: a logarithmic `y` axis (default `False`).
        legend: draw a legend (default `True`).

    Returns:
        (list[matplotlib.lines.Line2D]): the `Line2D`s, one per policy.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> by_policy = {"fixed": {"trajectory": js.simulate(scenario)}}
        >>> (line,) = plot.plot_error_norms(by_policy, log=True)
        >>> line.get_label(), line.get_ydata().shape
        ('fixed', (3,))
        >>> plt.close(line.figure)
    """
    ax = _axes(ax)
    times = next(iter(by_policy.values()))["trajectory"].times
    norms = {policy: run["trajectory"].error_norms for policy, run in by_policy.items()}
    lines = plot_curves(times, norms, ax, log=log, legend=legend)
    ax.set_ylabel(r"$\|e(t)\|_{L_2}$")
    return lines


def plot_sensor_paths(by_policy: dict, policies, ax=None, *, legend: bool = True):
    """Sensor positions against time, from `run_study`'s `{policy: {"trajectory": ...}}`
    (Figures 4.4, 4.5; see `plot_tracks` for arrays).

    Arguments:
        by_policy: `{policy: {"trajectory": Trajectory, ...}}` of one layout (`run_study`).
        policies (Sequence[str]): the policies to draw, a sequence of keys of `by_policy` (the first
            gives the times).
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.
        legend: draw a legend (default `True`).

    Returns:
        (list[matplotlib.lines.Line2D]): the `Line2D`s, one per sensor of each policy.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> by_policy = {"fixed": {"trajectory": js.simulate(scenario)}}
        >>> (line,) = plot.plot_sensor_paths(by_policy, ["fixed"])
        >>> line.get_ydata().tolist()
        [0.5, 0.5, 0.5]
        >>> plt.close(line.figure)
    """
    times = by_policy[policies[0]]["trajectory"].times
    tracks = {p: by_policy[p]["trajectory"].sensor_positions for p in policies}
    return plot_tracks(times, tracks, ax, legend=legend)


def figure_4_1(scenario, points=None):
    """Initial state `x(0, xi)` and estimate `xhat(0, xi)`.

    Arguments:
        scenario (Scenario): the `Scenario` whose `process` gives `x(0)` and `xhat(0)`.
        points (ArrayLike | None): where to draw them, shape `(p,)`, in units of length; `None`
            (default): 401 points over `[0, l]`.

    Returns:
        (matplotlib.figure.Figure): the `Figure`.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> fig = plot.figure_4_1(js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8)))
        >>> len(fig.axes[0].lines), fig.axes[0].get_title()  # x(0) and xhat(0)
        (2, 'Figure 4.1: initial condition (nondimensional units)')
        >>> plt.close(fig)
    """
    points = np.linspace(0.0, scenario.mesh.length, 401) if points is None else points
    fig, ax = plt.subplots(figsize=(6, 4))
    plot_field(
        points,
        np.asarray(scenario.process.initial_condition(points)),
        ax,
        color="k",
        label=r"$x(0,\xi)=\sin(\pi\xi)e^{-7\xi^2}$",
    )
    plot_field(
        points,
        np.asarray(scenario.process.initial_estimate(points)),
        ax,
        color="tab:blue",
        linestyle="--",
        label=r"$\hat x(0,\xi)$",
    )
    ax.set_ylabel("initial condition")
    ax.set_title(f"Figure 4.1: initial condition ({NONDIMENSIONAL})")
    ax.legend()
    fig.tight_layout()
    return fig


def figure_2_1(sensors, centre: float, length: float = 1.0):
    """The shaping functions `c` and `d` at `xi^s = centre` (the paper's Figure 2.1).

    Arguments:
        sensors (Sensors): the `Sensors` whose `shape` (`c`) and `noise_shape` (`d`) are drawn.
        centre: the sensor centre `xi^s`, in units of length.
        length: the domain length `l`, in units of length (default 1).

    Returns:
        (matplotlib.figure.Figure): the `Figure` (two axes: `c` and `d`).

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> fig = plot.figure_2_1(js.Sensors([0.5]), centre=0.5)
        >>> len(fig.axes), fig.axes[0].get_title()
        (2, '(a) output shaping $c$')
        >>> plt.close(fig)
    """
    points = np.linspace(0.0, length, 1001)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    plot_field(
        points,
        np.asarray(sensors.shape(points, centre)),
        axes[0],
        color="k",
        label=r"$c(\xi;\xi^s)$",
    )
    box = (np.abs(points - centre) <= float(sensors.shape.half_width)).astype(float)
    plot_field(points, box, axes[0], color="tab:gray", linestyle="--", label="box")
    axes[0].set_title("(a) output shaping $c$")
    d = np.asarray(sensors.noise_shape(points, centre))
    plot_field(points, d, axes[1], color="k", label=r"$d(\xi;\xi^s)$")
    plot_field(
        points,
        d * box,
        axes[1],
        color="tab:red",
        linestyle=":",
        label=r"$d$ times box (enters $y$)",
    )
    axes[1].set_title(r"(b) noise shaping $d$ (continuous reading)")
    fig.suptitle(f"Figure 2.1: the shaping functions at the centre {centre:g} ({NONDIMENSIONAL})")
    _legend_below(fig, axes, ncol=4)
    return fig


def figure_4_2(results):
    """Error norms, fixed vs Case 1 vs Case 2, one and two sensors; linear axes as in the
    paper (top) and semilog axes (bottom), where the late decay is visible.

    Arguments:
        results (dict): `run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`; the layouts
            are keys of `studies.paper.SENSOR_LAYOUTS`.

    Returns:
        (matplotlib.figure.Figure): two rows (linear, semilog) and a column per layout.

    Examples:
        `studies.paper.run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`, here
        of fixed sensors only, on a small mesh over a short horizon:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> def run(positions):
        ...     scenario = js.Scenario(js.Sensors(positions), mesh=js.Mesh(8), t_final=0.5,
        ...                            num_saves=3)
        ...     return {"scenario": scenario, "trajectory": js.simulate(scenario)}
        >>> results = {"one sensor": {"fixed": run([0.5])},
        ...            "two sensors": {"fixed": run([0.475, 0.525])}}
        >>> fig = plot.figure_4_2(results)
        >>> len(fig.axes), fig.axes[1].get_title()  # 2 rows x 2 layouts
        (4, 'two sensors: initial positions [0.475, 0.525]')
        >>> plt.close(fig)
    """
    fig, axes = plt.subplots(2, len(results), figsize=(11, 7.5), sharex=True, squeeze=False)
    for column, (layout, by_policy) in enumerate(results.items()):
        plot_error_norms(by_policy, axes[0, column], legend=False)
        plot_error_norms(by_policy, axes[1, column], log=True, legend=False)
        axes[0, column].set_title(f"{layout}: initial positions {list(SENSOR_LAYOUTS[layout])}")
        axes[0, column].set_xlabel("")
    axes[1, 0].set_ylabel(r"$\|e(t)\|_{L_2}$ (log scale)")
    fig.suptitle(f"Figure 4.2: evolution of state error norms ({NONDIMENSIONAL})")
    _legend_below(fig, axes, ncol=4)
    return fig


def figure_4_3(results, times):
    """Error profiles `e(t, xi)` at several times, one row per sensor layout.

    Arguments:
        results (dict): `run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`; the policies
            are keys of `STYLES`.
        times (ArrayLike): the times of the profiles, a sequence in units of time.

    Returns:
        (matplotlib.figure.Figure): a row per layout and a column per time.

    Examples:
        `studies.paper.run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`, here
        of fixed sensors only, on a small mesh over a short horizon:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> def run(positions):
        ...     scenario = js.Scenario(js.Sensors(positions), mesh=js.Mesh(8), t_final=0.5,
        ...                            num_saves=3)
        ...     return {"scenario": scenario, "trajectory": js.simulate(scenario)}
        >>> results = {"one sensor": {"fixed": run([0.5])},
        ...            "two sensors": {"fixed": run([0.475, 0.525])}}
        >>> fig = plot.figure_4_3(results, times=[0.0, 0.5])
        >>> [ax.get_title() for ax in fig.axes]
        ['one sensor, t = 0', 'one sensor, t = 0.5', 'two sensors, t = 0', 'two sensors, t = 0.5']
        >>> plt.close(fig)
    """
    fig, axes = plt.subplots(
        len(results), len(times), figsize=(3.2 * len(times), 6.5), sharex=True, squeeze=False
    )
    for row, (layout, by_policy) in enumerate(results.items()):
        for policy, run in by_policy.items():
            sc, tr = run["scenario"], run["trajectory"]
            points = np.linspace(0.0, sc.mesh.length, 401)
            prof = profiles(sc, tr, times, points)
            for col in range(len(times)):
                axes[row, col].plot(
                    points, prof[col], label=POLICY_LABELS[policy], **STYLES[policy]
                )
        for col, t in enumerate(times):
            ax = axes[row, col]
            ax.set_title(f"{layout}, t = {t:g}")
            ax.set_xlabel(r"$\xi$")
            ax.axhline(0.0, color="0.8", linewidth=0.5)
        axes[row, 0].set_ylabel(r"$e(t,\xi)$")
    fig.suptitle(
        f"Figure 4.3: spatial distribution of the error at different times ({NONDIMENSIONAL})"
    )
    _legend_below(fig, axes, ncol=4)
    return fig


def _figure_paths(results, policies, title):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, (layout, by_policy) in zip(axes, results.items(), strict=True):
        chosen = ["fixed", *[p for p in policies if p in by_policy]]
        plot_sensor_paths(by_policy, chosen, ax, legend=False)
        ax.set_title(layout)
    fig.suptitle(f"{title} ({NONDIMENSIONAL})")
    _legend_below(fig, axes)
    return fig


def figure_4_4(results):
    """Case 1 sensor trajectories (dashed) against the fixed sensors (solid).

    Arguments:
        results (dict): `run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`, two layouts.

    Returns:
        (matplotlib.figure.Figure): the two layouts side by side.

    Examples:
        `studies.paper.run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`, here
        of fixed sensors only, on a small mesh over a short horizon:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> def run(positions):
        ...     scenario = js.Scenario(js.Sensors(positions), mesh=js.Mesh(8), t_final=0.5,
        ...                            num_saves=3)
        ...     return {"scenario": scenario, "trajectory": js.simulate(scenario)}
        >>> results = {"one sensor": {"fixed": run([0.5])},
        ...            "two sensors": {"fixed": run([0.475, 0.525])}}
        >>> fig = plot.figure_4_4(results)  # the two layouts side by side
        >>> [len(ax.lines) for ax in fig.axes]  # a line per sensor
        [1, 2]
        >>> plt.close(fig)
    """
    return _figure_paths(results, ["case1"], "Figure 4.4: Case 1 sensor trajectories")


def figure_4_5(results):
    """Case 2 sensor trajectories (dotted; reversed sign dash-dot) against fixed (solid).

    Arguments:
        results (dict): `run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`, two layouts.

    Returns:
        (matplotlib.figure.Figure): the two layouts side by side.

    Examples:
        `studies.paper.run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`, here
        of fixed sensors only, on a small mesh over a short horizon:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> def run(positions):
        ...     scenario = js.Scenario(js.Sensors(positions), mesh=js.Mesh(8), t_final=0.5,
        ...                            num_saves=3)
        ...     return {"scenario": scenario, "trajectory": js.simulate(scenario)}
        >>> results = {"one sensor": {"fixed": run([0.5])},
        ...            "two sensors": {"fixed": run([0.475, 0.525])}}
        >>> fig = plot.figure_4_5(results)
        >>> fig.axes[1].lines[1].get_ydata().tolist()  # the second of the two sensors
        [0.525, 0.525, 0.525]
        >>> plt.close(fig)
    """
    return _figure_paths(
        results, ["case2", "case2-reversed"], "Figure 4.5: Case 2 sensor trajectories"
    )


def figure_case2_direction(velocity_map: dict, scenario):
    """Where (3.16) moves a sensor: its velocity at t = 0 against the initial error.

    Arguments:
        velocity_map: `studies.paper.case2_velocity_map`'s result: `"centres"` (shape
            `(c,)`, units of length) and `"velocity_printed"` (`{order: velocities (c,)}`,
            units of length per unit of time), with the scenario's quadrature order.
        scenario (Scenario): the `Scenario` whose initial error `x(0) - xhat(0)` is drawn.

    Returns:
        (matplotlib.figure.Figure): the `Figure`.

    Examples:
        `studies.paper.case2_velocity_map` on a small mesh, at 9 centres:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import dataclasses
        >>> import numpy as np
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> from jaxsense.studies import paper
        >>> config = dataclasses.replace(paper.StudyConfig(), elements=8)
        >>> velocity_map = paper.case2_velocity_map(config, orders=(2,),
        ...                                         centres=np.linspace(0.1, 0.9, 9))
        >>> fig = plot.figure_case2_direction(velocity_map, js.Scenario(js.Sensors([0.5]),
        ...                                                               mesh=js.Mesh(8)))
        >>> [line.get_label() for line in fig.axes[0].lines[:2]]
        ['(3.16) as printed', 'reversed sign']
        >>> plt.close(fig)
    """
    centres = velocity_map["centres"]
    order = scenario.mesh.quadrature_order
    velocity = velocity_map["velocity_printed"][order]
    points = np.linspace(0.0, scenario.mesh.length, 401)
    error0 = np.asarray(scenario.process.initial_condition(points)) - np.asarray(
        scenario.process.initial_estimate(points)
    )
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot(centres, velocity, color="tab:red", linestyle=":", label="(3.16) as printed")
    ax.plot(centres, -velocity, color="tab:gray", linestyle="-.", label="reversed sign")
    ax.axhline(0.0, color="0.7", linewidth=0.6)
    ax.set_xlabel(r"sensor centre $\xi^s$")
    ax.set_ylabel(r"$d\xi^s/dt$ at $t = 0$")
    twin = ax.twinx()
    twin.plot(points, error0**2, color="k", linewidth=1, label=r"$e(0,\xi)^2$")
    twin.set_ylabel(r"$e(0,\xi)^2$")
    ax.axvline(points[np.argmax(np.abs(error0))], color="k", linestyle="--", linewidth=0.6)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = twin.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="lower right")
    ax.set_title(
        "Case 2 at t = 0: the printed law moves a sensor away from the error peak\n"
        f"({NONDIMENSIONAL})"
    )
    fig.tight_layout()
    return fig


def figure_quadrature(study: dict, velocity_map: dict):
    """Dependence on the Gauss rule: one Case 2 run, and the t = 0 velocity map.

    Arguments:
        study: `{order: Trajectory}`, one run per Gauss rule (the highest order is the
            reference).
        velocity_map: `studies.paper.case2_velocity_map`'s result, `"centres"` and
            `"velocity_printed"` by order.

    Returns:
        (matplotlib.figure.Figure): the `Figure` (three axes).

    Examples:
        One run per Gauss rule (here of a fixed sensor, on a small mesh, with the paper's
        Gauss rule for the sensor terms) and the velocity map of
        `studies.paper.case2_velocity_map`:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import dataclasses
        >>> import numpy as np
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> from jaxsense.studies import paper
        >>> def run(order):
        ...     mesh = js.Mesh(8, quadrature_order=order, sensor_rule="gauss")
        ...     return js.simulate(js.Scenario(js.Sensors([0.5]), mesh=mesh, t_final=0.5,
        ...                                    num_saves=3))
        >>> config = dataclasses.replace(paper.StudyConfig(), elements=8)
        >>> velocity_map = paper.case2_velocity_map(config, orders=(2, 4),
        ...                                         centres=np.linspace(0.1, 0.9, 9))
        >>> fig = plot.figure_quadrature({2: run(2), 4: run(4)}, velocity_map)
        >>> [ax.get_title() for ax in fig.axes][:2]
        ['|error norm - error norm with 4 points|', 'sensor path']
        >>> plt.close(fig)
    """
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    highest = max(study)
    reference = study[highest]
    for order, tr in study.items():
        if order != highest:
            diff = np.abs(np.asarray(tr.error_norms - reference.error_norms))
            axes[0].semilogy(tr.times[1:], diff[1:], label=f"{order} points")
        axes[1].plot(tr.times, tr.sensor_positions[:, 0], label=f"{order} points")
    axes[0].set_title(f"|error norm - error norm with {highest} points|")
    axes[1].set_title("sensor path")
    for ax in axes[:2]:
        ax.set_xlabel("t")
    for order, velocity in velocity_map["velocity_printed"].items():
        axes[2].plot(velocity_map["centres"], velocity, label=f"{order} points")
    axes[2].set_xlabel(r"sensor centre $\xi^s$")
    axes[2].set_title(r"(3.16) velocity at $t = 0$")
    for ax in axes:
        ax.legend(fontsize="small")
    fig.suptitle(
        "Dependence on the Gauss-Legendre rule (Case 2 as printed, one sensor at 0.5; "
        f"{NONDIMENSIONAL})"
    )
    fig.tight_layout()
    return fig


def plot_band(times, mean, low, high, label=None, ax=None, **style):
    """A mean curve with a shaded band between two quantiles.

    Arguments:
        times (ArrayLike): the times, shape `(k,)`, in units of time.
        mean (ArrayLike): the mean curve, shape `(k,)`.
        low (ArrayLike): the band's lower edge, shape `(k,)`.
        high (ArrayLike): its upper edge, shape `(k,)`.
        label (str | None): the line's legend label; `None` (default): none.
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.
        **style (Any): passed to `ax.plot` (the band takes the line's colour).

    Returns:
        (tuple[matplotlib.lines.Line2D, matplotlib.collections.PolyCollection]): the `Line2D` and
            the `fill_between` collection, as `(line, band)`.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> times = np.linspace(0.0, 1.0, 5)
        >>> line, band = plot.plot_band(times, np.exp(-times), 0.9 * np.exp(-times),
        ...                             1.1 * np.exp(-times), label="mean")
        >>> line.get_label(), type(band).__name__
        ('mean', 'FillBetweenPolyCollection')
        >>> plt.close(line.figure)
    """
    ax = _axes(ax)
    (line,) = ax.plot(times, mean, label=label, **style)
    band = ax.fill_between(times, low, high, color=line.get_color(), alpha=0.18, linewidth=0)
    return line, band


def _band_indices(stats):
    levels = list(stats.quantile_levels)
    return levels.index(min(levels)), levels.index(max(levels))


def figure_noisy_error_norms(
    stats: dict, title: str = "Noisy Figure 4.2: state error norms under noise"
):
    """Noisy analogue of Figure 4.2, for every layout: the mean `||e(t)||` of each policy
    with the 95 % confidence band of the mean (top, semilog) and the paired difference to
    fixed sensors, run by run on the same noise, with its 95 % confidence band (bottom;
    below 0: better than fixed sensors).

    Arguments:
        stats: the noisy study's `{layout: {policy: EnsembleStatistics}}` (times `(k,)`,
            `error_mean`, `error_standard_error` `(k,)`, `error_runs` `(runs, k)`); the
            bottom row needs `"fixed"` in every layout.
        title: the figure's title (default: the noisy Figure 4.2's).

    Returns:
        (matplotlib.figure.Figure): a column per layout, one row (means) or two (and paired
            differences).

    Examples:
        The noisy study's `{layout: {policy: EnsembleStatistics}}`, here of fixed sensors
        only, from 4 runs on a small mesh:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> from jaxsense.montecarlo import statistics
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> ensemble = js.run_ensemble(scenario, runs=4, chunk_size=4, workers=1)
        >>> stats = {"one sensor": {"fixed": statistics(ensemble)}}
        >>> fig = plot.figure_noisy_error_norms(stats)
        >>> fig.axes[0].get_title(), fig.axes[0].get_yscale()
        ('one sensor (4 runs): mean, 95 % confidence band', 'log')
        >>> plt.close(fig)
    """
    paired = all("fixed" in by_policy for by_policy in stats.values())
    rows = 2 if paired else 1
    fig, axes = plt.subplots(
        rows,
        len(stats),
        figsize=(max(8.0, 5.5 * len(stats)), 3.6 * rows + 0.8),
        sharex=True,
        squeeze=False,
    )
    for column, (layout, by_policy) in enumerate(stats.items()):
        top = axes[0, column]
        for policy, st in by_policy.items():
            half = Z95 * np.asarray(st.error_standard_error)
            mean = np.asarray(st.error_mean)
            plot_band(
                st.times, mean, mean - half, mean + half, POLICY_LABELS[policy], top,
                **STYLES[policy],
            )  # fmt: skip
        top.set_yscale("log")
        runs = next(iter(by_policy.values())).runs
        top.set_title(f"{layout} ({runs} runs): mean, 95 % confidence band")
        top.set_ylabel(r"mean $\|e(t)\|_{L_2}$")
        if paired:
            bottom = axes[1, column]
            fixed = by_policy["fixed"].error_runs
            for policy, st in by_policy.items():
                if policy == "fixed":
                    continue
                paired = paired_difference(st.error_runs, fixed)
                mean, half = paired.mean, Z95 * paired.standard_error
                plot_band(
                    st.times, mean, mean - half, mean + half, POLICY_LABELS[policy], bottom,
                    **STYLES[policy],
                )  # fmt: skip
            bottom.axhline(0.0, **STYLES["fixed"], linewidth=0.8)
            bottom.set_title("paired difference to fixed sensors (same noise)")
            bottom.set_ylabel(r"$\|e\| - \|e_{fixed}\|$")
        axes[-1, column].set_xlabel("t")
    fig.suptitle(f"{title} ({NONDIMENSIONAL})")
    _legend_below(fig, axes, ncol=4)
    return fig


def figure_noisy_paths(stats: dict, policies, title: str):
    """Noisy analogue of Figures 4.4/4.5: mean sensor paths with 5-95 % bands.

    Arguments:
        stats: the noisy study's `{layout: {policy: EnsembleStatistics}}` (times `(k,)`,
            `position_mean` `(k, m)`, `position_quantiles` `(levels, k, m)`, units of
            length).
        policies (Sequence[str]): the policies drawn beside `"fixed"`, keys of `STYLES`.
        title: the figure's title.

    Returns:
        (matplotlib.figure.Figure): a column per layout.

    Examples:
        The noisy study's `{layout: {policy: EnsembleStatistics}}`, here of fixed sensors
        only, from 4 runs on a small mesh:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> from jaxsense.montecarlo import statistics
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> ensemble = js.run_ensemble(scenario, runs=4, chunk_size=4, workers=1)
        >>> stats = {"one sensor": {"fixed": statistics(ensemble)}}
        >>> fig = plot.figure_noisy_paths(stats, ["case1"], "noisy sensor paths")
        >>> fig.axes[0].get_title(), len(fig.axes[0].lines)  # case1 is not in stats: skipped
        ('one sensor: mean, 5-95 % band', 1)
        >>> plt.close(fig)
    """
    fig, axes = plt.subplots(
        1, len(stats), figsize=(max(8.0, 5.5 * len(stats)), 4), sharey=True, squeeze=False
    )
    for ax, (layout, by_policy) in zip(axes[0], stats.items(), strict=True):
        for policy in ["fixed", *policies]:
            if policy not in by_policy:
                continue
            st = by_policy[policy]
            lo, hi = _band_indices(st)
            for k in range(st.position_mean.shape[1]):
                plot_band(
                    st.times,
                    st.position_mean[:, k],
                    st.position_quantiles[lo, :, k],
                    st.position_quantiles[hi, :, k],
                    label=POLICY_LABELS[policy] if k == 0 else None,
                    ax=ax,
                    **STYLES[policy],
                )
        ax.set_title(f"{layout}: mean, 5-95 % band")
        ax.set_xlabel("t")
        ax.set_ylabel(r"sensor position $\xi^s(t)$")
    fig.suptitle(f"{title} ({NONDIMENSIONAL})")
    _legend_below(fig, axes)
    return fig


def figure_sensor_count(table: dict):
    """Final and time-integrated error against the number of sensors, one line per policy.

    `table[policy] = {"sensors": [...], "final_error_l2": [...],
    "integrated_squared_error": [...]}`.

    Arguments:
        table: `{policy: {"sensors", "final_error_l2", "integrated_squared_error"}}`, lists
            of equal length (`sweep.tabulate(...).sensor_count` per policy).

    Returns:
        (matplotlib.figure.Figure): the `Figure` (two semilog axes).

    Examples:
        `jaxsense sweep`'s table (`sweep.tabulate(...).sensor_count`), here typed in:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> from jaxsense import plot
        >>> table = {"fixed": {"sensors": [1, 2, 3], "final_error_l2": [0.2, 0.15, 0.1],
        ...                    "integrated_squared_error": [0.03, 0.02, 0.015]}}
        >>> fig = plot.figure_sensor_count(table)
        >>> len(fig.axes), fig.axes[0].get_xticks().tolist()
        (2, [1, 2, 3])
        >>> plt.close(fig)
    """
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for policy, row in table.items():
        style = {**STYLES[policy], "marker": "o"}
        axes[0].semilogy(
            row["sensors"], row["integrated_squared_error"], label=POLICY_LABELS[policy], **style
        )
        axes[1].semilogy(
            row["sensors"], row["final_error_l2"], label=POLICY_LABELS[policy], **style
        )
    axes[0].set_ylabel(r"$\int_0^T \|e\|^2 dt$")
    axes[1].set_ylabel(r"$\|e(T)\|$")
    counts = sorted({m for row in table.values() for m in row["sensors"]})
    for ax in axes:
        ax.set_xlabel("number of sensors m")
        ax.set_xticks(counts)  # whole sensors
    fig.suptitle(
        f"jaxsense sweep: the sensor count (evenly spaced initial positions; {NONDIMENSIONAL})",
        fontsize="medium",
    )
    _legend_below(fig, axes)
    return fig


def figure_gain_sweep(table: dict):
    """Time-integrated error against the policy gain, one line per sensor count.

    `table[policy] = {"gain": name, "values": [...], "by_sensors": {m: [ise...]}}`.

    Arguments:
        table: `{policy: {"gain": name, "values": [...], "by_sensors": {m: [...]}}}`, each
            list of `by_sensors` one integrated error per gain value
            (`sweep.tabulate(..., gain=...).gains` per policy).

    Returns:
        (matplotlib.figure.Figure): one log-log axes per policy.

    Examples:
        `jaxsense sweep`'s gain table (`sweep.tabulate(..., gain=...).gains`), here typed in:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> from jaxsense import plot
        >>> table = {"case2": {"gain": "gamma", "values": [0.5, 1.0, 2.0],
        ...                    "by_sensors": {1: [0.03, 0.025, 0.028], 2: [0.02, 0.018, 0.019]}}}
        >>> fig = plot.figure_gain_sweep(table)
        >>> fig.axes[0].get_title(), len(fig.axes[0].lines)  # a line per sensor count
        ('Case 2 (3.16), as printed', 2)
        >>> plt.close(fig)
    """
    width = max(6.5, 5.5 * len(table))
    fig, axes = plt.subplots(1, len(table), figsize=(width, 4.6), squeeze=False)
    for ax, (policy, row) in zip(axes[0], table.items(), strict=True):
        # The counts are ordered: one sequential colour map reads as m growing.
        colours = plt.cm.viridis(np.linspace(0.0, 0.9, len(row["by_sensors"])))
        for colour, (count, values) in zip(colours, row["by_sensors"].items(), strict=True):
            ax.plot(row["values"], values, marker="o", color=colour, label=f"m = {count}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        # ticks at the swept values (a log axis over a short range has crowded or no labels)
        ax.set_xticks(row["values"], [f"{v:g}" for v in row["values"]])
        ax.xaxis.set_minor_locator(plt.NullLocator())
        ax.set_xlabel(row["gain"])
        ax.set_ylabel(r"$\int_0^T \|e\|^2 dt$")
        ax.set_title(POLICY_LABELS[policy])
    fig.suptitle(
        "jaxsense sweep: the error against the gain\n"
        f"(one line per sensor count m; {NONDIMENSIONAL})",
        fontsize="medium",
    )
    _legend_below(fig, axes, ncol=6)  # outside the data: it hid a point inside
    return fig


def _ratio_half_width(entry: dict, name: str) -> float:
    paired = entry["policies"][name].get("paired_difference_vs_best_paper_policy")
    if paired is None:
        return 0.0
    best = entry["policies"][entry["best_paper_policy"]]["integrated_squared_error"]
    return Z95 * paired["standard_error"] / best


def plot_comparison_ratios(summary: dict, ax=None):
    """Each compared policy's time-integrated error over the best paper-derived policy's
    (the paper's laws, the window-limited Case 1 and the reversed Case 2 with its gain
    tuned: `comparison.PAPER`), for every setting and
    layout of `comparison.summarise_comparison` (1 = as good). With noise, the error bars
    are the 95 % confidence interval of the paired difference (same noise for every
    policy) divided by the best policy's mean.

    Arguments:
        summary: `comparison.summarise_comparison`'s summary: `"settings"`
            (`{setting: {layout: {"policies", "best_paper_policy"}}}`, each policy's
            `"vs_best_paper_policy"` ratio) and `"labels"`.
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.

    Returns:
        (list[matplotlib.container.BarContainer]): the `BarContainer`s, one per policy.

    Examples:
        A summary typed in, with two policies in one setting and layout:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> from jaxsense import plot
        >>> entry = {"best_paper_policy": "case1",
        ...          "policies": {"case1": {"vs_best_paper_policy": 1.0},
        ...                       "rhc": {"vs_best_paper_policy": 0.8}}}
        >>> summary = {"settings": {"noise-free": {"one sensor": entry}},
        ...            "labels": {"case1": "Case 1", "rhc": "receding horizon"}}
        >>> bars = plot.plot_comparison_ratios(summary)
        >>> [float(group[0].get_height()) for group in bars]
        [1.0, 0.8]
        >>> plt.close(bars[0][0].figure)
    """
    ax = _axes(ax)
    groups = [
        (f"{setting}\n{layout}", entry)
        for setting, by_layout in summary["settings"].items()
        for layout, entry in by_layout.items()
    ]
    names = list(groups[0][1]["policies"])
    width = 0.8 / len(names)
    bars = []
    for i, name in enumerate(names):
        ratios = [entry["policies"][name]["vs_best_paper_policy"] for _, entry in groups]
        # NaN draws no bar: noise-free ratios are exact
        errors = [_ratio_half_width(entry, name) or np.nan for _, entry in groups]
        x = np.arange(len(groups)) + (i - (len(names) - 1) / 2) * width
        bars.append(
            ax.bar(
                x,
                ratios,
                width,
                yerr=None if np.all(np.isnan(errors)) else errors,
                capsize=2,
                label=summary["labels"][name],
                color=STYLES[name]["color"],
                error_kw={"linewidth": 0.8},
            )
        )
    ax.axhline(1.0, color="k", linewidth=0.8)
    ax.set_xticks(np.arange(len(groups)), [g for g, _ in groups])
    ax.set_ylim(0.0, None)
    ax.set_ylabel("∫‖e‖²dt / best paper-derived policy")
    ax.set_title(
        "jaxsense compare, the line: each policy against the best paper-derived one\n"
        f"(1 = as good; {NONDIMENSIONAL})",
        fontsize="medium",
    )
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return bars


# The comparison's policies in small multiples of at most five curves: the paper's laws,
# their repaired variants, and the designs (the fixed vehicles, faded, in every panel as
# the reference).
COMPARISON_GROUPS = {
    "the paper's laws": ("fixed", "case1", "case2", "case2-reversed"),
    "repaired variants": ("case1-window", "case2-reversed-tuned"),
    "designs": ("fixed-optimal", "open-loop", "open-loop-placed", "rhc"),
}


def figure_comparison(summary: dict, setting: str, *, groups=None):
    """Error norms and sensor paths of every compared policy in small multiples: one row
    per group of `groups` (`{title: policy names}`, default `COMPARISON_GROUPS`; a name
    the summary lacks is skipped, one the groups lack gets a row of its own), per layout
    a column of error norms and one of sensor paths; the fixed vehicles, faded, in every
    panel as the reference. With noise the mean over the runs.

    Arguments:
        summary: `comparison.summarise_comparison`'s summary: `"settings"`, `"labels"` and
            `"config"`; each policy's `"t"` `(k,)` (units of time), `"error_l2"` `(k,)` and
            `"sensor_positions"` `(k, m)` (units of length).
        setting: the setting drawn, a key of `summary["settings"]` (e.g. `"noise-free"`,
            `"noisy"`).
        groups (dict[str, Sequence[str]] | None): `{title: policy names}`, one row each; `None`
            (default): `COMPARISON_GROUPS`.

    Returns:
        (matplotlib.figure.Figure): a row per group, two columns (error norms, paths) per layout.

    Examples:
        A summary built from one run (`AbstractRun.to_json` gives a policy's `t`,
        `error_l2` and `sensor_positions`, as `summarise_comparison` writes them):

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> fixed = js.simulate(scenario).to_json()
        >>> summary = {"settings": {"noise-free": {"one sensor": {"policies": {"fixed": fixed}}}},
        ...            "labels": {"fixed": "fixed"}, "config": {"length": 1.0}}
        >>> fig = plot.figure_comparison(summary, "noise-free")
        >>> [ax.get_title() for ax in fig.axes]
        ["one sensor: the paper's laws", "one sensor: the paper's laws, paths"]
        >>> plt.close(fig)
    """
    by_layout = summary["settings"][setting]
    names = list(next(iter(by_layout.values()))["policies"])
    groups = dict(COMPARISON_GROUPS if groups is None else groups)
    grouped = {n for members in groups.values() for n in members}
    rest = [n for n in names if n not in grouped]
    if rest:
        groups["others"] = tuple(rest)
    groups = {k: [n for n in v if n in names] for k, v in groups.items()}
    groups = {k: v for k, v in groups.items() if v}
    columns = 2 * len(by_layout)
    fig, axes = plt.subplots(
        len(groups), columns, figsize=(4.2 * columns, 3.0 * len(groups) + 1.4),
        squeeze=False, sharex=True,
    )  # fmt: skip
    mean = "mean " if setting == "noisy" else ""
    for c, (layout, entry) in enumerate(by_layout.items()):
        for r, (group, members) in enumerate(groups.items()):
            error_ax, path_ax = axes[r, 2 * c], axes[r, 2 * c + 1]
            shown = members if "fixed" in members or "fixed" not in names else ["fixed", *members]
            for name in shown:
                row = entry["policies"][name]
                style = dict(STYLES[name], label=summary["labels"][name])
                if name == "fixed" and name not in members:  # the reference, faded
                    style.update(alpha=0.35, label="_reference")
                t = np.asarray(row["t"])
                error_ax.plot(t, row["error_l2"], **style)
                paths = np.asarray(row["sensor_positions"])
                drawstyle = "steps-post" if name.startswith("case1") else "default"
                for k in range(paths.shape[1]):
                    label = style["label"] if k == 0 else "_"
                    path_ax.plot(t, paths[:, k], drawstyle=drawstyle, **{**style, "label": label})
            error_ax.set_title(f"{layout}: {group}", fontsize="small")
            path_ax.set_title(f"{layout}: {group}, paths", fontsize="small")
            error_ax.set_ylim(0.0, None)
            path_ax.set_ylim(0.0, summary["config"].get("length", 1.0))
            if c == 0:
                error_ax.set_ylabel(rf"{mean}$\|e(t)\|_{{L_2}}$")
            path_ax.set_ylabel(f"{mean}sensor position", fontsize="small")
        for ax in axes[-1, 2 * c : 2 * c + 2]:
            ax.set_xlabel("t")
    runs = summary["config"].get("runs")
    what = f"mean of {runs} noisy runs" if setting == "noisy" and runs else setting
    fig.suptitle(
        f"jaxsense compare, the line: {what} (fixed vehicles faded as the reference; "
        f"{NONDIMENSIONAL})"
    )
    _legend_below(fig, axes, ncol=4)
    return fig


def figure_design_histories(summary: dict):
    """Objective against Adam iteration: every placement start and the open-loop path.

    Arguments:
        summary: the comparison's summary; `summary["settings"][setting][layout]["designs"]`
            holds `"objective"` and the Adam histories of `"placement"`, `"open_loop"` and
            `"open_loop_placed"`.

    Returns:
        (matplotlib.figure.Figure): one axes per setting and layout.

    Examples:
        A summary typed in (the comparison records each design's objective per iteration):

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> from jaxsense import plot
        >>> designs = {"objective": "expected",
        ...            "placement": {"histories": [[3.0, 2.0, 1.5], [2.5, 2.0, 1.8]]},
        ...            "open_loop": {"histories": {"rest": [1.5, 1.2, 1.1]}},
        ...            "open_loop_placed": {"history": [1.4, 1.1, 1.0]}}
        >>> summary = {"settings": {"noise-free": {"one sensor": {"designs": designs}}}}
        >>> fig = plot.figure_design_histories(summary)
        >>> fig.axes[0].get_title(), len(fig.axes[0].lines)
        ('noise-free, one sensor (expected)', 4)
        >>> plt.close(fig)
    """
    entries = [
        (f"{setting}, {layout}", entry["designs"])
        for setting, by_layout in summary["settings"].items()
        for layout, entry in by_layout.items()
    ]
    fig, axes = plt.subplots(1, len(entries), figsize=(4.5 * len(entries), 4), squeeze=False)
    for ax, (title, designs) in zip(axes[0], entries, strict=True):
        for i, history in enumerate(designs["placement"]["histories"]):
            ax.plot(
                history,
                color=STYLES["fixed-optimal"]["color"],
                alpha=0.5 + 0.2 * (i == 0),
                label="placement starts" if i == 0 else None,
            )
        for start, history in designs["open_loop"]["histories"].items():
            style = dict(STYLES["open-loop"], linestyle="-" if start == "rest" else ":")
            ax.plot(history, label=f"open-loop path from {start}", **style)
        ax.plot(
            designs["open_loop_placed"]["history"],
            label="open-loop path from the placement",
            **STYLES["open-loop-placed"],
        )
        ax.set_title(f"{title} ({designs['objective']})", fontsize="small")
        ax.set_xlabel("Adam iteration")
    axes[0, 0].set_ylabel("objective (design model)")
    _legend_below(fig, axes, ncol=4)
    return fig


def figure_space_time(by_policy: dict, layout: str):
    """`|e(xi, t)|` of every policy of one layout as an image, its sensor tracks drawn
    over it (log colour scale over four decades below the peak, so that the late, small
    error stays visible; the colours are shared by the panels).

    Arguments:
        by_policy: `{policy: {"scenario", "trajectory"}}` of one layout (`run_study`).
        layout: the layout's name, for the title.

    Returns:
        (matplotlib.figure.Figure): a panel per policy and a shared colour bar.

    Examples:
        `studies.paper.run_study`'s `{layout: {policy: {"scenario", "trajectory"}}}`, here
        of fixed sensors only, on a small mesh over a short horizon:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import jaxsense as js
        >>> from jaxsense import plot
        >>> def run(positions):
        ...     scenario = js.Scenario(js.Sensors(positions), mesh=js.Mesh(8), t_final=0.5,
        ...                            num_saves=3)
        ...     return {"scenario": scenario, "trajectory": js.simulate(scenario)}
        >>> results = {"one sensor": {"fixed": run([0.5])},
        ...            "two sensors": {"fixed": run([0.475, 0.525])}}
        >>> fig = plot.figure_space_time(results["two sensors"], "two sensors")
        >>> fig.axes[0].get_title(), len(fig.axes[0].lines)  # a white track per sensor
        ('fixed', 2)
        >>> plt.close(fig)
    """
    names = list(by_policy)
    fig, axes = plt.subplots(
        1, len(names), figsize=(3.4 * len(names) + 1.2, 4.4), sharey=True, squeeze=False
    )
    images = {}
    for name in names:
        sc, tr = by_policy[name]["scenario"], by_policy[name]["trajectory"]
        points = np.linspace(0.0, sc.mesh.length, 201)
        images[name] = (sc, tr, profiles(sc, tr, np.asarray(tr.times), points), points)
    peak = max(float(np.max(np.abs(e))) for _, _, e, _ in images.values())
    norm = LogNorm(vmin=1e-4 * peak, vmax=peak, clip=True)
    for ax, name in zip(axes[0], names, strict=True):
        sc, tr, errors, points = images[name]
        times = np.asarray(tr.times)
        image = plot_space_time(
            points, times, errors, ax, norm=norm, tracks=tr.sensor_positions,
            jumps=name.startswith("case1"),
        )  # fmt: skip
        ax.set_title(POLICY_LABELS[name], fontsize="small")
        ax.set_ylabel("")
    axes[0, 0].set_ylabel("t")
    fig.suptitle(f"Error |e(ξ, t)| and sensor tracks (white), {layout} ({NONDIMENSIONAL})")
    fig.tight_layout(rect=(0.0, 0.0, 0.92, 1.0))
    fig.colorbar(image, cax=fig.add_axes((0.935, 0.14, 0.012, 0.72)), label=r"$|e(\xi, t)|$")
    return fig


def plot_grouped_bars(groups: list[str], values: dict[str, list[float]], ax=None):
    """One bar per group and series (`values[series][i]` for `groups[i]`), series side by
    side, with every value written over its bar.

    Arguments:
        groups: the group labels, `g` strings.
        values: `{series: heights}`, each a list of `g` values.
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.

    Returns:
        (list[matplotlib.container.BarContainer]): the `BarContainer`s, one per series.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> from jaxsense import plot
        >>> artists = plot.plot_grouped_bars(["fixed", "path"], {"C*": [0.031, 0.030],
        ...                                                      "Kalman": [0.029, 0.028]})
        >>> [[float(bar.get_height()) for bar in bars] for bars in artists]
        [[0.031, 0.03], [0.029, 0.028]]
        >>> plt.close(artists[0][0].figure)
    """
    ax = _axes(ax)
    width = 0.8 / len(values)
    artists = []
    for j, (series, heights) in enumerate(values.items()):
        x = np.arange(len(groups)) + (j - (len(values) - 1) / 2) * width
        bars = ax.bar(x, heights, width, label=series)
        ax.bar_label(bars, fmt="%.4f", fontsize="x-small", padding=2)
        artists.append(bars)
    ax.set_xticks(np.arange(len(groups)), groups, fontsize="small")
    ax.margins(y=0.15)
    return artists


def figure_filter_comparison(summary: dict):
    """Per layout: the exact ∫ tr(M P) dt of each motion design under C* and the chosen
    gain (bars), and of the optimal path against the speed limit (lines, log speed).

    Arguments:
        summary: `jaxsense compare --gain`'s summary: `"layouts"` (each with `"exact"`:
            `{gain: {elements: {design: value}, "speeds": {v_max: value}}}`), `"gains"`
            (`{key: label}`) and `"config"` (`"elements"`, `"max_speed"`).

    Returns:
        (matplotlib.figure.Figure): a row per layout, bars of the designs and lines against the
            speed.

    Examples:
        A summary typed in, one layout and two gains:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> from jaxsense import plot
        >>> def exact(value):
        ...     return {"80": dict.fromkeys(("fixed", "placed", "path", "rhc"), value),
        ...             "speeds": {"0.1": value, "1.0": value}}
        >>> summary = {
        ...     "layouts": {"one sensor": {"exact": {"adjoint": exact(0.031),
        ...                                          "kalman": exact(0.03)}}},
        ...     "gains": {"adjoint": "C*", "kalman": "Kalman"},
        ...     "config": {"elements": 80, "max_speed": 0.2}}
        >>> fig = plot.figure_filter_comparison(summary)
        >>> [float(ax.get_ylim()[0]) for ax in fig.axes]  # both axes from zero
        [0.0, 0.0]
        >>> plt.close(fig)
    """
    layouts = summary["layouts"]
    gains = summary["gains"]
    n = str(summary["config"]["elements"])
    fig, axes = plt.subplots(len(layouts), 2, figsize=(11, 3.6 * len(layouts)), squeeze=False)
    short = {
        "fixed": "fixed, initial",
        "placed": "fixed, optimal",
        "path": "optimal path",
        "rhc": "receding horizon",
    }
    for row, (layout, entry) in zip(axes, layouts.items(), strict=True):
        exact = entry["exact"]
        values = {gains[k]: [exact[k][n][m] for m in short] for k in gains}
        plot_grouped_bars(list(short.values()), values, ax=row[0])
        # From zero: a truncated axis made differences of a few % look large.
        row[0].set_ylim(0.0, 1.2 * max(max(v) for v in values.values()))
        row[0].set_title(f"{layout}: designs (v_max = {summary['config']['max_speed']:g})")
        row[0].set_ylabel("∫ tr(M P) dt")
        for key in gains:
            speeds = exact[key]["speeds"]
            row[1].plot([float(v) for v in speeds], list(speeds.values()), "o-", label=gains[key])
        row[1].set_xscale("log")
        row[1].set_ylim(0.0, 1.2 * max(max(exact[k]["speeds"].values()) for k in gains))
        row[1].set_xlabel("speed limit v_max")
        row[1].set_ylabel("∫ tr(M P) dt")
        row[1].set_title(f"{layout}: optimal path from the optimal placement")
        row[1].grid(alpha=0.3)
    fig.suptitle(
        "jaxsense compare --gain, the line: the exact filtering error of each design\n"
        f"under each gain (axes from zero; {NONDIMENSIONAL})"
    )
    _legend_below(fig, axes, ncol=len(gains))
    return fig


def plot_against_speed(
    speeds, values: dict[str, list[float]], labels: dict[str, str], reference=None, ax=None
):
    """One line per policy, `values[name][i]` at `speeds[i]` (log speed axis, styles of
    `STYLES`), and `reference = (name, value)` as a horizontal line.

    Arguments:
        speeds (Sequence[float]): the speed limits, `s` values in units of length per unit of time.
        values: `{policy: values}`, each a list of `s` values; the policies are keys of
            `STYLES`.
        labels: `{policy: legend label}`, covering `values` and the reference.
        reference (tuple[str, float] | None): `(policy, value)` drawn as a horizontal line; `None`
            (default): none.
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.

    Returns:
        (list[matplotlib.lines.Line2D]): the `Line2D`s, one per policy, then the reference's.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> from jaxsense import plot
        >>> labels = {"case1": "Case 1", "rhc": "receding horizon", "fixed-optimal": "placed"}
        >>> lines = plot.plot_against_speed([0.05, 0.2, 2.0], {"case1": [3.0, 2.0, 1.0],
        ...                                 "rhc": [2.5, 2.0, 1.5]}, labels, ("fixed-optimal", 2.2))
        >>> [line.get_label() for line in lines], lines[0].axes.get_xscale()
        (['Case 1', 'receding horizon', 'placed'], 'log')
        >>> plt.close(lines[0].figure)
    """
    ax = _axes(ax)
    lines = [
        ax.plot(speeds, heights, label=labels[name], **dict(STYLES[name], marker="o"))[0]
        for name, heights in values.items()
    ]
    if reference is not None:
        name, value = reference
        lines.append(ax.axhline(value, label=labels[name], **STYLES[name]))
    ax.set_xscale("log")
    ax.set_xlabel("speed limit v_max")
    ax.grid(alpha=0.3)
    return lines


def figure_speed_sweep(sweep: dict, labels: dict[str, str]):
    """`comparison.speed_sweep`: each speed-limited policy's noise-free ∫‖e‖²dt against the
    speed limit, one panel per layout; the optimal placement (no motion) as a line.

    Arguments:
        sweep: `comparison.speed_sweep`'s result: `"speeds"` and `"layouts"` (each with
            `"speeds"`, `{repr(v_max): {"integrated_squared_error": {policy: value}}}`, and
            `"fixed-optimal"`).
        labels: `{policy: legend label}`.

    Returns:
        (matplotlib.figure.Figure): a panel per layout.

    Examples:
        A sweep typed in, one layout and two speed limits:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> from jaxsense import plot
        >>> speeds = [0.1, 1.0]
        >>> rows = {repr(v): {"integrated_squared_error": {"rhc": 0.03 / (1 + v)}} for v in speeds}
        >>> sweep = {"speeds": speeds,
        ...          "layouts": {"one sensor": {"speeds": rows, "fixed-optimal": 0.03}}}
        >>> fig = plot.figure_speed_sweep(sweep, {"rhc": "receding horizon",
        ...                                       "fixed-optimal": "placed"})
        >>> fig.axes[0].get_title(), fig.axes[0].get_xscale()
        ('one sensor, noise-free', 'log')
        >>> plt.close(fig)
    """
    layouts = sweep["layouts"]
    fig, axes = plt.subplots(1, len(layouts), figsize=(6 * len(layouts), 4.5), squeeze=False)
    speeds = sweep["speeds"]
    for ax, (layout, entry) in zip(axes[0], layouts.items(), strict=True):
        rows = [entry["speeds"][repr(v)]["integrated_squared_error"] for v in speeds]
        values = {name: [row[name] for row in rows] for name in rows[0]}
        reference = ("fixed-optimal", entry["fixed-optimal"])
        plot_against_speed(speeds, values, labels, reference, ax=ax)
        ax.set_title(f"{layout}, noise-free")
    axes[0, 0].set_ylabel("∫‖e‖²dt")
    _legend_below(fig, axes)
    return fig


def figure_estimate(times, points, field, error_bounds, tracks=None, *, title=None):
    """The field estimated from recorded data (`jaxsense.estimate`): `xhat(xi, t)` as a
    space–time image (signed, a diverging colour scale symmetric about 0), the sensor
    tracks drawn over it in black, and beside it the filter's own error bound
    `sqrt(tr(M P))` over time.

    Arguments:
        times (ArrayLike): the sample times, shape `(k,)`.
        points (ArrayLike): the positions `xi` of the field's values, shape `(p,)`.
        field (ArrayLike): the estimate there, shape `(k, p)`.
        error_bounds (ArrayLike): `sqrt(tr(M P))` at the times, shape `(k,)`.
        tracks (ArrayLike | None): the sensors' positions, shape `(k, m)`; `None`: none.
        title (str | None): the figure's title (default: a plain description).

    Returns:
        (matplotlib.figure.Figure): the figure (two panels and a colour bar).

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> times, points = np.linspace(0.0, 1.0, 5), np.linspace(0.0, 1.0, 9)
        >>> fig = plot.figure_estimate(times, points, np.outer(1 - times, np.sin(np.pi * points)),
        ...                            np.linspace(0.1, 0.05, 5), np.full((5, 1), 0.5))
        >>> len(fig.axes), len(fig.axes[0].lines)  # image, bound, colour bar; one track
        (3, 1)
        >>> plt.close(fig)
    """
    times, points = np.asarray(times), np.asarray(points)
    field = np.asarray(field)
    fig, (ax, right) = plt.subplots(
        1, 2, figsize=(9.0, 4.2), gridspec_kw={"width_ratios": (2.2, 1.0)}
    )
    peak = max(float(np.max(np.abs(field))), 1e-300)
    image = ax.pcolormesh(
        points, times, field, cmap="RdBu_r", vmin=-peak, vmax=peak, shading="auto"
    )
    if tracks is not None:
        paths = np.asarray(tracks).reshape(len(times), -1)
        for k in range(paths.shape[1]):
            ax.plot(paths[:, k], times, color="k", linewidth=1.2)
    ax.set_xlabel(r"$\xi$")
    ax.set_ylabel("t")
    ax.set_title(r"estimate $\hat x(\xi, t)$, sensor tracks (black)", fontsize="small")
    fig.colorbar(image, ax=ax, label=r"$\hat x$")
    right.plot(times, np.asarray(error_bounds), color="C0")
    right.set_xlabel("t")
    right.set_ylabel(r"$\sqrt{\mathrm{tr}(M P)}$")
    right.set_title("the filter's own error bound", fontsize="small")
    right.set_ylim(bottom=0.0)
    fig.suptitle(title or f"Estimate from recorded data ({NONDIMENSIONAL})")
    fig.tight_layout()
    return fig
