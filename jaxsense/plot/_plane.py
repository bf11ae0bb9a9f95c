"""The plane's figures: a planar field with the vehicles' supports and tracks, the
snapshots of a run (the field, the estimate and the error) and its animation.

Array-level: every function takes plain arrays (a `PlaneTrajectory`'s fields, as the
`jaxsense plane animate` command passes them), so it reads no result type.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


def _axes(ax):
    if ax is None:
        _, ax = plt.subplots()
    return ax


def _with_boundary(field) -> np.ndarray:
    """Interior-node values `[Nx, Ny]` padded with the Dirichlet zeros of the boundary."""
    return np.pad(np.asarray(field), 1)


def plot_plane_field(
    field,
    extent,
    ax=None,
    *,
    positions=None,
    tracks=None,
    radius=None,
    title=None,
    color="w",
    **kwargs,
):
    """A planar field given at the interior nodes (`[Nx, Ny]`, `i` along x) over
    `extent = (lx, ly)`, with the sensors' supports at `positions` (`[m, 2]`, circles of
    `radius`) and their `tracks` (`[k, m, 2]`), drawn in `color`. Returns the image.

    Arguments:
        field (ArrayLike): the values at the interior nodes, shape `(Nx, Ny)` (`i` along x); the
            boundary's zeros are added.
        extent (tuple[float, float]): the domain's size `(lx, ly)`, in units of length.
        ax (matplotlib.axes.Axes | None): the axes to draw on; `None` (default): a new figure's.
        positions (ArrayLike | None): the sensor centres, shape `(m, 2)`, in units of length; `None`
            (default): none drawn.
        tracks (ArrayLike | None): the sensor tracks, shape `(k, m, 2)`, in units of length; `None`
            (default): none drawn.
        radius (float | None): the supports' radius, in units of length (circles around
            `positions`); `None` (default): no circles.
        title (str | None): the axes' title; `None` (default): none.
        color (str): the colour of the sensors, circles and tracks (default `"w"`).
        **kwargs (Any): passed to `ax.imshow` (`cmap`, `vmin`, `vmax`, ...).

    Returns:
        (matplotlib.image.AxesImage): the `AxesImage`.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> field = np.outer(np.hanning(8)[1:-1], np.hanning(8)[1:-1])  # [Nx, Ny] = [6, 6]
        >>> image = plot.plot_plane_field(field, (1.0, 1.0), positions=[(0.5, 0.5)], radius=0.1)
        >>> image.get_array().shape  # with the boundary's zeros
        (8, 8)
        >>> len(image.axes.patches)  # the support's circle
        1
        >>> plt.close(image.figure)
    """
    ax = _axes(ax)
    lx, ly = extent
    kwargs = {"cmap": "viridis", "origin": "lower", "extent": (0, lx, 0, ly), **kwargs}
    image = ax.imshow(_with_boundary(field).T, interpolation="bilinear", **kwargs)
    if tracks is not None:
        tracks = np.asarray(tracks)
        for k in range(tracks.shape[1]):
            ax.plot(tracks[:, k, 0], tracks[:, k, 1], color=color, lw=1.0, alpha=0.8)
    if positions is not None:
        for k, (x, y) in enumerate(np.asarray(positions)):
            ax.plot(x, y, "o", color=color, ms=4, mec="k")
            if radius is not None:
                ax.add_patch(plt.Circle((x, y), radius, fill=False, color=color, lw=1.0, ls="--"))
            ax.annotate(str(k + 1), (x, y), color=color, xytext=(4, 4), textcoords="offset points")
    ax.set_xlim(0, lx)
    ax.set_ylim(0, ly)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title)
    return image


NONDIMENSIONAL = "nondimensional units"


def _scales(states, errors, j, scale: str):
    """The colour scales (vmin, vmax) of the field, the estimate and the error at save `j`.

    `scale="frame"`: each save its own, so a decaying field stays visible to the end; the
    field and the estimate share theirs (one save's two images compare by colour), the
    error's is symmetric. `scale="run"`: one scale for the whole run (frames compare, but
    late frames fade out)."""
    if scale not in ("frame", "run"):
        raise ValueError(f"scale={scale!r} is invalid: use 'frame' or 'run'")
    states, errors = np.asarray(states), np.asarray(errors)
    estimates = states - errors
    pick = (lambda a: a[j]) if scale == "frame" else (lambda a: a)
    both = np.stack([pick(states), pick(estimates)])
    top = float(np.abs(both).max()) or 1.0
    low = min(0.0, float(both.min()))
    etop = float(np.abs(pick(errors)).max()) or 1.0
    return [(low, top), (low, top), (-etop, etop)]


_PANELS = (
    ("field x", {"cmap": "viridis", "color": "w"}),
    ("estimate x̂", {"cmap": "viridis", "color": "w"}),
    ("error e = x − x̂", {"cmap": "RdBu_r", "color": "k"}),
)


def _panel_fields(states, errors):
    states, errors = np.asarray(states), np.asarray(errors)
    return (states, states - errors, errors)


def _colour_bar_axes(ax):
    # A thin axes at the right of `ax`, inside its figure slot, reused frame after frame.
    return ax.inset_axes((1.04, 0.0, 0.05, 1.0))


def _draw_panel(fig, ax, cax, values, extent, tracks, j, radius, title, limits, style, ticks):
    """One panel of save `j`: the field with the vehicles and their tracks so far, and
    its colour bar in `cax` (`ticks`: the bar's label size)."""
    vmin, vmax = limits
    image = plot_plane_field(
        values,
        extent,
        ax,
        positions=tracks[j],
        tracks=tracks[: j + 1],
        radius=radius,
        title=title,
        vmin=vmin,
        vmax=vmax,
        **style,
    )
    bar = fig.colorbar(image, cax=cax)
    bar.ax.tick_params(labelsize=ticks)
    bar.formatter.set_powerlimits((-2, 3))


def figure_plane_snapshots(
    times, states, errors, tracks, extent, radius, indices, *, scale="frame", title=None
):
    """Rows: the field, the estimate and the error; columns: the saves at `indices`, each
    with the vehicles' supports and their tracks so far, and its own colour bar.

    `scale="frame"` (default): the colour scale follows each save (the field and the
    estimate of a save share one, the error's is symmetric about 0), so the late, small
    error stays visible; `scale="run"`: one scale per row for the whole run. `title`: the
    figure's title (the study and layout); the model's nondimensional units are said in it.

    Arguments:
        times (ArrayLike): the save times, shape `(k,)`, in units of time.
        states (ArrayLike): the true field at the interior nodes, shape `(k, Nx, Ny)`.
        errors (ArrayLike): the error `x - xhat`, shape `(k, Nx, Ny)`.
        tracks (ArrayLike): the sensor positions, shape `(k, m, 2)`, in units of length.
        extent (tuple[float, float]): the domain's size `(lx, ly)`, in units of length.
        radius (float | None): the supports' radius, in units of length (or `None`: no circles).
        indices (Sequence[int]): the saves drawn, a sequence of indices into `times`, one column
            each.
        scale (str): `"frame"` (default) or `"run"` (above).
        title (str | None): the figure's title; `None` (default): a generic one.

    Returns:
        (matplotlib.figure.Figure): three rows and a column per index.

    Raises:
        ValueError: if `scale` is not `"frame"` or `"run"`.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> times = np.arange(4.0)
        >>> shape = np.outer(np.hanning(8)[1:-1], np.hanning(8)[1:-1])  # [Nx, Ny] = [6, 6]
        >>> states = np.stack([shape * 0.5**j for j in range(4)])  # [k, Nx, Ny], decaying
        >>> tracks = np.full((4, 1, 2), 0.5)  # [k, m, 2]: one vehicle at the centre
        >>> fig = plot.figure_plane_snapshots(times, states, 0.5 * states, tracks, (1.0, 1.0),
        ...                                   0.1, indices=[0, 3])
        >>> sorted(ax.get_title() for ax in fig.axes if ax.get_title())[:2]
        ['error e = x − x̂, t = 0', 'error e = x − x̂, t = 3']
        >>> plt.close(fig)
    """
    fig, axes = plt.subplots(
        3,
        len(indices),
        figsize=(3.3 * len(indices) + 0.4, 9.2),
        squeeze=False,
        gridspec_kw={"wspace": 0.55, "hspace": 0.32},
    )
    tracks = np.asarray(tracks)
    fields = _panel_fields(states, errors)
    for c, j in enumerate(indices):
        limits = _scales(states, errors, j, scale)
        for r, ((name, style), values, (vmin, vmax)) in enumerate(
            zip(_PANELS, fields, limits, strict=True)
        ):
            ax = axes[r][c]
            _draw_panel(
                fig,
                ax,
                _colour_bar_axes(ax),
                values[j],
                extent,
                tracks,
                j,
                radius,
                f"{name}, t = {times[j]:.3g}",
                (vmin, vmax),
                style,
                "x-small",
            )
            ax.title.set_fontsize("small")
    head = title or "field, estimate and error of one run"
    scope = "colour scale per save" if scale == "frame" else "one colour scale per row"
    fig.suptitle(f"{head}\n({scope}; {NONDIMENSIONAL})", fontsize="medium")
    fig.subplots_adjust(left=0.04, right=0.95, top=0.9, bottom=0.04)
    return fig


def animate_plane(
    times, states, errors, tracks, extent, radius, *, fps: int = 10, scale="frame", title=None
):
    """A `matplotlib.animation.FuncAnimation` of the field, the estimate and the error
    side by side, with the vehicles and their tracks (one frame per save) and a colour bar
    per panel; `scale` and `title` as in `figure_plane_snapshots` (default: the colour
    scale follows each frame).

    Arguments:
        times (ArrayLike): the save times, shape `(k,)`, in units of time.
        states (ArrayLike): the true field at the interior nodes, shape `(k, Nx, Ny)`.
        errors (ArrayLike): the error `x - xhat`, shape `(k, Nx, Ny)`.
        tracks (ArrayLike): the sensor positions, shape `(k, m, 2)`, in units of length.
        extent (tuple[float, float]): the domain's size `(lx, ly)`, in units of length.
        radius (float | None): the supports' radius, in units of length (or `None`: no circles).
        fps: frames per second of the animation (default 10).
        scale (str): `"frame"` (default) or `"run"`, as in `figure_plane_snapshots`.
        title (str | None): the figure's title; `None` (default): a generic one.

    Returns:
        (matplotlib.animation.FuncAnimation): the `FuncAnimation`, `k` frames (keep a reference to
            it while it plays or saves).

    Raises:
        ValueError: if `scale` is not `"frame"` or `"run"`.

    Examples:

        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> times = np.arange(4.0)
        >>> shape = np.outer(np.hanning(8)[1:-1], np.hanning(8)[1:-1])  # [Nx, Ny] = [6, 6]
        >>> states = np.stack([shape * 0.5**j for j in range(4)])  # [k, Nx, Ny], decaying
        >>> tracks = np.full((4, 1, 2), 0.5)  # [k, m, 2]: one vehicle at the centre
        >>> animation = plot.animate_plane(times, states, 0.5 * states, tracks, (1.0, 1.0), 0.1)
        >>> fig = plt.gcf()  # the animation's figure
        >>> [ax.get_title() for ax in fig.axes[:3]]
        ['field x', 'estimate x̂', 'error e = x − x̂']
        >>> import pathlib
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     path = pathlib.Path(folder) / "run.gif"
        ...     animation.save(path, writer="pillow", dpi=30)
        ...     print(path.stat().st_size > 0)
        True
        >>> plt.close(fig)
    """
    from matplotlib.animation import FuncAnimation

    fields = _panel_fields(states, errors)
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 5.0), gridspec_kw={"wspace": 0.45})
    fig.subplots_adjust(left=0.04, right=0.94, top=0.8, bottom=0.08)
    bars = [_colour_bar_axes(ax) for ax in axes]
    tracks = np.asarray(tracks)
    head = title or "field, estimate and error of one run"
    scope = "colour scale per frame" if scale == "frame" else "one colour scale"

    def draw(j):
        limits = _scales(states, errors, j, scale)
        for ax, cax, (name, style), values, (vmin, vmax) in zip(
            axes, bars, _PANELS, fields, limits, strict=True
        ):
            # The last frame's artists go, not the axes (`ax.clear()` would take its
            # colour bar's inset axes with it).
            for artist in [*ax.images, *ax.lines, *ax.patches, *ax.texts]:
                artist.remove()
            cax.clear()
            _draw_panel(
                fig,
                ax,
                cax,
                values[j],
                extent,
                tracks,
                j,
                radius,
                name,
                (vmin, vmax),
                style,
                "small",
            )
        fig.suptitle(f"{head}\nt = {times[j]:.3g} ({scope}; {NONDIMENSIONAL})")
        return []

    draw(0)
    return FuncAnimation(fig, draw, frames=len(times), interval=1000 / fps, blit=False)


def figure_plane_compare(times, error_means: dict, *, runs=None, title=None):
    """The comparison of guidance laws per observer: `error_means[(policy, observer)]` is
    the mean ‖e(t)‖ at `times` (as `jaxsense plane compare` writes it in
    plane_compare.json's "error_mean", keyed "policy, observer").

    One column per observer. Top row: the mean ‖e(t)‖ (log scale), the fixed vehicles
    highlighted and the other laws faded; bottom row: each law's difference from the fixed
    vehicles' curve (same observer, same noise), where laws whose curves coincide above
    come apart. One legend below the panels; `title` names the study and layout, and the
    model's nondimensional units are said in it.

    Arguments:
        times (ArrayLike): the save times, shape `(k,)`, in units of time.
        error_means: `{(policy, observer): mean ||e(t)||}` (or keys `"policy, observer"`),
            each of shape `(k,)`.
        runs (int | None): the number of runs averaged, for the titles; `None` (default): not said.
        title (str | None): the figure's title; `None` (default): a generic one.

    Returns:
        (matplotlib.figure.Figure): two rows and a column per observer.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> t = np.linspace(0.0, 1.0, 5)
        >>> means = {"fixed, kalman": np.exp(-t), "case2, kalman": np.exp(-t) + 0.01 * t}
        >>> fig = plot.figure_plane_compare(t, means, runs=8, title="my study")
        >>> fig.axes[0].get_title(), fig.axes[0].get_yscale()
        ('observer: kalman (mean of 8 runs)', 'log')
        >>> plt.close(fig)
    """
    from ._line import _legend_below, _style

    error_means = {
        (tuple(k.split(", ", 1)) if isinstance(k, str) else tuple(k)): np.asarray(v)
        for k, v in error_means.items()
    }
    observers = list(dict.fromkeys(o for _, o in error_means))
    fig, axes = plt.subplots(
        2, len(observers), figsize=(4.8 * len(observers), 6.6), squeeze=False, sharex=True
    )
    for c, observer in enumerate(observers):
        top, bottom = axes[0][c], axes[1][c]
        means = {p: v for (p, o), v in error_means.items() if o == observer}
        base = means.get("fixed")
        for policy, values in means.items():
            style = _style(policy)
            if policy == "fixed":
                top.plot(times, values, **{**style, "linewidth": 2.0, "zorder": 3})
            else:
                faded = {**style, "linewidth": 1.0, "alpha": 0.45, "label": "_faded"}
                top.plot(times, values, **faded)
                if base is not None:
                    bottom.plot(times, values - base, **style)
        top.set_yscale("log")
        heading = f"observer: {observer}"
        top.set_title(heading + (f" (mean of {runs} runs)" if runs else ""), fontsize="medium")
        bottom.axhline(0.0, **{**_style("fixed"), "linewidth": 1.5})
        bottom.set_xlabel("t")
        bottom.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    axes[0][0].set_ylabel("mean ‖e(t)‖ (L2)")
    axes[1][0].set_ylabel("mean ‖e(t)‖ − fixed vehicles'")
    head = title or "guidance laws compared"
    fig.suptitle(f"{head} ({NONDIMENSIONAL})", fontsize="medium")
    _legend_below(fig, axes, ncol=3)
    return fig


def figure_plane_estimate(
    times, estimates, error_bounds, tracks, extent, radius, indices, *, title=None
):
    """The field estimated from recorded data in the plane (`jaxsense.estimate`): the
    estimate `x̂` at the saves `indices` (one column each, its own colour scale, the
    vehicles' supports and tracks so far), and the filter's own error bound `√tr(M P)`
    over time below them.

    Arguments:
        times (ArrayLike): the sample times, shape `(k,)`.
        estimates (ArrayLike): the estimate at the interior nodes, shape `(k, Nx, Ny)`.
        error_bounds (ArrayLike): `√tr(M P)` at the times, shape `(k,)`.
        tracks (ArrayLike): the sensor positions, shape `(k, m, 2)`.
        extent (tuple[float, float]): the domain's size `(lx, ly)`.
        radius (float | None): the supports' radius (or `None`: no circles).
        indices (Sequence[int]): the samples drawn, one column each.
        title (str | None): the figure's title; `None` (default): a plain description.

    Returns:
        (matplotlib.figure.Figure): a row of snapshots and the bound's panel.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> times = np.arange(4.0)
        >>> shape = np.outer(np.hanning(8)[1:-1], np.hanning(8)[1:-1])  # [Nx, Ny] = [6, 6]
        >>> estimates = np.stack([shape * 0.5**j for j in range(4)])
        >>> fig = plot.figure_plane_estimate(times, estimates, np.linspace(0.2, 0.1, 4),
        ...                                  np.full((4, 1, 2), 0.5), (1.0, 1.0), 0.1, [0, 3])
        >>> [ax.get_title() for ax in fig.axes[:2]]
        ['estimate x̂, t = 0', 'estimate x̂, t = 3']
        >>> plt.close(fig)
    """
    estimates, tracks = np.asarray(estimates), np.asarray(tracks)
    columns = len(indices)
    fig = plt.figure(figsize=(3.3 * columns + 0.4, 6.6))
    grid = fig.add_gridspec(2, columns, height_ratios=(1.4, 1.0), wspace=0.55, hspace=0.35)
    panels = [fig.add_subplot(grid[0, c]) for c in range(columns)]
    for ax, j in zip(panels, indices, strict=True):
        top = float(np.abs(estimates[j]).max()) or 1.0
        low = min(0.0, float(estimates[j].min()))
        name = f"estimate x̂, t = {times[j]:.3g}"
        _draw_panel(fig, ax, _colour_bar_axes(ax), estimates[j], extent, tracks, j, radius,
                    name, (low, top), _PANELS[1][1], "x-small")  # fmt: skip
        ax.title.set_fontsize("small")
    bound = fig.add_subplot(grid[1, :])
    bound.plot(times, np.asarray(error_bounds), color="C0")
    bound.set_xlabel("t")
    bound.set_ylabel("√tr(M P)")
    bound.set_ylim(bottom=0.0)
    bound.set_title("the filter's own error bound (its reduced covariance)", fontsize="small")
    head = title or "field estimated from recorded data"
    fig.suptitle(f"{head}\n(colour scale per sample; {NONDIMENSIONAL})", fontsize="medium")
    fig.subplots_adjust(left=0.06, right=0.93, top=0.88, bottom=0.08)
    return fig


def animate_plane_estimate(times, estimates, tracks, extent, radius, *, fps=10, title=None):
    """A `matplotlib.animation.FuncAnimation` of the field estimated from recorded data in
    the plane: `x̂` at every sample (its own colour scale) with the vehicles and their
    tracks so far.

    Arguments:
        times (ArrayLike): the sample times, shape `(k,)`.
        estimates (ArrayLike): the estimate at the interior nodes, shape `(k, Nx, Ny)`.
        tracks (ArrayLike): the sensor positions, shape `(k, m, 2)`.
        extent (tuple[float, float]): the domain's size `(lx, ly)`.
        radius (float | None): the supports' radius (or `None`: no circles).
        fps (int): frames per second (default 10).
        title (str | None): the figure's title; `None` (default): a plain description.

    Returns:
        (matplotlib.animation.FuncAnimation): `k` frames (keep a reference while it saves).

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")  # no window: this example draws in memory
        >>> import matplotlib.pyplot as plt
        >>> import numpy as np
        >>> from jaxsense import plot
        >>> shape = np.outer(np.hanning(8)[1:-1], np.hanning(8)[1:-1])  # [Nx, Ny] = [6, 6]
        >>> estimates = np.stack([shape * 0.5**j for j in range(3)])
        >>> animation = plot.animate_plane_estimate(np.arange(3.0), estimates,
        ...                                         np.full((3, 1, 2), 0.5), (1.0, 1.0), 0.1)
        >>> plt.gcf().axes[0].get_title()
        'estimate x̂'
        >>> plt.close(plt.gcf())
    """
    from matplotlib.animation import FuncAnimation

    estimates, tracks = np.asarray(estimates), np.asarray(tracks)
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    fig.subplots_adjust(left=0.1, right=0.86, top=0.84, bottom=0.08)
    head = title or "field estimated from recorded data"
    # The first frame's artists, updated in place frame after frame (one image, one track
    # line, one marker and one circle per vehicle): redrawing them was most of the time.
    image = plot_plane_field(estimates[0], extent, ax, positions=tracks[0], tracks=tracks[:1],
                             radius=radius, title="estimate x̂", **_PANELS[1][1])  # fmt: skip
    bar = fig.colorbar(image, cax=_colour_bar_axes(ax))
    bar.formatter.set_powerlimits((-2, 3))
    m = tracks.shape[1]
    paths, markers = ax.lines[:m], ax.lines[m:]
    circles, labels = list(ax.patches), list(ax.texts)

    def draw(j):
        top = float(np.abs(estimates[j]).max()) or 1.0
        image.set_data(_with_boundary(estimates[j]).T)
        image.set_clim(min(0.0, float(estimates[j].min())), top)
        for k in range(m):
            paths[k].set_data(tracks[: j + 1, k, 0], tracks[: j + 1, k, 1])
            markers[k].set_data([tracks[j, k, 0]], [tracks[j, k, 1]])
            labels[k].xy = tuple(tracks[j, k])
            if circles:
                circles[k].center = tuple(tracks[j, k])
        fig.suptitle(f"{head}\nt = {times[j]:.3g} (colour scale per frame; {NONDIMENSIONAL})",
                     fontsize="medium")  # fmt: skip
        return []

    draw(0)
    return FuncAnimation(fig, draw, frames=len(times), interval=1000 / fps, blit=False)
