"""Aggregation against numpy, the table renderers, metric-row CSV and the figures."""

import io

import numpy as np
import pytest
from rich.console import Console
from scipy import stats

from analysis.metrics import METRIC_COLUMNS, compute_metrics
from analysis.plots import (
    controller_color,
    plot_controls,
    plot_errors,
    plot_metric_curve,
    plot_paths,
)
from analysis.tables import (
    aggregate,
    aggregate_nested,
    format_number,
    interquartile_mean,
    latex_escape,
    print_table,
    read_metrics_csv,
    render_csv,
    render_latex,
    render_markdown,
    render_text,
    rich_table,
    write_metrics_csv,
)
from analysis.trace import TRACE_COLUMNS, Trace

RNG = np.random.default_rng(5)
ROWS = [
    {
        "controller": c,
        "scenario": "circle",
        "seed": s,
        "terrain": terrain,
        "pos_iae": RNG.uniform(1, 3) * (1 + i),
        "tvu": RNG.uniform(5, 9),
        "wall_contacts": s % 2,
    }
    for i, c in enumerate(["td3_lstm", "nmpc", "pi"])
    for terrain in ("dry", "mud")
    for s in range(4)
]


def values(controller, metric, terrain=None):
    return np.array(
        [
            r[metric]
            for r in ROWS
            if r["controller"] == controller and terrain in (None, r["terrain"])
        ]
    )


# --- aggregation ----------------------------------------------------------------------


def test_aggregate_matches_numpy_and_keeps_first_seen_order():
    groups = aggregate(ROWS, confidence=0.95)
    assert [g.key["controller"] for g in groups] == ["td3_lstm", "nmpc", "pi"]
    assert list(groups[0].mean) == ["pos_iae", "tvu", "wall_contacts"]  # seed excluded
    for g in groups:
        v = values(g.key["controller"], "pos_iae")
        assert g.n == 8
        assert g.mean["pos_iae"] == pytest.approx(np.mean(v), rel=1e-12)
        assert g.std["pos_iae"] == pytest.approx(np.std(v, ddof=1), rel=1e-12)
        low, high = stats.t.interval(0.95, len(v) - 1, loc=np.mean(v), scale=stats.sem(v))
        assert g.half_width["pos_iae"] == pytest.approx((high - low) / 2, rel=1e-9)


def test_aggregate_by_two_keys():
    groups = aggregate(ROWS, by=("controller", "terrain"), metrics=["tvu"])
    assert [tuple(g.key.values()) for g in groups][:3] == [
        ("td3_lstm", "dry"),
        ("td3_lstm", "mud"),
        ("nmpc", "dry"),
    ]
    g = groups[3]
    assert g.n == 4
    assert g.mean["tvu"] == pytest.approx(np.mean(values("nmpc", "tvu", "mud")))


def test_single_run_has_nan_std_and_mean_only_cell():
    groups = aggregate(ROWS[:1], metrics=["pos_iae"])
    assert np.isnan(groups[0].std["pos_iae"])
    assert "±" not in render_markdown(groups)


# --- renderers ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("x", "text"),
    [
        (1.23456, "1.23"),
        (0.012345, "0.0123"),
        (123.456, "123"),
        (12345.6, "12346"),
        (0.0, "0"),
        (-2.5e-5, "-2.50e-05"),
        (float("nan"), "nan"),
    ],
)
def test_format_number(x, text):
    assert format_number(x, sig=3) == text


def test_markdown_contains_mean_pm_std():
    groups = aggregate(ROWS, metrics=["pos_iae", "tvu"])
    md = render_markdown(groups)
    lines = md.splitlines()
    assert lines[0] == "| controller | n | pos_iae | tvu |"
    assert lines[1] == "| --- | --: | --: | --: |"
    v = values("nmpc", "tvu")
    cell = f"{format_number(np.mean(v))} ± {format_number(np.std(v, ddof=1))}"
    assert cell in lines[3] and lines[3].startswith("| nmpc | 8 |")


def test_latex_escapes_and_bolds_lowest():
    groups = aggregate(ROWS, metrics=["pos_iae", "tvu"])
    tex = render_latex(groups)
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    assert r"pos\_iae" in tex and r"td3\_lstm" in tex and "pos_iae" not in tex
    means = {g.key["controller"]: g.mean["tvu"] for g in groups}
    best = min(means, key=means.get)
    best_line = next(line for line in tex.splitlines() if line.startswith(latex_escape(best)))
    assert rf"\textbf{{{format_number(means[best])} $\pm$" in best_line
    assert tex.count(r"\textbf") == 2  # one per column
    # td3_lstm has the lowest pos_iae by construction (factor 1 vs 2 and 3)
    assert r"td3\_lstm & 8 & \textbf{" in tex


def test_latex_higher_is_better_bolds_largest():
    rows = [{"controller": "a", "min_clearance": 0.1}, {"controller": "b", "min_clearance": 0.5}]
    tex = render_latex(aggregate(rows))
    assert r"b & 1 & \textbf{0.500}" in tex


def test_csv_has_separate_mean_std_columns():
    groups = aggregate(ROWS, metrics=["pos_iae"], confidence=0.95)
    header, first, *_ = render_csv(groups).splitlines()
    assert header == "controller,n,pos_iae_mean,pos_iae_std,pos_iae_ci95"
    fields = first.split(",")
    assert float(fields[2]) == groups[0].mean["pos_iae"]
    assert float(fields[3]) == groups[0].std["pos_iae"]


def test_text_and_rich_tables():
    groups = aggregate(ROWS, metrics=["pos_iae"])
    text = render_text(groups)
    assert text.splitlines()[0].split() == ["controller", "n", "pos_iae"]
    assert len(text.splitlines()) == 2 + len(groups)
    assert rich_table(groups).row_count == len(groups)
    buffer = io.StringIO()
    print_table(groups, console=Console(file=buffer, force_terminal=False))
    assert buffer.getvalue() == text


# --- metric-row CSV -------------------------------------------------------------------


def test_metrics_csv_round_trip(tmp_path):
    n = 150
    cols = {name: np.zeros(n) for name in TRACE_COLUMNS}
    cols["t"] = np.arange(n) * 0.1
    cols["x_ref"] = np.linspace(0.0, 1.0, n)
    cols["step_ms"] = np.linspace(1.0, 3.0, n)
    trace = Trace(**cols, controller="nmpc", scenario="mine", seed=2, solver_failures=1)
    rows = [compute_metrics(trace, extra={"min_clearance": 0.31}), compute_metrics(trace)]
    path = write_metrics_csv(rows, tmp_path / "metrics.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header == [*METRIC_COLUMNS, "min_clearance"]
    back = read_metrics_csv(path)
    assert back[0] == rows[0]
    assert back[1] == {**rows[1], "min_clearance": None}
    assert isinstance(back[0]["seed"], int) and isinstance(back[0]["pos_iae"], float)


# --- plots ----------------------------------------------------------------------------


def demo_traces():
    t = np.arange(120) * 0.1
    traces = []
    for k, name in enumerate(["nmpc", "td3_lstm"]):
        cols = {name_: np.zeros_like(t) for name_ in TRACE_COLUMNS}
        cols.update(
            t=t,
            x_ref=np.cos(0.3 * t),
            y_ref=np.sin(0.3 * t),
            psi_ref=0.3 * t + np.pi / 2,
            v_ref=np.full_like(t, 0.3),
            omega_ref=np.full_like(t, 0.3),
        )
        cols.update(
            x=cols["x_ref"] + 0.05 * (k + 1),
            y=cols["y_ref"],
            psi=cols["psi_ref"] - 0.1,
            v=np.full_like(t, 0.28),
            u_v=0.3 + 0.01 * np.sin(t),
            u_omega=np.cos(t),
        )
        traces.append(Trace(**cols, controller=name, scenario="circle", seed=0))
    return traces


def is_png(path):
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_plots_write_png_files(tmp_path):
    traces = demo_traces()
    drawn = []

    def background(ax):
        drawn.append(ax)
        ax.axhspan(-0.2, 0.2, color="0.9")

    paths = [
        plot_paths(traces, tmp_path / "paths.png", background=background, title="circle"),
        plot_errors(traces, tmp_path / "errors.png"),
        plot_controls(traces, tmp_path / "controls.png"),
    ]
    assert drawn, "background callable was not used"
    for path in paths:
        assert is_png(path), path


def test_plot_metric_curve(tmp_path):
    rows = [
        {"controller": c, "beta_scale": b, "seed": s, "pos_rmse": b * (i + 1) + 0.01 * s}
        for i, c in enumerate(["pi", "sac"])
        for b in (0.5, 1.0, 1.5)
        for s in range(3)
    ]
    path = plot_metric_curve(
        rows,
        "beta_scale",
        "pos_rmse",
        tmp_path / "beta.png",
        xlabel=r"$\beta$ scale (-)",
        ylabel="position RMSE (m)",
    )
    assert is_png(path)


def test_plots_reject_empty_input(tmp_path):
    with pytest.raises(ValueError, match="at least one"):
        plot_errors([], tmp_path / "x.png")


def test_controller_colors_fixed_and_distinct():
    assert controller_color("nmpc") == controller_color("NMPC") == "#1f77b4"
    assert controller_color("td3-lstm") == controller_color("td3_lstm")
    assert controller_color("my_new_ctrl") == controller_color("my_new_ctrl")
    names = ["nmpc", "smc", "pi", "ppo", "ddpg", "td3", "sac", "ppo_lstm", "sac_lstm"]
    assert len({controller_color(n) for n in names}) == len(names)


def test_nested_aggregate_is_over_unit_means_and_iqm_is_the_middle_half():
    # three training seeds with two evaluation runs each: unit means 1, 2, 6
    values = {0: (0.5, 1.5), 1: (2.0, 2.0), 2: (5.0, 7.0)}
    rows = [
        {"agent": "a", "seed_of_training": u, "m": v} for u, pair in values.items() for v in pair
    ]
    (g,) = aggregate_nested(rows, ("agent",), "seed_of_training", "m", confidence=0.95)
    means = np.array([1.0, 2.0, 6.0])
    assert g.unit_means == {0: 1.0, 1: 2.0, 2: 6.0} and g.mean == pytest.approx(3.0)
    assert g.half_width == pytest.approx(stats.t.ppf(0.975, 2) * means.std(ddof=1) / np.sqrt(3))
    assert g.worst == 6.0 and g.n_runs == 6
    # IQM of (0.5, 1.5, 2, 2, 5, 7): 25 % of 6 is 1.5 runs trimmed per side; scipy trims
    # whole runs (one each side), so the mean of the middle four
    assert g.iqm == pytest.approx(np.mean([1.5, 2.0, 2.0, 5.0]))
    assert interquartile_mean(np.arange(8.0)) == pytest.approx(np.mean([2.0, 3.0, 4.0, 5.0]))


def test_log_t_interval_is_the_exponentiated_t_interval_of_the_logs():
    from analysis.tables import log_t_interval

    wall = np.array([1.0, 2.0, 12.0])  # minutes: spread wide, as training wall times are
    centre, low, high = log_t_interval(wall, 0.95)
    logs = np.log(wall)
    half = stats.t.ppf(0.975, 2) * logs.std(ddof=1) / np.sqrt(3)
    assert centre == pytest.approx(np.exp(logs.mean()))
    assert (low, high) == pytest.approx((np.exp(logs.mean() - half), np.exp(logs.mean() + half)))
    # the plain t-interval of these reaches below 0; this one cannot
    assert wall.mean() - stats.t.ppf(0.975, 2) * stats.sem(wall) < 0 < low
    assert log_t_interval([4.0], 0.95) == (4.0, 4.0, 4.0)
    assert all(np.isnan(log_t_interval([1.0, 0.0], 0.95)))
