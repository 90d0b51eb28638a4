"""The scoreboard and the small multiples: values, colours and layout read off the figure.

Each plot function hands its finished figure to ``analysis.plots._save``; the tests wrap
that function to keep the figure, so what is checked is what gets drawn.
"""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_hex

from analysis import plots
from analysis.trace import TRACE_COLUMNS, Trace
from scenarios.suite_report import column_label

NAMES = ["pi", "smc", "nmpc", "ppo", "td3_lstm", "sac_lstm"]


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions save, in order (saved all the same)."""
    figures = []
    save = plots._save

    def keep(fig, path, **kwargs):
        figures.append(fig)
        return save(fig, path, **kwargs)

    monkeypatch.setattr(plots, "_save", keep)
    return figures


def circle_traces(names):
    """Each controller on a circle of radius 1 m, offset outwards by 2 cm more than the last."""
    t = np.arange(200) * 0.1
    traces = []
    for k, name in enumerate(names):
        cols = {c: np.zeros_like(t) for c in TRACE_COLUMNS}
        cols.update(
            t=t,
            x_ref=np.cos(0.2 * t),
            y_ref=np.sin(0.2 * t),
            psi_ref=0.2 * t + np.pi / 2,
            v_ref=np.full_like(t, 0.2),
            omega_ref=np.full_like(t, 0.2),
        )
        radius = 1.0 + 0.02 * (k + 1)
        cols.update(
            x=radius * np.cos(0.2 * t),
            y=radius * np.sin(0.2 * t),
            psi=cols["psi_ref"],
            v=np.full_like(t, 0.2),
            u_v=np.full_like(t, 0.2 + 0.01 * k),
            u_omega=np.full_like(t, 0.2),
        )
        traces.append(Trace(**cols, controller=name, scenario="circle", seed=0))
    return traces


def score_rows():
    """pos_rmse = base * factor * (1 + 0.1 seed) for two seeds: the seed mean is 1.05 x."""
    factor = {"nmpc": 1.0, "pi": 0.5, "ppo": 2.0, "sac_lstm": 8.0}
    base = {"lemniscate": 0.02, "square": 0.04}
    return [
        {
            "controller": c,
            "test": test,
            "variant": "nominal",
            "seed": s,
            "pos_rmse": base[test] * f * (1 + 0.1 * s),
        }
        for test in base
        for c, f in factor.items()
        for s in (0, 1)
        if not (c == "ppo" and test == "square")
    ]


# --- scoreboard ---------------------------------------------------------------------------


def test_relative_scores_are_ratios_of_seed_means():
    controllers, columns, ratios, base = plots.relative_scores(score_rows(), column_label)
    assert controllers == ["nmpc", "pi", "ppo", "sac_lstm"]
    assert columns == ["lemniscate", "square"]
    np.testing.assert_allclose(ratios[:, 0], [1.0, 0.5, 2.0, 8.0], rtol=1e-12)
    assert np.isnan(ratios[2, 1])  # ppo did not run the square
    assert base["square"] == pytest.approx(0.04 * 1.05, rel=1e-12)


def test_relative_scores_without_the_baseline_are_nan():
    rows = [r for r in score_rows() if not (r["controller"] == "nmpc" and r["test"] == "square")]
    _, _, ratios, base = plots.relative_scores(rows, column_label)
    assert np.isnan(base["square"]) and np.all(np.isnan(ratios[:, 1]))


def test_scoreboard_writes_each_ratio_and_colours_it_around_one(drawn, tmp_path):
    path = plots.plot_scoreboard(score_rows(), tmp_path / "score.png", column=column_label)
    assert path.stat().st_size > 1000
    ax = drawn[0].axes[0]
    texts = [t.get_text() for t in ax.texts]  # row-major: nmpc, pi, ppo, sac_lstm x 2 tests
    assert texts == ["0.021", "0.042", "0.50", "0.50", "2.00", "n/a", "8.00", "8.00"]
    image = ax.images[0]
    values = image.get_array()
    assert image.norm(0.0) == pytest.approx(0.5)  # ratio 1 is the centre of the map
    np.testing.assert_allclose(values[:, 0], np.log2([1.0, 0.5, 2.0, 8.0]), atol=1e-12)
    blue, red = image.cmap(image.norm(values[1, 0])), image.cmap(image.norm(values[3, 0]))
    assert blue[2] > blue[0] and red[0] > red[2]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["lemniscate", "square"]


def test_scoreboard_needs_rows(tmp_path):
    with pytest.raises(ValueError, match="at least one"):
        plots.plot_scoreboard([], tmp_path / "x.png")


# --- small multiples ----------------------------------------------------------------------


def lines_of(ax):
    return [(to_hex(line.get_color()), line.get_linestyle()) for line in ax.get_lines()]


@pytest.mark.parametrize("n", [1, 4])
def test_few_controllers_are_overlaid_in_one_axes(drawn, tmp_path, n):
    plots.plot_paths(circle_traces(NAMES[:n]), tmp_path / "p.png")
    assert len(drawn[0].axes) == 1


def test_many_controllers_get_one_path_panel_each_with_nmpc_and_reference_behind(drawn, tmp_path):
    traces = circle_traces(NAMES)
    plots.plot_paths(traces, tmp_path / "p.png", title="circle")
    axes = [ax for ax in drawn[0].axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == NAMES
    grey, reference = to_hex(plots.GREY), to_hex(plots.REFERENCE_GREY)
    nmpc = traces[NAMES.index("nmpc")]
    for ax, name in zip(axes, NAMES):
        styles = lines_of(ax)
        assert (reference, "--") in styles
        assert ((grey, "-") in styles) == (name != "nmpc")
        assert (to_hex(plots.controller_color(name)), "-") in styles
        if name != "nmpc":  # the grey line is the nmpc's path, drawn before the controller's
            np.testing.assert_array_equal(ax.get_lines()[0].get_xdata(), nmpc.x)
    assert len(drawn[0].axes) == 8  # a 4 x 2 grid, two panels hidden
    assert axes[0].get_shared_x_axes().joined(axes[0], axes[-1])


def test_many_controllers_get_one_row_of_error_panels_each(drawn, tmp_path):
    traces = circle_traces(NAMES)
    plots.plot_errors(traces, tmp_path / "e.png")
    axes = np.array(drawn[0].axes).reshape(len(NAMES), 3)
    assert [row[0].get_ylabel() for row in axes] == NAMES
    for row, name in zip(axes, NAMES):
        for ax in row:
            styles = lines_of(ax)
            assert ((to_hex(plots.GREY), "-") in styles) == (name != "nmpc")
        position = row[0].get_lines()[-1].get_ydata()
        offset = 0.02 * (NAMES.index(name) + 1)
        np.testing.assert_allclose(position, offset, atol=1e-12)  # e_p of a concentric circle
    assert axes[0, 0].get_shared_y_axes().joined(axes[0, 0], axes[-1, 0])


def test_controls_small_multiples_have_no_reference_line(drawn, tmp_path):
    plots.plot_controls(circle_traces(NAMES), tmp_path / "c.png")
    axes = drawn[0].axes
    assert len(axes) == 2 * len(NAMES)
    assert all(style != "--" for ax in axes for _, style in lines_of(ax))
