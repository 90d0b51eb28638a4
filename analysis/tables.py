"""Aggregate per-run metric rows over seeds and render them as tables.

A *metric row* is the dict returned by :func:`analysis.metrics.compute_metrics` (plus any
extra metrics). :func:`aggregate` groups rows by a key such as ``("controller",)`` or
``("controller", "terrain")`` and returns, per group and metric, the mean, the sample
standard deviation (ddof = 1, over seeds) and optionally the half-width of a Student-t
confidence interval. Renderers turn the groups into terminal text, Markdown, CSV or LaTeX.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import stats as st

from analysis.metrics import METRIC_COLUMNS

TEXT_COLUMNS: tuple[str, ...] = ("controller", "scenario")
"""Metric-row columns always read back as strings."""

NOT_AGGREGATED: tuple[str, ...] = ("seed",)
"""Numeric metric-row columns that are identifiers, not metrics."""

HIGHER_IS_BETTER: tuple[str, ...] = ("min_clearance",)
"""Metrics whose best value is the largest; every other metric is best when lowest."""


@dataclass(frozen=True)
class GroupStats:
    """Statistics of every metric over the runs (seeds) of one group.

    Attributes
    ----------
    key : the grouping values, e.g. ``{"controller": "pi"}``.
    n : number of rows in the group.
    mean, std : per-metric mean and sample standard deviation (ddof = 1; NaN when n = 1).
    half_width : per-metric half-width of the ``confidence`` t-interval, or None.
    confidence : confidence level of ``half_width`` (e.g. 0.95), or None.
    """

    key: dict
    n: int
    mean: dict[str, float]
    std: dict[str, float]
    half_width: dict[str, float] | None = None
    confidence: float | None = None


def metric_names(rows: Iterable[dict], by: Sequence[str] = ("controller",)) -> list[str]:
    """Numeric columns of ``rows`` in first-seen order, without the grouping keys and
    identifiers (:data:`NOT_AGGREGATED`)."""
    names: dict[str, None] = {}
    for row in rows:
        for name, value in row.items():
            numeric = isinstance(value, int | float | np.number) and not isinstance(value, bool)
            if numeric and name not in by and name not in NOT_AGGREGATED:
                names.setdefault(name)
    return list(names)


def group_rows(rows: Iterable[dict], by: Sequence[str]) -> dict[tuple, list[dict]]:
    """Split ``rows`` by the values of the columns ``by``, keeping first-seen group order."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row[name] for name in by), []).append(row)
    return groups


def t_half_width(values: np.ndarray, confidence: float) -> float:
    """Half-width of the Student-t confidence interval of the mean,
    t_{(1+c)/2, n-1} s / sqrt(n), with s the sample std; NaN for n < 2."""
    n = values.size
    if n < 2:
        return math.nan
    return float(st.t.ppf(0.5 * (1.0 + confidence), n - 1) * np.std(values, ddof=1) / np.sqrt(n))


def log_t_interval(values, confidence: float = 0.95) -> tuple[float, float, float]:
    """Geometric mean and confidence interval of strictly positive ``values``, from the
    Student-t interval of their logarithms::

        g = exp(m),  [exp(m - h), exp(m + h)],  m = mean(ln x),
        h = t_{(1+c)/2, n-1} s_ln / sqrt(n),  s_ln = std(ln x, ddof = 1)

    An interval for the geometric mean (the median of a log-normal spread), in the values'
    unit; unlike the t-interval of the plain mean it never reaches below 0, as wall times,
    step counts and errors cannot. ``(g, g, g)`` for one value; all NaN if there is none
    or any value is <= 0 or not finite."""
    x = np.asarray(values, dtype=float)
    if x.size == 0 or not np.all(np.isfinite(x)) or np.any(x <= 0):
        return math.nan, math.nan, math.nan
    logs = np.log(x)
    m = float(np.mean(logs))
    h = t_half_width(logs, confidence) if x.size > 1 else 0.0
    return math.exp(m), math.exp(m - h), math.exp(m + h)


def _summarise(values: np.ndarray, confidence: float | None) -> tuple[float, float, float]:
    mean = float(np.mean(values)) if values.size else math.nan
    std = float(np.std(values, ddof=1)) if values.size > 1 else math.nan
    half = t_half_width(values, confidence) if confidence is not None else math.nan
    return mean, std, half


def aggregate(
    rows: Sequence[dict],
    by: Sequence[str] = ("controller",),
    metrics: Sequence[str] | None = None,
    confidence: float | None = None,
) -> list[GroupStats]:
    """Mean and standard deviation of each metric per group, groups in first-seen order.

    Parameters
    ----------
    rows : sequence of dict
        Metric rows, one per run.
    by : sequence of str
        Grouping columns, e.g. ``("controller",)`` or ``("controller", "terrain")``.
    metrics : sequence of str, optional
        Metrics to aggregate; default :func:`metric_names` of ``rows``. A row lacking a
        metric (or holding None) is left out of that metric's statistics.
    confidence : float, optional
        If given (e.g. 0.95), also the Student-t interval half-width per metric.
    """
    metrics = list(metrics) if metrics is not None else metric_names(rows, by)
    result = []
    for key, members in group_rows(rows, by).items():
        summary = {}
        for name in metrics:
            values = [row[name] for row in members if row.get(name) is not None]
            summary[name] = _summarise(np.asarray(values, dtype=float), confidence)
        result.append(
            GroupStats(
                key=dict(zip(by, key, strict=True)),
                n=len(members),
                mean={name: s[0] for name, s in summary.items()},
                std={name: s[1] for name, s in summary.items()},
                half_width=None if confidence is None else {m: s[2] for m, s in summary.items()},
                confidence=confidence,
            )
        )
    return result


def interquartile_mean(values) -> float:
    """Mean of the middle 50 % of ``values`` (25 % trimmed from each end), the aggregate
    that Agarwal et al. (2021, rliable) recommend over few training runs; NaN if empty.
    rliable's own (:func:`analysis.statistics.iqm`)."""
    # imported here: rliable takes seconds to import, and every command imports this module
    from analysis.statistics import iqm

    return iqm(values)


@dataclass(frozen=True)
class NestedStats:
    """A metric over units (training seeds) of repeated runs (evaluation seeds).

    key : the group's columns. unit_means : {unit: mean over its runs}. mean : mean of
    the unit means. half_width : half-width of the ``confidence`` t-interval over the unit
    means (NaN below 2 units). iqm : interquartile mean over all runs. worst : the largest
    unit mean. n_runs : runs in all. geometric : (geometric mean, low, high) of the unit
    means, the interval by :func:`log_t_interval` (all NaN unless every unit mean is > 0).
    """

    key: dict
    unit_means: dict
    mean: float
    half_width: float
    iqm: float
    worst: float
    n_runs: int
    geometric: tuple[float, float, float] = (math.nan, math.nan, math.nan)


def aggregate_nested(
    rows: Sequence[dict], by: Sequence[str], unit: str, metric: str, confidence: float = 0.95
) -> list[NestedStats]:
    """``metric`` per group of ``by``: each ``unit``'s mean over its rows first (e.g. a
    training seed's mean over evaluation seeds), then the mean and t-interval of those, so
    the interval speaks of the spread between units (training runs), not between runs;
    ``geometric`` is their geometric mean with its interval (:func:`log_t_interval`), the
    one to show for a positive metric."""
    result = []
    for key, members in group_rows(rows, by).items():
        values = [(row[unit], row[metric]) for row in members if row.get(metric) is not None]
        per_unit: dict = {}
        for u, value in values:
            per_unit.setdefault(u, []).append(value)
        unit_means = {u: float(np.mean(v)) for u, v in sorted(per_unit.items())}
        means = np.array(list(unit_means.values()))
        result.append(
            NestedStats(
                key=dict(zip(by, key, strict=True)),
                unit_means=unit_means,
                mean=float(means.mean()) if means.size else math.nan,
                half_width=t_half_width(means, confidence),
                iqm=interquartile_mean([v for _, v in values]),
                worst=float(means.max()) if means.size else math.nan,
                n_runs=len(values),
                geometric=log_t_interval(means, confidence),
            )
        )
    return result


# --- formatting -----------------------------------------------------------------------


def format_number(x: float, sig: int = 3) -> str:
    """Format ``x`` with ``sig`` significant figures in fixed point, switching to
    scientific notation below 1e-3 or from 1e6 in magnitude; large values keep all their
    integer digits (12345.6 -> "12346")."""
    if not math.isfinite(x):
        return str(float(x))
    if x == 0:
        return "0"
    exponent = math.floor(math.log10(abs(x)))
    if exponent < -3 or exponent >= 6:
        return f"{x:.{sig - 1}e}"
    return f"{x:.{max(sig - 1 - exponent, 0)}f}"


def format_mean_std(mean: float, std: float, sig: int = 3, pm: str = "±") -> str:
    """``"mean ± std"``, or just the mean when the std is NaN (a single run)."""
    if math.isnan(std):
        return format_number(mean, sig)
    return f"{format_number(mean, sig)} {pm} {format_number(std, sig)}"


def _metrics_of(groups: Sequence[GroupStats], metrics: Sequence[str] | None) -> list[str]:
    if metrics is not None:
        return list(metrics)
    return list(dict.fromkeys(name for g in groups for name in g.mean))


def _cells(
    groups: Sequence[GroupStats], metrics: Sequence[str] | None, sig: int
) -> tuple[list[str], list[list[str]]]:
    """Header and body cells (strings) shared by the text, rich and Markdown renderers."""
    metrics = _metrics_of(groups, metrics)
    header = [*groups[0].key, "n", *metrics] if groups else []
    body = [
        [*map(str, g.key.values()), str(g.n)]
        + [format_mean_std(g.mean[m], g.std[m], sig) for m in metrics]
        for g in groups
    ]
    return header, body


# --- renderers ------------------------------------------------------------------------


def render_text(
    groups: Sequence[GroupStats], metrics: Sequence[str] | None = None, sig: int = 3
) -> str:
    """Plain fixed-width table: key columns left-aligned, numbers right-aligned."""
    header, body = _cells(groups, metrics, sig)
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header))]
    n_keys = len(header) - len(_metrics_of(groups, metrics)) - 1

    def line(cells: list[str]) -> str:
        return "  ".join(
            c.ljust(w) if i < n_keys else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(header), rule, *map(line, body)]) + "\n"


def rich_table(
    groups: Sequence[GroupStats],
    metrics: Sequence[str] | None = None,
    sig: int = 3,
    title: str | None = None,
) -> Table:
    """The same table as a :class:`rich.table.Table` for terminal display."""
    header, body = _cells(groups, metrics, sig)
    n_keys = len(header) - len(_metrics_of(groups, metrics)) - 1
    table = Table(title=title)
    for i, name in enumerate(header):
        table.add_column(name, justify="left" if i < n_keys else "right")
    for row in body:
        table.add_row(*row)
    return table


def print_table(
    groups: Sequence[GroupStats],
    metrics: Sequence[str] | None = None,
    sig: int = 3,
    console: Console | None = None,
) -> None:
    """Print a rich table on a terminal, or the plain text table otherwise (pipes, logs)."""
    console = console or Console()
    if console.is_terminal:
        console.print(rich_table(groups, metrics, sig))
    else:
        console.file.write(render_text(groups, metrics, sig))


def render_markdown(
    groups: Sequence[GroupStats], metrics: Sequence[str] | None = None, sig: int = 3
) -> str:
    """GitHub Markdown table with ``mean ± std`` cells."""
    header, body = _cells(groups, metrics, sig)
    n_keys = len(header) - len(_metrics_of(groups, metrics)) - 1
    align = ["---" if i < n_keys else "--:" for i in range(len(header))]
    lines = [header, align, *body]
    return "\n".join("| " + " | ".join(cells) + " |" for cells in lines) + "\n"


def render_csv(groups: Sequence[GroupStats], metrics: Sequence[str] | None = None) -> str:
    """CSV with the key columns, ``n``, then ``<metric>_mean`` and ``<metric>_std`` (and
    ``<metric>_ci<level>``, the t-interval half-width, when computed) per metric; floats at
    full (repr) precision."""
    if not groups:
        return ""
    metrics = _metrics_of(groups, metrics)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    ci = groups[0].half_width is not None
    suffix = f"ci{100 * groups[0].confidence:g}" if ci else ""
    header = [*groups[0].key, "n"]
    for m in metrics:
        header += [f"{m}_mean", f"{m}_std"] + ([f"{m}_{suffix}"] if ci else [])
    writer.writerow(header)
    for g in groups:
        row = [*g.key.values(), g.n]
        for m in metrics:
            row += [repr(g.mean[m]), repr(g.std[m])] + ([repr(g.half_width[m])] if ci else [])
        writer.writerow(row)
    return buffer.getvalue()


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def latex_escape(text: str) -> str:
    """Escape LaTeX special characters (``_`` -> ``\\_`` and so on)."""
    return "".join(_LATEX_SPECIAL.get(c, c) for c in str(text))


def best_groups(groups: Sequence[GroupStats], metric: str, higher_is_better: bool) -> set[int]:
    """Indices of the groups whose mean of ``metric`` is best (ties all count); empty when
    no group stands out (every group ties, or no mean is finite)."""
    means = np.array([g.mean.get(metric, math.nan) for g in groups], dtype=float)
    if not np.any(np.isfinite(means)):
        return set()
    best = np.nanmax(means) if higher_is_better else np.nanmin(means)
    winners = {int(i) for i in np.flatnonzero(means == best)}
    return winners if len(winners) < len(groups) else set()


def render_latex(
    groups: Sequence[GroupStats],
    metrics: Sequence[str] | None = None,
    sig: int = 3,
    higher_is_better: Sequence[str] = HIGHER_IS_BETTER,
) -> str:
    """booktabs ``tabular`` with ``mean $\\pm$ std`` cells and the best mean of each
    metric in bold (lowest, or highest for ``higher_is_better`` metrics)."""
    metrics = _metrics_of(groups, metrics)
    keys = list(groups[0].key) if groups else []
    best = {m: best_groups(groups, m, m in higher_is_better) for m in metrics}
    lines = [
        r"\begin{tabular}{" + "l" * len(keys) + "r" * (len(metrics) + 1) + "}",
        r"\toprule",
        " & ".join(latex_escape(h) for h in [*keys, "n", *metrics]) + r" \\",
        r"\midrule",
    ]
    for i, g in enumerate(groups):
        cells = [latex_escape(v) for v in g.key.values()] + [str(g.n)]
        for m in metrics:
            cell = format_mean_std(g.mean[m], g.std[m], sig, pm=r"$\pm$")
            cells.append(rf"\textbf{{{cell}}}" if i in best[m] else cell)
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


# --- raw metric rows ------------------------------------------------------------------


def write_metrics_csv(rows: Sequence[dict], path: str | Path) -> Path:
    """Write metric rows to ``path``: :data:`~analysis.metrics.METRIC_COLUMNS` first, then
    extra columns in first-seen order. Floats are written with ``repr`` (exact round trip);
    None and missing values as empty cells."""
    path = Path(path)
    extra = dict.fromkeys(k for row in rows for k in row if k not in METRIC_COLUMNS)
    columns = [*METRIC_COLUMNS, *extra]
    with path.open("w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(name)) for name in columns])
    return path


def _cell(value) -> str:
    if value is None:
        return ""
    return repr(float(value)) if isinstance(value, float | np.floating) else str(value)


def _parse(name: str, text: str):
    """Cell text back to a value: strings for :data:`TEXT_COLUMNS`, None when empty,
    else int, else float, else the text."""
    if name in TEXT_COLUMNS:
        return text
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


def read_metrics_csv(path: str | Path) -> list[dict]:
    """Read rows written by :func:`write_metrics_csv`, restoring ints, floats and None."""
    with Path(path).open(newline="") as f:
        return [{k: _parse(k, v) for k, v in row.items()} for row in csv.DictReader(f)]
