"""Figures: the one package that imports matplotlib.

Each `plot_*` function draws on `ax` (a new figure when `ax is None`) and returns the
artists it drew; the array-level ones take plain arrays, for users' own results. Each
`figure_*` function builds one whole figure of a study from its results and returns the
`Figure`. The line's (`_line`: the array-level `plot_*`, the figures of the paper's study,
the sweeps and the comparisons) and the plane's (`_plane`: a planar field, a run's
snapshots and its animation) are written apart; every name is read from here,
`jaxsense.plot`, as it was while the figures were one module.

A wing: nothing numerical imports it (tests/test_architecture.py).
"""

from __future__ import annotations

# Every public name of the one module `jaxsense/plot.py` was, the imported ones included
# (`plot.plt`, `plot.np`: users' scripts and the tests read them); tests/test_plot.py
# checks that none is lost.
from ._line import (  # noqa: F401
    POLICY_LABELS,
    SENSOR_LAYOUTS,
    STYLES,
    Z95,
    LogNorm,
    figure_2_1,
    figure_4_1,
    figure_4_2,
    figure_4_3,
    figure_4_4,
    figure_4_5,
    figure_case2_direction,
    figure_comparison,
    figure_design_histories,
    figure_estimate,
    figure_filter_comparison,
    figure_gain_sweep,
    figure_noisy_error_norms,
    figure_noisy_paths,
    figure_quadrature,
    figure_sensor_count,
    figure_space_time,
    figure_speed_sweep,
    np,
    paired_difference,
    plot_against_speed,
    plot_band,
    plot_comparison_ratios,
    plot_curves,
    plot_error_norms,
    plot_field,
    plot_grouped_bars,
    plot_sensor_paths,
    plot_space_time,
    plot_tracks,
    plt,
    profiles,
)
from ._plane import (  # noqa: F401
    animate_plane,
    animate_plane_estimate,
    figure_plane_compare,
    figure_plane_estimate,
    figure_plane_snapshots,
    plot_plane_field,
)
