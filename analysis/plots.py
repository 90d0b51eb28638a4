"""Paper-quality figures of closed-loop runs (PNG, 150 dpi, headless Agg backend).

Each function takes the traces of one scenario (one per controller) or metric rows, writes
one PNG to ``path`` and returns the path. A controller keeps the same colour in every
figure (:func:`controller_color`).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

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


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_paths(
    traces: Sequence[Trace],
    path: str | Path,
    background: Callable[[plt.Axes], None] | None = None,
    title: str | None = None,
) -> Path:
    """Plan view: the reference path (dashed black, from the first trace) and each
    controller's true path (x, y in m), with start markers, at equal aspect.

    ``background(ax)``, if given, draws a map (e.g. mine tunnels) before anything else.
    """
    _check(traces)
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


def _plot_series(
    traces: Sequence[Trace],
    path: str | Path,
    series: Callable[[Trace], list[np.ndarray]],
    ylabels: Sequence[str],
) -> Path:
    """Stacked subplots against time, one per entry of ``ylabels``; ``series(trace)``
    returns the matching list of arrays."""
    _check(traces)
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
    return _plot_series(traces, path, errors, labels)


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
