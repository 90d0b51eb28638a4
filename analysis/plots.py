"""Paper-quality figures of closed-loop runs (PNG, 150 dpi, headless Agg backend).

Each function takes the traces of one scenario (one per controller) or metric rows, writes
one PNG to ``path`` and returns the path. A controller keeps the same colour in every
figure (:func:`controller_color`). Paths, errors and controls of up to
:data:`SMALL_MULTIPLES_ABOVE` controllers are overlaid in one axes; more are drawn as small
multiples, one panel per controller with the reference and the :data:`BASELINE` in grey
behind it. :func:`plot_scoreboard` condenses a whole study into one table of colours.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402
from matplotlib.colors import TwoSlopeNorm  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.textpath import TextPath  # noqa: E402

from analysis.metrics import tracking_errors  # noqa: E402
from analysis.tables import aggregate  # noqa: E402
from analysis.trace import Trace  # noqa: E402

DPI = 150
"""Resolution of saved figures (dots per inch)."""

CONTROLLER_COLORS: dict[str, str] = {
    "nmpc": "#1f77b4",
    "smc": "#ff7f0e",
    "pi": "#2ca02c",
    "ppo": "#d62728",
    "ppo_lstm": "#8b1a1a",
    "ddpg": "#9467bd",
    "ddpg_lstm": "#4b2c83",
    "td3": "#8c564b",
    "td3_lstm": "#4e2f28",
    "sac": "#e377c2",
    "sac_lstm": "#a0307f",
}
"""Fixed colour per known controller name; LSTM variants are darker shades of their base."""

FALLBACK_COLORS: tuple[str, ...] = tuple(
    "#7f7f7f #bcbd22 #17becf #393b79 #637939 #8c6d31 #843c39 #7b4173".split()
)
"""Colours for other names, picked by a stable hash (CRC-32) of the name."""


SMALL_MULTIPLES_ABOVE = 4
"""Figures of more controllers than this get one panel per controller instead of an overlay."""

BASELINE = "nmpc"
"""The controller drawn in grey behind every small-multiple panel, and the scoreboard's unit."""

GREY = "#8f8f8f"
"""The baseline's colour in small multiples (drawn wide, behind)."""
REFERENCE_GREY = "#303030"
"""The reference's colour in small multiples (drawn thin and dashed)."""
GRID_COLUMNS = 4
"""Panels per row of the small-multiple path figure."""


def controller_color(name: str) -> str:
    """Colour of controller ``name``, the same in every figure and every process."""
    key = name.lower().replace("-", "_")
    if key in CONTROLLER_COLORS:
        return CONTROLLER_COLORS[key]
    return FALLBACK_COLORS[zlib.crc32(key.encode()) % len(FALLBACK_COLORS)]


def _label(trace: Trace, index: int) -> str:
    return trace.controller or f"run {index}"


def _check(traces: Sequence[Trace]) -> None:
    if not traces:
        raise ValueError("need at least one trace to plot")


def _save(
    fig: plt.Figure, path: str | Path, legend_margin: float = 0.0, margins: dict | None = None
) -> Path:
    """Lay out, write and close. Without ``margins``, matplotlib's tight layout keeping
    ``legend_margin`` inches free at the bottom; with them, :func:`_fixed_layout` (a small
    multiple's tight layout measures every tick of every panel and took most of its time)."""
    path = Path(path)
    if margins is None:
        fig.tight_layout(rect=(0.0, legend_margin / fig.get_figheight(), 1.0, 1.0))
    else:
        _fixed_layout(fig, **{**margins, "bottom": margins["bottom"] + legend_margin})
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _fixed_layout(fig, left, bottom, right, top, wspace, hspace) -> None:
    """Margins ``left``, ``bottom``, ``right``, ``top`` and gaps ``wspace`` (between
    columns), ``hspace`` (between rows), all in inches, for a figure of one grid of panels."""
    width, height = fig.get_size_inches()
    grid = fig.axes[0].get_subplotspec().get_gridspec()
    nrows, ncols = grid.get_geometry()
    panel_w = (width - left - right - wspace * (ncols - 1)) / ncols
    panel_h = (height - bottom - top - hspace * (nrows - 1)) / nrows
    fig.subplots_adjust(
        left=left / width,
        right=1.0 - right / width,
        bottom=bottom / height,
        top=1.0 - top / height,
        wspace=wspace / panel_w,
        hspace=hspace / panel_h,
    )


def plot_paths(
    traces: Sequence[Trace],
    path: str | Path,
    background: Callable[[plt.Axes], None] | None = None,
    title: str | None = None,
) -> Path:
    """Plan view: the reference path (dashed black, from the first trace) and each
    controller's true path (x, y in m), with start markers, at equal aspect.

    ``background(ax)``, if given, draws a map (e.g. mine tunnels) before anything else.
    More than :data:`SMALL_MULTIPLES_ABOVE` traces: one panel per controller (x, y in m,
    shared axes), the reference dashed and the :data:`BASELINE` solid, both grey, behind.
    """
    _check(traces)
    if len(traces) > SMALL_MULTIPLES_ABOVE:
        return _paths_small_multiples(traces, path, background, title)
    fig, ax = plt.subplots(figsize=(6.0, 5.0))
    if background is not None:
        background(ax)
    ref = traces[0]
    ax.plot(ref.x_ref, ref.y_ref, "k--", lw=1.2, label="reference")
    ax.plot(ref.x_ref[0], ref.y_ref[0], "k^", ms=7, label="reference start")
    for i, trace in enumerate(traces):
        color = controller_color(_label(trace, i))
        ax.plot(trace.x, trace.y, color=color, lw=1.4, label=_label(trace, i))
        ax.plot(trace.x[0], trace.y[0], "o", color=color, ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    if title:
        ax.set_title(title)
    return _save(fig, path)


def _baseline(traces: Sequence[Trace]) -> Trace | None:
    return next((t for t in traces if t.controller == BASELINE), None)


def _paths_small_multiples(traces, path, background, title) -> Path:
    n = len(traces)
    ncols = min(GRID_COLUMNS, n)
    nrows = -(-n // ncols)
    width = 2.9  # in, of one panel
    fig, grid = plt.subplots(
        nrows, ncols, sharex=True, sharey=True, squeeze=False, figsize=(width * ncols, 3.0 * nrows)
    )
    ref, base = traces[0], _baseline(traces)
    for i, (ax, trace) in enumerate(zip(grid.flat, traces)):
        if background is not None:
            background(ax)
        if base is not None and trace is not base:
            ax.plot(base.x, base.y, color=GREY, lw=1.5)
        ax.plot(ref.x_ref, ref.y_ref, "--", color=REFERENCE_GREY, lw=0.8)
        color = controller_color(_label(trace, i))
        ax.plot(trace.x, trace.y, color=color, lw=1.3)
        ax.plot(trace.x[0], trace.y[0], "o", color=color, ms=4)
        ax.set_title(_label(trace, i), color=color, fontsize=10, fontweight="bold", pad=3)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    _finish_grid(grid, n, "x (m)", "y (m)")
    (x0, x1), (y0, y1) = grid[0, 0].get_xlim(), grid[0, 0].get_ylim()  # shared by all panels
    aspect = float(np.clip((y1 - y0) / (x1 - x0), 0.3, 3.0))
    fig.set_size_inches(width * ncols, nrows * ((width - 0.5) * aspect + 0.75) + 0.8)
    if title:
        fig.suptitle(title, x=0.02, ha="left", fontsize=11)
    top = 0.55 if title else 0.3  # room for the figure's and the first row's titles
    margins = dict(left=0.6, bottom=0.5, right=0.15, top=top, wspace=0.15, hspace=0.45)
    return _save_with_key(fig, path, base is not None, "reference", margins)


def _finish_grid(grid: np.ndarray, n: int, xlabel: str, ylabel: str) -> None:
    """Hide the panels after the first ``n``; label the outer axes, tick labels under the
    lowest panel of every column."""
    nrows, ncols = grid.shape
    for ax in grid.flat:
        ax.set_xlabel("")  # a background may have labelled every panel
        ax.set_ylabel("")
    for ax in grid.flat[n:]:
        ax.set_visible(False)
    for col in range(min(ncols, n)):
        lowest = grid[(n - 1 - col) // ncols, col]  # the last used row of this column
        lowest.xaxis.set_tick_params(labelbottom=True)
        lowest.set_xlabel(xlabel)
    for row in range(nrows):
        grid[row, 0].set_ylabel(ylabel)


def _series_small_multiples(traces, path, series, ylabels, zero_line: bool) -> Path:
    """Rows = controllers, columns = quantities; the baseline grey behind each panel."""
    n, m = len(traces), len(ylabels)
    fig, grid = plt.subplots(
        n, m, sharex=True, sharey="col", squeeze=False, figsize=(3.6 * m + 0.6, 0.92 * n + 0.9)
    )
    base = _baseline(traces)
    base_values = series(base) if base is not None else None
    for row, trace in enumerate(traces):
        name, color = _label(trace, row), controller_color(_label(trace, row))
        for col, values in enumerate(series(trace)):
            ax = grid[row, col]
            if base_values is not None and trace is not base:
                ax.plot(base.t, base_values[col], color=GREY, lw=1.2)
            if zero_line:
                ax.axhline(0.0, color=REFERENCE_GREY, ls="--", lw=0.7)
            ax.plot(trace.t, values, color=color, lw=1.0)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
            ax.ticklabel_format(axis="y", useOffset=False)
        grid[row, 0].set_ylabel(
            name, rotation=0, ha="right", va="center", color=color, fontsize=9, fontweight="bold"
        )
    for col, ylabel in enumerate(ylabels):
        grid[0, col].set_title(ylabel, fontsize=9)
        grid[-1, col].set_xlabel("time t (s)", fontsize=9)
    names = max(_text_width_in(_label(t, i), 9) for i, t in enumerate(traces))
    margins = dict(left=names + 0.65, bottom=0.45, right=0.15, top=0.3, wspace=0.45, hspace=0.1)
    return _save_with_key(
        fig, path, base is not None, "reference (zero error)" if zero_line else "", margins
    )


def _save_with_key(fig, path, baseline_drawn: bool, reference: str, margins: dict) -> Path:
    """Save a small-multiple figure with a key to its grey lines at the bottom, laid out
    with ``margins`` (:func:`_fixed_layout`)."""
    handles = [Line2D([], [], color=REFERENCE_GREY, ls="--", lw=1.0, label=reference)]
    handles = handles if reference else []
    if baseline_drawn:
        handles.append(Line2D([], [], color=GREY, lw=1.5, label=f"{BASELINE}, behind each panel"))
    if not handles:
        return _save(fig, path, margins=margins)
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False)
    return _save(fig, path, legend_margin=0.3, margins=margins)


def _plot_series(
    traces: Sequence[Trace],
    path: str | Path,
    series: Callable[[Trace], list[np.ndarray]],
    ylabels: Sequence[str],
    zero_line: bool = False,
) -> Path:
    """Stacked subplots against time, one per entry of ``ylabels``; ``series(trace)``
    returns the matching list of arrays. More than :data:`SMALL_MULTIPLES_ABOVE` traces:
    one row of panels per controller; ``zero_line`` draws y = 0 (the reference of an error)."""
    _check(traces)
    if len(traces) > SMALL_MULTIPLES_ABOVE:
        return _series_small_multiples(traces, path, series, ylabels, zero_line)
    fig, grid = plt.subplots(
        len(ylabels), 1, sharex=True, squeeze=False, figsize=(7.0, 2.2 * len(ylabels))
    )
    axes = grid[:, 0]
    for i, trace in enumerate(traces):
        style = {"color": controller_color(_label(trace, i)), "lw": 1.2}
        for ax, values in zip(axes, series(trace), strict=True):
            ax.plot(trace.t, values, label=_label(trace, i), **style)
    for ax, ylabel in zip(axes, ylabels, strict=True):
        ax.set_ylabel(ylabel)
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t (s)")
    axes[0].legend(loc="best", fontsize="small", ncol=min(len(traces), 4))
    return _save(fig, path)


def plot_errors(traces: Sequence[Trace], path: str | Path) -> Path:
    """Tracking errors against time (true state): position e_p (m), wrapped orientation
    e_psi (rad) and speed e_v (m/s), in three stacked subplots."""

    def errors(trace: Trace) -> list[np.ndarray]:
        e = tracking_errors(trace)
        return [e["pos"], e["psi"], e["v"]]

    labels = [
        "position error $e_p$ (m)",
        r"orientation error $e_\psi$ (rad)",
        "speed error $e_v$ (m/s)",
    ]
    return _plot_series(traces, path, errors, labels, zero_line=True)


def plot_controls(traces: Sequence[Trace], path: str | Path) -> Path:
    """Applied commands against time: u_v (m/s) and u_omega (rad/s)."""
    labels = ["linear speed $u_v$ (m/s)", r"yaw rate $u_\omega$ (rad/s)"]
    return _plot_series(traces, path, lambda tr: [tr.u_v, tr.u_omega], labels)


def plot_metric_curve(
    rows: Sequence[dict],
    x_key: str,
    metric: str,
    path: str | Path,
    by: str = "controller",
    xlabel: str | None = None,
    ylabel: str | None = None,
) -> Path:
    """A metric against a swept parameter (e.g. the slip-coefficient scale beta), one line
    per controller: mean over seeds with +-1 sample std error bars.

    Parameters
    ----------
    rows : sequence of dict
        Metric rows holding ``by``, ``x_key`` and ``metric``.
    x_key, metric : str
        Columns for the horizontal and vertical axes.
    by : str
        Column naming the line (default the controller).
    xlabel, ylabel : str, optional
        Axis labels with units; default the column names.
    """
    if not rows:
        raise ValueError("need at least one metric row to plot")
    lines: dict[str, list[tuple[float, float, float]]] = {}
    for g in aggregate(rows, by=(by, x_key), metrics=[metric]):
        std = 0.0 if np.isnan(g.std[metric]) else g.std[metric]
        lines.setdefault(str(g.key[by]), []).append((g.key[x_key], g.mean[metric], std))
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for name, points in lines.items():
        x, mean, std = np.array(sorted(points), dtype=float).T
        ax.errorbar(
            x,
            mean,
            yerr=std,
            color=controller_color(name),
            marker="o",
            ms=4,
            capsize=3,
            lw=1.2,
            label=name,
        )
    ax.set_xlabel(xlabel or x_key)
    ax.set_ylabel(ylabel or metric)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)


def relative_scores(
    rows: Sequence[dict],
    column: Callable[[dict], str],
    metric: str = "pos_rmse",
    baseline: str = BASELINE,
) -> tuple[list[str], list[str], np.ndarray, dict[str, float]]:
    """Mean ``metric`` of each controller over its seeds divided by the baseline's mean in
    the same column: ``r = mean_c / mean_baseline`` (1 = as good as the baseline).

    Returns
    -------
    controllers, columns : list of str
        In first-seen order.
    ratios : array (len(controllers), len(columns))
        NaN where a controller or the baseline has no run in that column, or the
        baseline's mean is 0.
    baseline_means : dict
        The baseline's mean per column (NaN where it did not run).
    """
    sums: dict[tuple[str, str], list[float]] = {}
    for row in rows:
        sums.setdefault((str(row["controller"]), column(row)), []).append(float(row[metric]))
    controllers = list(dict.fromkeys(c for c, _ in sums))
    columns = list(dict.fromkeys(k for _, k in sums))
    means = {key: float(np.mean(values)) for key, values in sums.items()}
    base = {k: means.get((baseline, k), np.nan) for k in columns}
    ratios = np.full((len(controllers), len(columns)), np.nan)
    for i, c in enumerate(controllers):
        for j, k in enumerate(columns):
            if (c, k) in means and base[k] > 0:
                ratios[i, j] = means[c, k] / base[k]
    return controllers, columns, ratios, base


def plot_scoreboard(
    rows: Sequence[dict],
    path: str | Path,
    column: str | Callable[[dict], str] = "scenario",
    metric: str = "pos_rmse",
    baseline: str = BASELINE,
    unit: str = "m",
    title: str | None = None,
) -> Path:
    """Controllers x tests: each cell the controller's mean ``metric`` over seeds relative
    to ``baseline``'s in that column (:func:`relative_scores`), written in the cell and
    coloured on a diverging map centred at 1 in log2 (blue better, red worse; the colour
    saturates at 1/8 and 8). The baseline's own row gives its mean in ``unit``.

    Parameters
    ----------
    rows : sequence of dict
        Metric rows with ``controller`` and ``metric``.
    column : str or callable
        The row key naming the column, or ``row -> label``.
    """
    if not rows:
        raise ValueError("need at least one metric row for a scoreboard")
    key = column if callable(column) else (lambda row: str(row[column]))
    controllers, columns, ratios, base = relative_scores(rows, key, metric, baseline)
    log_r = np.log2(ratios)
    finite = np.abs(log_r[np.isfinite(log_r)])
    limit = float(np.clip(finite.max() if finite.size else 1.0, 1.0, 3.0))
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="#f0f0f0")
    nrows, ncols = ratios.shape
    fig, ax = plt.subplots(figsize=(max(5.0, 0.72 * ncols + 2.4), 0.34 * nrows + 1.9))
    image = ax.imshow(
        np.ma.masked_invalid(log_r),
        cmap=cmap,
        aspect="auto",
        norm=TwoSlopeNorm(vcenter=0.0, vmin=-limit, vmax=limit),
    )
    for (i, j), r in np.ndenumerate(ratios):
        text, style = _cell(r, base[columns[j]], controllers[i] == baseline, limit)
        ax.text(j, i, text, ha="center", va="center", fontsize=8, **style)
    ax.set_yticks(range(nrows), controllers, fontsize=9)
    for label, name in zip(ax.get_yticklabels(), controllers):
        label.set_color(controller_color(name))
    ax.set_xticks(
        range(ncols), columns, fontsize=8, rotation=35, ha="right", rotation_mode="anchor"
    )
    ax.set_xticks(np.arange(ncols + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(nrows + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", lw=1.5)
    ax.tick_params(which="minor", length=0)
    ticks = [t for t in (-3, -2, -1, 0, 1, 2, 3) if abs(t) <= limit]
    bar = fig.colorbar(image, ax=ax, ticks=ticks, fraction=0.035, pad=0.015)
    bar.ax.set_yticklabels([f"{2.0**t:g}" for t in ticks], fontsize=8)
    bar.set_label(f"{metric} / {baseline}'s {metric}", fontsize=9)
    default = (
        f"{metric} relative to {baseline} (< 1: better); {baseline}'s row: "
        f"its own {metric}" + (f" ({unit})" if unit else "")
    )
    # a figure title from the left edge, wrapped to the figure's width (less margins), so
    # that a scoreboard of two controllers keeps its whole title
    wrapped = fit_title(title or default, fig.get_figwidth() - 0.3, 10)
    fig.set_figheight(fig.get_figheight() + 0.17 * wrapped.count("\n"))
    fig.suptitle(wrapped, x=0.02, ha="left", fontsize=10)
    return _save(fig, path)


def fit_title(text: str, width_in: float, fontsize: float) -> str:
    """``text`` wrapped at word boundaries into lines no wider than ``width_in`` inches at
    ``fontsize`` points, each line measured in the default font (a word longer than the
    width gets a line of its own), so a small figure's title is not cut off."""
    lines: list[str] = []
    for word in text.split():
        joined = f"{lines[-1]} {word}" if lines else word
        if lines and _text_width_in(joined, fontsize) <= width_in:
            lines[-1] = joined
        else:
            lines.append(word)
    return "\n".join(lines)


def _text_width_in(text: str, fontsize: float) -> float:
    """Width of ``text`` drawn at ``fontsize`` points in the default font, inches."""
    return TextPath((0.0, 0.0), text, size=fontsize).get_extents().width / 72.0


def _cell(ratio: float, base: float, is_baseline: bool, limit: float) -> tuple[str, dict]:
    """Text and text style of one scoreboard cell (white on strongly coloured cells)."""
    if is_baseline and np.isfinite(base):
        return f"{base:.3g}", {"weight": "bold"}
    if not np.isfinite(ratio):
        return "n/a", {"color": "#777777"}
    text = f"{ratio:.2f}" if ratio < 9.995 else f"{ratio:.1f}"
    return text, {"color": "white" if abs(np.log2(ratio)) > 0.55 * limit else "black"}


def plot_performance_profiles(
    profiles: Mapping[str, tuple[np.ndarray, np.ndarray]],
    taus: np.ndarray,
    path: str | Path,
    xlabel: str,
    title: str = "",
) -> Path:
    """Draw each controller's profile (``name -> (profile, band)`` of
    :func:`analysis.statistics.performance_profile`) against ``taus`` with its band
    shaded; returns the path."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, (profile, band) in profiles.items():
        color = controller_color(name)
        ax.plot(taus, profile, color=color, label=name, linewidth=1.5)
        ax.fill_between(taus, band[0], band[1], color=color, alpha=0.15, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of runs below the threshold")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize="small", frameon=False)
    path = Path(path)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path
