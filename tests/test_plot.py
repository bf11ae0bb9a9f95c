"""The array-level plot functions: what they draw is the data they are given."""

import matplotlib.pyplot as plt
import numpy as np

from jaxsense import plot

LABELS = {"case1": "Case 1", "rhc": "receding horizon", "fixed-optimal": "placed"}


def test_plot_against_speed_draws_each_policy_and_the_reference():
    fig, ax = plt.subplots()
    speeds = [0.05, 0.2, 2.0]
    values = {"case1": [3.0, 2.0, 1.0], "rhc": [2.5, 2.0, 1.5]}
    lines = plot.plot_against_speed(speeds, values, LABELS, ("fixed-optimal", 2.2), ax=ax)
    assert [line.get_label() for line in lines] == ["Case 1", "receding horizon", "placed"]
    for line, name in zip(lines[:2], values, strict=True):
        np.testing.assert_array_equal(line.get_xdata(), speeds)
        np.testing.assert_array_equal(line.get_ydata(), values[name])
        assert line.get_color() == plot.STYLES[name]["color"]
    np.testing.assert_array_equal(lines[2].get_ydata(), [2.2, 2.2])
    assert ax.get_xscale() == "log"
    plt.close(fig)


def test_plot_grouped_bars_puts_every_value_on_its_bar():
    fig, ax = plt.subplots()
    values = {"C*": [0.031, 0.030], "Kalman": [0.029, 0.028]}
    artists = plot.plot_grouped_bars(["fixed", "path"], values, ax=ax)
    heights = [[bar.get_height() for bar in bars] for bars in artists]
    assert heights == [values["C*"], values["Kalman"]]
    texts = sorted(text.get_text() for text in ax.texts)
    assert texts == sorted(f"{v:.4f}" for series in values.values() for v in series)
    plt.close(fig)
