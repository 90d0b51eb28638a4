"""Robustness curves: a tracking metric against a disturbance's level, one panel per
controller, and the level at which each controller first fails.

Rows are metric rows (:func:`analysis.metrics.compute_metrics`) with the columns
``controller``, ``reference``, ``disturbance``, ``level`` and ``seed`` added. A curve is
the mean over seeds at each level with a band from the lowest to the highest seed.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from analysis.plots import DPI, GREY, controller_color  # noqa: E402
from harness.commands import UsageError  # noqa: E402

RECORD = "robustness.json"
REFERENCES = ("lemniscate", "square")
#: Mean pos_rmse over seeds (m) above which a controller counts as failing to track.
FAILURE_RMSE = 0.5
#: Disturbances that grow as their level falls.
DESCENDING = ("track_gain",)

#: Line style of each reference in a panel.
REFERENCE_STYLES = {"lemniscate": "-", "square": "--"}


def curves(rows: Sequence[dict], metric: str = "pos_rmse") -> dict[tuple, tuple]:
    """``{(controller, reference): (levels, mean, low, high)}`` of ``metric`` over seeds,
    levels ascending (arrays); ``low`` and ``high`` are the seeds' minimum and maximum."""
    values: dict[tuple, dict[float, list[float]]] = {}
    for row in rows:
        key = (row["controller"], row["reference"])
        values.setdefault(key, {}).setdefault(float(row["level"]), []).append(row[metric])
    out = {}
    for key, by_level in values.items():
        levels = sorted(by_level)
        samples = [np.asarray(by_level[x], dtype=float) for x in levels]
        out[key] = (
            np.array(levels),
            np.array([s.mean() for s in samples]),
            np.array([s.min() for s in samples]),
            np.array([s.max() for s in samples]),
        )
    return out


def first_failure(levels, means, threshold: float, descending: bool = False) -> float | None:
    """The first level, going from the nominal one, whose mean exceeds ``threshold`` (None
    if none does); ``descending`` for disturbances that grow as the level falls (a track
    gain of 1 is nominal, 0.5 the worst)."""
    order = np.argsort(levels)[::-1] if descending else np.argsort(levels)
    for k in order:
        if means[k] > threshold:
            return float(levels[k])
    return None


def plot_robustness(
    rows: Sequence[dict],
    path: str | Path,
    title: str,
    level_label: str,
    threshold: float,
    metric: str = "pos_rmse",
    descending: bool = False,
) -> Path:
    """Small multiples, one panel per controller (in the rows' order): ``metric`` against
    the level, one line per reference with its band over seeds, the failure threshold
    dashed in grey. Panels share both axes; the y axis is logarithmic when the values span
    more than a factor of 20. ``descending``: the level axis runs from high to low, so that
    the disturbance grows to the right (a track gain from 1 down to 0.5)."""
    data = curves(rows, metric)
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    references = list(dict.fromkeys(r["reference"] for r in rows))
    n_cols = min(4, len(controllers))
    n_rows = math.ceil(len(controllers) / n_cols)
    fig, grid = plt.subplots(
        n_rows,
        n_cols,
        figsize=(3.0 * n_cols, 2.4 * n_rows + 0.6),
        sharex=True,
        sharey=True,
        squeeze=False,
    )
    for ax, name in zip(grid.flat, controllers):
        for ref in references:
            if (name, ref) not in data:
                continue
            levels, mean, low, high = data[name, ref]
            style = REFERENCE_STYLES.get(ref, ":")
            color = controller_color(name)
            ax.plot(levels, mean, style, color=color, marker="o", ms=3, label=ref)
            ax.fill_between(levels, low, high, color=color, alpha=0.2, lw=0)
        ax.axhline(threshold, color=GREY, ls=":", lw=1)
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in grid.flat[len(controllers) :]:
        ax.set_visible(False)
    values = [v for *_, low, high in data.values() for v in (*low, *high) if v > 0]
    if values and max(values) / min(values) > 20:
        grid[0, 0].set_yscale("log")
    if descending:
        grid[0, 0].invert_xaxis()
    for ax in grid[-1]:
        ax.set_xlabel(level_label, fontsize=8)
    for ax in grid[:, 0]:
        ax.set_ylabel(f"{metric} (m)" if metric.startswith("pos") else metric, fontsize=8)
    handles = [
        Line2D([], [], color="black", ls=REFERENCE_STYLES.get(r, ":"), label=r) for r in references
    ]
    handles.append(Line2D([], [], color=GREY, ls=":", label=f"failure: {threshold:g}"))
    fig.legend(handles=handles, loc="lower center", fontsize=8, ncol=len(handles))
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path = Path(path)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def read_sweep(folder: Path) -> tuple[list[dict], str]:
    """The rows of the finished sweep in ``folder`` (its robustness.csv, values as text)
    and the command that made it (from robustness.json); UsageError if there is none."""
    path = Path(folder) / "robustness.csv"
    if not path.is_file():
        raise UsageError(
            f"{folder}: no robustness.csv (make one with python -m scenarios.robustness "
            f"--out {folder})"
        )
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    try:
        record = json.loads((Path(folder) / RECORD).read_text())
    except (OSError, ValueError):
        record = {}
    return rows, record.get("command", "python -m scenarios.robustness")


def failure_table(rows: list[dict], reference: str, threshold: float) -> str:
    """Markdown: per controller (rows' order) and disturbance, the first level at which the
    mean pos_rmse over seeds on ``reference`` exceeds ``threshold``; "ok" if none does up to
    the strongest level run, "-" if the disturbance was not run."""
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    swept = list(dict.fromkeys(r["disturbance"] for r in rows))
    lines = [
        "| controller | " + " | ".join(swept) + " |",
        "|---|" + "---|" * len(swept),
    ]
    for name in controllers:
        cells = []
        for disturbance in swept:
            picked = [
                r for r in rows if r["disturbance"] == disturbance and r["reference"] == reference
            ]
            data = curves(picked).get((name, reference))
            if data is None or len(data[0]) < 2:
                cells.append("-")
                continue
            levels, means, *_ = data
            failed = first_failure(levels, means, threshold, disturbance in DESCENDING)
            cells.append("ok" if failed is None else f"{failed:g}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
